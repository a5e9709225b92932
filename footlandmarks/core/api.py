"""The one call a script needs: ``predict_landmarks``.

    from footlandmarks.core import predict_landmarks
    result = predict_landmarks(V, {"heel": [x, y, z], ...}, scan_points)
    result.landmarks["heel"]        # in the scan's coordinates and units

Pipeline: both sets normalised (unit robust bounding-box diagonal) -> rigid
CPD with scale from several starts, for the template and (side="auto") its
mirror image -> the scan is mapped into the template's normalised frame, where
everything after runs -> (ours) affine CPD + ICP -> deformation graph fitted by
non-rigid ICP, stiff to soft -> landmarks moved by the graph, mapped back to
the scan's frame. ``method="icp"`` / ``"cpd"`` run the paper's baselines
through the same inputs and the same result type.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from . import validate
from .ankle_cut import MISPOSED, cut_warning, find_cut, low_part
from .baselines import cpd_nonrigid
from .correspondences import Matching, TargetSurface
from .diagnostics import diagnostics, fit_warnings, scale_limits, snap, stretch
from .errors import FootLandmarksError, InputError, SeveralPartsError
from .geometry import (MIRROR, Similarity, even_subsample, faces_within, normalizing_similarity,
                       open_edge_extents, open_edge_vertices, point_cloud_normals, spatial_order,
                       subsample, vertex_normals)
from .graph import build_graph, deform
from .leg import above_with_leg
from .measurements import FRAME_NEEDS, foot_frame, foot_measurements
from .options import Options
from .partial import ONE_SIDED_SCALE, align_one_sided, flatness, looks_one_sided
from .registration import Stage, fit_graph
from .rigid import (Affine, cpd_affine, icp_affine_symmetric, icp_scaled, multi_start_cpd,
                    pca_starts, symmetric_fit_score)
from .scan_cleanup import (CROP_MARGIN, CROP_WARNING, above_template, floor_kept, floor_warning,
                           refuse_several_feet, thinned, two_parts, worth_cropping)
from .two_feet import SPLIT_STRETCH, one_foot_of_two, stretched
from .winding import outward_inputs

METHODS = ("graph", "icp", "cpd")
CUT_ROUNDS = 3                        # rigid stages run again below a scan's ankle cut, at most
ONE_SIDED_POSES = 8                   # one-sided scans: rigid poses refined and ranked by the
                                      # graph's bending (4: 4 of 40 soles on the wrong side, 8: 1)
PRUNE_BENDING = 2.5                   # one-sided scans: a pose bending this many times the least
                                      # after the first stiff stage is not ranked further (of 57
                                      # soles' winners the most was 1.8; about 2-3 of 8 go on)
BENDING_SIDE = 0.25                   # one-sided scans: the other side bending this much more
                                      # (relative) is a side score of 1
AFFINE_ICP_POINTS = 4000              # template points in the affine ICP polish
POLISH_SCAN_POINTS = 8000             # scan points pairing scan -> template in the ICP polishes and
                                      # side scores: a uniform subset of a denser scan (a 30k-point
                                      # scan then costs about what a 5k one does)
SIDE_DECIDED = 2.0                    # side votes: a gap of the first two beyond this decides alone
                                      # (74 standard and hard whole feet: the third vote 0.6-1.45,
                                      # never against the first two; they summed 0.66-3.8, past 2.0
                                      # on 49): the third, an affine ICP per side, is then skipped
SIDE_TRUST = 0.85                     # a point-cloud normal takes the template's side only where
                                      # the two lines agree this well (TargetSurface.orient_like)


@dataclass
class Result:
    """Predicted landmarks and what the fit did, in the target's coordinates and units."""

    names: list
    landmark_array: np.ndarray           # (m, 3), row i is names[i]
    deformed_vertices: np.ndarray        # the whole template, fitted onto the target
    transform: Similarity                # rigid stage, template -> target; det(R) = -1 when mirrored
    affine: np.ndarray | None            # 4x4 of the affine stage in the target frame (ours), or None
    landmark_distance: dict              # name -> distance to the target surface
    landmark_in_scan: dict               # name -> False where the scan did not see that landmark
    fit_residual: float                  # median distance from the fitted template points to the target
    coverage: float                      # fraction of the template the scan covers
    side: str                            # "same" as the template, or "mirrored"
    target_side: str | None              # "left" / "right" when the template's side is given
    side_margin: float                   # how clearly the side was decided (auto only; < 1 is uncertain)
    iterations: int
    energy: float                        # final E_total (normalised frame) for the last correspondences
    energy_trace: list                   # E_total at the end of each stiffness stage
    seconds: float
    stage_seconds: dict                  # rigid (with a leg's search and the cut rounds), affine, graph,
                                         # nonrigid (summed over the poses fitted), output
    method: str
    options: Options
    warnings: list = field(default_factory=list)
    measurements: dict = field(default_factory=dict)   # name -> Measurement (core.measurements)
    in_scan_distance: float = float("nan")   # a landmark this close to the scan counts as seen
    scan_kept: np.ndarray | None = None      # which of the target points were registered against
                                             # (False: left out as a floor, a leg or the other
                                             # of two touching feet); None: all
    stretch: np.ndarray | None = None        # singular values of the fit's overall affine map
                                             # (diagnostics.stretch; a foot's fit: 0.7-1.3)
    feet_in_scan: int = 1                    # 2: two feet were found in the scan and these
                                             # landmarks are one's (other_foot=True: the other's);
                                             # 1 otherwise, also with split_two_feet=False
    bending: float = float("nan")            # how far the graph bent the template to fit
                                             # (registration.FitTrace.bending: whole feet
                                             # 0.03-0.09; nan for the baselines)

    @property
    def landmarks(self) -> dict:
        return {n: self.landmark_array[i].copy() for i, n in enumerate(self.names)}

    @property
    def scale(self) -> float:
        return float(self.transform.s)

    @property
    def measurement_values(self) -> dict:
        """{name: value or None} of the foot measurements (scan units; big_toe_angle in degrees)."""
        return {k: m.value for k, m in self.measurements.items()}

    def summary(self) -> dict:
        """Plain values for CSV/JSON writers."""
        return {"method": self.method, "side": self.target_side or self.side,
                "side_margin": self.side_margin, "iterations": self.iterations,
                "energy": self.energy, "fit_residual": self.fit_residual, "coverage": self.coverage,
                "scale": self.scale, "seconds": self.seconds, "feet_in_scan": self.feet_in_scan,
                "bending": self.bending, "warnings": list(self.warnings)}


