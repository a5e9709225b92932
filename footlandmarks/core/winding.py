"""Triangle winding made consistent and outward, as Blender's Recalculate Outside does.

The facing test (core.correspondences) compares the sides of the scan's and the
template's normals, and a mesh's normals take their side from its winding. Scans
often come inside out (an STL exported that way, an object mirrored with a negative
scale) or with mixed winding (a broken export): on standard meshes turned inside out
the facing test dropped ~90 % of the pairs and errors rose by up to 2.3 mm
(docs/method-notes.md, "Faces wound inside out").
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

OUTWARD_MIN = 0.05    # a part is turned only when its normals point inward this clearly (an open,
                      # nearly flat patch, e.g. a sole on a glass plate, has no clear inside)


def consistent_winding(F: np.ndarray) -> np.ndarray:
    """F with faces flipped so that every edge shared by exactly two faces is traversed in
    opposite directions by them (each connected part keeps the winding of its first face).
    Non-orientable parts and edges of three or more faces are left as they are."""
    F = np.asarray(F)
    m = len(F)
    if m == 0:
        return F.copy()
    # every directed edge (a, b) of face f; an undirected edge is shared by the two faces
    # holding (a, b) and (b, a) (consistent) or (a, b) twice (one of them must flip)
    a = F.reshape(-1)
    b = F[:, [1, 2, 0]].reshape(-1)
    face = np.repeat(np.arange(m), 3)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo.astype(np.int64) * (int(F.max()) + 1) + hi
    order = np.argsort(key, kind="stable")
    k = key[order]
    start = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    count = np.diff(np.r_[start, len(k)])
    pair = start[count == 2]                       # manifold edges only
    e1, e2 = order[pair], order[pair + 1]
    f1, f2 = face[e1], face[e2]
    same = a[e1] == a[e2]                          # traversed the same way: one must flip
    # a double cover: node f (as is) and f + m (flipped); consistent neighbours join as-is to
    # as-is, inconsistent ones as-is to flipped. A part is orientable when f and f + m fall
    # in different components; f flips when its flipped node shares the part's root's component
    src = np.r_[f1, f1 + m]
    dst = np.r_[np.where(same, f2 + m, f2), np.where(same, f2, f2 + m)]
    g = coo_matrix((np.ones(len(src)), (src, dst)), shape=(2 * m, 2 * m))
    _, comp = connected_components(g, directed=False)
    n_parts, part = connected_components(
        coo_matrix((np.ones(len(f1)), (f1, f2)), shape=(m, m)), directed=False)
    root = np.full(n_parts, m)
    np.minimum.at(root, part, np.arange(m))        # the first face of each part
    root_comp = comp[root[part]]
    orientable = root_comp != comp[root[part] + m]
    flip = orientable & (comp[np.arange(m) + m] == root_comp)
    out = F.copy()
    out[flip] = out[flip][:, ::-1]
    return out


def outward_winding(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """consistent_winding(F), each connected part then turned where its outwardness is below
    -OUTWARD_MIN (parts within OUTWARD_MIN of 0 either way are left as they were)."""
    F = consistent_winding(F)
    if len(F) == 0:
        return F
    n_parts, part = connected_components(
        coo_matrix((np.ones(2 * len(F)), (np.r_[F[:, 0], F[:, 1]], np.r_[F[:, 1], F[:, 2]])),
                   shape=(len(V), len(V))), directed=False)
    fpart = part[F[:, 0]]
    turn = (_outwardness(V, F, fpart, n_parts) < -OUTWARD_MIN)[fpart]
    F = F.copy()
    F[turn] = F[turn][:, ::-1]
    return F


def outwardness(V: np.ndarray, F: np.ndarray) -> float:
    """How far the whole mesh's normals point away from its centroid: the area-weighted sum
    of (face centre - centroid) . face normal as a share of its magnitude (whole feet about
    0.5, open sole bowls 0.16-0.31, inside out the same below 0, a flat patch about 0)."""
    return float(_outwardness(V, F, np.zeros(len(F), int), 1)[0])


def _outwardness(V, F, fpart, n_parts) -> np.ndarray:
    """outwardness of each part (fpart: the part of each face), about its own centroid."""
    V = np.asarray(V, float)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)                     # twice the area, along the face normal
    centre = (a + b + c) / 3.0
    area = np.linalg.norm(n, axis=1)
    w = np.bincount(fpart, area, n_parts)
    centroid = np.stack([np.bincount(fpart, area * centre[:, i], n_parts) for i in range(3)], 1)
    r = centre - (centroid / np.maximum(w, 1e-300)[:, None])[fpart]
    s = np.bincount(fpart, np.einsum("ij,ij->i", r, n), n_parts)
    mag = np.bincount(fpart, np.linalg.norm(r, axis=1) * area, n_parts)
    return s / np.maximum(mag, 1e-300)


TURNED_WARN = 0.01    # a share of faces turned past this is worth a warning


def outward_inputs(V, F, X, FX) -> tuple:
    """(template faces, scan faces, warnings) for the fit: the scan's winding made consistent
    and outward (outward_winding); the template only turned as a whole when it is inside out
    (an expert's template is consistent; the full pass costs 0.1 s at 44k vertices). The
    caller's arrays are never changed."""
    warnings = []
    if F is not None and len(F) and outwardness(V, F) < -OUTWARD_MIN:
        F = F[:, ::-1].copy()
        warnings.append("the template's faces are wound inside out (normals pointing in): the fit "
                        "used them turned outward; the template itself is unchanged")
    if FX is not None and len(FX):
        out = outward_winding(X, FX)
        turned = float(np.mean(np.any(out != FX, axis=1)))
        if turned > TURNED_WARN:
            warnings.append(f"{100 * turned:.0f}% of the scan's faces were wound inside out or against "
                            "their neighbours: the fit used them turned outward; the scan itself is "
                            "unchanged")
        FX = out
    return F, FX, warnings
