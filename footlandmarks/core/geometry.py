"""Small geometric building blocks shared by the registration stages."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

MIRROR = np.diag([-1.0, 1.0, 1.0])   # a left foot <-> a right foot: any reflection will do,
                                     # the rigid stage finds the rotation


@dataclass(frozen=True)
class Similarity:
    """x -> s * R @ x + t, applied to row vectors as s * X @ R.T + t."""

    s: float
    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity() -> "Similarity":
        return Similarity(1.0, np.eye(3), np.zeros(3))

    def apply(self, X: np.ndarray) -> np.ndarray:
        return self.s * (np.asarray(X, float) @ self.R.T) + self.t

    def apply_vectors(self, N: np.ndarray) -> np.ndarray:
        """Rotate directions (normals); a reflection (det R < 0) is applied as well."""
        return np.asarray(N, float) @ self.R.T

    def compose(self, inner: "Similarity") -> "Similarity":
        """self after inner: x -> self(inner(x))."""
        return Similarity(self.s * inner.s, self.R @ inner.R, self.s * (self.R @ inner.t) + self.t)

    def inverse(self) -> "Similarity":
        Ri = self.R.T
        return Similarity(1.0 / self.s, Ri, -(Ri @ self.t) / self.s)

    def matrix(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = self.s * self.R
        M[:3, 3] = self.t
        return M


def normalizing_similarity(X: np.ndarray) -> Similarity:
    """Centre at the median and scale to unit length along the first principal axis.

    The length of a foot (heel to toe, the long axis) is the size measure that
    survives how a scan was made: a scan cut lower at the ankle, or one that
    saw only the sole, has a different bounding box but the same length. The
    extent is taken between the 0.5 and 99.5 percentiles, so a few stray
    points do not shrink the foot. Registration runs in such frames, so alpha,
    sigma and distance thresholds mean the same for metres and millimetres.
    """
    c = np.median(X, axis=0)
    _, E, _ = pca_frame(X)
    lo, hi = np.percentile((X - c) @ E[:, 0], [0.5, 99.5])
    length = float(hi - lo)
    if not length > 0:
        length = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))
    return Similarity(1.0 / length, np.eye(3), -c / length)


def pca_frame(X: np.ndarray):
    """Centroid and principal axes (columns, by decreasing variance, right-handed)."""
    c = X.mean(axis=0)
    C = np.cov((X - c).T)
    evals, evecs = np.linalg.eigh(C)
    order = np.argsort(evals)[::-1]
    E = evecs[:, order]
    if np.linalg.det(E) < 0:
        E[:, 2] *= -1
    return c, E, evals[order]


def farthest_point_sampling(X: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of k points spread evenly over X (greedy farthest-point order)."""
    n = len(X)
    k = min(k, n)
    idx = np.empty(k, dtype=np.int64)
    idx[0] = int(rng.integers(n))
    # the coordinates as three contiguous columns and the squares summed into preallocated
    # buffers: the same sums in the same order as np.sum(... ** 2, axis=1) (so the same
    # nodes), 7x faster (26 -> 4 ms for 150 nodes of 5k points)
    cols = [np.ascontiguousarray(X[:, a]) for a in range(X.shape[1])]
    d, near, t = (np.empty(n, dtype=cols[0].dtype) for _ in range(3))

    def sqdist_to(i, out):
        for a, c in enumerate(cols):
            np.subtract(c, c[i], out=t)
            if a == 0:
                np.multiply(t, t, out=out)
            else:
                np.multiply(t, t, out=t)
                np.add(out, t, out=out)
        return out

    sqdist_to(idx[0], d)
    for i in range(1, k):
        idx[i] = int(np.argmax(d))
        np.minimum(d, sqdist_to(idx[i], near), out=d)
    return idx


def spatial_order(X: np.ndarray, bits: int = 10) -> np.ndarray:
    """A permutation putting X in Z-order (Morton code on a 2^bits grid over its bounding box).

    Nearest-neighbour queries issued in this order touch the k-d tree's memory coherently:
    10-20 % faster than in a scan's random point order, for the same answers."""
    X = np.asarray(X, float)
    if len(X) == 0:
        return np.arange(0)
    span = float(np.max(X.max(axis=0) - X.min(axis=0))) or 1.0
    q = ((X - X.min(axis=0)) / span * (2 ** bits - 1)).astype(np.int64)
    code = np.zeros(len(X), dtype=np.int64)
    for b in range(bits):
        for a in range(3):
            code |= ((q[:, a] >> b) & 1) << (3 * b + a)
    return np.argsort(code, kind="stable")


