"""Several annotated templates for one scan: pick the best fit, and say how sure we are.

The method's weak spot is a scan that looks unlike the template. With several
templates (different foot shapes, or both sides), each is registered onto the
scan; the one whose deformed surface fits the scan best is chosen, and the
spread of the templates' predictions for each landmark is its confidence
figure: where templates agree the landmark is well determined by the scan's
shape, where they disagree it is not.

    from footlandmarks.core.templates import Template, predict_with_templates
    multi = predict_with_templates([Template("find", V1, lm1, F1), Template("other", V2, lm2, F2)], X)
    multi.best.landmarks; multi.spread["heel"]; multi.chosen
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from .api import Result, predict_landmarks, working_scan
from .correspondences import TargetSurface
from .diagnostics import surface_distance
from .geometry import faces_within
from .errors import FootLandmarksError, InputError, LandmarkError
from .measurements import foot_measurements
from .options import Options


@dataclass
class Template:
    name: str
    vertices: np.ndarray
    landmarks: dict
    faces: np.ndarray | None = None


@dataclass
class MultiResult:
    results: dict                 # template name -> Result (templates that failed are absent)
    fit_quality: dict             # template name -> symmetric surface distance (scan units; lower is better)
    chosen: str                   # the template with the best fit
    spread: dict                  # landmark -> RMS distance of the templates' predictions to their median
    errors: dict = field(default_factory=dict)   # template name -> error message, for failures

    @property
    def best(self) -> Result:
        return self.results[self.chosen]

    @property
    def consensus(self) -> dict:
        """The per-landmark median over templates (an alternative to the best template)."""
        return {n: np.median([r.landmarks[n] for r in self.results.values()], axis=0)
                for n in self.spread}

    def combined(self, combine: str, target_points, target_faces=None) -> Result:
        """The result to hand to a user: the best template's ("best"), or with its landmarks
        replaced by the per-landmark median over templates ("median"; footbench: 2.5 mm
        against 2.8 mm for best with four templates, docs/benchmarks.md).

        The median result keeps the best template's fit (deformed vertices, diagnostics)
        and recomputes what depends on the landmarks: the distances to the scan, which
        landmarks the scan saw (the best fit's threshold) and the measurements.
        Only the landmarks all templates share are kept.
        """
        if combine == "best":
            return self.best
        if combine != "median":
            raise InputError(f"unknown combine {combine!r}; use 'best' or 'median'")
        best = self.best
        names = list(self.spread)
        P = np.array([self.consensus[n] for n in names])
        X, FX = _registered_part(best, target_points, target_faces)
        # the same distance every Result reports (mesh, or tangent planes of a point cloud),
        # against the scan as the registration saw it (without a floor or leg it left out,
        # a dense scan's subset)
        W, FW, NW = working_scan(X, FX, best.options)
        dist = surface_distance(P, TargetSurface.build(W, FW, normals=NW), W, FW)
        near = best.in_scan_distance
        lm = dict(zip(names, P))
        # measured like predict_landmarks does: a whole mesh, or the (thinned) points
        MX, MF = (X, FX) if FX is not None else (W, None)
        return replace(best, names=names, landmark_array=P,
                       landmark_distance={n: float(d) for n, d in zip(names, dist)},
                       landmark_in_scan={n: bool(d <= near) for n, d in zip(names, dist)},
                       landmark_distortion={n: best.landmark_distortion.get(n, float("nan"))
                                            for n in names},
                       measurements=foot_measurements(lm, MX, MF) if best.measurements else {})


def _registered_part(result: Result, target_points, target_faces=None):
    """(points, faces) of the scan that result was registered against (Result.scan_kept)."""
    X = np.asarray(target_points, float)
    FX = np.asarray(target_faces) if target_faces is not None and len(target_faces) else None
    if result.scan_kept is None:
        return X, FX
    return X[result.scan_kept], faces_within(FX, result.scan_kept)


def fit_quality(result: Result, target_points: np.ndarray) -> float:
    """Symmetric surface distance of a fit: mean of the two median closest-point distances.

    Both directions, so a template that covers only part of the scan (or
    spills beyond it) pays for it; medians, so stray scan points do not decide.
    """
    D = result.deformed_vertices
    # the scan as the registration saw it: a floor or leg it left out would decide the
    # median of the scan -> fit distances (a 40 cm leg is 60 % of a scan); a dense scan's subset
    target_points = working_scan(_registered_part(result, target_points)[0], None, result.options)[0]
    d1 = cKDTree(target_points).query(D)[0]
    d2 = cKDTree(D).query(target_points)[0]
    return 0.5 * (float(np.median(d1)) + float(np.median(d2)))


def predict_with_templates(templates: list[Template], target_points, *, target_faces=None,
                           options: Options | None = None, progress=None) -> MultiResult:
    """Register every template; choose the best fit; per-landmark spread as confidence.

    Only landmarks every template has are compared. Raises LandmarkError when the
    templates share no landmark name, and the first template's error when all fail.
    """
    if not templates:
        raise LandmarkError("no templates given")
    names = [t.name for t in templates]
    if len(set(names)) != len(names):
        raise LandmarkError(f"template names must be unique, got {names}")
    common = set(templates[0].landmarks)
    for t in templates[1:]:
        common &= set(t.landmarks)
    if not common:
        raise LandmarkError("the templates share no landmark name; nothing to compare")
    X = np.asarray(target_points, float)
    results, quality, errors = {}, {}, {}
    first_error = None
    for i, t in enumerate(templates):
        # each template's stages as a share of the whole run, named after the template
        sub = None if progress is None else (
            lambda f, stage, i=i, name=t.name: progress((i + f) / len(templates), f"{name}: {stage}"))
        try:
            r = predict_landmarks(t.vertices, t.landmarks, X, template_faces=t.faces,
                                  target_faces=target_faces, options=options, progress=sub)
        except FootLandmarksError as e:
            errors[t.name] = str(e)
            first_error = first_error or e
            continue
        results[t.name] = r
        quality[t.name] = fit_quality(r, X)
        if progress is not None:
            progress((i + 1) / len(templates), t.name)
    if not results:
        raise first_error
    chosen = min(quality, key=quality.get)
    order = [n for n in templates[0].landmarks if n in common]
    spread = {}
    for n in order:
        P = np.array([r.landmarks[n] for r in results.values()])
        spread[n] = float(np.sqrt(np.mean(np.sum((P - np.median(P, axis=0)) ** 2, axis=1))))
    return MultiResult(results, quality, chosen, spread, errors)
