"""What a scan may hold besides the one foot to register, and what to do about it.

The same point twice (merged: split mesh vertices, a triangle soup, points written twice),
more points than the registration needs (a dense scan is thinned to a uniform subset), a
floor it caught (left out), a flat lid closing a sole-only scan (left out), a second foot
apart from the first (separate parts: refused, unless predict_landmarks can register both,
core.two_feet), more leg than the template has (found here, cropped by the api, which
restarts the fit). Each threshold was
measured against the standard and hard footbench suites and the real scans (none of them
triggers any of this) and against the defects of tools/scan_defects.py
(docs/method-notes.md, docs/benchmarks.md "Scanner defects").
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .errors import SeveralPartsError
from .geometry import (beyond_footprint, faces_within, floor_plane, median_spacing, pca_frame,
                       point_cloud_normals, separate_parts, subsample, vertex_normals)
from .measurements import FRAME_NEEDS, foot_frame
from .partial import ONE_SIDED_GAP, flatness, looks_flat, open_gap, principal_extents

CROP_MARGIN = 0.08                    # scan points this far (template lengths, ~2 cm) above the
                                      # template's top are a leg the template lacks ...
CROP_MIN_FRACTION = 0.02              # ... and are left out when at least this share of the scan
                                      # (footbench and the real scans: at most 0.4 %, all outliers)
CROP_WARNING = "part of the scan lay above the template's top"
LID_CROP_MARGIN = 0.01                # a template cut at its ankle (its flat lid): the scan is
                                      # cropped this close above the lid (~2.6 mm)
FLOOR_THICKNESS = 2.0                 # a floor: a plane's points within this many spacings,
FLOOR_MARGIN = 4.0                    # farther than this from the foot's footprint,
FLOOR_SHARE = 0.05                    # at least this share of the scan (clean scans: <= 0.5 %)
SEPARATE_GAP = 8.0                    # scan parts farther apart than this many point spacings,
SEPARATE_SHARE = 0.25                 # each holding this share of the points, are separate feet
LID_BAND = 1.5                        # a closed sole's lid: the points within this many spacings
LID_SHARE = 0.1                       # of a plane at one face of a flat scan, at least this share
                                      # of its points,
LID_FLAT = 0.2                        # half of them within this share of the band of the plane,
LID_FILL = 0.8                        # over this share of the footprint (a 3 cm sole's open rim
                                      # and contact patches fill 26-71 %, its lid 95-100 %);
LID_FACING = 0.94                     # of those, the ones facing along the plane (20 degrees) go
SOLE_PART_LENGTH = 0.6                # in a sole-only scan, a part this long (of the whole scan's
                                      # length) is a sole, not a heel or ball patch


_HASH = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], dtype=np.uint64)


def welded(X, FX):
    """(points, faces, rep) with exact duplicate points merged into their first occurrence, or
    None when the scan has none (the common case, then left exactly as it was). rep: for each
    of the caller's points, its index among the merged points (Result.scan_kept maps back).

    A mesh whose vertices are split (a triangle soup written as a mesh, an OBJ or PLY with
    vertices per face or along seams, a Blender mesh after Edge Split) shows an open edge
    along every split and winds each piece on its own, and a duplicate's distance 0 to its
    twin is no spacing: merged, it is the surface it describes. The check hashes each row's
    bits (a sort of n integers: ~25 ms at 300k points, where np.unique over rows takes 0.5 s)
    and merges with np.unique only when two hashes meet."""
    b = np.ascontiguousarray(X + 0.0).view(np.uint64).reshape(-1, 3)    # + 0.0: -0.0 is 0.0
    h = np.bitwise_xor.reduce(b * _HASH, axis=1)
    hs = np.sort(h)
    if not np.any(hs[1:] == hs[:-1]):
        return None
    _, first, group = np.unique(X, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(X):               # the hashes of two different points met
        return None
    order = np.argsort(first, kind="stable")
    place = np.empty(len(first), dtype=np.int64)
    place[order] = np.arange(len(first))   # a group's place among the kept, in the caller's order
    # ravel: the inverse's shape with axis=0 has varied across numpy versions
    rep = place[np.asarray(group).ravel()]
    return X[first[order]], None if FX is None else rep[FX], rep


def thinned(X, FX, max_points, rng):
    """(points, faces, normals) the registration works on: the scan itself, or for a scan of
    more than max_points points a uniform random subset of that many. A 300k-point scan
    took 6 s, most of it in per-point work (normals, spacing, diagnostics) that a subset
    does as well: the standard meshes resampled to 30k, 100k and 300k points scored alike.
    A thinned mesh keeps its own (oriented) vertex normals, taken on the whole mesh."""
    if max_points is None or len(X) <= max_points:
        return X, FX, None
    keep = subsample(len(X), max_points, rng)
    normals = vertex_normals(X, FX)[keep] if FX is not None else None
    return X[keep], None, normals


def floor_kept(X, V, rng):
    """Which scan points to keep when the scan caught a floor (geometry.floor_plane: a plane's
    points beyond the foot's footprint) holding FLOOR_SHARE of it or more, and what is left
    still looks like a whole foot (a sole-only scan's own sole is never a floor: what is
    left of it is flat, and too sparse a rim for open_gap to judge); None when there is
    none."""
    P = X[::max(1, len(X) // 5000)]
    spacing = median_spacing(cKDTree(P), P) * np.sqrt(len(P) / len(X))
    thickness = FLOOR_THICKNESS * spacing
    plane = floor_plane(X, thickness, FLOOR_MARGIN * spacing, rng)
    if plane is None:
        return None
    floor = beyond_footprint(X, *plane, thickness, FLOOR_MARGIN * spacing)
    if floor.mean() < FLOOR_SHARE or looks_flat(flatness(X[~floor]), flatness(V)):
        return None
    # a floor it is: now all of its points beyond the footprint go. The margin that keeps a
    # clean scan's own sole edge from looking like floor left a ring of floor round the
    # foot, and the toes slid into it (toes 2-4 30 mm off on one case; 10 cases with a
    # dense floor: 3.83 -> 2.94 mm mean, worst 11.0 -> 3.9)
    return ~beyond_footprint(X, *plane, thickness, 0.0)


def lid_kept(X, FX, flat):
    """Which scan points (X, faces FX or None) to keep when a sole-only scan came closed by a
    flat lid (a plantar scan made watertight; flat: partial.flatness of the scan and of the
    template): a scan flat like a sole with a plane at one face of its thin axis that holds
    LID_SHARE of its points and covers LID_FILL of its footprint (a sole's open rim is a ring,
    its contact patches lie under the heel and the ball), and an open tray without it
    (partial.open_gap). None when there is none. Closed, a 3 cm sole took the
    whole-template path, or the one-sided one with its lid: 40 standard cases 25.96 / 9.63 mm,
    12 failures; with the lid found and left out 8.69 / 6.57, 4 (open: 7.80 / 5.62, 1)."""
    if len(X) < 200 or not looks_flat(*flat):
        return None
    P = X[::max(1, len(X) // 5000)]
    band = LID_BAND * median_spacing(cKDTree(P), P) * np.sqrt(len(P) / len(X))
    _, E, _ = pca_frame(X)
    h = X @ E[:, 2]
    for face in (np.percentile(h, 99.9), np.percentile(h, 0.1)):
        # a plane through the points near that face (the thin axis is a PCA's, a little off
        # the lid's normal), then the points within the band of it
        near = np.abs(h - face) <= 3.0 * band
        if near.sum() < 3:
            continue
        c = X[near].mean(axis=0)
        n = np.linalg.svd(X[near] - c, full_matrices=False)[2][2]
        d = np.abs((X - c) @ n)
        on = d <= band
        if (~on).sum() < 200:             # nothing left of a sole to register (a flat patch)
            continue
        # flat, not just low: a 2 cm sole's own bottom fills as much of its footprint, but
        # curves through the band (half of it) where a lid lies in it to the scanner's noise
        if (on.mean() >= LID_SHARE and np.median(d[on]) <= LID_FLAT * band
                and _fills(X[on], X, E, 4.0 * band) >= LID_FILL and open_gap(X[~on]) > ONE_SIDED_GAP):
            # found with the band, but left out only where facing along the plane: the band
            # also holds the walls' top few mm (a quarter of a 3 cm sole's points), some of
            # them on the lid's plane to 0.1 mm, and without them the sole took wrong poses
            N = vertex_normals(X, FX) if FX is not None and len(FX) else point_cloud_normals(X)
            return ~(on & (np.abs(N @ n) >= LID_FACING))
    return None


def _fills(Q, X, E, cell):
    """The share of X's footprint (its cells of size cell in the plane of E's first two axes)
    that Q's points occupy."""
    def cells(P):
        return {tuple(k) for k in np.floor((P @ E[:, :2]) / cell).astype(np.int64)}
    return len(cells(Q)) / max(len(cells(X)), 1)