def predict_landmarks(template_vertices, template_landmarks, target_points, *,
                      template_faces=None, target_faces=None, options: Options | None = None,
                      method: str = "graph", progress=None, **overrides) -> Result:
    """Register the template onto the target and return the landmarks it carries there.

    template_vertices: (n, 3) template points (mesh vertices).
    template_landmarks: {name: [x, y, z]} (or (names, (m, 3) array)) in the template's frame;
        they need not be template vertices.
    target_points: (N, 3) scan points or mesh vertices; target_faces optional.
    options: an Options (Options.paper() for the published settings); keyword
        overrides such as n_nodes=300 are applied on top.
    method: "graph" (the method), "icp" or "cpd" (the paper's baselines).
    progress: optional callable(fraction in [0, 1], stage name), called between stages and
        at every ICP iteration; an exception it raises (a user's cancel) ends the run there.

    Raises a FootLandmarksError (a ValueError) with a readable message for bad input.
    Never modifies the arrays passed in.
    """
    opts = (options or Options()).replace(**overrides).validate()
    return _predict_feet(opts, template_vertices, template_landmarks, target_points, template_faces,
                         target_faces, method, progress, both=False)[0]


def predict_feet(template_vertices, template_landmarks, target_points, *, template_faces=None,
                 target_faces=None, options: Options | None = None, method: str = "graph",
                 progress=None, **overrides) -> list:
    """Every foot in the scan: [Result] for one foot; for a scan holding two (feet_in_scan ==
    2), [the foot predict_landmarks gives, the one it leaves out], the same two Results as
    predict_landmarks with other_foot False and True, from one pass (both feet's fits are
    made once: 4 registrations against 7 for the two calls on touching feet, 2 against 4 apart).
    Arguments as predict_landmarks."""
    opts = (options or Options()).replace(**overrides).validate()
    return _predict_feet(opts, template_vertices, template_landmarks, target_points, template_faces,
                         target_faces, method, progress, both=True)


def _predict_feet(opts, template_vertices, template_landmarks, target_points, template_faces,
                  target_faces, method, progress, both) -> list:
    """predict_landmarks (both=False: one Result in the list) or predict_feet."""
    split = method == "graph" and opts.split_two_feet
    try:
        r = _predict(template_vertices, template_landmarks, target_points, template_faces,
                     target_faces, opts, method, progress, {}, crop_rounds=2)
    except SeveralPartsError as several:
        if not split:
            raise
        try:
            feet = _one_of_two_feet(opts, template_vertices, template_landmarks, target_points,
                                    template_faces, target_faces, progress, apart=True, both=both)
        except FootLandmarksError:         # a part that cannot be registered: not two feet
            feet = None
        if feet is None:
            raise several
        return feet
    if split and stretched(r.stretch, SPLIT_STRETCH):
        return _one_of_two_feet(opts, template_vertices, template_landmarks, target_points,
                                template_faces, target_faces, progress, whole=r, both=both) or [r]
    return [r]


def _one_of_two_feet(opts, template_vertices, template_landmarks, target_points, template_faces,
                     target_faces, progress, whole=None, apart=False, both=False) -> list | None:
    """core.two_feet.one_foot_of_two on the caller's scan less its floor, registering each
    foot like predict_landmarks does: feet touching (whole: the stretched fit over both) or
    apart (separate parts, scan_cleanup.two_parts). [the foot asked for], with both=True
    [it, the other]; None when the scan does not hold two feet."""
    t = time.perf_counter() - (whole.seconds if whole is not None else 0.0)
    X = validate.points(target_points, "target")
    FX = validate.faces(target_faces, len(X), "target")
    report = progress or (lambda f, s: None)

    def register(idx, options, step):
        f = _predict(template_vertices, template_landmarks, X[idx], template_faces,
                     faces_within(FX, _mask(len(X), idx)), options, "graph",
                     lambda q, st: report(q, f"one foot of two ({step}): {st}"), {}, 2)
        f.scan_kept = _mask(len(X), idx if f.scan_kept is None else idx[f.scan_kept])
        return f

    floor = None
    if opts.remove_floor:                      # a floor joins the feet: cut without it
        floor = floor_kept(X, validate.points(template_vertices, "template"), _streams(opts.seed)[5])
    labels = None
    if apart:
        labels = two_parts(X if floor is None else X[floor])
        if labels is None:
            return None
    feet = one_foot_of_two(X, floor, opts, register, whole=whole, labels=labels, both=both)
    if feet is None:
        return None
    feet = feet if both else [feet]
    for f in feet:                             # the whole call's time (the feet share the fits)
        f.seconds = time.perf_counter() - t
    return feet