BITMAP_CELLS = 1 << 22      # even_subsample counts occupied cells with a bitmap (one byte a cell)
                            # up to this many, with a sort of the cell keys beyond


def _cell_keys(offsets: np.ndarray, h: float, top: np.ndarray | None = None):
    """(one integer key per point for its cell of side h, the number of cells of the grid);
    offsets: the points less the grid's corner; top: offsets.max(axis=0) if at hand (the
    grid's size is floor(top / h) + 1: rounded division and floor are monotone, so this is
    the largest cell index, without a column-wise max over every point)."""
    cell = np.floor(offsets / h).astype(np.int64)
    top = offsets.max(axis=0) if top is None else top
    dims = np.floor(top / h).astype(np.int64) + 1
    return (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2], int(np.prod(dims))


def occupied_cells(offsets: np.ndarray, h: float, top: np.ndarray | None = None) -> int:
    """How many cells of side h hold a point (offsets: the points less the grid's corner).

    A bitmap while the grid is small (a foot's grids at the cell sizes even_subsample tries
    are mostly 1e3-1e6 cells: 10x faster than sorting the keys), a sort beyond."""
    keys, total = _cell_keys(offsets, h, top)
    if total <= BITMAP_CELLS:
        seen = np.zeros(total, bool)
        seen[keys] = True
        return int(np.count_nonzero(seen))
    keys.sort()
    return int(np.count_nonzero(np.diff(keys))) + 1


