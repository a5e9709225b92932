"""Scanner defects added to footbench cases: more leg, less ankle, a floor, a second foot, a hole or
many, an end cut off, noise, a density that varies over the foot.

footbench's targets are clean whole feet cut like the template. Real scans
reach higher up the leg or are cut lower at the ankle (often closed there with a flat
cap), stand on a floor (whose sole the scanner then never sees), miss patches. These functions add
such defects to a case (its ground truth is unchanged: the foot itself is not
moved), so the tests and `tools/scan_defects.py` can measure what each does
to the landmarks. Sizes are in metres, footbench's units.
"""
from __future__ import annotations

import numpy as np

from .core.geometry import faces_within, median_spacing, rotation_about, sample_mesh_surface
from .core.rigid import weighted_similarity


def upright(points: np.ndarray, truth_landmarks: dict, template_landmarks: dict):
    """(points in the template's frame, Similarity template -> case): the case stood up like
    the template (z up), by a similarity fitted on the true landmarks."""
    names = list(template_landmarks)
    T = weighted_similarity(np.array([template_landmarks[n] for n in names], float),
                            np.array([truth_landmarks[n] for n in names], float))
    return T.inverse().apply(points), T


def add_leg(points, truth_landmarks, template_landmarks, height, tilt_deg=0.0, seed=0, calf=1.0):
    """The case with `height` of leg standing on its ankle opening: a tube of points on the
    opening's rim (radius and centre from the top 5 mm), about as dense as the foot's own
    surface, tilted `tilt_deg` towards the toes, widening to `calf` times the ankle's radius
    30 cm up (a calf; 1 = a straight tube)."""
    Xt, T = upright(points, truth_landmarks, template_landmarks)
    top = Xt[:, 2].max()
    rim = Xt[Xt[:, 2] > top - 0.005]
    c = rim[:, :2].mean(axis=0)
    r = np.median(np.linalg.norm(rim[:, :2] - c, axis=1))
    rng = np.random.default_rng(seed)
    n = int(len(Xt) * 4.0 * height)
    th, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(top, top + height, n)
    rz = r * (1.0 + (calf - 1.0) * np.minimum((z - top) / 0.3, 1.0))
    tube = np.c_[rz * np.cos(th), rz * np.sin(th), z - top]
    if tilt_deg:
        toe, heel = (np.asarray(template_landmarks[k], float) for k in ("toe2_tip", "heel"))
        fwd = np.r_[(toe - heel)[:2], 0.0]
        tube = tube @ rotation_about(np.cross([0.0, 0.0, 1.0], fwd), np.radians(tilt_deg)).T
    return T.apply(np.vstack([Xt, tube + np.r_[c, top]]))


def cut_ankle(points, faces, truth_landmarks, template_landmarks, height, cap=True):
    """(points, faces): the case cut `height` above its sole, as scanners cut the leg (the
    shared in-store scans at 10 cm; footbench's feet reach 15-16 cm), and with cap=True closed
    there by a flat cap of points as dense as the foot's surface, triangulated and facing
    up (a closed scanner mesh). Faces keep the triangles below the cut (None stays None;
    the cap is then bare points too)."""
    from scipy.spatial import ConvexHull, Delaunay, cKDTree
    Xt, T = upright(points, truth_landmarks, template_landmarks)
    z_cut = Xt[:, 2].min() + height
    keep = Xt[:, 2] <= z_cut
    Y, F = Xt[keep], faces_within(faces, keep)
    if not cap:
        return T.apply(Y), F
    rim = Y[Y[:, 2] > z_cut - 0.004]
    outline = Delaunay(rim[ConvexHull(rim[:, :2]).vertices, :2])
    spacing = median_spacing(cKDTree(Y), Y)
    lo, hi = rim[:, :2].min(axis=0), rim[:, :2].max(axis=0)
    g = np.stack(np.meshgrid(np.arange(lo[0], hi[0], spacing), np.arange(lo[1], hi[1], spacing)),
                 axis=-1).reshape(-1, 2)
    g = g[outline.find_simplex(g) >= 0]
    lid = np.c_[g, np.full(len(g), z_cut)]
    if F is None:
        return T.apply(np.vstack([Y, lid])), None
    tri = Delaunay(g).simplices
    a, b, c = g[tri[:, 0]], g[tri[:, 1]], g[tri[:, 2]]
    cw = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) < 0
    tri[cw] = tri[cw][:, ::-1]                      # counter-clockwise seen from above: facing up
    return T.apply(np.vstack([Y, lid])), np.vstack([F, tri + len(Y)])