def _predict(template_vertices, template_landmarks, target_points, template_faces, target_faces,
             options, method, progress, overrides, crop_rounds, scan_total=None) -> Result:
    """predict_landmarks; crop_rounds: how many more times a leg may be cropped off and the
    registration restarted; scan_total: the caller's point count, for the crop warning."""
    t_start = time.perf_counter()
    opts = (options or Options()).replace(**overrides) if overrides else (options or Options())
    opts.validate()
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    V = validate.points(template_vertices, "template")
    X = validate.points(target_points, "target")
    n_in = len(X)
    F = validate.faces(template_faces, len(V), "template")
    FX = validate.faces(target_faces, len(X), "target")
    names, L = validate.landmarks(template_landmarks)
    validate.landmarks_near(V, names, L)
    # the facing test compares normals' sides, which come from the faces' winding
    F, FX, winding_warnings = outward_inputs(V, F, X, FX)
    report = progress or (lambda f, s: None)
    # one random stream per stage: a stage's subsets then stay the same when another stage's
    # settings change, so comparing two options compares the options, not two new draws
    rng, rng_surface, rng_affine, rng_fit, rng_thin, rng_floor = _streams(opts.seed)
    X_all, FX_all = X, FX                  # the whole scan: measured on, when a mesh
    idx_all = np.arange(len(X))            # X_all's points among the caller's
    X, FX, scan_normals = thinned(X, FX, opts.max_scan_points, rng_thin)
    floor_share = 0.0
    if method == "graph" and opts.remove_floor:
        keep = floor_kept(X, V, rng_floor)
        if keep is not None:
            floor_share = 1.0 - float(keep.mean())
            X, FX, X_all, FX_all, idx_all, scan_normals = _left_out(keep, X, FX, X_all, FX_all,
                                                                    idx_all, scan_normals)
    timings = {}

    nt, nx = normalizing_similarity(V), normalizing_similarity(X)
    Vn, Ln, Xn = nt.apply(V), nt.apply(L), nx.apply(X)

    t_rigid = time.perf_counter()          # "rigid": the pose, with a leg's search and the cut rounds
    report(0.0, "rigid alignment")
    flat = (flatness(X), flatness(V))                  # scan, template: a sole-only scan is flat
    seems_one_sided = looks_one_sided(X, flat[1])
    one_sided = method == "graph" and (opts.one_sided == "on" or (
        opts.one_sided == "auto" and seems_one_sided))
    refuse_several_feet(Xn, one_sided)
    # the scan points pairing scan -> template in the polishes: one set, the same points in
    # the rigid and the affine stage (the icp baseline and one-sided scans draw their own)
    polish = _polish_index(len(X), rng) if method != "icp" and not one_sided else None
    candidates = []                    # one-sided, pick_by_bending: the rigid poses the graph's
                                       # fit decides among
    if one_sided:
        T, mirrored, margin, sigma2, candidates = _one_sided_stage(Xn, Vn, opts, rng)
    else:
        poses = {}                     # each side's pose, for the ankle-cut check below
        T, mirrored, margin, sigma2 = _rigid_stage(Xn, Vn, opts, method, rng, polish, poses)
    # how far the kept rigid pose is from the scan (trimmed symmetric distance; whole feet at
    # most 0.0198): past MISPOSED the result says the pose may be wrong
    pose_score = poses[mirrored][1] if not one_sided and poses.get(mirrored) else float("nan")
    M, Vw, Lw, Fw, Xw = _working_frame(Vn, Ln, F, Xn, T, mirrored)
    if method == "graph" and opts.crop_leg and not one_sided and crop_rounds > 0:
        above = above_template(Vw, names, Lw, Xw)
        too_small = T.s <= scale_limits(opts, False)[0] * 1.01
        if ((above is not None or too_small) and scan_total is None and not seems_one_sided
                and set(FRAME_NEEDS) <= set(names)):
            # the first fit saw the leg as well, and with 15 cm or more of it that pose is
            # wrong (along the leg, upside down; with 40 cm the scan's length is mostly leg,
            # and the foot comes out at the smallest scale allowed): take the crop from the
            # pose a template with a leg of its own finds (core.leg), when that one finds one
            report(0.05, "finding the foot below the leg")
            up = foot_frame(dict(zip(names, Ln)), Vn).up
            # both sides, as in the rigid stage: the template as given alone saves 1 s a leg
            # scan but scored a little worse in two sweeps (ten cases x six legs: 3.06 vs 3.00
            # mm mean; six right feet x six legs: 3.00 vs 2.93)
            legged = above_with_leg(Xn, Vn, up, CROP_MARGIN,
                                    lambda A, B: _rigid_stage(A, B, opts, method, rng, polish)[:2], rng)
            if worth_cropping(legged):
                above = legged
        r = None
        if above is not None:
            # the rigid fit saw the leg too: start again on the foot (once more, from the
            # better pose); what the caller gave is left as it was
            keep, source, source_faces = ~above, X, FX
            if X_all is not X:
                # X is a subset of a denser scan: crop that one (each point as its nearest in
                # the subset), so the restart keeps its mesh, normals and measurements (on the
                # subset alone a ball girth came out up to 22 mm off)
                keep, source, source_faces = _on_whole(keep, X, X_all), X_all, FX_all
            total = scan_total or len(source)
            try:
                r = _predict(V, (names, L), source[keep], F, faces_within(source_faces, keep), opts,
                             method, lambda f, st: report(0.1 + 0.9 * f, st), {}, crop_rounds - 1,
                             total)
            except SeveralPartsError:
                # the crop cut the scan in two: that was no leg but the bridge between two
                # touching feet; go on uncropped (predict_landmarks then cuts them apart)
                r = None
        if r is not None:
            if not any(w.startswith(CROP_WARNING) for w in r.warnings):     # the last crop says it
                left = 1.0 - keep.sum() / total
                r.warnings.insert(0, f"{CROP_WARNING} by more than {CROP_MARGIN:.0%} of the foot's "
                                     f"length ({100 * left:.0f}% of the scan: a leg the template "
                                     "lacks?) and was left out")
            if floor_share:                # the restart saw the scan without its floor already
                r.warnings.insert(0, floor_warning(floor_share))
            r.warnings[:0] = winding_warnings          # and its faces turned outward already
            inner = idx_all[keep]          # the restart's points among the caller's
            r.scan_kept = _mask(n_in, inner if r.scan_kept is None else inner[r.scan_kept])
            r.seconds = time.perf_counter() - t_start
            return r
    start = _ScanPose(X, FX, X_all, FX_all, idx_all, scan_normals, Xn, polish, T, mirrored, margin,
                      sigma2, pose_score, None, "")
    seen = []                              # a cut scan's poses a poor fit chooses among
    if (method == "graph" and opts.match_cut and not one_sided and scan_total is None
            and set(FRAME_NEEDS) <= set(names)):
        # not in the restart after a leg's crop: the scan's top is then where the crop cut it
        start, seen = _match_cut(start, poses, Vn, Ln, names, nx, opts, method, rng, report)
    timings["rigid"] = time.perf_counter() - t_rigid
    rngs = (rng_surface, rng_affine, rng_fit)
    if seen:                                 # the first pose and at least one cut round's
        n = len(seen)
        each = [{} for _ in seen]            # the stages' seconds, summed over the poses below
        fits = [_deformation(s, Vn, Ln, F, opts, method, False, None, [copy.deepcopy(r) for r in rngs],
                             lambda f, st, i=i: report(0.1 + 0.85 * (i + f) / n,
                                                       f"pose {i + 1} of {n}: {st}"),
                             each[i]) for i, s in enumerate(seen)]
        for stage in each[0]:
            timings[stage] = sum(e[stage] for e in each)
        k = int(np.argmin([f.bending for f in fits]))
        start, fit = seen[k], fits[k]
    else:
        graph_fit = None
        if len(candidates) > 1:
            graph_fit, T, mirrored, margin = _pick_by_bending(candidates, Vn, Ln, F, Xn, FX,
                                                              scan_normals, opts, rng_surface, rng_fit,
                                                              report, timings)
            start = replace(start, T=T, mirrored=mirrored, margin=margin)
        fit = _deformation(start, Vn, Ln, F, opts, method, one_sided, graph_fit, rngs, report, timings)
    # what the rest reads of the pose kept: the scan as then fitted, the pose, its cut
    X, FX, X_all, FX_all, idx_all = start.X, start.FX, start.X_all, start.FX_all, start.idx_all
    T, mirrored, margin, pose_score = start.T, start.mirrored, start.margin, start.pose_score
    cut, capped = start.cut, start.capped
    M, Vw, Xw, target, Yd, LYd, fit_pts = fit.M, fit.Vw, fit.Xw, fit.target, fit.Yd, fit.LYd, fit.fit_pts
    energy, trace, iterations, bending = fit.energy, fit.trace, fit.iterations, fit.bending
    to_world = nx.inverse().compose(T)
    unit = to_world.s                                   # working-frame length -> scan units
    rigid_world = to_world.compose(Similarity(1.0, M, np.zeros(3))).compose(nt)
    affine_world = None
    if fit.A4 is not None:
        W4 = to_world.matrix()
        affine_world = W4 @ fit.A4 @ np.linalg.inv(W4)

    t = time.perf_counter()
    report(0.95, "landmarks")
    if opts.snap_landmarks:
        LYd = snap(LYd, target, Xw, FX)
    diag = diagnostics(LYd, fit_pts, target, Xw, FX)
    diag["stretch"] = stretch(Vw, Yd)
    diag["bending"] = bending
    diag["pose_score"] = pose_score if method == "graph" else float("nan")
    warnings = fit_warnings(V, X, T, opts, mirrored, margin, diag, names, unit, one_sided, flat,
                         seems_one_sided)
    if floor_share:
        warnings.insert(0, floor_warning(floor_share))
    warnings[:0] = winding_warnings
    if cut is not None:
        warnings.insert(0, cut_warning(cut, capped))
    landmarks_world = to_world.apply(LYd)
    measurements = {}
    if opts.measurements:
        # a mesh's sections are its edge crossings (cheap at any size); points give slabs
        surface, surface_faces = (X_all, FX_all) if FX_all is not None else (X, None)
        measurements = foot_measurements(dict(zip(names, landmarks_world)), surface, surface_faces)
    timings["output"] = time.perf_counter() - t
    report(1.0, "done")
    side = "mirrored" if mirrored else "same"
    target_side = None
    if opts.template_side is not None:
        other = {"left": "right", "right": "left"}[opts.template_side]
        target_side = other if mirrored else opts.template_side
    return Result(
        names=names, landmark_array=landmarks_world, deformed_vertices=to_world.apply(Yd),
        transform=rigid_world, affine=affine_world,
        landmark_distance={n: float(d * unit) for n, d in zip(names, diag["landmark_distance"])},
        landmark_in_scan={n: bool(v) for n, v in zip(names, diag["in_scan"])},
        fit_residual=diag["residual"] * unit, coverage=diag["coverage"], side=side,
        target_side=target_side, side_margin=float(margin), iterations=int(iterations),
        energy=float(energy), energy_trace=[float(e) for e in trace],
        seconds=time.perf_counter() - t_start, stage_seconds=timings, method=method, options=opts,
        warnings=warnings, measurements=measurements, in_scan_distance=float(diag["near"] * unit),
        scan_kept=None if len(idx_all) == n_in else _mask(n_in, idx_all), stretch=diag["stretch"],
        bending=float(bending))


