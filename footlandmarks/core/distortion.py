"""How unevenly the fit stretched the template's surface around each landmark.

A landmark can sit on the scan's surface and still be on the wrong feature: on a foot whose
big toe is spread far from the second (footbench's case_018), the template's big toe tip
slides onto the second toe while the side of its big toe is drawn out over the scan's, 31 mm
from the truth and flagged by nothing else. The template's surface there is stretched much
more one way than across: each triangle's two principal stretches (the singular values of its
map from the template to the fit) differ there by 2.3 on average, where fits of whole feet
stay under 1.9 (one false alarm in 360 fits measured). The fit's overall affine map (a
longer, narrower foot) is taken out first, so only the local part counts.
Options.max_distortion (2.0) is where a landmark is warned about and its fit done again
(api._refit_if_distorted); the measurements behind both are in docs/method-notes.md, "A
landmark on the wrong feature".
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .gmm import sqdist
from .narrow_gaps import template_length

RADIUS = 0.057       # of the template's length: 15 mm of a 26 cm foot, a toe's end


def best_affine(Y0: np.ndarray, Y1: np.ndarray) -> np.ndarray:
    """The 3x3 linear part of the affine map that best takes Y0 to Y1 (least squares):
    Y1 - mean ~ (Y0 - mean) @ A."""
    return np.linalg.lstsq(Y0 - Y0.mean(axis=0), Y1 - Y1.mean(axis=0), rcond=None)[0]


def triangle_stretches(V: np.ndarray, F: np.ndarray, D: np.ndarray):
    """Each triangle's principal stretches from V to D, and its area in V.

    With the edge Gram matrices G (in V) and H (in D), the squared stretches are the
    eigenvalues of G^-1 H. Returns (log of the smaller, log of the larger, area); a
    triangle degenerate in either (zero area) gets area 0 and no stretch."""
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    f1, f2 = D[F[:, 1]] - D[F[:, 0]], D[F[:, 2]] - D[F[:, 0]]
    g11, g12, g22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    h11, h12, h22 = (f1 * f1).sum(1), (f1 * f2).sum(1), (f2 * f2).sum(1)
    det_g = g11 * g22 - g12 * g12
    det_h = h11 * h22 - h12 * h12
    scale = np.maximum(g11 + g22, 1e-300)
    ok = (det_g > 1e-9 * scale * scale) & (det_h > 0)
    safe = np.where(ok, det_g, 1.0)
    tr = np.where(ok, (g22 * h11 - 2.0 * g12 * h12 + g11 * h22) / safe, 2.0)
    dt = np.where(ok, det_h / safe, 1.0)
    disc = np.sqrt(np.maximum(0.25 * tr * tr - dt, 0.0))
    hi = 0.5 * tr + disc
    lo = np.maximum(dt / np.maximum(hi, 1e-300), 1e-300)     # = tr/2 - disc, without cancellation
    area = np.where(ok, 0.5 * np.sqrt(np.maximum(det_g, 0.0)), 0.0)
    return 0.5 * np.log(lo), 0.5 * np.log(hi), area


def neighbour_triangles(V: np.ndarray, k: int = 6) -> np.ndarray:
    """Triangles for a template without faces: each vertex with the two of its k nearest
    neighbours whose directions from it are closest to square (a sliver's stretch across
    would be its tiny height's noise; a regular grid's nearest two are often in a line)."""
    k = min(k, len(V) - 1)
    _, j = cKDTree(V).query(V, k=k + 1)
    j = j[:, 1:]
    E = V[j] - V[:, None, :]
    E /= np.maximum(np.linalg.norm(E, axis=2, keepdims=True), 1e-300)
    a, b = np.triu_indices(k, 1)
    cos = np.abs(np.einsum("nij,nij->ni", E[:, a], E[:, b]))
    best = np.argmin(cos, axis=1)
    rows = np.arange(len(V))
    return np.column_stack([rows, j[rows, a[best]], j[rows, b[best]]])


def landmark_distortion(V: np.ndarray, F: np.ndarray | None, D: np.ndarray, L: np.ndarray,
                        radius: float = RADIUS) -> np.ndarray:
    """Per landmark (rows of L, on the template V), how unevenly the fit V -> D stretched the
    template's surface within radius x its length: the area-weighted mean over those triangles
    of the ratio of their principal stretches (geometric mean; 1 where the fit moved the
    surface there by a similarity, after the fit's best overall affine map is taken out).
    F: the template's triangles (None: neighbour_triangles). nan where no triangle is near."""
    V = np.asarray(V, float)
    D = np.asarray(D, float)
    L = np.asarray(L, float).reshape(-1, 3)
    F = neighbour_triangles(V) if F is None or len(F) == 0 else np.asarray(F)
    # only the triangles near a landmark: a few per cent of a template's
    C = (V[F[:, 0]] + V[F[:, 1]] + V[F[:, 2]]) / 3.0
    near = sqdist(L, C) <= (radius * template_length(V)) ** 2
    used = np.flatnonzero(near.any(axis=0))
    Fu = F[used]
    affine = (V - V.mean(axis=0)) @ best_affine(V, D)   # the template moved by the fit's overall map
    lo, hi, seen = triangle_stretches(affine, Fu, D)
    area = triangle_stretches(V, Fu, V)[2] * (seen > 0)
    out = np.full(len(L), np.nan)
    for i in range(len(L)):
        idx = near[i, used]
        w = area[idx]
        if w.sum() > 0:
            out[i] = float(np.exp(np.average((hi - lo)[idx], weights=w)))
    return out
