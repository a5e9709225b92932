"""A template's landmarks calibrated to an annotator, from scans that annotator marked.

Part of a transfer's error is the same on every scan: where the template's annotator put
"arch2" and where this clinic's does, or a slide of the fit along a smooth side that repeats
from foot to foot (docs/method-notes.md, "Where the remaining error is"). Registering the
template onto scans whose landmarks are known shows it: each case's error, mapped back
through the fit's local linear map at the landmark into the template's frame, is an offset on
the template; their mean, shrunk towards zero as far as the cases disagree (a landmark whose
offsets scatter around nothing is left where it is; shrunk_means), moves the template's
landmark. The result is an ordinary landmark set for the same template mesh, so
every other path (Blender, batch, the API) uses it unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .api import Result, predict_landmarks
from . import validate
from .errors import FootLandmarksError, InputError
from .geometry import closest_points_on_mesh
from .options import Options

LOCAL_POINTS = 60       # template vertices around a landmark that give the fit's local map
REGULARISATION = 0.01   # its ridge towards the rigid stage's map (a share of the mean spread)
FAILED_FACTOR = 3.0     # a case this many times the median case's error is a failed fit: left out,
FAILED_FLOOR = 0.03     # once past this share of the template's length too (8 mm on a foot)
# a landmark this close to the template's surface (a fraction of its size) is kept on it
ON_SURFACE = 0.01
# below this many scans a calibration is a gamble: on footbench the calibrated landmarks were
# worse than the template's for 16 % of random sets of 2 scans, 10 % of 3, 5 % of 5, none of 10
FEW_SCANS = 5
# the pooled spread of the landmarks' offsets counts as this many cases of a landmark's own
# (shrunk_means)
POOLED_DOF = 6


@dataclass
class Calibration:
    """What calibrate() found, in the template's units (a scan's errors divided by its fit's
    scale, so scans in other units compare)."""

    landmarks: dict                     # the calibrated template landmarks
    moved: dict                         # name -> how far the landmark moved on the template
    shrink: dict                        # name -> the share of the mean offset applied (0..1)
    case_offsets: dict                  # used case -> {name: its offset, template frame}
    case_errors: dict                   # case -> mean landmark error before
    # case -> the same with the others' calibration (each case left out in turn; through the
    # fit's local maps, no new registration)
    estimated_errors: dict
    used: list = field(default_factory=list)       # the cases learnt from
    left_out: list = field(default_factory=list)   # (case, why) of cases not learnt from
    results: dict = field(default_factory=dict)    # case -> the registration's Result
    warnings: list = field(default_factory=list)   # what the user should know about the result

    @property
    def offsets(self) -> dict:
        """name -> (n, 3) the used cases' offsets of that landmark."""
        return offsets_by_landmark(self.landmarks, self.case_offsets)


def local_map(template_vertices: np.ndarray, deformed_vertices: np.ndarray, point: np.ndarray,
              tree: cKDTree | None = None, k: int = LOCAL_POINTS,
              prior: np.ndarray | None = None) -> np.ndarray:
    """The fit's linear map (3 x 3, template -> scan) around point: least squares over the k
    template vertices nearest it, centred (so the fit's local translation drops out).

    A patch's vertices hardly spread along its normal, and not at all where it is flat, so
    that direction is pinned to prior (the rigid stage's s R; identity if None) by a ridge of
    REGULARISATION times the patch's mean spread: A = (B^T A0 + l P)(A0^T A0 + l I)^-1.
    """
    tree = tree or cKDTree(template_vertices)
    _, nb = tree.query(point, k=min(k, len(template_vertices)))
    a = template_vertices[nb] - template_vertices[nb].mean(0)
    b = deformed_vertices[nb] - deformed_vertices[nb].mean(0)
    gram = a.T @ a
    lam = REGULARISATION * np.trace(gram) / 3.0
    prior = np.eye(3) if prior is None else prior
    return np.linalg.solve((gram + lam * np.eye(3)).T, (b.T @ a + lam * prior).T).T


def local_maps(template_vertices, template_landmarks: dict, result: Result,
               tree: cKDTree | None = None, names=None) -> dict:
    """name -> the fit's local map (local_map) at each template landmark (those in names, else
    all the result has), pinned along the normal to the rigid stage's s R."""
    tree = tree or cKDTree(template_vertices)
    prior = _rigid_map(result)
    return {n: local_map(template_vertices, result.deformed_vertices, template_landmarks[n], tree,
                         prior=prior)
            for n in (result.landmarks if names is None else names)}


