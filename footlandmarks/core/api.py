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

Here: the order of the stages and what a scan's defects change in it (a leg cropped and
the fit restarted, or a scan cropped at a template's own lid, an ankle cut's rounds, a
sole's poses); the stages themselves live in
rigid_stage, graph_stage, pose_pick (soles), open_edge and scan_cleanup.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace

import numpy as np

from . import validate
from .ankle_cut import MISPOSED, cut_warning, find_cut, low_part, template_lid
from .baselines import cpd_nonrigid
from .blas_threads import one_blas_thread
from .correspondences import TargetSurface
from .cpd_sampling import template_density_weights, weighted_draw
from .diagnostics import diagnostics, fit_warnings, scale_limits, snap, stretch
from .distortion import landmark_distortion
from .errors import FootLandmarksError, InputError, SeveralPartsError
from .geometry import MIRROR, Similarity, even_subsample, faces_within, normalizing_similarity, subsample
from .graph_stage import graph_stage
from .leg import above_with_leg
from .measurements import FRAME_NEEDS, foot_frame, foot_measurements
from .open_edge import mark_open_edge
from .options import Options
from .partial import flatness, looks_one_sided
from .pose_pick import one_sided_stage, pick_by_bending
from .rigid import Affine, cpd_affine, icp_affine_symmetric
from .rigid_stage import other_poses, polish_index, pose_distance, rigid_stage, working_frame
from .scan_density import even_density, kept_index
from .scan_cleanup import (CROP_MARGIN, CROP_WARNING, LID_CROP_MARGIN, above_template, floor_kept,
                           floor_warning, left_out, lid_kept, lid_warning, mask_of, on_whole,
                           refuse_several_feet, thinned, two_parts, welded, worth_cropping)
from .two_feet import SPLIT_STRETCH, one_foot_of_two, stretched
from .winding import outward_inputs

METHODS = ("graph", "icp", "cpd")
CUT_ROUNDS = 3                        # rigid stages run again below a scan's ankle cut, at most
AFFINE_ICP_POINTS = 4000              # template points in the affine ICP polish
REFIT_STIFF = 2                       # a distortion refit's stiff stages: this many times the
                                      # iterations (case_018: the big toe 31 -> 7 mm)
REPOSE_POSES = 3                      # a fit bending past Options.repose_bending: the other rigid
                                      # poses fitted (feet 7 and 8 of seed 123, clouds: the right
                                      # pose 1st-2nd of the others by its polished distance)
REPOSE_DISTANCE = 0.02                # ... and only where the whole template in the fit's rigid pose
                                      # lies farther from the scan than this (rigid_stage.pose_distance;
                                      # whole feet's poses up to 0.0198, the wrong ones 0.023-0.027):
                                      # a template unlike the scan bends more everywhere
REPOSE_GAIN = 0.95                    # ... and one of them is kept where its bending times its
                                      # rigid distance to the scan is below this share of the
                                      # first's (the 14 such fits of feet 7 and 8: 0.53-0.93;
                                      # a leg cropped at a tilt, right already: 1.28)