def lid_warning(share):
    return (f"a flat lid closing the sole-only scan ({100 * share:.0f}% of its points) was left "
            "out")


def floor_warning(share):
    return (f"a floor the scan caught ({100 * share:.0f}% of its points: a plane beyond the "
            "foot's outline) was left out")


def refuse_several_feet(Xn, one_sided=False):
    """Raise SeveralPartsError (an InputError) when the scan falls into two or more separate
    parts of a foot's size (both feet in one scan, say): registering one template onto them
    straddles both (80-220 mm off, with no other warning on two footbench cases side by side).
    A sole-only scan's own contact patches (heel, ball) may lie apart: there a part counts
    only when it is about as long as the whole scan (SOLE_PART_LENGTH), as each of two soles
    side by side is. predict_landmarks then tries the parts as two feet (two_parts)."""
    P, labels, big = _foot_sized_parts(Xn, one_sided)
    if len(big) >= 2:
        shares = ", ".join(f"{100 * (labels == k).mean():.0f}%" for k in big)
        raise SeveralPartsError(f"the scan falls into {len(big)} separate parts ({shares} of its points): "
                                "two feet, or a foot and something else? Register one foot at a time "
                                "and remove the rest (in Blender: Edit Mode > Separate > By Loose Parts)")


def two_parts(X) -> np.ndarray | None:
    """0/1 per point of X when it falls into exactly two separate parts of a foot's size (any
    smaller bits go with the nearer part), else None."""
    P, labels, big = _foot_sized_parts(X, False)
    if len(big) != 2:
        return None
    inside = np.isin(labels, big)
    side = (labels[inside] == big[1]).astype(int)
    return side[cKDTree(P[inside]).query(X)[1]]