def template_offsets(template_vertices, template_landmarks: dict, result: Result, truth: dict,
                     tree: cKDTree | None = None, maps: dict | None = None) -> dict:
    """name -> the case's error (truth - prediction) as an offset on the template, for the
    landmarks truth has. maps: the fit's local_maps, if already at hand."""
    names = [n for n in result.landmarks if n in truth]
    if maps is None:
        maps = local_maps(template_vertices, template_landmarks, result, tree, names)
    return {n: np.linalg.solve(maps[n], np.asarray(truth[n], dtype=np.float64) - result.landmarks[n])
            for n in names}


def _rigid_map(result) -> np.ndarray | None:
    """The rigid stage's linear part s R (with its mirror), or None where the result has none."""
    T = getattr(result, "transform", None)
    return None if T is None else T.s * np.asarray(T.R)


def shrunk_means(offsets: dict) -> tuple[dict, dict]:
    """name -> (n, 3) offsets  =>  (name -> the shift applied, name -> its share of the mean).

    Each landmark keeps the share tau^2 / (tau^2 + noise) of its mean offset, noise being what
    that mean scatters by (the trace of the offsets' covariance over n) and tau^2 how far true
    offsets spread. Estimated from the landmark alone (|mean|^2 - noise, floored at zero) that
    is positive-part James-Stein, which adapts to a landmark whose annotation alone differs but
    swings with every case when the scans are few; pooled over the landmarks (empirical Bayes,
    Efron and Morris 1973) it is steady but gives a landmark that needs no correction a share of
    the others' spread. So tau^2 is taken between the two on a log scale,
    own^w pooled^(1 - w), the landmark's own weight w = (n - 1) / (n - 1 + POOLED_DOF) growing
    with its cases. On footbench, 300 random sets of 3 calibration scans: worse than the
    template 10 % of the time against 17 % for James-Stein alone, 7 % fully pooled; with one
    landmark annotated differently (simulated, five scans), the others' spurious shift 0.33 mm
    against 0.21 and 0.69 (docs/benchmarks.md). A landmark with fewer than two cases is not moved and
    not counted.
    """
    means, noise, dof = {}, {}, {}
    for n, O in offsets.items():
        O = np.asarray(O, dtype=np.float64).reshape(-1, 3)
        if len(O) >= 2:
            means[n] = O.mean(0)
            noise[n] = float(O.var(0, ddof=1).sum()) / len(O)
            dof[n] = len(O) - 1
    spread = {n: float(m @ m) - noise[n] for n, m in means.items()}   # tau^2 from n alone
    pooled = max(float(np.mean(list(spread.values()))), 0.0) if means else 0.0
    shifts = {n: np.zeros(3) for n in offsets}
    shares = {n: 0.0 for n in offsets}
    for n, m in means.items():
        w = dof[n] / (dof[n] + POOLED_DOF)
        tau2 = max(spread[n], 0.0) ** w * pooled ** (1.0 - w)
        if tau2 > 0:
            shares[n] = tau2 / (tau2 + noise[n])
            shifts[n] = m * shares[n]
    return shifts, shares