REPOSE_CLOSER = 1.15                  # ... of the poses no farther from the scan than this times
                                      # the fit's own rigid distance (the 8 kept of 156 generated
                                      # fits: 0.74-1.07; a template of another foot, 9 of 12 scans
                                      # past both gates, the nearest 1.02-1.23, none kept: their
                                      # fits cost 2.5-3.7 s a scan for nothing)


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
    landmark_distortion: dict = field(default_factory=dict)  # name -> how unevenly the fit
                                             # stretched the template around it (the ratio of
                                             # its principal stretches, core.distortion: 1 a
                                             # similarity; whole feet <= ~1.9; above
                                             # Options.max_distortion it is warned about)
    refit: str = ""                          # a fit that distorted a landmark's surround was
                                             # done again (Options.refit_distorted): "kept" (the
                                             # second, of lower energy, is this result) or
                                             # "dropped"; "" when none was needed
    repose: str = ""                         # a fit bending more than Options.repose_bending was
                                             # done again from the rigid stage's next poses:
                                             # "kept" (another pose's fit, less bent, is this
                                             # result) or "dropped"; "" when none was needed

    @property
    def landmarks(self) -> dict:
        return {n: self.landmark_array[i].copy() for i, n in enumerate(self.names)}

    @property
    def landmark_distorted(self) -> dict:
        """name -> True where the fit stretched the template around it more unevenly than
        Options.max_distortion (the landmark may sit on the wrong feature; warned about)."""
        limit = self.options.max_distortion
        return {n: bool(limit is not None and v > limit) for n, v in self.landmark_distortion.items()}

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
                "bending": self.bending, "refit": self.refit, "repose": self.repose,
                "warnings": list(self.warnings)}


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
    Never modifies the arrays passed in. numpy's and scipy's OpenBLAS run on one thread while
    it works (core/blas_threads.py; faster where another thread or program is busy) and get
    their thread counts back after.
    """
    opts = (options or Options()).replace(**overrides).validate()
    with one_blas_thread():
        return _predict_feet(opts, template_vertices, template_landmarks, target_points,
                             template_faces, target_faces, method, progress, both=False)[0]


def predict_feet(template_vertices, template_landmarks, target_points, *, template_faces=None,
                 target_faces=None, options: Options | None = None, method: str = "graph",
                 progress=None, **overrides) -> list:
    """Every foot in the scan: [Result] for one foot; for a scan holding two (feet_in_scan ==
    2), [the foot predict_landmarks gives, the one it leaves out], the same two Results as
    predict_landmarks with other_foot False and True, from one pass (both feet's fits are
    made once: 4 registrations against 7 for the two calls on touching feet, 2 against 4 apart).
    Arguments as predict_landmarks."""
    opts = (options or Options()).replace(**overrides).validate()
    with one_blas_thread():
        return _predict_feet(opts, template_vertices, template_landmarks, target_points,
                             template_faces, target_faces, method, progress, both=True)


def _predict_feet(opts, template_vertices, template_landmarks, target_points, template_faces,
                  target_faces, method, progress, both) -> list:
    """predict_landmarks (both=False: one Result in the list) or predict_feet."""
    t = time.perf_counter()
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
        feet = _one_of_two_feet(opts, template_vertices, template_landmarks, target_points,
                                template_faces, target_faces, progress, whole=r, both=both)
        if feet:
            return feet
        if r.repose == "deferred":
            # not two feet: one foot, fitted in a wrong pose (turned end to end, stretched to
            # the scan's length), whose other poses _register left for the split to try first
            again = _predict(template_vertices, template_landmarks, target_points, template_faces,
                             target_faces, opts, method, progress, {"split_two_feet": False},
                             crop_rounds=2)
            again.options, again.seconds = opts, time.perf_counter() - t
            return [again]
    if r.repose == "deferred":             # only set where the split runs: never shown as such
        r.repose = ""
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
                     faces_within(FX, mask_of(len(X), idx)), options, "graph",
                     lambda q, st: report(q, f"one foot of two ({step}): {st}"), {}, 2)
        f.scan_kept = mask_of(len(X), idx if f.scan_kept is None else idx[f.scan_kept])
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
    registration restarted; scan_total: the caller's point count, for the crop warning.
    The scan's exact duplicate points (split mesh vertices, points written twice) are merged
    first (scan_cleanup.welded); the result's scan_kept then maps back to every one of the
    caller's points."""
    t_start = time.perf_counter()
    X = validate.points(target_points, "target")
    FX = validate.faces(target_faces, len(X), "target")
    merged = welded(X, FX)
    if merged is None:
        return _register(template_vertices, template_landmarks, X, template_faces, FX, options,
                         method, progress, overrides, crop_rounds, scan_total, t_start)
    r = _register(template_vertices, template_landmarks, merged[0], template_faces, merged[1],
                  options, method, progress, overrides, crop_rounds, scan_total, t_start)
    r.scan_kept = None if r.scan_kept is None else r.scan_kept[merged[2]]
    return r