# ----------------------------------------------------------------------------- stages

def _rigid_stage(Xn, Vn, opts: Options, method: str, rng, polish=None, poses=None):
    """(T template_n -> target_n, mirrored?, side score margin, CPD sigma^2).

    side="auto" fits the template and its mirror image and keeps the likelier:
    a right foot is a mirrored left foot, and the landmark names stay right
    (the medial extreme of the mirror is still medial). The decision adds three
    votes, each scaled by its typical gap between the right and the wrong side
    on footbench: the CPD log-likelihood (0.3 per point), the trimmed symmetric
    surface distance after the ICP polish (0.006) and the same after an affine
    polish (0.005). Each alone got one or two of 120 full-foot cases wrong;
    together, none. The third (an affine ICP per side) is only run when the first two
    leave the gap within SIDE_DECIDED: no third vote seen came near that size.
    """
    sides = _sides(opts)
    fits = {}
    tree_x = cKDTree(Xn)             # built once: a real scan's tree costs more than the fits using it
    Xr = Xn if polish is None else Xn[polish]
    for mirrored in sides:
        Vs = Vn @ MIRROR.T if mirrored else Vn
        if method == "icp":
            T, score = _icp_baseline(Xn, Vs, rng)
            fits[mirrored] = _SideFit([score / 0.006], T, None, score)
            continue
        rig = multi_start_cpd(Xn, Vs, rng, w=opts.cpd_w, n_roll=opts.n_roll,
                              scale_bounds=opts.scale_bounds)
        # CPD on subsets with an outlier weight leaves a small bias (scale a little low); a
        # trimmed ICP on the dense sets polishes it (exact for a scan equal to the template)
        Vp = Vs[even_subsample(Vs, 1500, rng)]
        T, _, _ = icp_scaled(Xn, Vp, rig.transform, max_iter=10, trim=0.9, tol=1e-5,
                             scale_bounds=opts.scale_bounds, tree=tree_x)
        votes = [rig.cpd.objective / 0.3]
        Y = T.apply(Vp)
        score = (symmetric_fit_score(Y, Xn, tree_x=tree_x, X_rev=Xr)
                 if len(sides) == 2 or poses is not None else None)
        if len(sides) == 2:
            votes.append(score / 0.006)
        fits[mirrored] = _SideFit(votes, T, rig.cpd.sigma2, score, Y)
    if len(fits) == 2:
        gap = sum(fits[True].votes) - sum(fits[False].votes)    # > 0: the mirror fits worse
        if abs(gap) <= SIDE_DECIDED and method != "icp":
            for f in fits.values():
                A = icp_affine_symmetric(Xn, f.polished, Affine(np.eye(3), np.zeros(3)), max_iter=6,
                                         tree_x=tree_x, X_rev=Xr)
                f.votes.append(symmetric_fit_score(A.apply(f.polished), Xn, tree_x=tree_x, X_rev=Xr)
                               / 0.005)
            gap = sum(fits[True].votes) - sum(fits[False].votes)
        mirrored, margin = gap < 0, abs(gap)
    else:
        mirrored, margin = sides[0], float("nan")
    if poses is not None:
        # poses: filled with {mirrored?: (T, its trimmed symmetric distance to the scan)}
        poses.update({m: (f.T, f.score) for m, f in fits.items()})
    return fits[mirrored].T, mirrored, margin, fits[mirrored].sigma2