def even_subsample(X: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """About k indices spread evenly over X: one random point per cell of a voxel grid.

    A cheap stand-in for farthest-point sampling when k is in the thousands.
    The cell size is found by bisection on the number of occupied cells.
    """
    n = len(X)
    if k >= n:
        return np.arange(n)
    lo_c, hi_c = X.min(axis=0), X.max(axis=0)
    extent = float(np.max(hi_c - lo_c))
    lo, hi = extent / 1000.0, extent
    order = rng.permutation(n)
    Xs = X[order] - lo_c                    # the offsets every cell index is taken from
    top = hi_c - lo_c                       # = Xs.max(axis=0) exactly: x - lo_c is monotone in x

    # the bisection only counts occupied cells; which point represents each cell (a stable
    # argsort, twice the cost of a count) is found once, for the cell size kept
    best, best_count = None, 0
    for _ in range(20):
        h = np.sqrt(lo * hi)
        count = occupied_cells(Xs, h, top)
        if count > k:
            lo = h
        else:
            hi = best = h
            best_count = count
        if best is not None and abs(best_count - k) <= 0.05 * k:
            break
    _, first = np.unique(_cell_keys(Xs, h if best is None else best, top)[0], return_index=True)
    return np.sort(order[first])


def subsample(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k random distinct indices out of n (all of them, sorted, when k >= n)."""
    if k >= n:
        return np.arange(n)
    return np.sort(rng.choice(n, size=k, replace=False))


def faces_within(F: np.ndarray | None, keep: np.ndarray) -> np.ndarray | None:
    """The faces whose three vertices are all kept, re-indexed to the kept vertices (None if
    none, or if F is None)."""
    if F is None:
        return None
    new = np.cumsum(keep) - 1
    ok = keep[F].all(axis=1)
    return new[F[ok]] if ok.any() else None


def open_edges(n: int, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(a, b): the edges that only one triangle uses (the mesh's open edge: an ankle opening,
    a hole, a sole the scanner never saw), as vertex pairs a < b; n: the vertex count."""
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    u, count = np.unique(e[:, 0].astype(np.int64) * n + e[:, 1], return_counts=True)
    once = u[count == 1]
    return once // n, once % n


def open_edge_vertices(n: int, F: np.ndarray) -> np.ndarray:
    """Per vertex: does it lie on the mesh's open edge (open_edges)."""
    a, b = open_edges(n, F)
    out = np.zeros(n, bool)
    out[a] = out[b] = True
    return out


def open_edge_extents(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Per vertex: the size of the open edge it lies on (the diagonal of the bounding box of a
    connected run of edges that only one triangle uses; 0 off the edge). A hole's rim is as
    wide as the hole, the rim of a sole the scanner never saw is as long as the foot. (Not the
    run's length: a rim along a mesh's edges zigzags, longer the finer the mesh.)"""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    n = len(V)
    a, b = open_edges(n, F)
    out = np.zeros(n)
    if not len(a):
        return out
    _, comp = connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)),
                                   directed=False)
    on = np.zeros(n, bool)
    on[a] = on[b] = True
    idx = np.flatnonzero(on)
    c = comp[idx]
    k = c.max() + 1
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    np.minimum.at(lo, c, V[idx])
    np.maximum.at(hi, c, V[idx])
    out[idx] = np.linalg.norm(hi - lo, axis=1)[c]
    return out


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a triangle mesh (unit length; zero where undefined)."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = np.zeros_like(V)
    for c in range(3):
        np.add.at(N, F[:, c], fn)
    return _unit(N)


def sample_mesh_surface(V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator,
                        N: np.ndarray | None = None, density: np.ndarray | None = None):
    """n points uniformly over a triangle mesh's area, with the vertex normals blended
    barycentrically at each (unit; N: the vertex normals if at hand). density: a relative
    density per face (None: even)."""
    N = vertex_normals(V, F) if N is None else N
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if density is not None:
        area = area * density
    f = rng.choice(len(F), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    w = np.c_[1 - u - v, u, v]
    P = np.einsum("nk,nkj->nj", w, V[F[f]])
    return P, _unit(np.einsum("nk,nkj->nj", w, N[F[f]]))


DUPLICATE_REACH = 16    # neighbours looked through for a point's nearest distinct one


def nearest_gaps(d: np.ndarray) -> np.ndarray:
    """Per row of a k-nearest query of a set's own points (distances sorted, the point itself
    first): the distance to the nearest point at a positive distance, inf where the row holds
    none. Exact duplicates (a scan whose points were written twice, split mesh vertices)
    would otherwise make a scan's spacing 0, and every test scaled by it fail."""
    return np.where(d[:, 1:] > 0, d[:, 1:], np.inf).min(axis=1)


def median_spacing(tree: cKDTree, Q: np.ndarray) -> float:
    """The median distance from the points Q (of the tree's own set) to their nearest distinct
    neighbours: the scan's point spacing, exact duplicates not counted. 0.0 if Q's points
    have no distinct neighbour within DUPLICATE_REACH (all one point)."""
    d = tree.query(Q, k=2)[0][:, 1]
    dup = np.flatnonzero(d == 0)
    if len(dup):        # only then the wider query: scans without duplicates pay nothing
        d[dup] = nearest_gaps(tree.query(Q[dup], k=min(DUPLICATE_REACH, tree.n))[0])
    return _finite_median(d)


def _finite_median(gaps: np.ndarray) -> float:
    """The median of nearest_gaps' finite entries; 0.0 when there are none."""
    gaps = gaps[np.isfinite(gaps)]
    return float(np.median(gaps)) if len(gaps) else 0.0


def separate_parts(X: np.ndarray, gap: float, k: int = 8) -> np.ndarray:
    """Part label per point: points joined through chains of nearest neighbours (k each) less
    than gap point spacings apart (the median distance to the nearest distinct point) share a
    part. Labels are ordered by part size, 0 the largest."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    k = min(k + 1, len(X))
    d, nb = cKDTree(X).query(X, k=k)
    ok = d[:, 1:] < gap * _finite_median(nearest_gaps(d))
    rows = np.repeat(np.arange(len(X)), k - 1)[ok.ravel()]
    G = coo_matrix((np.ones(len(rows)), (rows, nb[:, 1:].ravel()[ok.ravel()])), shape=(len(X), len(X)))
    _, labels = connected_components(G, directed=False)
    sizes = np.bincount(labels)
    rank = np.empty_like(sizes)
    rank[np.argsort(-sizes, kind="stable")] = np.arange(len(sizes))
    return rank[labels]


ONE_SIDE = 0.98     # a floor candidate: this share of the points off it lie on one side


def floor_plane(X: np.ndarray, thickness: float, margin: float, rng: np.random.Generator,
                trials: int = 200, sample: int = 1500, candidates: int = 16):
    """(normal, offset) of the plane most likely to be a floor the scan caught, or None.
    Candidate planes (tangent planes of `trials` random points of a `sample`-point subset)
    are counted by their inliers within `thickness`; of the best `candidates` distinct ones,
    each refitted to its inliers, the one with the most inliers beyond the footprint of
    everything else (beyond_footprint with `margin`) wins. A foot's own flat sole lies
    inside its footprint; so does all of a sole-only scan, whose walls span its outline.
    16 candidates, not 8: a floor of 10-11 % of the scan can rank below eight of the foot's
    own planes (2 of 4 such cases were missed with 8, none more with 24); about 1 ms each."""
    P = X[rng.choice(len(X), min(len(X), sample), replace=False)]
    # candidate planes: the tangent planes of random sample points (the smallest axis of
    # their 16 nearest sample points). A floor holding 13 % of the points is then a candidate
    # 13 % of the time, where a three-point RANSAC draws it 0.2 % of the time
    a = P[rng.choice(len(P), min(len(P), trials), replace=False)]
    _, nb = cKDTree(P).query(a, k=min(16, len(P)))
    Q = P[nb] - P[nb].mean(axis=1, keepdims=True)
    n = np.linalg.eigh(np.einsum("nki,nkj->nij", Q, Q))[1][:, :, 0]
    d = np.einsum("ij,ij->i", n, a)
    h = P @ n.T - d
    count = (np.abs(h) < thickness).sum(axis=0)
    # a foot stands on its floor: all of the rest lies on one side of it. Such planes are
    # judged first (a sparse floor ranked 17th by inliers alone, behind the foot's own)
    above, below = (h > thickness).sum(axis=0), (h < -thickness).sum(axis=0)
    one_sided = np.maximum(above, below) >= ONE_SIDE * np.maximum(above + below, 1)
    order = np.lexsort((-count, ~one_sided))
    # the best few *distinct* planes: the runners-up of the top one are mostly itself, tilted
    picked = []
    for c in order:
        if all(abs(n[c] @ n[q]) < 0.98 or abs(d[c] - d[q] * (n[c] @ n[q])) > thickness for q in picked):
            picked.append(c)
            if len(picked) == candidates:
                break
    plane, most = None, 0
    for c in picked:
        nrm, off = n[c], d[c]
        for _ in range(3):      # refit to the inliers: a sampled plane is tilted a little
            Q = P[np.abs(P @ nrm - off) < thickness]
            if len(Q) < 3:
                break
            centre = Q.mean(axis=0)
            nrm = np.linalg.svd(Q - centre, full_matrices=False)[2][2]
            off = float(nrm @ centre)
        k = int(beyond_footprint(P, nrm, off, thickness, margin).sum())    # judged on the sample
        if k > most:
            plane, most = (nrm, off), k
    return plane


def beyond_footprint(X, nrm, off, thickness, margin):
    """Mask of the points within thickness of the plane (nrm, off) that lie outside the convex
    hull of the other points' projection onto it, by more than margin from any of those."""
    from scipy.spatial import ConvexHull, QhullError
    out = np.zeros(len(X), bool)
    on = np.abs(X @ nrm - off) < thickness
    if on.all() or (~on).sum() < 10:
        return out
    e1, e2 = plane_basis(nrm)
    uv = np.c_[X @ e1, X @ e2]
    body = uv[~on]
    try:
        hull = ConvexHull(body)
    except QhullError:
        return out
    idx = np.flatnonzero(on)
    # outside the hull: beyond one of its edge lines (the hull's own half-planes, cheaper
    # than a triangulation); only those few need the distance to the body
    outside = np.max(uv[idx] @ hull.equations[:, :2].T + hull.equations[:, 2], axis=1) > 0.0
    idx = idx[outside]
    if len(idx):
        near = cKDTree(body).query(uv[idx], distance_upper_bound=margin)[0] < margin
        out[idx[~near]] = True
    return out


def plane_basis(n: np.ndarray):
    """Two unit vectors spanning the plane perpendicular to the unit vector n."""
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def point_cloud_normals(X: np.ndarray, k: int = 12, tree: cKDTree | None = None) -> np.ndarray:
    """Unoriented normals from the smallest principal axis of each point's k neighbours.

    Orientation is made consistent with the outward direction from the centroid,
    which is right on most of a foot and only matters for the facing test
    (that test uses |cos| for point clouds anyway).
    """
    return point_cloud_neighbourhoods(X, k, tree)[0]


def point_cloud_neighbourhoods(X: np.ndarray, k: int = 12, tree: cKDTree | None = None):
    """(normals as point_cloud_normals, each point's k nearest points (itself first), and how
    flat those lie: the smallest eigenvalue of their scatter over the sum, 0 on a plane)."""
    tree = tree or cKDTree(X)
    k = min(k, len(X))
    _, nb = tree.query(X, k=k)
    nb = nb.reshape(len(X), k)
    P = X[nb] - X[nb].mean(axis=1, keepdims=True)
    C = np.einsum("nki,nkj->nij", P, P)
    evals, evecs = np.linalg.eigh(C)
    N = evecs[:, :, 0]
    flip = np.einsum("ij,ij->i", N, X - X.mean(axis=0)) < 0
    N[flip] *= -1
    variation = evals[:, 0] / np.maximum(evals.sum(axis=1), np.finfo(float).tiny)
    return _unit(N), nb, variation


def oriented_normals(X: np.ndarray, N: np.ndarray, k: int = 10) -> np.ndarray:
    """N (unit normals of the points X, sides arbitrary) with consistent sides: each point takes
    the side of its parent along a minimum spanning tree of the k-nearest-neighbour graph
    weighted 1 - |n_i . n_j| (Hoppe et al. 1992: the tree follows the surface where normals
    change least), each connected part started at its point farthest from the centroid,
    facing away from it. Outward from the centroid alone turns the toes' tops down and the
    arch inwards; an open scan (no sole) has no inside to tell from."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
    n = len(X)
    N = np.array(N, float)
    if n < 3:
        return N
    k = min(k, n - 1)
    _, nb = cKDTree(X).query(X, k=k + 1)
    rows, cols = np.repeat(np.arange(n), k), nb[:, 1:].ravel()
    w = 1.0 - np.abs(np.einsum("ij,ij->i", N[rows], N[cols])) + 1e-9     # > 0: zero means no edge
    G = coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr()
    tree = minimum_spanning_tree(G.maximum(G.T))
    tree = tree + tree.T
    parts, label = connected_components(tree, directed=False)
    c = X.mean(axis=0)
    sign = np.ones(n)                    # each part sets its own points' sides
    for part in range(parts):
        idx = np.flatnonzero(label == part)
        root = idx[np.argmax(np.einsum("ij,ij->i", X[idx] - c, X[idx] - c))]
        if N[root] @ (X[root] - c) < 0:
            N[root] *= -1
        order, parent = breadth_first_order(tree, root, directed=False)
        # the side relative to the parent, as the points came (the parent's own side is
        # settled before its children in breadth-first order)
        same = np.einsum("ij,ij->i", N[order[1:]], N[parent[order[1:]]]) >= 0
        for v, keep in zip(order[1:], same):
            sign[v] = sign[parent[v]] if keep else -sign[parent[v]]
        N[idx] *= sign[idx, None]
    return N


def _unit(N: np.ndarray) -> np.ndarray:
    L = np.linalg.norm(N, axis=1, keepdims=True)
    return np.divide(N, L, out=np.zeros_like(N), where=L > 0)


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def closest_points_on_mesh(V: np.ndarray, F: np.ndarray, P: np.ndarray, tree: cKDTree | None = None,
                           k_candidates: int = 8):
    """Closest point on a triangle mesh to each query point (approximate candidate set).

    Candidates are the faces around the k nearest vertices, which is exact for
    points near the surface (the only use here: snapping landmarks).
    Returns (closest points, distances).
    """
    tree = tree or cKDTree(V)
    k = min(k_candidates, len(V))
    _, nb = tree.query(P, k=k)
    nb = np.atleast_2d(nb)
    # vertex -> faces incidence as CSR
    order = np.argsort(F.ravel(), kind="stable")
    face_of = order // 3
    counts = np.bincount(F.ravel(), minlength=len(V))
    start = np.concatenate([[0], np.cumsum(counts)])
    best = np.empty_like(P)
    bestd = np.full(len(P), np.inf)
    for i, p in enumerate(P):
        faces = np.unique(np.concatenate([face_of[start[v]:start[v + 1]] for v in nb[i]]))
        if len(faces) == 0:
            best[i] = V[nb[i][0]]
            bestd[i] = np.linalg.norm(p - best[i])
            continue
        q = closest_point_triangles(p, V[F[faces, 0]], V[F[faces, 1]], V[F[faces, 2]])
        d = np.linalg.norm(q - p, axis=1)
        j = int(np.argmin(d))
        best[i], bestd[i] = q[j], d[j]
    return best, bestd


def closest_point_triangles(p, A, B, C):
    """Closest point to p on each triangle (A[i], B[i], C[i]); Ericson's region test, vectorised."""
    ab, ac, ap = B - A, C - A, p - A
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - B
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - C
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    denom = np.where(np.abs(denom) < 1e-300, 1e-300, denom)
    v = vb / denom
    w = vc / denom
    out = A + ab * v[:, None] + ac * w[:, None]  # interior
    # edges and vertices (later assignments take precedence in region order)
    with np.errstate(divide="ignore", invalid="ignore"):
        m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        out[m] = (B + (C - B) * t[:, None])[m]
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        t = d2 / (d2 - d6)
        out[m] = (A + ac * t[:, None])[m]
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        t = d1 / (d1 - d3)
        out[m] = (A + ab * t[:, None])[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = C[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = B[m]
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = A[m]
    return out