def _register(template_vertices, template_landmarks, X, template_faces, FX, options, method,
              progress, overrides, crop_rounds, scan_total, t_start) -> Result:
    """_predict on the validated scan X, FX (without duplicate points)."""
    opts = (options or Options()).replace(**overrides) if overrides else (options or Options())
    opts.validate()
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    V = validate.points(template_vertices, "template")
    X_in, FX_in = X, FX            # as given: a fit cropped at a lid may be compared with the uncropped one
    n_in = len(X)
    F = validate.faces(template_faces, len(V), "template")
    names, L = validate.landmarks(template_landmarks)
    validate.landmarks_near(V, names, L)
    # the facing test compares normals' sides, which come from the faces' winding
    F, FX, winding_warnings = outward_inputs(V, F, X, FX)
    report = progress or (lambda f, s: None)
    # one random stream per stage: a stage's subsets then stay the same when another stage's
    # settings change, so comparing two options compares the options, not two new draws
    (rng, rng_surface, rng_affine, rng_fit, rng_thin, rng_floor, rng_density,
     rng_repose) = _streams(opts.seed)
    X_all, FX_all = X, FX                  # the whole scan: measured on, when a mesh
    idx_all = np.arange(len(X))            # X_all's points among the caller's
    X, FX, scan_normals = thinned(X, FX, opts.max_scan_points, rng_thin)
    floor_share = 0.0
    if method == "graph" and opts.remove_floor:
        keep = floor_kept(X, V, rng_floor)
        if keep is not None:
            floor_share = 1.0 - float(keep.mean())
            X, FX, X_all, FX_all, idx_all, scan_normals = left_out(keep, X, FX, X_all, FX_all,
                                                                   idx_all, scan_normals)
    lid_share = 0.0
    flat = (flatness(X), flatness(V))                  # scan, template: a sole-only scan is flat
    if method == "graph" and opts.one_sided == "auto":
        keep = lid_kept(X, FX, flat)
        if keep is not None:
            lid_share = 1.0 - float(keep.mean())
            X, FX, X_all, FX_all, idx_all, scan_normals = left_out(keep, X, FX, X_all, FX_all,
                                                                   idx_all, scan_normals)
            flat = (flatness(X), flat[1])
    timings = {}

    nt, nx = normalizing_similarity(V), normalizing_similarity(X)
    Vn, Ln, Xn = nt.apply(V), nt.apply(L), nx.apply(X)
    up_template = template_up(opts, names, Ln, Vn)     # for a scan open below (core.open_edge)
    # a template cut and capped at its ankle (a scan annotated as one): a scan with more ankle is
    # cropped at the lid, and the restart leaves the lid out of the fit
    lid = template_lid(Vn, F, names, Ln) if method == "graph" and opts.template_lid else None
    # the restart after a crop: the scan has no lid there to match the template's (the crop at the
    # lid is taken once, on the caller's scan: taken again from the restart's pose, it ate into the foot)
    lid_out = lid if scan_total is not None else None

    t_rigid = time.perf_counter()          # "rigid": the pose, with a leg's search and the cut rounds
    report(0.0, "rigid alignment")
    seems_one_sided = looks_one_sided(X, flat[1])
    one_sided = method == "graph" and (opts.one_sided == "on" or (
        opts.one_sided == "auto" and seems_one_sided))
    # a scan sampled much more densely in places: the pose stages see it through an evener
    # subset (core.scan_density), and its length and axes are taken on that one too
    density = None
    if method == "graph" and opts.even_density and not one_sided and FX is None and scan_normals is None:
        # bare points only: a mesh's vertices crowd where its meshing put them (decimation where
        # it curves, a cap as the scanner's software closed it), and its pose stages did better
        # on them as they are (docs/method-notes.md, "Scans denser in places")
        density = even_density(Xn, rng_density)
    even, scan_weight = (None, None) if density is None else (density.idx, density.weight)
    if even is not None:
        nx = normalizing_similarity(X[even])
        Xn = nx.apply(X)
    refuse_several_feet(Xn, one_sided)
    # the scan points pairing scan -> template in the polishes: one set, the same points in
    # the rigid and the affine stage (the icp baseline and one-sided scans draw their own);
    # for an unevenly dense scan, the evener subset
    polish = polish_index(len(X), rng) if method != "icp" and not one_sided and even is None else even
    candidates = []                    # one-sided, pick_by_bending: the rigid poses the graph's
                                       # fit decides among
    if one_sided:
        T, mirrored, margin, sigma2, candidates = one_sided_stage(Xn, Vn, opts, rng)
    else:
        poses = {}                     # each side's pose, for the ankle-cut check below
        # the restart after a crop at the template's lid: the lid has nothing to match (a fit of the
        # rigid stage with it went mirrored at 0.7x on a scan capped 2 cm higher, 165 mm off)
        T, mirrored, margin, sigma2 = rigid_stage(Xn, Vn if lid_out is None else Vn[~lid_out], opts,
                                                  method, rng, polish, poses, even)
    # how far the kept rigid pose is from the scan (trimmed symmetric distance; whole feet at
    # most 0.0198): past MISPOSED the result says the pose may be wrong
    pose_score = poses[mirrored][1] if not one_sided and poses.get(mirrored) else float("nan")
    M, Vw, Lw, Fw, Xw = working_frame(Vn, Ln, F, Xn, T, mirrored)
    if method == "graph" and opts.crop_leg and not one_sided and crop_rounds > 0:
        # a template cut at its ankle is cropped against at its lid, once, from the first pose
        # (docs/method-notes.md, "A template cut at its ankle")
        at_lid = lid is not None and scan_total is None
        above = above_template(Vw, names, Lw, Xw, LID_CROP_MARGIN if at_lid else CROP_MARGIN)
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
                                    lambda A, B: rigid_stage(A, B, opts, method, rng, polish)[:2], rng)
            if worth_cropping(legged):
                above, at_lid = legged, False
        r = None
        if above is not None:
            # the rigid fit saw the leg too: start again on the foot (once more, from the
            # better pose); what the caller gave is left as it was
            keep, source, source_faces = ~above, X, FX
            if X_all is not X:
                # X is a subset of a denser scan: crop that one (each point as its nearest in
                # the subset), so the restart keeps its mesh, normals and measurements (on the
                # subset alone a ball girth came out up to 22 mm off)
                keep, source, source_faces = on_whole(keep, X, X_all), X_all, FX_all
            total = scan_total or len(source)
            try:
                r = _predict(V, (names, L), source[keep], F, faces_within(source_faces, keep), opts,
                             method, lambda f, st: report(0.1 + 0.9 * f, st), {}, crop_rounds - 1,
                             total)
            except SeveralPartsError:
                # the crop cut the scan in two: that was no leg but the bridge between two
                # touching feet; go on uncropped (predict_landmarks then cuts them apart)
                r = None
        if (r is not None and lid is not None and scan_total is None and opts.repose_bending is not None
                and r.bending > opts.repose_bending):
            # a crop at a lid that ended in a fit bending like a wrong pose: the crop came from a
            # pose the scan's extra ankle turned, and the restart chose another side or scale
            # (capped templates onto scans capped 2 cm higher: 5.7 -> 179 mm); the scan as given,
            # uncropped, is fitted too, and the fit bending less kept. Lid crops bend 0.11-0.2 on
            # good fits too, so this runs on ~1 in 10 such scans and costs ~0.1 mm mean there
            # (docs/method-notes.md)
            plain = _register(V, (names, L), X_in, template_faces, FX_in, opts, method, progress, {},
                              0, None, t_start)
            if plain.bending < r.bending:
                return plain
        if r is not None:
            if not any(w.startswith(CROP_WARNING) for w in r.warnings):     # the last crop says it
                left = 1.0 - keep.sum() / total
                r.warnings.insert(0, f"{CROP_WARNING} by more than {CROP_MARGIN:.0%} of the foot's "
                                     f"length ({100 * left:.0f}% of the scan: a leg the template "
                                     "lacks?) and was left out" if lid is None else
                                  f"{CROP_WARNING}, the flat lid of its cut at the ankle "
                                  f"({100 * left:.0f}% of the scan: more ankle than the template "
                                  "has) and was left out, and the lid was not fitted")
            if floor_share:                # the restart saw the scan without its floor already
                r.warnings.insert(0, floor_warning(floor_share))
            r.warnings[:0] = winding_warnings          # and its faces turned outward already
            inner = idx_all[keep]          # the restart's points among the caller's
            r.scan_kept = mask_of(n_in, inner if r.scan_kept is None else inner[r.scan_kept])
            r.seconds = time.perf_counter() - t_start
            return r
    start = _ScanPose(X, FX, X_all, FX_all, idx_all, scan_normals, Xn, polish, T, mirrored, margin,
                      sigma2, pose_score, None, "", even, scan_weight, lid_out)
    first = start                          # the rigid stage's pose on the scan as given
    seen = []                              # a cut scan's poses a poor fit chooses among
    refit = ""                             # the distortion refit: "" not run, "kept", "dropped"
    repose = ""                            # the other poses' fits: "" not run, "kept", "dropped"
    distortion = None                      # the kept fit's landmark_distortion, where known
    if (method == "graph" and opts.match_cut and not one_sided and scan_total is None
            and set(FRAME_NEEDS) <= set(names)):
        # not in the restart after a leg's crop: the scan's top is then where the crop cut it
        start, seen = _match_cut(first, poses, Vn, Ln, names, nx, opts, method, rng, report)
    timings["rigid"] = time.perf_counter() - t_rigid
    rngs = (rng_surface, rng_affine, rng_fit)
    repose_rngs = [copy.deepcopy(r) for r in rngs]         # the same streams for other poses' fits
    if seen:                                 # the first pose and at least one cut round's
        n = len(seen)
        each = [{} for _ in seen]            # the stages' seconds, summed over the poses below
        fits = [_deformation(s, Vn, Ln, F, up_template, opts, method, False, None,
                             [copy.deepcopy(r) for r in rngs],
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
            graph_fit, T, mirrored, margin = pick_by_bending(candidates, Vn, Ln, F, Xn, FX,
                                                             scan_normals, opts, rng_surface, rng_fit,
                                                             report, timings)
            start = replace(start, T=T, mirrored=mirrored, margin=margin)
        refit_rngs = [copy.deepcopy(r) for r in rngs]      # the same streams for a refit
        fit = _deformation(start, Vn, Ln, F, up_template, opts, method, one_sided, graph_fit, rngs, report,
                           timings)
        if method == "graph" and not one_sided and opts.refit_distorted and opts.max_distortion is not None:
            fit, refit, distortion = _refit_if_distorted(fit, start, Vn, Ln, F, up_template, opts,
                                                         refit_rngs, report, timings)
    # bent much, and the whole template far from the scan in its rigid pose: the signs of a
    # wrong pose (a foot whose fit bends much in the right pose, a tilted leg's stump, lies close)
    wrong_pose = (method == "graph" and not one_sided and opts.repose_bending is not None
                  and fit.bending > opts.repose_bending
                  and pose_distance(first.Xn, Vn, start.T, start.mirrored, first.polish)
                  > REPOSE_DISTANCE)
    if wrong_pose and opts.split_two_feet and stretched(stretch(fit.Vw, fit.Yd), SPLIT_STRETCH):
        # stretched like one template over two feet: cut in two first (the other poses of
        # touching feet cost 5 s for nothing); _predict_feet comes back with split_two_feet
        # off if the cut finds one foot
        repose = "deferred"
    elif wrong_pose:
        first_bending = fit.bending
        fit, start, repose = _repose(fit, start, first, Vn, Ln, F, up_template, opts, repose_rngs,
                                     rng_repose, report, timings)
        if repose == "kept":
            refit, distortion = "", None           # the refit concerned the first pose's fit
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
    diag = diagnostics(LYd, fit_pts, target, Xw, FX, whole=Yd[::max(1, len(Yd) // 4000)])
    diag["stretch"] = stretch(Vw, Yd)
    diag["bending"] = bending
    diag["pose_score"] = pose_score if method == "graph" else float("nan")
    # on the unmirrored template: a triangle's stretches do not change with a mirror
    diag["distortion"] = landmark_distortion(Vn, F, Yd, Ln) if distortion is None else distortion
    warnings = fit_warnings(V, X, T, opts, mirrored, margin, diag, names, unit, one_sided, flat,
                         seems_one_sided)
    if repose == "kept":
        warnings.insert(0, f"the first pose's fit bent the template far more than fits of feet do "
                           f"(bending {first_bending:.2f}) in a pose far from the scan; other rigid "
                           f"poses were fitted and one bending it less kept ({bending:.2f}): a foot "
                           "pointed down, its leg raked back? Check the pose")
    if floor_share:
        warnings.insert(0, floor_warning(floor_share))
    if lid_share:
        warnings.insert(0, lid_warning(lid_share))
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
        scan_kept=None if len(idx_all) == n_in else mask_of(n_in, idx_all), stretch=diag["stretch"],
        bending=float(bending),
        landmark_distortion={n: float(v) for n, v in zip(names, diag["distortion"])}, refit=refit,
        repose=repose)


# ----------------------------------------------------------------------------- stages

def _streams(seed):
    """The random streams of one run: rigid, surface, affine, fit, thinning, floor, density,
    repose (spawned children do not depend on how many are spawned: a stream added last leaves
    the others as they were)."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(8))


def working_scan(target_points, target_faces=None, options: Options | None = None):
    """(points, faces, normals): the scan as predict_landmarks registers it with these options,
    i.e. exact duplicate points merged (scan_cleanup.welded), then the same uniform subset when
    it has more than max_scan_points points (then faces is None and normals are the whole
    mesh's at the kept vertices, or None for a point cloud); otherwise the scan itself. For
    callers that measure against the scan afterwards."""
    opts = options or Options()
    X = np.asarray(target_points, float)
    FX = None if target_faces is None or not len(target_faces) else np.asarray(target_faces)
    merged = welded(X, FX)
    if merged is not None:
        X, FX = merged[:2]
    return thinned(X, FX, opts.max_scan_points, _streams(opts.seed)[4])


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
    even: np.ndarray | None = None     # an unevenly dense scan's evener subset (core.scan_density;
                                       # then also the polish set), which its CPDs sample,
    weight: np.ndarray | None = None   # and its points' weights in the graph's scan -> template pairs
    lid_out: np.ndarray | None = None  # the template's lid (ankle_cut.template_lid), left out of the
                                       # data terms: the scan was cropped there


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
                    first = rigid_stage(s.Xn, Vn[low_part(Vn, names, Ln)], opts, method, rng,
                                        s.polish, poses, s.even)[1]
                    continue
            break
        rounds += 1
        if found.scan_cap is not None:
            X, FX, X_all, FX_all, idx_all, normals = left_out(
                ~found.scan_cap, s.X, s.FX, s.X_all, s.FX_all, s.idx_all, s.normals)
            even = None if s.even is None else kept_index(s.even, ~found.scan_cap)
            s = replace(s, X=X, FX=FX, X_all=X_all, FX_all=FX_all, idx_all=idx_all, normals=normals,
                        Xn=nx.apply(X), polish=polish_index(len(X), rng) if even is None else even,
                        capped="lid" if found.lid or s.capped == "lid" else "edge", even=even,
                        weight=None if s.weight is None else s.weight[~found.scan_cap])
        elif s.cut is not None and np.mean(found.template_kept != s.cut.template_kept) < 0.01:
            s = replace(s, cut=found)
            break
        poses = {}
        report(0.05, "rigid alignment below the ankle cut")
        T, mirrored, margin, sigma2 = rigid_stage(s.Xn, Vn[found.template_kept], opts, method, rng,
                                                  s.polish, poses, s.even)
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


def _refit_if_distorted(fit: _Deformation, start: _ScanPose, Vn, Ln, F, up, opts: Options, rngs,
                        report, timings) -> tuple:
    """A landmark whose surround the fit stretched very unevenly (core.distortion) mostly marks
    a large motion the stiff stages did not finish: a big toe spread from the second, which the
    template's side was drawn over while its tip slid onto toe 2 (case_018). Then the graph is
    fitted once more from the rigid pose, without the affine stage (it had widened the forefoot
    instead) and with REFIT_STIFF times the stiff iterations, and the fit of lower energy is
    kept. Returns (fit, "" | "kept" | "dropped", its landmark_distortion or None). rngs: the
    streams the first fit started with."""
    distortion = landmark_distortion(Vn, F, fit.Yd, Ln)
    if not np.any(distortion > opts.max_distortion):
        return fit, "", distortion
    if stretched(stretch(fit.Vw, fit.Yd), SPLIT_STRETCH):
        # one template over two touching feet (the split is tried next), or not a foot: a refit
        # would not change that (two touching feet: 3 s more, dropped)
        return fit, "", distortion
    t = time.perf_counter()
    again = replace(opts, affine=False, coarse_iterations=REFIT_STIFF * opts.coarse_iterations)
    other = _deformation(start, Vn, Ln, F, up, again, "graph", False, None, rngs,
                         lambda f, st: report(0.95, f"refit: {st}"), {})
    timings["refit"] = time.perf_counter() - t
    return (other, "kept", None) if other.energy < fit.energy else (fit, "dropped", distortion)


def _repose(fit: _Deformation, start: _ScanPose, first: _ScanPose, Vn, Ln, F, up, opts: Options,
            rngs, rng, report, timings) -> tuple:
    """A whole foot's fit that bent the template more than Options.repose_bending: the graph is
    fitted again from the rigid stage's REPOSE_POSES next best poses (rigid_stage.other_poses:
    every start refined and polished, both sides where the side is auto) that lie within
    REPOSE_CLOSER of the fit's own rigid distance to the scan, and the pose whose
    fit's bending times its rigid distance to the scan is least is kept, if below REPOSE_GAIN
    times the first's. On feet plantarflexed about 40 degrees (the leg raked back in line with
    the foot) the likeliest CPD start is the pose turned end to end, bending 0.13-0.17, while
    the right one bends 0.08-0.12; the rigid distance keeps a fit that bends much because the
    scan is odd (a leg cropped off at a tilt: the other side bent as much, 30 % farther from
    the scan). Returns (fit, its pose, "kept" where another pose's fit won, else "dropped").

    start: the fit's pose; first: the rigid stage's on the scan as given, before an ankle cut's
    rounds (a wrong pose shows cuts that are not there), from which the other poses are fitted.
    A fit below a cut bends more than one of the whole scan, so where start has a cut its pose
    is fitted on the whole scan too and judged by that fit; if it wins, the fit below the cut
    stays the result (on one foot the whole-scan fit of the same pose was 7.8 mm off against
    5.0; judged below the cut, a wrong pose bending less won on another, 57 mm). rngs: the
    streams the first fit started with, copied for each pose's fit so that each draws the same
    subsets."""
    t = time.perf_counter()
    report(0.95, "fitting other poses")
    kept_score, others = other_poses(first.Xn, Vn, opts, rng, (start.T, start.mirrored),
                                     REPOSE_POSES, first.polish, first.even)
    # a pose well farther from the scan than the fit's own has not won: its fit is not made (nor,
    # with none left, the fit's own pose on the whole scan below)
    others = [o for o in others if o[2] <= REPOSE_CLOSER * kept_score]
    # the other side's pose was not the side vote's: no side margin if it wins
    tries = [replace(first, T=T, mirrored=mirrored, pose_score=score, sigma2=sigma2,
                     margin=first.margin if mirrored == first.mirrored else 0.0)
             for T, mirrored, score, sigma2 in others]
    n = len(tries) + 1 + (start.cut is not None)

    def fitted(s, i):
        return _deformation(s, Vn, Ln, F, up, opts, "graph", False, None,
                            [copy.deepcopy(r) for r in rngs],
                            lambda fr, st: report(0.95, f"pose {i} of {n}: {st}"), {})
    judged = fit
    if start.cut is not None and tries:      # the fit's own pose, judged on the whole scan
        judged = fitted(replace(first, T=start.T, mirrored=start.mirrored, sigma2=start.sigma2,
                                pose_score=kept_score, margin=start.margin), 2)
    best, best_start, best_cost = fit, start, REPOSE_GAIN * judged.bending * kept_score
    for i, s in enumerate(tries, start=n - len(tries) + 1):
        f = fitted(s, i)
        cost = f.bending * s.pose_score
        if cost < best_cost:
            best, best_start, best_cost = f, s, cost
    timings["repose"] = time.perf_counter() - t
    return best, best_start, "kept" if best is not fit else "dropped"


def template_up(opts: Options, names, Ln, Vn):
    """Options.template_up as a unit vector (the normalised frame turns nothing), or None. Where
    the template's landmarks give its sole's frame (measurements.foot_frame) and that is more
    than 60 degrees from it, the template does not stand on its xy plane (a Y-up file, say):
    the landmarks' up then. (Within that, the given axis: the FIND template's z is 12 degrees
    from its landmark frame, and z scored better on scans open below, docs/method-notes.md.)"""
    if opts.template_up is None:
        return None
    up = np.asarray(opts.template_up, float)
    up = up / np.linalg.norm(up)
    if set(FRAME_NEEDS) <= set(names):
        own = foot_frame(dict(zip(names, Ln)), Vn).up
        if own @ up < 0.5:
            return own
    return up


def _deformation(s: _ScanPose, Vn, Ln, F, up, opts: Options, method: str, one_sided: bool, graph_fit,
                 rngs, report, timings) -> _Deformation:
    """The affine stage and the graph's fit (or a baseline's) from the pose s; graph_fit: a
    one-sided scan's fit from pick_by_bending, already done. rngs: the surface, affine and
    fit streams. up: the template's (template_up), or None."""
    rng_surface, rng_affine, rng_fit = rngs
    M, Vw, Lw, Fw, Xw = working_frame(Vn, Ln, F, s.Xn, s.T, s.mirrored)
    fitted = None if s.cut is None else s.cut.template_kept     # template vertices in the data terms
    if s.lid_out is not None:
        fitted = ~s.lid_out if fitted is None else fitted & ~s.lid_out
    target = graph_fit[4] if graph_fit is not None else TargetSurface.build(
        Xw, s.FX, max_pull=opts.max_reverse_points, rng=rng_surface,
        normals=None if s.normals is None else s.normals @ s.T.R,
        border=method == "graph" and opts.cloud_border, weights=s.weight)
    if method == "graph" and opts.skip_open_edge and graph_fit is None:
        fitted = mark_open_edge(s, Vw, Xw, target, fitted, Fw, None if up is None else M @ up)
    A4 = None
    energy, trace, iterations, bending = float("nan"), [], 0, float("nan")
    Y, LY = Vw, Lw
    if method == "graph":
        # a global affine polish would squash a whole template into a one-sided scan
        if opts.affine and not one_sided:
            t = time.perf_counter()
            report(0.1, "affine alignment")
            Y, LY, A4 = _affine_stage(Xw, Vw, Lw, opts, s.sigma2, rng_affine, target.tree, s.polish,
                                      fitted, s.even, opts.cpd_sampling == "template")
            timings["affine"] = time.perf_counter() - t
        t = time.perf_counter()
        if graph_fit is not None:               # fitted already, from each pose
            Yd, LYd, fit_pts, tr, _ = graph_fit
        else:
            Yd, LYd, fit_pts, tr = graph_stage(Y, LY, Fw, target, opts, rng_fit, report, timings,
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


def _affine_stage(Xw, Vw, Lw, opts, sigma2, rng, tree_x=None, polish=None, fitted=None, even=None,
                  weighted=False):
    """Affine CPD, then a symmetric affine ICP polish; returns the moved points and the 4x4.

    Without the CPD (affine_cpd=False, the ICP from the rigid fit) footbench's medians
    were lower, but on the real scans the ICP alone bent the template to the scan's
    different ankle cut (left/right disagreement 7.6 mm instead of 3.6): CPD's outlier
    model keeps what the template does not have from pulling it. even: an unevenly dense
    scan's evener subset (core.scan_density), which the CPD samples instead of the whole.
    weighted: the CPD draws the scan's points with the template's vertex density
    (core.cpd_sampling) instead of uniformly."""
    aff = Affine(np.eye(3), np.zeros(3))
    Vf = Vw if fitted is None else Vw[fitted]     # fitted: the template below a scan's ankle cut
    if opts.affine_cpd:
        si = even_subsample(Vf, opts.cpd_points, rng)
        pool = np.arange(len(Xw)) if even is None else even
        if weighted:
            # the scan's points where the template's vertices crowd (core.cpd_sampling)
            ix, w = template_density_weights(Xw[pool], Vf, rng)
            sx = pool[ix[weighted_draw(w, opts.cpd_points, rng)]]
        else:
            sx = pool[subsample(len(pool), opts.cpd_points, rng)]
        s2 = max((sigma2 or 1e-4) * 4.0, 1e-6)
        aff, _, _ = cpd_affine(Xw[sx], Vf[si], w=opts.cpd_w, max_iter=opts.affine_iterations, sigma2=s2)
    aff = icp_affine_symmetric(Xw, Vf[even_subsample(Vf, AFFINE_ICP_POINTS, rng)], aff, tree_x=tree_x,
                               X_rev=None if polish is None else Xw[polish])
    A4 = np.eye(4)
    A4[:3, :3], A4[:3, 3] = aff.A, aff.t
    return aff.apply(Vw), aff.apply(Lw), A4
