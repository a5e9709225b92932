"""Where a bare point cloud ends: its holes' rims and its borders, told from each pair's side.

A mesh's open edge is exact (core.open_edge); a cloud has none to read, and the tests that mark
border *points* (the largest angular gap round a point's neighbours, the shift of their centroid)
flag hundreds of points of a clean, randomly sampled cloud (docs/method-notes.md, "Holes in a
point cloud"). This asks a narrower question per pair instead: the template point v paired with
its closest scan point x lies beyond the cloud when

* v sits beside x, along the scan's tangent plane, by more than TANGENTIAL spacings and
  MIN_BESIDE (over a surface the closest point lies under v, along the normal, up to the
  sampling and the fit's misfit), and
* no neighbour of x lies more than AHEAD spacings further that way (the surface does not go on
  towards v: x is on a rim facing v).

Each iteration's pairs that pass are dropped (correspondences), as a mesh's pairs onto its open
edge are. The template over a hole is also left out of the data terms, as a mesh's beyond its
edge is, twice: at the rigid pose only where the part flagged is *surrounded* by the scan points
it pairs with (over_holes: a hole; a template toe sticking out past the scan's at the rough pose
pairs with a few points on one side, and leaving it out cost whole clouds 0.2 mm), and again
after the stiff stages (graph_stage), where the fit is close enough for the test alone. A sole
(a one-sided scan) uses it in its winning pose's softer stages only (core.pose_pick).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .geometry import median_spacing

TANGENTIAL = 2.5     # spacings beside the closest scan point (clean clouds' pairs: 99 % below 2.2),
MIN_BESIDE = 0.02    # and at least this (template lengths, ~5 mm): a dense cloud's spacing is finer
                     # than the fit's misfit after the stiff stages (a 30k-point cloud's template
                     # toe 6 spacings past its own, left out: big toe tip +1.6 mm)
AHEAD = 1.5          # spacings: no neighbour further than this towards v (a hole's rim: median 0.2-0.6)
FLAT = 0.03          # at the rigid pose only: x's neighbourhood this flat (smallest eigenvalue share;
                     # 0.02 typical, 0.17 where the template's toes pair with a toe's tip)
ENCLOSED_GAP = 150.0  # degrees: a cluster whose scan partners leave no larger gap round it is over a hole
                     # (holes 26-140, a toe past the scan's 280-360)
MIN_CLUSTER = 5      # template vertices: smaller flagged clusters are noise
LATE_MIN = 10        # after the stiff stages: fewer flagged vertices change nothing (clean clouds 0-12)


@dataclass
class CloudBorder:
    """Per scan point of a bare cloud: its nearest neighbours (itself first; those its normal came
    from) and how flat they lie (smallest eigenvalue over the sum: 0 on a plane)."""

    neighbours: np.ndarray
    variation: np.ndarray


def beyond(V: np.ndarray, j: np.ndarray, target, flat: float | None = None,
           steep: bool = False) -> np.ndarray:
    """Per point of V (paired with point j of the cloud target, a TargetSurface with its
    border): it lies beyond the cloud's border or hole rim. flat: only where x's neighbourhood
    is at least this flat; steep: only where v lies more beside x than above it (both for the
    rough rigid pose, where normals at sharp places and the template's offsets mislead)."""
    points, normals, border, spacing = target.points, target.normals, target.border, target.spacing
    r = V - points[j]
    n = normals[j]
    up = np.einsum("ij,ij->i", r, n)
    beside2 = np.einsum("ij,ij->i", r, r) - up * up        # squared offset along the plane
    cand = beside2 > max(TANGENTIAL * spacing, MIN_BESIDE) ** 2
    if steep:
        cand &= beside2 > up * up
    if flat is not None:
        cand &= border.variation[j] < flat
    out = np.zeros(len(V), bool)
    idx = np.flatnonzero(cand)
    if len(idx):
        side = r[idx] - up[idx, None] * n[idx]
        u = side / np.linalg.norm(side, axis=1, keepdims=True)
        nb = border.neighbours[j[idx]]
        ahead = np.einsum("ikj,ij->ik", points[nb] - points[j[idx], None, :], u).max(axis=1)
        out[idx[ahead < AHEAD * spacing]] = True
    return out


def over_holes(V: np.ndarray, target) -> np.ndarray:
    """The template vertices V (at the rigid pose) over a hole in the cloud target: flagged by
    beyond (flat, steep), in clusters the scan points they pair with surround (no angular gap
    over ENCLOSED_GAP round the cluster's centre, in the plane of the cluster and its partners)."""
    _, j = target.tree.query(V)
    flags = beyond(V, j, target, flat=FLAT, steep=True)
    idx = np.flatnonzero(flags)
    out = np.zeros(len(V), bool)
    if len(idx) < MIN_CLUSTER:
        return out
    P = V[idx]
    gap = median_spacing(cKDTree(V), V[::max(1, len(V) // 2000)])       # the template's spacing
    pairs = cKDTree(P).query_pairs(2.5 * gap, output_type="ndarray")
    n = len(idx)
    A = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(A, directed=False)
    for c in np.flatnonzero(np.bincount(label) >= MIN_CLUSTER):
        m = label == c
        Q = target.points[np.unique(j[idx[m]])]
        if len(Q) < 3:
            continue
        centre = P[m].mean(axis=0)
        Z = np.vstack([P[m], Q])
        _, _, W = np.linalg.svd(Z - Z.mean(axis=0), full_matrices=False)
        d = Q - centre
        a = np.sort(np.arctan2(d @ W[1], d @ W[0]))
        if np.degrees(np.diff(np.r_[a, a[0] + 2 * np.pi]).max()) < ENCLOSED_GAP:
            out[idx[m]] = True
    return out


def beyond_after_fit(Yd: np.ndarray, target) -> np.ndarray | None:
    """The template vertices Yd (fitted through the stiff stages) beyond the cloud, or None
    where fewer than LATE_MIN are."""
    _, j = target.tree.query(Yd)
    flags = beyond(Yd, j, target)
    return flags if flags.sum() >= LATE_MIN else None