def _foot_sized_parts(X, one_sided):
    """(stride subset P, part label per point of P, the labels of the parts that count)."""
    P = X[::max(1, len(X) // 5000)]            # a stride subset has the same parts
    labels = separate_parts(P, SEPARATE_GAP)
    parts = np.bincount(labels)
    big = [int(k) for k in np.flatnonzero(parts >= SEPARATE_SHARE * len(P))]
    if one_sided:
        whole = principal_extents(P)[0]
        big = [k for k in big if principal_extents(P[labels == k])[0] >= SOLE_PART_LENGTH * whole]
    return P, labels, big


def above_template(Vw, names, Lw, Xw, margin=CROP_MARGIN):
    """Which scan points lie more than margin above the aligned template's top, when they
    are at least CROP_MIN_FRACTION of the scan (else None). Up is the template's foot frame
    (its landmarks: heel, toe 2, medial and lateral extremes, lower heel); a template without
    those landmarks is never cropped against."""
    if not all(n in names for n in FRAME_NEEDS):
        return None
    up = foot_frame(dict(zip(names, Lw)), Vw).up
    above = Xw @ up > float(np.max(Vw @ up)) + margin
    return above if worth_cropping(above) else None


def worth_cropping(above) -> bool:
    """A crop is taken when it holds CROP_MIN_FRACTION of the scan and leaves a foot (a third)."""
    return (above is not None and above.mean() >= CROP_MIN_FRACTION
            and (~above).sum() >= max(100, len(above) // 3))


def left_out(keep, X, FX, X_all, FX_all, idx_all, normals):
    """The scan without the points keep (a mask over X) leaves out: (X, FX, X_all, FX_all,
    idx_all, normals) again. Where X is a subset of a denser scan X_all (measured on), that
    one loses them too, each of its points as its nearest in the subset."""
    if X_all is not X:
        whole = on_whole(keep, X, X_all)
        X_all, FX_all, idx_all = X_all[whole], faces_within(FX_all, whole), idx_all[whole]
        X, FX = X[keep], None
    else:
        X, FX = X[keep], faces_within(FX, keep)
        X_all, FX_all, idx_all = X, FX, idx_all[keep]
    return X, FX, X_all, FX_all, idx_all, None if normals is None else normals[keep]


def on_whole(keep, X, X_all):
    """A mask over the subset X of the scan X_all, spread to X_all: each point as its nearest
    in the subset."""
    return keep[cKDTree(X).query(X_all)[1]]


def mask_of(n, idx):
    out = np.zeros(n, bool)
    out[idx] = True
    return out