def calibrate(template_vertices, template_landmarks: dict, cases, template_faces=None,
              options: Options | None = None, progress=None) -> Calibration:
    """Calibrate template_landmarks from annotated scans.

    cases: (name, scan points, scan faces or None, {landmark: position}) per scan, in the
    scan's own units and frame. Each scan is registered with options (the defaults if None).
    progress: optional callable(fraction in [0, 1], stage), as predict_landmarks takes it, with
    the stage "<case>: <its registration's stage>"; an exception it raises (a cancel) ends the
    calibration there. Raises InputError with fewer than two usable cases.
    """
    V = validate.points(template_vertices, "template")
    names, C = validate.landmarks(template_landmarks)
    L = {n: C[i] for i, n in enumerate(names)}
    cases = [(name, X, FX, _truth(truth, name)) for name, X, FX, truth in cases]
    tree = cKDTree(V)
    per_case, errors, results, maps, left_out = {}, {}, {}, {}, []
    for i, (name, X, FX, truth) in enumerate(cases):
        report = None if progress is None else _within(progress, i, len(cases), name)
        if progress is not None:
            progress(i / len(cases), f"{name}: starting")
        shared = [n for n in L if n in truth]
        if not shared:
            left_out.append((name, "names none of the template's landmarks"))
            continue
        try:
            r = predict_landmarks(V, L, X, template_faces=template_faces, target_faces=FX,
                                  options=options, progress=report)
        except FootLandmarksError as e:          # this scan cannot be registered: say why
            left_out.append((name, str(e)))
            continue
        results[name] = r
        maps[name] = local_maps(V, L, r, tree)       # once: the offsets and the estimate below
        per_case[name] = template_offsets(V, L, r, truth, tree, maps[name])
        errors[name] = float(np.mean([np.linalg.norm(np.asarray(truth[n]) - r.landmarks[n])
                                      for n in shared])) / r.scale
    if errors:
        typical = float(np.median(list(errors.values())))
        limit = max(FAILED_FACTOR * typical, FAILED_FLOOR * float(np.ptp(V, axis=0).max()))
        for name, e in errors.items():
            if e > limit:
                left_out.append((name, f"its fit failed ({e:.4g} against {typical:.4g} typical)"))
                del per_case[name]
    if len(per_case) < 2:
        raise InputError(f"calibration needs at least two annotated scans whose fits worked; "
                         f"{len(per_case)} of {len(cases)} were usable"
                         + "".join(f"; {c}: {why}" for c, why in left_out))
    new, moved, shrink = calibrated_landmarks(V, L, per_case, template_faces, tree)
    warnings = []
    if len(per_case) < FEW_SCANS:
        warnings.append(f"learnt from {len(per_case)} scans only: with fewer than {FEW_SCANS} a "
                        "calibration can make the landmarks worse rather than better; add "
                        "annotated scans, and compare on a scan it did not learn from")
    return Calibration(landmarks=new, moved=moved, shrink=shrink, case_offsets=per_case,
                       case_errors=errors,
                       estimated_errors=_left_out_in_turn(L, per_case, results, maps, cases),
                       used=list(per_case), left_out=left_out, results=results,
                       warnings=warnings)


def offsets_by_landmark(names, case_offsets: dict) -> dict:
    """name -> (n, 3) array of the offsets the cases have for it (case_offsets: case -> {name:
    offset})."""
    return {n: np.array([o[n] for o in case_offsets.values() if n in o]).reshape(-1, 3)
            for n in names}


def calibrated_landmarks(template_vertices, template_landmarks: dict, case_offsets: dict,
                         template_faces=None, tree: cKDTree | None = None):
    """(landmarks, moved, shares) from the cases' offsets: each landmark moved by their shrunk
    mean (shrunk_means), then back onto the template's surface where it was annotated on it."""
    V, L = template_vertices, template_landmarks
    tree = tree or cKDTree(V)
    shifts, shrink = shrunk_means(offsets_by_landmark(L, case_offsets))
    new = {n: L[n] + shifts[n] for n in L}
    if template_faces is not None and len(template_faces):
        F = np.asarray(template_faces)
        names = list(L)
        _, before = closest_points_on_mesh(V, F, np.array([L[n] for n in names]), tree)
        onto, _ = closest_points_on_mesh(V, F, np.array([new[n] for n in names]), tree)
        size = float(np.linalg.norm(V.max(0) - V.min(0)))
        for i, n in enumerate(names):
            if before[i] <= ON_SURFACE * size:          # annotated on the surface: kept there
                new[n] = onto[i]
    moved = {n: float(np.linalg.norm(new[n] - L[n])) for n in L}
    return new, moved, shrink


def _within(progress, i, n, name):
    """The progress of case i of n's registration, as the calibration's."""
    def report(fraction, stage):
        progress((i + fraction) / n, f"{name}: {stage}")
    return report


def _truth(truth, case) -> dict:
    """A case's landmarks as {name: float64 xyz}; LandmarkError naming the case if malformed."""
    if truth is None or len(truth) == 0:
        return {}                          # left out below: it names none of the landmarks
    names, C = validate.landmarks(truth, what=f"the landmarks of '{case}'")
    return {n: C[i] for i, n in enumerate(names)}


def _left_out_in_turn(L, per_case, results, maps, cases) -> dict:
    """case -> its mean landmark error had it been calibrated on the other cases: each
    landmark moved by the others' shrunk mean offset, through this fit's local map."""
    truths = {name: truth for name, _, _, truth in cases}
    out = {}
    for case in per_case:
        r, truth, A = results[case], truths[case], maps[case]
        shifts, _ = shrunk_means(offsets_by_landmark(L, {c: o for c, o in per_case.items()
                                                          if c != case}))
        errs = [np.linalg.norm(np.asarray(truth[n]) - (p + A[n] @ shifts[n]))
                for n, p in r.landmarks.items() if n in truth]
        out[case] = float(np.mean(errs)) / r.scale
    return out
