"""One options object for the whole pipeline, with the paper's settings one call away.

The operator, the batch CLI and the bench all build an ``Options`` and pass it
to ``predict_landmarks``; a new setting is added here once.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace


@dataclass(frozen=True)
class Options:
    # --- deformation graph (the paper: 500 nodes, k = 10, random sampling)
    n_nodes: int = 150               # (paper: 500) fewer nodes, smoother fit, as accurate
    k: int = 8                        # nodes blended per vertex / landmark (paper: 10)
    graph_neighbors: int = 32         # smoothness neighbours per node (paper: 10, the k nearest)
    node_sampling: str = "fps"        # "fps" (ours) or "random" (paper)
    weighting: str = "sumner"         # "sumner" (1 - d/d_{k+1})^2 (ours: smooth, so landmarks
                                      # depend less on where the nodes fell) or "inverse" 1/d (paper)
    # --- energy and solver (the paper: alpha = 2000, node-wise closed form)
    alpha: float = 2000.0             # final data weight; normalised frame, so unit-independent
    stiffness_schedule: tuple = (0.001, 0.005, 0.05, 0.25, 1.0)
                                      # alpha multipliers, stiff to soft ((1.0,) = paper)
    iterations: int = 5               # ICP iterations per stiffness stage (the soft stages settle
                                      # in a few; the stiff ones get coarse_iterations)
    coarse_stages: int = 2            # the stiffest stages run on a coarse point set (0 = none),
    coarse_points: int = 1000         # this many fitted points,
    coarse_iterations: int = 16       # with this many iterations: large motions (a flexed toe)
                                      # need many stiff iterations; coarse ones cost half
    solver: str = "hybrid"            # "hybrid" (sweeps + exact global translations) or "nodewise" (paper)
    tol: float = 5e-4                 # a stage stops when no point moved more than this in an
                                      # iteration (in template lengths: 0.13 mm on a 26 cm foot)
    max_fit_points: int | None = 3000  # template points in the data term (None = all: paper)
    # --- correspondences (the paper: closest point, point-to-point)
    tangential: float = 0.1           # 1 = point-to-point; 0 = point-to-plane
    reverse: float = 1.0              # weight of scan -> template pairs (0 = paper)
    max_reverse_points: int | None = 5000  # scan points forming those pairs (a random subset of
                                      # a denser scan, each pair weighing `reverse`, so a dense
                                      # scan does not pull harder; None = all)
    max_scan_points: int | None = 50000  # a denser scan is registered on a uniform random subset
                                      # of this many (None = all): as accurate, 300k points
                                      # 6 s -> ~1.6 s; measurements still use a whole mesh
    robust: bool = True               # Welsch-weighted pairs + facing test (outliers, partial scans)
    even_density: bool = True         # a bare cloud sampled far more densely in places: the rigid
                                      # and affine stages see it through an evener subset, its
                                      # reverse pairs weigh its share of the skin (core.scan_density;
                                      # ten meshes drawn as 8000 points with six dense patches
                                      # 4.40 -> 2.78 mm, one side 20x the other 10.86 -> 3.26);
                                      # evenly sampled clouds and meshes untouched
    skip_open_edge: bool = True       # a mesh scan with an open edge (a sole or patch the scanner
                                      # never saw): template points whose closest scan point is
                                      # on that edge pair with nothing (ours)
    cloud_border: bool = True         # a bare point cloud: pairs onto its border or a hole's rim
                                      # (told from each pair's side, core.cloud_border) pair with
                                      # nothing, and the template over a hole is left out (ours;
                                      # a 3 cm hole, five places x ten clouds: 4.41 -> 3.83 mm);
                                      # with skip_open_edge, an end cut square off is read as an
                                      # open edge (core.cloud_ends; 2 cm off the toes 4.22 -> 3.23)
    gap_radius: float | None = 0.023  # template vertices a ball of this radius (template lengths:
                                      # 6 mm of a 26 cm foot) cannot touch from outside, the toe
                                      # gaps and the creases under the toes, pair with nothing in
                                      # the graph's fit, either way: scanners bridge them
                                      # (core.narrow_gaps; ten meshes webbed at 6 / 8 mm, as points:
                                      # 3.06 / 3.30 -> 2.81 / 3.00 mm). None: every vertex (paper)
    template_up: tuple | None = (0.0, 0.0, 1.0)   # which way is up in the template's own coordinates
                                      # (the floor below it: Blender's Z; FIND's template). A scan
                                      # open round its sole (seen from above only): the template
                                      # turned down more steeply than the scan's rim (bare points:
                                      # its lowest normal) is left out of the fit (None: a mesh's
                                      # open-edge test alone). 20 scans with nothing facing down:
                                      # meshes 6.88 -> 4.80 mm, bare points 11.16 -> 5.10. 60+ degrees
                                      # from the up of the template's landmark frame: that up
                                      # instead (api.template_up)
    # --- initial alignment
    side: str = "auto"                # "auto" (detect left/right by fitting the mirror too),
                                      # "same" as the template (paper), or "mirrored"
    template_side: str | None = None  # "left" / "right": the template's side, to name the scan's
    one_sided: str = "auto"           # "auto": a scan much flatter than the template (sole only)
                                      # is aligned to the template's slab (core.partial); "on", "off"
    remove_floor: bool = True         # a floor plane caught beyond the foot's outline is left
                                      # out before anything else (ours)
    crop_leg: bool = True             # scan points well above the template's top (a leg it
                                      # lacks) are left out and the fit started again (ours)
    match_cut: bool = True            # a scan cut lower at the ankle than the template: its cap
                                      # and the template above the cut are left out (core.ankle_cut; ours)
    template_lid: bool = True         # a template cut and capped at its ankle (a scan annotated as
                                      # a template): a scan with more ankle is cropped at the lid,
                                      # and the lid left out of the fit (core.ankle_cut.template_lid; ours)
    split_two_feet: bool = True       # a scan of two feet, apart or touching, is registered
                                      # on each and one foot kept (core.two_feet; ours;
                                      # False: feet apart are refused, touching ones warned)
    other_foot: bool = False          # of two feet, keep the one split_two_feet leaves out
                                      # (the other side's, or the worse fit of two same-side feet)
    affine: bool = True               # affine alignment after the rigid stage (ours)
    affine_cpd: bool = True           # start it with an affine CPD (False: from the rigid fit)
    cpd_w: float = 0.1                # CPD outlier weight
    cpd_points: int = 600             # points per set in the affine CPD
    cpd_sampling: str = "template"    # how the affine CPD draws the scan's points: "template":
                                      # where the template's vertices crowd, relative to the scan's
                                      # own density (core.cpd_sampling; standard suite seeds 0-2
                                      # 2.93 / 2.79 -> 2.77 / 2.63 mm); "uniform": at random (before)
    affine_iterations: int = 10       # its EM iterations: stopped early, it keeps the affine
                                      # map close to the rigid one (30 scored 3.18 mm, 10: 3.00)
    scale_bounds: tuple | None = (0.8, 1.25)  # rigid scale after length normalisation (None = free);
                                      # keeps a partial scan from shrinking the template
    max_bending: float | None = 0.2   # warn when the fit bent the template more than this
                                      # (Result.bending; feet <= ~0.1, a pose turned end to end
                                      # 0.23-0.27; None = never). Measured for these smoothness
                                      # settings: one stiffness stage bends whole feet up to 0.23,
                                      # graph_neighbors=10 up to 0.12, the paper 0.4-1.3
    max_distortion: float | None = 2.0  # warn about a landmark whose surround the fit stretched
                                      # more unevenly than this (Result.landmark_distortion,
                                      # core.distortion; whole feet <= ~1.9 over 3 seeds and 4
                                      # template sizes, a spread big toe's tip slid onto toe 2
                                      # 2.2-2.6; of 360 fits, every landmark above 2 but one was
                                      # 6+ mm off; None = never)
    refit_distorted: bool = True      # ... and then fit the graph once more from the rigid pose
                                      # (no affine stage, twice the stiff iterations), keeping the
                                      # fit of lower energy (whole feet: only where warned)
    repose_bending: float | None = 0.1  # a whole foot's fit bending more than this (Result.bending;
                                      # the standard suite's fits up to 0.093) in a rigid pose far
                                      # from the scan (api.REPOSE_DISTANCE) is fitted again from the
                                      # rigid stage's next three poses, and one bending less (times
                                      # its distance) kept: feet plantarflexed 35-45 degrees, turned
                                      # end to end, 40-85 -> 4-8 mm (docs/method-notes.md); None = never
    pick_by_bending: bool = True      # one-sided scans: the graph is fitted from each of the
                                      # best rigid poses, and the least bent fit kept (ours)
    rim_band: float | None = 0.3      # one-sided scans, with pick_by_bending: after the stiff
                                      # stages the data terms see the template only up to this
                                      # share of the scan's thickness short of its open rim
                                      # (core.partial.below_rim; None: all of it). 40 3 cm soles:
                                      # 9.41 -> 7.80 mm mean (docs/method-notes.md)
    n_roll: int = 4                   # start rotations about the long axis (x2 for the flip)
    # --- output
    snap_landmarks: bool = False      # project each landmark onto the scan surface
    measurements: bool = True         # foot length, widths, girths, heights (core.measurements)
    seed: int = 0

    @staticmethod
    def paper(**overrides) -> "Options":
        """The method as published: random nodes, one stiffness, closest points, node-wise solver."""
        base = Options(n_nodes=500, k=10, graph_neighbors=10, node_sampling="random", weighting="inverse",
                       stiffness_schedule=(1.0,), iterations=30, solver="nodewise",
                       max_fit_points=None, tangential=1.0, reverse=0.0,
                       affine=False, cpd_sampling="uniform", snap_landmarks=False, robust=False,
                       even_density=False,
                       side="same", one_sided="off",
                       crop_leg=False, match_cut=False, template_lid=False, remove_floor=False,
                       split_two_feet=False,
                       skip_open_edge=False, cloud_border=False, gap_radius=None,
                       pick_by_bending=False, rim_band=None, max_bending=None, max_distortion=None,
                       refit_distorted=False, repose_bending=None,
                       coarse_stages=0, tol=2e-4,
                       scale_bounds=None)
        return replace(base, **overrides)

    @staticmethod
    def preset(name: str, **overrides) -> "Options":
        if name == "ours":
            return replace(Options(), **overrides)
        if name == "paper":
            return Options.paper(**overrides)
        from .errors import InputError
        raise InputError(f"unknown preset {name!r}; use 'ours' or 'paper'")

    def replace(self, **changes) -> "Options":
        """A copy with these settings changed; an unknown name raises InputError naming the
        closest option (``predict_landmarks(..., n_node=300)`` reaches here)."""
        unknown = [k for k in changes if k not in OPTION_NAMES]
        if unknown:
            import difflib
            from .errors import InputError
            hints = []
            for k in unknown:
                near = difflib.get_close_matches(k, OPTION_NAMES, n=1)
                hints.append(f"{k!r}" + (f" (did you mean {near[0]!r}?)" if near else ""))
            raise InputError(f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(hints)}; "
                             f"options are: {', '.join(OPTION_NAMES)}")
        return replace(self, **changes)

    def as_dict(self) -> dict:
        return asdict(self)

    def validate(self) -> "Options":
        """self, or InputError listing every setting that is of the wrong kind or out of range."""
        import math
        import numbers

        from .errors import InputError
        problems = [f"{f.name} must be {_FIELD_TYPES[f.name].replace(' | ', ' or ')}, "
                    f"got {getattr(self, f.name)!r}"
                    for f in fields(self) if not _of_kind(getattr(self, f.name), _FIELD_TYPES[f.name])]
        if problems:                       # the range checks below compare: types first
            raise InputError("invalid options: " + "; ".join(problems))
        if self.seed < 0:
            problems.append("seed must be a whole number >= 0")
        if self.n_nodes < 4:
            problems.append("n_nodes must be at least 4")
        if self.k < 1:
            problems.append("k must be at least 1")
        if self.graph_neighbors < 1:
            problems.append("graph_neighbors must be at least 1")
        if self.node_sampling not in ("fps", "random"):
            problems.append("node_sampling must be 'fps' or 'random'")
        if self.weighting not in ("inverse", "sumner"):
            problems.append("weighting must be 'inverse' or 'sumner'")
        if self.solver not in ("hybrid", "nodewise"):
            problems.append("solver must be 'hybrid' or 'nodewise'")
        if not self.alpha > 0:
            problems.append("alpha must be positive")
        if not self.stiffness_schedule or any(
                not isinstance(a, (int, float)) or not a > 0 for a in self.stiffness_schedule):
            problems.append("stiffness_schedule must be a non-empty list of positive factors")
        if self.iterations < 1 or self.coarse_iterations < 1:
            problems.append("iterations and coarse_iterations must be at least 1")
        if self.coarse_stages < 0 or self.coarse_points < 10:
            problems.append("coarse_stages must be >= 0 and coarse_points at least 10")
        if not 0.0 <= self.tangential <= 1.0:
            problems.append("tangential must be within [0, 1]")
        if self.reverse < 0:
            problems.append("reverse must be >= 0")
        if not 0.0 <= self.cpd_w < 1.0:
            problems.append("cpd_w must be within [0, 1)")
        if self.side not in ("auto", "same", "mirrored"):
            problems.append("side must be 'auto', 'same' or 'mirrored'")
        if self.cpd_sampling not in ("template", "uniform"):
            problems.append("cpd_sampling must be 'template' or 'uniform'")
        if self.one_sided not in ("auto", "on", "off"):
            problems.append("one_sided must be 'auto', 'on' or 'off'")
        if self.template_side not in (None, "left", "right"):
            problems.append("template_side must be 'left', 'right' or None")
        if self.rim_band is not None and not 0.0 <= self.rim_band < 1.0:
            problems.append("rim_band must be within [0, 1) (or None: fit all of the template)")
        if self.gap_radius is not None and not 0.0 <= self.gap_radius <= 0.1:
            problems.append("gap_radius must be within [0, 0.1] template lengths (or None: no gaps)")
        if self.max_bending is not None and not self.max_bending > 0:
            problems.append("max_bending must be positive (or None: never warn)")
        if self.repose_bending is not None and not self.repose_bending > 0:
            problems.append("repose_bending must be positive (or None: never fit other poses)")
        if self.max_distortion is not None and not self.max_distortion >= 1.0:
            problems.append("max_distortion must be at least 1 (or None: never warn)")
        if self.scale_bounds is not None and not (
                len(self.scale_bounds) == 2 and 0 < self.scale_bounds[0] < self.scale_bounds[1]):
            problems.append("scale_bounds must be None or (low, high) with 0 < low < high")
        if self.template_up is not None and not (
                len(self.template_up) == 3
                and all(isinstance(a, numbers.Real) and math.isfinite(a) for a in self.template_up)
                and any(a != 0 for a in self.template_up)):
            problems.append("template_up must be None or a direction (x, y, z), not all zero")
        if self.affine_iterations < 1:
            problems.append("affine_iterations must be at least 1")
        if self.cpd_points < 50:
            problems.append("cpd_points must be at least 50")
        if self.max_scan_points is not None and self.max_scan_points < 100:
            problems.append("max_scan_points must be at least 100 (or None for all)")
        if self.max_reverse_points is not None and self.max_reverse_points < 10:
            problems.append("max_reverse_points must be at least 10 (or None for all)")
        if self.max_fit_points is not None and self.max_fit_points < 10:
            problems.append("max_fit_points must be at least 10 (or None for all)")
        if problems:
            raise InputError("invalid options: " + "; ".join(problems))
        return self


OPTION_NAMES = tuple(f.name for f in fields(Options))


def parse_option_pairs(pairs) -> dict:
    """{"name": value} from "name=value" strings (command lines' --set); values are Python
    literals (numbers, None, tuples, True) or else plain strings. Raises InputError for a
    pair without "=" or an unknown option name."""
    import ast
    from .errors import InputError
    out = {}
    for p in pairs or []:
        if "=" not in p:
            raise InputError(f"--set expects OPTION=VALUE, got {p!r}")
        k, v = (x.strip() for x in p.split("=", 1))
        if k not in OPTION_NAMES:
            raise InputError(f"--set: unknown option {k!r}; options are: {', '.join(OPTION_NAMES)}")
        try:
            val = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            val = v
        if isinstance(val, list):
            val = tuple(val)
        kinds = {t.strip() for t in _FIELD_TYPES[k].split("|")}
        kind = "None" if val is None else type(val).__name__
        if kind == "int" and "float" in kinds:
            val, kind = float(val), "float"
        if kind not in kinds:
            raise InputError(f"--set {k}: expected {' or '.join(sorted(kinds))}, got {v!r}")
        out[k] = val
    return out


_FIELD_TYPES = {f.name: str(f.type) for f in fields(Options)}


def _of_kind(value, kinds: str) -> bool:
    """Whether value fits a field annotated kinds ("int", "float | None", ...): numpy numbers
    count, an int is a float, a bool field takes 0 and 1 too; a bool is no count (True nodes)."""
    import numbers

    import numpy as np
    is_bool = isinstance(value, (bool, np.bool_))     # numpy's too (numpy 2 names its type "bool")
    for kind in (k.strip() for k in kinds.split("|")):
        if (kind == "None" and value is None
                or kind == "bool" and (is_bool or isinstance(value, numbers.Integral) and value in (0, 1))
                or kind == "int" and not is_bool and isinstance(value, numbers.Integral)
                or kind == "float" and not is_bool and isinstance(value, numbers.Real)
                or kind == "str" and isinstance(value, str)
                or kind == "tuple" and isinstance(value, (tuple, list))):
            return True
    return False