def without_sole(points, faces, truth_landmarks, template_landmarks, facing_down=-0.3):
    """(points, faces): the case as a scanner sees a foot standing on an opaque floor, from
    above and around: the vertices whose normal faces down more than `facing_down` (the z of
    the unit normal, upright; -0.3: past 17 degrees below level) left out, so the sole and
    the heel's and arch's undersides are missing and the mesh is open there. Needs faces."""
    from .core.geometry import vertex_normals
    Xt, T = upright(points, truth_landmarks, template_landmarks)
    keep = vertex_normals(Xt, faces)[:, 2] > facing_down
    return T.apply(Xt[keep]), faces_within(faces, keep)


def add_floor(points, truth_landmarks, template_landmarks, n=5000, seed=0, foot=None):
    """The case standing on a 40 x 24 cm floor patch of `n` points (0.3 mm noise, 1 mm under
    the sole), the part under the foot left out as the foot occludes it. foot: the points
    that stand on it, when `points` hold more (a leg added first; default: all of them)."""
    from scipy.spatial import ConvexHull, Delaunay
    Xt, T = upright(points, truth_landmarks, template_landmarks)
    Ft = Xt if foot is None else T.inverse().apply(foot)
    rng = np.random.default_rng(seed)
    c, z0 = Ft.mean(axis=0), Ft[:, 2].min()
    fl = np.c_[rng.uniform(c[0] - 0.2, c[0] + 0.2, n), rng.uniform(c[1] - 0.12, c[1] + 0.12, n),
               z0 - 0.001 + rng.normal(0.0, 3e-4, n)]
    fl = fl[Delaunay(Ft[ConvexHull(Ft[:, :2]).vertices, :2]).find_simplex(fl[:, :2]) < 0]
    return T.apply(np.vstack([Xt, fl]))


def add_other_foot(points, truth_landmarks, other, other_truth, template_landmarks, gap=0.0):
    """The case with a second foot beside it: `other` (a case's points, with its true
    landmarks), mirrored into a right foot and stood `gap` from the case's medial side on the
    same ground (gap 0: touching)."""
    Xt, T = upright(points, truth_landmarks, template_landmarks)
    Ot = upright(other, other_truth, template_landmarks)[0] * [1.0, -1.0, 1.0]
    Ot += [0.0, Xt[:, 1].max() - Ot[:, 1].min() + gap, Xt[:, 2].min() - Ot[:, 2].min()]
    return T.apply(np.vstack([Xt, Ot]))


def cut_end(points, faces, truth_landmarks, template_landmarks, length, end="toes"):
    """(points, faces) without the `length` (m) of the foot at one end, "toes" or "heel", cut
    square to its long axis (the template's x once stood up): what a scanner's field of view,
    or a platform the foot overhangs, leaves out. Open, never capped; faces keep only their
    triangles whose three corners remain (None stays None)."""
    if end not in ("toes", "heel"):
        raise ValueError(f"end must be 'toes' or 'heel', not {end!r}")
    x = upright(points, truth_landmarks, template_landmarks)[0][:, 0]
    keep = x <= x.max() - length if end == "toes" else x >= x.min() + length
    return points[keep], faces_within(faces, keep)


def cut_hole(points, faces, centre, radius):
    """(points, faces) without everything within `radius` of `centre` (a patch the scanner
    missed); faces keep only their triangles whose three corners remain (None stays None)."""
    keep = np.linalg.norm(points - np.asarray(centre, float), axis=1) > radius
    return points[keep], faces_within(faces, keep)


