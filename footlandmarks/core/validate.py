"""Input checks: turn anything unusable into an error message a user understands.

Every function copies what it returns, so the caller's arrays are never touched.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError, LandmarkError

MIN_POINTS = 20


def points(arr, what: str, min_points: int = MIN_POINTS) -> np.ndarray:
    """A finite (n, 3) float64 copy of arr that spans a volume, or InputError."""
    if np.iscomplexobj(arr):           # numpy would drop the imaginary parts with a warning
        raise InputError(f"{what}: coordinates must be real numbers, got complex ones")
    try:
        P = np.array(arr, dtype=np.float64, copy=True)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected an (n, 3) array of coordinates") from None
    if P.ndim != 2 or P.shape[1] != 3:
        if P.size == 0:
            raise InputError(f"{what} is empty: it has no points")
        raise InputError(f"{what}: expected an (n, 3) array of coordinates, got shape {P.shape}")
    if len(P) == 0:
        raise InputError(f"{what} is empty: it has no points")
    bad = ~np.isfinite(P).all(axis=1)
    if bad.any():
        raise InputError(f"{what}: {int(bad.sum())} of {len(P)} points have NaN or infinite "
                         f"coordinates (first at index {int(np.flatnonzero(bad)[0])})")
    if len(P) < min_points:
        raise InputError(f"{what} has only {len(P)} points; at least {min_points} are needed "
                         "for a registration")
    extent = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    if extent == 0.0:
        raise InputError(f"{what}: all points coincide; it has no shape to register")
    far = float(np.abs(P).max())
    if extent < 1e-9 * max(1.0, far):
        # float64 keeps ~16 digits: a shape this small against its distance from the origin
        # (or against 1 unit) is mostly rounding
        where = f" at {far:.3g} units from the origin" if far > 1.0 else ""
        raise InputError(f"{what}: its points span only {extent:.3g} units{where}, too little to "
                         "register; check its units, or move it near the origin")
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    if sv[1] <= 1e-6 * sv[0]:
        raise InputError(f"{what}: all points lie on a line; a foot scan must span a volume")
    if sv[2] <= 1e-4 * sv[0]:
        raise InputError(f"{what}: all points lie in a plane; a foot scan must span a volume")
    return P


def faces(arr, n_vertices: int, what: str) -> np.ndarray | None:
    """An (m, 3) int64 copy of arr with every index in range, None for no faces, or InputError."""
    if arr is None:
        return None
    try:
        F = np.array(arr, copy=True)
    except (TypeError, ValueError):
        raise InputError(f"{what} faces: expected an (m, 3) array of vertex indices") from None
    if F.size == 0:
        return None
    if F.ndim != 2 or F.shape[1] != 3:
        raise InputError(f"{what} faces: expected triangles as an (m, 3) array, got shape {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        if not np.all(np.isfinite(F)) or not np.all(F == np.round(F)):
            raise InputError(f"{what} faces: vertex indices must be whole numbers")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= n_vertices:
        raise InputError(f"{what} faces index vertices that do not exist (indices {int(F.min())}.."
                         f"{int(F.max())}, but there are {n_vertices} vertices)")
    return F


def landmarks(lm, what: str = "template landmarks") -> tuple[list[str], np.ndarray]:
    """(names, (m, 3) float64 array) from a {name: xyz} mapping or a (names, array) pair."""
    if lm is None:
        raise LandmarkError(f"{what}: none given; annotate the template first")
    if isinstance(lm, Mapping):
        names, coords = list(lm.keys()), list(lm.values())
    else:
        try:
            names, coords = lm
            names = list(names)
        except (TypeError, ValueError):
            raise LandmarkError(f"{what}: expected a {{name: [x, y, z]}} mapping") from None
    if len(names) == 0:
        raise LandmarkError(f"{what}: none given; annotate the template first")
    for n in names:
        if not isinstance(n, str) or not n.strip():
            raise LandmarkError(f"{what}: every landmark needs a non-empty text name, got {n!r}")
    seen, dup = set(), []
    for n in names:
        if n in seen:
            dup.append(n)
        seen.add(n)
    if dup:
        raise LandmarkError(f"{what}: duplicate landmark names {sorted(set(dup))}; names must be unique")
    try:
        C = np.array(coords, dtype=np.float64)
    except (TypeError, ValueError):
        raise LandmarkError(f"{what}: each landmark must be three numbers [x, y, z]") from None
    if C.shape != (len(names), 3):
        raise LandmarkError(f"{what}: each landmark must be three numbers [x, y, z]")
    bad = ~np.isfinite(C).all(axis=1)
    if bad.any():
        raise LandmarkError(f"{what}: landmark {names[int(np.flatnonzero(bad)[0])]!r} has NaN or "
                            "infinite coordinates")
    return names, C


def landmarks_near(V: np.ndarray, names: list[str], L: np.ndarray, tree: cKDTree | None = None,
                   limit: float = 0.25) -> None:
    """LandmarkError if a landmark lies farther than limit x the template size from it.

    The usual cause is landmarks exported in another frame or unit than the mesh.
    """
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    d, _ = (tree or cKDTree(V)).query(L)
    far = np.flatnonzero(d > limit * diag)
    if len(far):
        i = int(far[0])
        raise LandmarkError(
            f"landmark {names[i]!r} lies {d[i] / diag:.2f} template sizes away from the template "
            "surface; are the landmarks in the same coordinates and units as the template mesh?")