@dataclass
class _SideFit:
    """One side's rigid fit in _rigid_stage: its side votes so far, the transform, CPD's
    sigma^2 (None for the icp baseline), its trimmed symmetric distance to the scan (None
    when unused) and the polished template subset the third vote starts from."""

    votes: list
    T: Similarity
    sigma2: float | None
    score: float | None
    polished: np.ndarray | None = None


def _streams(seed):
    """The random streams of one run: rigid, surface, affine, fit, thinning, floor."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(6))


def working_scan(target_points, target_faces=None, options: Options | None = None):
    """(points, faces, normals): the scan as predict_landmarks registers it with these options,
    i.e. the same uniform subset when it has more than max_scan_points points (then faces is
    None and normals are the whole mesh's at the kept vertices, or None for a point cloud);
    otherwise the scan itself. For callers that measure against the scan afterwards."""
    opts = options or Options()
    X = np.asarray(target_points, float)
    FX = None if target_faces is None or not len(target_faces) else np.asarray(target_faces)
    return thinned(X, FX, opts.max_scan_points, _streams(opts.seed)[4])


def _working_frame(Vn, Ln, F, Xn, T, mirrored):
    """(M, template, landmarks, faces, scan) in the working frame: the template's normalised
    frame, mirrored (M) if so decided. The scan comes to the template, so every setting
    after the rigid stage means the same for any scan."""
    M = MIRROR if mirrored else np.eye(3)
    Fw = F[:, ::-1].copy() if (mirrored and F is not None) else F
    return M, Vn @ M.T, Ln @ M.T, Fw, T.inverse().apply(Xn)


@dataclass
class _ScanPose:
    """A rigid pose with the scan as it was fitted then (a cut scan's rounds leave a cap out
    and fit the template below the cut): what the stages after the rigid one start from."""

    X: np.ndarray
    FX: np.ndarray | None
    X_all: np.ndarray
    FX_all: np.ndarray | None
    idx_all: np.ndarray
    normals: np.ndarray | None
    Xn: np.ndarray
    polish: np.ndarray | None
    T: Similarity
    mirrored: bool
    margin: float
    sigma2: float | None
    pose_score: float
    cut: object
    capped: str


def _match_cut(s: _ScanPose, poses: dict, Vn, Ln, names, nx, opts: Options, method: str, rng,
               report):
    """A scan that ends lower up the leg than the template: fit the template below the cut
    (core.ankle_cut), the rigid stage again first, and look again from each new pose until
    the cut settles. Both sides' poses are looked at: the template's extra ankle can win the
    wrong side, and only the other side's pose then shows the cut. Up comes from the
    template's foot frame. s: the rigid stage's pose; poses: each side's (pose, score) there.

    Returns (the pose to go on from, [] or the poses a poor fit chooses among by bending:
    each cut round's on both sides, and the first one where the cut was seen only from the
    low part's pose)."""
    rounds, low_tried, before, seen = 0, False, None, []
    first = s.mirrored
    while rounds < CUT_ROUNDS:
        found = None
        for side in sorted(poses, key=lambda m: m != first):        # the chosen side first
            Ms, Ts = (MIRROR if side else np.eye(3)), poses[side][0]
            found = find_cut(Vn @ Ms.T, names, Ln @ Ms.T, Ts.inverse().apply(s.Xn), s.FX,
                             None if s.normals is None else s.normals @ Ts.R)
            if found is not None:
                break
        if found is None:
            if s.cut is None and not low_tried:
                # no pose shows a cut, but the fit is poor: a scan cut so low that the
                # template's ankle turned the pose on both sides shows its cut from the
                # pose of the template's lowest part (core.ankle_cut.MISPOSED)
                low_tried = True
                if poses[s.mirrored][1] > MISPOSED:
                    before = s             # kept to go back to: a cut seen only from
                    poses = {}             # there must end in a good fit
                    # the cut is looked for first from the side the low part's fit
                    # chose (from the whole template's, case_022 at 10 cm went wrong)
                    first = _rigid_stage(s.Xn, Vn[low_part(Vn, names, Ln)], opts, method, rng,
                                         s.polish, poses)[1]
                    continue
            break
        rounds += 1
        if found.scan_cap is not None:
            X, FX, X_all, FX_all, idx_all, normals = _left_out(
                ~found.scan_cap, s.X, s.FX, s.X_all, s.FX_all, s.idx_all, s.normals)
            s = replace(s, X=X, FX=FX, X_all=X_all, FX_all=FX_all, idx_all=idx_all, normals=normals,
                        Xn=nx.apply(X), polish=_polish_index(len(X), rng),
                        capped="lid" if found.lid or s.capped == "lid" else "edge")
        elif s.cut is not None and np.mean(found.template_kept != s.cut.template_kept) < 0.01:
            s = replace(s, cut=found)
            break
        poses = {}
        report(0.05, "rigid alignment below the ankle cut")
        T, mirrored, margin, sigma2 = _rigid_stage(s.Xn, Vn[found.template_kept], opts, method, rng,
                                                   s.polish, poses)
        s = replace(s, cut=found, T=T, mirrored=mirrored, margin=margin, sigma2=sigma2,
                    pose_score=poses[mirrored][1])
        first = mirrored
        # both sides' poses: the side vote below a low cut can go to the wrong one
        # (the other side's with no side margin: if it wins, its side was not the rigid vote's)
        seen += [s] + [replace(s, T=poses[m][0], mirrored=m, pose_score=poses[m][1], margin=0.0)
                       for m in poses if m != mirrored]
    if s.cut is not None and before is not None and poses[s.mirrored][1] > MISPOSED:
        # seen only from the low part's pose and fitting poorly below the cut too (a scan
        # missing its forefoot does, and its planar end is no ankle cut): the pose before
        # the cut and the cut rounds' ones are each fitted, and the fit bending the
        # template least is kept (as for soles: a wrong pose takes far more bending)
        return s, [before] + seen
    if s.cut is not None and len(seen) > 1 and poses[s.mirrored][1] > MISPOSED:
        # the cut rounds settled on a pose that fits poorly below the cut as well: the side
        # vote below a low cut can go wrong, so each round's pose on both sides is fitted and
        # the least bent kept here too (8 cm open, case_009 seed 2: mirrored 33.6 -> 3.4 mm)
        return s, seen
    return s, []


@dataclass
class _Deformation:
    """The stages after the rigid one, from one pose: the working frame (M, template, scan),
    the scan's surface, the moved template, landmarks and fitted points, the fit's trace and
    the affine stage's 4x4 (working frame; None without one)."""

    M: np.ndarray
    Vw: np.ndarray
    Xw: np.ndarray
    target: TargetSurface
    Yd: np.ndarray
    LYd: np.ndarray
    fit_pts: np.ndarray
    energy: float
    trace: list
    iterations: int
    bending: float
    A4: np.ndarray | None


def _deformation(s: _ScanPose, Vn, Ln, F, opts: Options, method: str, one_sided: bool, graph_fit,
                 rngs, report, timings) -> _Deformation:
    """The affine stage and the graph's fit (or a baseline's) from the pose s; graph_fit: a
    one-sided scan's fit from _pick_by_bending, already done. rngs: the surface, affine and
    fit streams."""
    rng_surface, rng_affine, rng_fit = rngs
    M, Vw, Lw, Fw, Xw = _working_frame(Vn, Ln, F, s.Xn, s.T, s.mirrored)
    fitted = None if s.cut is None else s.cut.template_kept     # template vertices in the data terms
    target = graph_fit[4] if graph_fit is not None else TargetSurface.build(
        Xw, s.FX, max_pull=opts.max_reverse_points, rng=rng_surface,
        normals=None if s.normals is None else s.normals @ s.T.R)
    if method == "graph" and opts.skip_open_edge and graph_fit is None:
        fitted = _skip_open_edge(s, Vw, Xw, target, fitted)
    A4 = None
    energy, trace, iterations, bending = float("nan"), [], 0, float("nan")
    Y, LY = Vw, Lw
    if method == "graph":
        # a global affine polish would squash a whole template into a one-sided scan
        if opts.affine and not one_sided:
            t = time.perf_counter()
            report(0.1, "affine alignment")
            Y, LY, A4 = _affine_stage(Xw, Vw, Lw, opts, s.sigma2, rng_affine, target.tree, s.polish,
                                      fitted)
            timings["affine"] = time.perf_counter() - t
        t = time.perf_counter()
        if graph_fit is not None:               # fitted already, from each pose
            Yd, LYd, fit_pts, tr, _ = graph_fit
        else:
            Yd, LYd, fit_pts, tr = _graph_stage(Y, LY, Fw, target, opts, rng_fit, report, timings,
                                                one_sided, fitted)
            timings["nonrigid"] = time.perf_counter() - t - timings["graph"]
        energy, trace, iterations = tr.energy[-1], tr.energy, tr.iterations
        bending = tr.bending
    elif method == "cpd":
        t = time.perf_counter()
        report(0.2, "non-rigid CPD")
        si, sx = subsample(len(Y), 800, rng_fit), subsample(len(Xw), 1200, rng_fit)
        displace, iterations = cpd_nonrigid(Xw[sx], Y[si], w=opts.cpd_w, max_iter=80)
        Yd, LYd = displace(Y), displace(LY)
        timings["nonrigid"] = time.perf_counter() - t
        fit_pts = Yd[even_subsample(Yd, 4000, rng_fit)]
    else:
        Yd, LYd = Y, LY
        fit_pts = Yd[even_subsample(Yd, 4000, rng_fit)]
    return _Deformation(M, Vw, Xw, target, Yd, LYd, fit_pts, energy, trace, iterations, bending, A4)


RIM_BAND = 0.04        # a cut scan's open edge within this of the template the cut left out
                       # (template lengths, ~1 cm) is the cut's rim, not a part the scanner missed
MAX_EDGE_SHARE = 0.5   # more of the scan on an edge is a triangle soup: no edge is known
RIM_EXTENT = 0.5       # an open edge this wide (template lengths, ~13 cm) is a sole's rim (1.1-1.2),
                       # not a hole's (3 cm radius at the heel: 0.31; 6 mm: 0.12-0.16)
MIN_SEEN = 0.2         # the template beyond an open edge is left out of the fit only while this
                       # much of it stays (sole-less scans keep 60-75 %)


def _skip_open_edge(s: _ScanPose, Vw, Xw, target: TargetSurface, fitted):
    """Set target.edge (the pairs onto it are dropped in every ICP iteration) and return the
    template vertices the data terms see: fitted (None: all) less those beyond the edge."""
    target.edge = scan_edge(s.X, s.FX, s.X_all, s.FX_all)
    if target.edge is not None and s.cut is not None:
        # a cut's own rim stays: the template above the cut is left out already, and the
        # pairs onto the rim hold the kept template's top to it (without this, 8 cm cuts
        # scored 0.03-0.09 mm worse). The rim: the edge whose nearest template vertex is
        # left out or within RIM_BAND of one that is.
        kept = s.cut.template_kept
        near_cut = ~kept
        near_cut[kept] = cKDTree(Vw[~kept]).query(Vw[kept])[0] < RIM_BAND
        on = np.flatnonzero(target.edge)
        target.edge[on[near_cut[cKDTree(Vw).query(Xw[on])[1]]]] = False
        target.edge = target.edge if target.edge.any() else None
    if target.edge is None:
        return fitted
    if s.FX is not None:
        # only a long edge pulls (a sole's rim: a hole's rim pulling as hard cost 0.1-0.3 mm)
        target.rim = target.edge & (open_edge_extents(Xw, s.FX) > RIM_EXTENT)
        target.rim = target.rim if target.rim.any() else None
    # the template beyond the scan's open edge (closest scan point on it) is left out of the
    # affine and the graph's data terms from the start: the scanner never saw it
    seen = ~target.edge[target.tree.query(Vw)[1]]
    if fitted is not None:
        seen &= fitted
    return seen if seen.mean() >= MIN_SEEN else fitted   # a patch of a foot: the pairs' skip only


def scan_edge(X, FX, X_all, FX_all):
    """Per point of the scan X: on its mesh's open edge, or None (a point cloud, a closed mesh).
    X may be a uniform subset of the mesh X_all (a dense scan, thinned): its points within one
    spacing of the whole mesh's edge then stand for it, as a subset keeps few edge vertices."""
    if FX is not None:
        edge = open_edge_vertices(len(X), FX)
    elif FX_all is not None and X_all is not X:
        E = X_all[open_edge_vertices(len(X_all), FX_all)]
        if not len(E):
            return None
        tree = cKDTree(X)
        spacing = float(np.median(tree.query(X[::max(1, len(X) // 5000)], k=2)[0][:, 1]))
        edge = np.zeros(len(X), bool)
        edge[np.unique(np.concatenate(tree.query_ball_point(E, spacing)).astype(np.int64))] = True
    else:
        return None
    # a triangle soup (an STL whose triangles share no vertices) has every vertex on an edge:
    # no edge is known then (a scan without its sole has 12-16 % of its vertices on it)
    return edge if edge.any() and edge.mean() <= MAX_EDGE_SHARE else None


def _left_out(keep, X, FX, X_all, FX_all, idx_all, normals):
    """The scan without the points keep (a mask over X) leaves out: (X, FX, X_all, FX_all,
    idx_all, normals) again. Where X is a subset of a denser scan X_all (measured on), that
    one loses them too, each of its points as its nearest in the subset."""
    if X_all is not X:
        whole = _on_whole(keep, X, X_all)
        X_all, FX_all, idx_all = X_all[whole], faces_within(FX_all, whole), idx_all[whole]
        X, FX = X[keep], None
    else:
        X, FX = X[keep], faces_within(FX, keep)
        X_all, FX_all, idx_all = X, FX, idx_all[keep]
    return X, FX, X_all, FX_all, idx_all, None if normals is None else normals[keep]


def _on_whole(keep, X, X_all):
    """A mask over the subset X of the scan X_all, spread to X_all: each point as its nearest
    in the subset."""
    return keep[cKDTree(X).query(X_all)[1]]


def _mask(n, idx):
    out = np.zeros(n, bool)
    out[idx] = True
    return out


def _polish_index(n, rng):
    """Which of n scan points pair scan -> template in the polishes: None (all), or for a scan
    denser than POLISH_SCAN_POINTS a uniform random subset of that many (drawn only then, so
    the random streams of ordinary scans stay as they were)."""
    return None if n <= POLISH_SCAN_POINTS else subsample(n, POLISH_SCAN_POINTS, rng)


def _sides(opts: Options) -> tuple:
    """The mirrored? hypotheses to fit: one when the side is given, both for "auto"."""
    return {"same": (False,), "mirrored": (True,), "auto": (False, True)}[opts.side]


def _one_sided_stage(Xn, Vn, opts: Options, rng):
    """The rigid stage for a scan that saw one side only (core.partial)."""
    sides = _sides(opts)
    fit = align_one_sided(Xn, Vn, rng, sides=sides, n_roll=opts.n_roll, w=opts.cpd_w,
                          scale_bounds=ONE_SIDED_SCALE,
                          keep=ONE_SIDED_POSES if opts.pick_by_bending else 4,
                          refine_other=opts.pick_by_bending)
    margin = fit.margin if len(sides) == 2 else float("nan")
    poses = [(T, m) for _, m, T in fit.candidates] if opts.pick_by_bending else []
    return fit.transform, fit.mirrored, margin, None, poses


def _pick_by_bending(candidates, Vn, Ln, F, Xn, FX, scan_normals, opts, rng_surface, rng_fit,
                     report, timings):
    """The graph's fit from the rigid pose of a one-sided scan that bends the template least
    ((Yd, LYd, fit points, trace, target), T, mirrored, side margin). On a sole the rigid
    stage's slab distances barely tell the sides apart (the wrong side often fits closer),
    but fitting the wrong side, or a pose turned on the sole, takes far more bending
    (docs/method-notes.md). The poses are ranked by the bending of the stiff stages alone
    (on the coarse points; cut to 6 iterations they ranked 4 of 40 soles wrong again); after
    each stiff stage but the last, poses bending PRUNE_BENDING times the least are dropped
    (the other side's least bent stays, for the side score), and the best goes on from the
    last stiff stage to the end. Every pose's fit draws the same subsets."""
    t, graph_s, n = time.perf_counter(), 0.0, len(candidates)
    n_stiff = max(1, opts.coarse_stages)
    poses = []
    for i, (T, mirrored) in enumerate(candidates):
        report(0.1 + 0.1 * i / n, f"pose {i + 1} of {n}")
        _, Vw, Lw, Fw, Xw = _working_frame(Vn, Ln, F, Xn, T, mirrored)
        target = TargetSurface.build(Xw, FX, max_pull=opts.max_reverse_points,
                                     rng=copy.deepcopy(rng_surface),
                                     normals=None if scan_normals is None else scan_normals @ T.R)
        p = _graph_problem(Vw, Fw, target, opts, copy.deepcopy(rng_fit), lambda f, st: None, timings,
                           True)
        graph_s += timings["graph"]
        poses.append(dict(mirrored=mirrored, T=T, Vw=Vw, Lw=Lw, target=target, problem=p, state=None))
    alive = list(range(n))
    for s in range(n_stiff):
        for k, i in enumerate(alive):
            q = poses[i]
            report(0.2 + 0.3 * (s + k / len(alive)) / n_stiff, f"pose {i + 1} of {n}")
            q["state"] = _fit_problem(q["problem"], q["Vw"], q["target"], opts, lambda f, st: None,
                                      first=s, last=s + 1, start=q["state"])
        alive.sort(key=lambda i: (poses[i]["state"][2].bending, i))
        if s < n_stiff - 1:
            least = poses[alive[0]]["state"][2].bending
            other = [i for i in alive if poses[i]["mirrored"] != poses[alive[0]]["mirrored"]][:1]
            alive = [i for i in alive
                     if poses[i]["state"][2].bending <= PRUNE_BENDING * least or i in other]
    best = poses[alive[0]]
    bend = best["state"][2].bending
    other = [poses[i]["state"][2].bending for i in alive if poses[i]["mirrored"] != best["mirrored"]]
    margin = (other[0] / bend - 1.0) / BENDING_SIDE if other and opts.side == "auto" else float("nan")
    R, Tn, tr = _fit_problem(best["problem"], best["Vw"], best["target"], opts,
                             lambda f, st: report(0.5 + 0.45 * f, st), first=n_stiff, start=best["state"])
    timings["graph"], timings["nonrigid"] = graph_s, time.perf_counter() - t - graph_s
    return ((*_moved(best["problem"], best["Vw"], best["Lw"], R, Tn), tr, best["target"]), best["T"],
            best["mirrored"], margin)


def _affine_stage(Xw, Vw, Lw, opts, sigma2, rng, tree_x=None, polish=None, fitted=None):
    """Affine CPD, then a symmetric affine ICP polish; returns the moved points and the 4x4.

    Without the CPD (affine_cpd=False, the ICP from the rigid fit) footbench's medians
    were lower, but on the real scans the ICP alone bent the template to the scan's
    different ankle cut (left/right disagreement 7.6 mm instead of 3.6): CPD's outlier
    model keeps what the template does not have from pulling it."""
    aff = Affine(np.eye(3), np.zeros(3))
    Vf = Vw if fitted is None else Vw[fitted]     # fitted: the template below a scan's ankle cut
    if opts.affine_cpd:
        si, sx = even_subsample(Vf, opts.cpd_points, rng), subsample(len(Xw), opts.cpd_points, rng)
        s2 = max((sigma2 or 1e-4) * 4.0, 1e-6)
        aff, _, _ = cpd_affine(Xw[sx], Vf[si], w=opts.cpd_w, max_iter=opts.affine_iterations, sigma2=s2)
    aff = icp_affine_symmetric(Xw, Vf[even_subsample(Vf, AFFINE_ICP_POINTS, rng)], aff, tree_x=tree_x,
                               X_rev=None if polish is None else Xw[polish])
    A4 = np.eye(4)
    A4[:3, :3], A4[:3, 3] = aff.A, aff.t
    return aff.apply(Vw), aff.apply(Lw), A4


@dataclass
class _GraphProblem:
    """A graph fit set up on the aligned template: the graph, the template vertices in the
    data terms (Z-ordered), their normals, and the coarse subset (indices into fit_idx) the
    stiff stages fit; fitting its stages in two calls gives what one call gives."""

    graph: object
    fit_idx: np.ndarray
    N: np.ndarray
    coarse: np.ndarray | None


def _graph_problem(Y, Fw, target: TargetSurface, opts: Options, rng, report, timings, one_sided=False,
                   fitted=None) -> _GraphProblem:
    """Build the deformation graph on the (aligned) template Y and pick the points it is fitted
    with; orients a point-cloud target's normals. fitted: which template vertices the data
    terms see (None: all); the graph covers and moves every one."""
    t = time.perf_counter()
    report(0.15, "deformation graph")
    # nodes come from at most 10k evenly spread vertices: the same cover, less work at 44k
    pool = even_subsample(Y, 10000, rng) if len(Y) > 12000 else np.arange(len(Y))
    graph = build_graph(Y[pool], opts.n_nodes, opts.k, opts.graph_neighbors, opts.node_sampling,
                        rng, weighting=opts.weighting)
    graph.node_vertex = pool[graph.node_vertex]
    fit_idx = np.arange(len(Y)) if fitted is None else np.flatnonzero(fitted)
    if opts.max_fit_points is not None and len(fit_idx) > opts.max_fit_points:
        fit_idx = fit_idx[even_subsample(Y[fit_idx], opts.max_fit_points, rng)]
    if Fw is not None:
        N = vertex_normals(Y, Fw)
        if opts.robust:
            # a one-sided scan needs every side (sole against top); a whole one only the sure ones
            target.orient_like(Y, N, trust=0.0 if one_sided else SIDE_TRUST)
    else:
        N = point_cloud_normals(Y)
        target.oriented = False          # unsigned template normals: the facing test ignores sign
    timings["graph"] = time.perf_counter() - t
    coarse = None
    if opts.coarse_stages and len(fit_idx) > opts.coarse_points:
        coarse = even_subsample(Y[fit_idx], opts.coarse_points, rng)
    # the same fit points, put in Z-order: their k-d queries (every ICP iteration) run faster
    order = spatial_order(Y[fit_idx])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    fit_idx = fit_idx[order]
    if coarse is not None:
        coarse = np.sort(rank[coarse])
    return _GraphProblem(graph, fit_idx, N[fit_idx], coarse)


def _fit_problem(p: _GraphProblem, Y, target, opts: Options, report, first=0, last=None, start=None):
    """Fit stages first..last (exclusive; None = to the end) of the schedule; start: the
    (R, T, trace) the stages before first left. Returns (R, T, trace)."""
    stages = _stages(opts, p.coarse)[first:last]
    if not stages and start is not None:
        return start
    R, T, tr, _ = fit_graph(p.graph, Y[p.fit_idx], p.N, target, stages, tol=opts.tol,
                            progress=lambda f: report(0.2 + 0.75 * f, "non-rigid fit"), start=start)
    return R, T, tr


def _moved(p: _GraphProblem, Y, LY, R, T):
    """The template and its landmarks moved by the fitted graph, and the moved fitted points."""
    Yd = deform(Y, p.graph.blend(Y), p.graph.nodes, R, T)
    return Yd, deform(LY, p.graph.blend(LY), p.graph.nodes, R, T), Yd[p.fit_idx]


def _graph_stage(Y, LY, Fw, target: TargetSurface, opts: Options, rng, report, timings, one_sided=False,
                 fitted=None):
    """Build the deformation graph on the (aligned) template and fit it; returns the moved
    template, moved landmarks, the fitted points and the fit trace."""
    p = _graph_problem(Y, Fw, target, opts, rng, report, timings, one_sided, fitted)
    R, T, tr = _fit_problem(p, Y, target, opts, report)
    return (*_moved(p, Y, LY, R, T), tr)


def _stages(opts: Options, coarse=None) -> list[Stage]:
    """The stiffness schedule as stages; the first coarse_stages run on the coarse points."""
    m = Matching(tangential=opts.tangential, reverse=opts.reverse, robust=opts.robust)
    hybrid = opts.solver == "hybrid"
    out = []
    for i, f in enumerate(opts.stiffness_schedule):
        on_coarse = i < opts.coarse_stages
        out.append(Stage(opts.alpha * f, opts.coarse_iterations if on_coarse else opts.iterations, m,
                         translation_solves=hybrid, points=coarse if on_coarse else None))
    return out


def _icp_baseline(Xn, Vn, rng):
    """Scaled rigid ICP from each PCA start, the best by trimmed symmetric distance."""
    Xs = Xn[subsample(len(Xn), 2000, rng)]
    Ys = Vn[subsample(len(Vn), 2000, rng)]
    tree = cKDTree(Xs)
    best = None
    for S in pca_starts(Ys, Xs):
        T, _, _ = icp_scaled(Xs, Ys, S, max_iter=40, tree=tree)
        sc = symmetric_fit_score(T.apply(Ys), Xs)
        if best is None or sc < best[0]:
            best = (sc, T)
    return best[1], best[0]