def random_holes(points, faces, count, radius, seed=0):
    """(points, faces) with `count` holes of `radius` around scan points drawn at random (a
    scanner mesh riddled with small patches it missed: shine, hair, occlusion)."""
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(seed)
    centres = points[rng.choice(len(points), min(count, len(points)), replace=False)]
    keep = cKDTree(centres).query(points)[0] > radius
    return points[keep], faces_within(faces, keep)


def add_noise(points, sigma, seed=0):
    """The points with isotropic Gaussian noise of `sigma` (per axis) added: a noisier scanner
    (footbench's cases already carry 0.3 mm)."""
    return points + np.random.default_rng(seed).normal(0.0, sigma, np.shape(points))


DENSITIES = ("even", "heel", "top", "side", "step", "patches")


def resampled_unevenly(points, faces, truth_landmarks, template_landmarks, kind="patches", n=8000,
                       seed=0, ratio=None):
    """Bare points: n points on the case's mesh, as a scanner whose density varies over the
    foot leaves them (passes overlapping, a phone held closer to one part). kind: "even" (area
    sampling), "heel" (the heel `ratio` (5) times denser than the toes, linear along the
    foot), "top" (the top 5x the sole), "side" (one side 5x the other, linear across),
    "step" (one side `ratio` (20) times the other, a step at the middle), "patches" (six
    patches at random places, up to 16x the rest, falling off with a 2.5 cm standard
    deviation). Needs faces."""
    if kind not in DENSITIES:
        raise ValueError(f"kind must be one of {', '.join(DENSITIES)}, not {kind!r}")
    rng = np.random.default_rng(seed)
    Xt, T = upright(points, truth_landmarks, template_landmarks)
    F = np.asarray(faces)
    c = Xt[F].mean(axis=1)
    lo, hi = Xt.min(axis=0), Xt.max(axis=0)
    u = (c - lo) / (hi - lo)                          # 0..1 along length, width, height
    if kind == "even":
        dens = np.ones(len(F))
    elif kind == "heel":
        dens = (ratio or 5.0) - ((ratio or 5.0) - 1.0) * u[:, 0]
    elif kind == "top":
        dens = 1.0 + 4.0 * u[:, 2]
    elif kind == "side":
        dens = 1.0 + 4.0 * u[:, 1]
    elif kind == "step":
        dens = np.where(u[:, 1] > 0.5, ratio or 20.0, 1.0)
    else:
        centres = Xt[rng.choice(len(Xt), 6, replace=False)]
        d2 = ((c[:, None, :] - centres[None]) ** 2).sum(axis=2).min(axis=1)
        dens = 1.0 + 15.0 * np.exp(-d2 / (2 * 0.025 ** 2))
    P = sample_mesh_surface(Xt, F, n, rng, density=dens)[0]
    return T.apply(P + rng.normal(0.0, 3e-4, P.shape))


def wind_faces(faces, share=1.0, seed=0):
    """The faces with `share` of them (at random; 1: all) wound the other way round: a scan
    exported inside out, or a broken export with faces against their neighbours."""
    F = np.array(faces)
    flip = np.ones(len(F), bool) if share >= 1.0 else np.random.default_rng(seed).random(len(F)) < share
    F[flip] = F[flip][:, ::-1]
    return F


def webbed_toes(points, faces, truth_landmarks, template_landmarks, radius=0.005, voxel=0.001,
                seed=0, reach=0.06):
    """Bare points: the case as a scanner that cannot see between the toes returns it, the gaps
    filled by a skin (structured-light and laser scanners miss the gaps; their surface
    reconstruction closes them, most between the big toe and the second). The closed mesh is
    voxelised (`voxel` cells) and closed morphologically with a ball of `radius` (every
    concavity narrower than that filled); within `reach` of a true toe tip, the case's vertices
    buried under the closed solid are left out and its surface there is sampled as densely as
    the case's own. Needs a closed mesh (faces)."""
    from scipy import ndimage
    from scipy.spatial import cKDTree
    Xt, T = upright(points, truth_landmarks, template_landmarks)
    solid, lo = _voxelised(Xt, np.asarray(faces), voxel, radius + 4 * voxel)
    depth = ndimage.distance_transform_edt(~solid)              # cells off the foot's own
    closed = ndimage.distance_transform_edt(depth <= radius / voxel) > radius / voxel
    to_outside = ndimage.distance_transform_edt(closed)         # in cells
    tips = T.inverse().apply(np.array([v for k, v in truth_landmarks.items() if k.endswith("_tip")]))
    at_toes = cKDTree(tips)
    cell = np.clip(np.floor((Xt - lo) / voxel).astype(int), 0, np.array(solid.shape) - 1)
    buried = (to_outside[tuple(cell.T)] > 2.0) & (at_toes.query(Xt)[0] < reach)
    # the skin: cells on the closed solid's surface more than 1.5 cells off the foot's own (the
    # rest is the cells' staircase, not a gap)
    S = lo + (np.argwhere(closed & (to_outside <= 1.0) & (depth > 1.5)) + 0.5) * voxel
    S = S[at_toes.query(S)[0] < reach]
    rng = np.random.default_rng(seed)
    spacing = median_spacing(cKDTree(Xt), Xt)
    S = S[rng.random(len(S)) < min(1.0, 0.8 * (voxel / spacing) ** 2)]   # a cell ~ voxel^2 of skin
    S = S + rng.normal(0.0, 3e-4, S.shape)
    return T.apply(np.vstack([Xt[~buried], S]))


def _voxelised(V, F, h, pad):
    """(inside, lo): the cells (size h, corner lo) whose centres lie inside the closed mesh
    (V, F), by parity along z: each column's crossings with the triangles, sorted, bound the
    inside runs (a column crossing an odd number of times, an open or grazed spot, is left
    empty)."""
    lo = V.min(axis=0) - pad
    n = np.ceil((V.max(axis=0) + pad - lo) / h).astype(int) + 1
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    first = np.floor((np.minimum(np.minimum(A, B), C)[:, :2] - lo[:2]) / h - 0.5).astype(int)
    span = np.ceil((np.maximum(np.maximum(A, B), C)[:, :2] - lo[:2]) / h - 0.5).astype(int) - first + 1
    count = span[:, 0] * span[:, 1]
    t = np.repeat(np.arange(len(F)), count)                     # (triangle, column) candidates
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    i, j = first[t, 0] + k % span[t, 0], first[t, 1] + k // span[t, 0]
    px, py = lo[0] + (i + 0.5) * h, lo[1] + (j + 0.5) * h
    a, b, c = A[t], B[t], C[t]
    d = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ok = np.abs(d) > 1e-30
    d = np.where(ok, d, 1.0)
    w1 = ((px - a[:, 0]) * (c[:, 1] - a[:, 1]) - (py - a[:, 1]) * (c[:, 0] - a[:, 0])) / d
    w2 = ((b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (b[:, 1] - a[:, 1]) * (px - a[:, 0])) / d
    hit = ok & (w1 >= 0) & (w2 >= 0) & (w1 + w2 <= 1)
    z = (a[:, 2] + w1 * (b[:, 2] - a[:, 2]) + w2 * (c[:, 2] - a[:, 2]))[hit]
    col = (i * n[1] + j)[hit]
    o = np.lexsort((z, col))
    col, z = col[o], z[o]
    start = np.r_[0, np.flatnonzero(np.diff(col)) + 1]
    runs = np.diff(np.r_[start, len(col)])
    rank = np.arange(len(col)) - np.repeat(start, runs)
    even = np.repeat(runs % 2 == 0, runs)
    col, z, rank = col[even], z[even], rank[even]
    kz = np.clip(np.ceil((z - lo[2]) / h - 0.5).astype(int), 0, n[2])    # first centre above z
    steps = np.zeros((n[0] * n[1], n[2] + 1), np.int32)
    np.add.at(steps, (col, kz), np.where(rank % 2 == 0, 1, -1))
    return np.cumsum(steps[:, :-1], axis=1).reshape(n) > 0, lo
