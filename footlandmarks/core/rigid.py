"""Rigid alignment: Coherent Point Drift with scale, its multi-start driver, and scaled ICP.

CPD (Myronenko and Song 2010, "Point set registration: Coherent Point
Drift", section 4): EM on a Gaussian mixture centred on the moving points Y,
with a uniform outlier component of weight w. The M-step is a weighted
Procrustes with scale in closed form. Notation follows the paper (X target
N x 3, Y moving M x 3, P the M x N posterior matrix).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .geometry import Similarity, pca_frame, rotation_about
from .gmm import posterior, sqdist
from .warm_nearest import MovingData, MovingQueries


def weighted_similarity(Y: np.ndarray, X: np.ndarray, w: np.ndarray | None = None,
                        scale: bool = True, reflect: bool = False) -> Similarity:
    """argmin over (s, R, t) of sum_i w_i |s R y_i + t - x_i|^2 (Umeyama), det(R) = +1 unless reflect."""
    w = np.ones(len(Y)) if w is None else np.asarray(w, float)
    W = w.sum()
    mu_y = w @ Y / W
    mu_x = w @ X / W
    Yc, Xc = Y - mu_y, X - mu_x
    A = (Xc * w[:, None]).T @ Yc
    U, S, Vt = np.linalg.svd(A)
    C = np.ones(3)
    if not reflect:
        C[2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = (U * C) @ Vt
    spread = float(np.sum(w * np.sum(Yc * Yc, axis=1)))
    # a single (or coincident) source point fixes no scale: leave it at 1 rather than 0 / 0
    s = float(np.sum(S * C)) / spread if (scale and spread > 0.0) else 1.0
    return Similarity(s, R, mu_x - s * (R @ mu_y))


@dataclass
class CPDResult:
    transform: Similarity
    sigma2: float
    iterations: int
    objective: float   # negative log-likelihood per target point (lower is better)
    history: list = field(default_factory=list)


def cpd_rigid(X: np.ndarray, Y: np.ndarray, init: Similarity | None = None, w: float = 0.1,
              max_iter: int = 100, tol: float = 1e-6, scale: bool = True,
              sigma2: float | None = None, scale_bounds: tuple | None = None) -> CPDResult:
    """Rigid CPD with scale moving Y onto X.

    w: weight of the uniform outlier component (0 <= w < 1).
    sigma2: start variance; by default the paper's initialisation (mean squared
    distance over all pairs). One start of ``cpd_rigid_many``, which holds the iteration.
    """
    return cpd_rigid_many(X, Y, [init or Similarity.identity()], w=w, max_iter=max_iter, tol=tol,
                          scale=scale, sigma2=None if sigma2 is None else [sigma2],
                          scale_bounds=scale_bounds)[0]


def cpd_rigid_many(X: np.ndarray, Y: np.ndarray, inits: list[Similarity], w: float = 0.1,
                   max_iter: int = 100, tol: float = 1e-6, scale: bool = True,
                   sigma2=None, scale_bounds: tuple | None = None) -> list[CPDResult]:
    """Rigid CPD with scale (``cpd_rigid``) from several starts at once: one (S, M, N) E-step
    per iteration (Myronenko and Song 2010, Fig. 2: EM with an outlier weight, the weighted
    Procrustes M-step with scale and the det correction).

    Each start has its own sigma2 and stopping test and stops when it has converged; only
    the ones still running are stepped, so each ends where it would alone. Why: the
    multi-start driver runs ~20 such small CPDs a scan side (150 x 150 points), where
    numpy's per-call overhead outweighed the arithmetic.
    sigma2: None (each start's paper initialisation) or one start variance per start.
    """
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    N, D = X.shape
    M = len(Y)
    S = len(inits)
    s = np.array([T.s for T in inits], float)
    R = np.stack([T.R for T in inits]).astype(float)
    t = np.stack([T.t for T in inits]).astype(float)
    TY = s[:, None, None] * (Y @ R.transpose(0, 2, 1)) + t[:, None, :]
    if sigma2 is None:
        s2 = np.array([float(sqdist(TY[i], X).sum() / (D * M * N)) for i in range(S)])
    else:
        s2 = np.array(sigma2, float).reshape(S)
    s2 = np.maximum(s2, 1e-12)
    X32 = X.astype(np.float32)
    history = [[] for _ in range(S)]
    obj_prev = np.full(S, np.inf)
    its = np.zeros(S, int)
    live = np.arange(S)
    for it in range(1, max_iter + 1):
        if not len(live):
            break
        its[live] = it
        P, obj = posterior(TY[live], X32, s2[live], w)            # E-step, a x M x N
        for i, o in zip(live, obj):
            history[i].append(float(o))
        Pt1, P1 = P.sum(axis=1, dtype=np.float64), P.sum(axis=2, dtype=np.float64)
        Np = P1.sum(axis=1)
        L = live
        ok = Np >= 1e-12
        if not ok.all():                    # no posterior mass left: that start stops there
            P, Pt1, P1, Np, obj, L = P[ok], Pt1[ok], P1[ok], Np[ok], obj[ok], live[ok]
        mu_x = Pt1 @ X / Np[:, None]
        mu_y = P1 @ Y / Np[:, None]
        Xh, Yh = X[None] - mu_x[:, None, :], Y[None] - mu_y[:, None, :]
        A = Xh.transpose(0, 2, 1) @ (P.transpose(0, 2, 1) @ Yh.astype(np.float32)).astype(np.float64)
        U, Sg, Vt = np.linalg.svd(A)
        C = np.ones((len(L), D))
        d = np.sign(np.linalg.det(U @ Vt))
        C[:, -1] = np.where(d == 0, 1.0, d)
        Rn = (U * C[:, None, :]) @ Vt
        trAR = np.sum(Sg * C, axis=1)
        yPy = np.sum(P1 * np.sum(Yh * Yh, axis=2), axis=1)
        sn = np.ones(len(L))
        if scale:
            # all posterior mass on (nearly) one template point (a one-sided scan's slab of
            # coincident points) leaves the scale undetermined: keep the current one
            safe = yPy > 1e-12 * Np
            sn = np.where(safe, trAR / np.where(safe, yPy, 1.0), s[L])
        if scale_bounds is not None:
            # a partial scan lets CPD shrink the whole template into the part it sees
            sn = np.clip(sn, *scale_bounds)
        tn = mu_x - sn[:, None] * np.einsum("sab,sb->sa", Rn, mu_y)
        xPx = np.sum(Pt1 * np.sum(Xh * Xh, axis=2), axis=1)
        s2[L] = np.maximum((xPx - 2.0 * sn * trAR + sn * sn * yPy) / (Np * D), 1e-10)
        s[L], R[L], t[L] = sn, Rn, tn
        TY[L] = sn[:, None, None] * (Y @ Rn.transpose(0, 2, 1)) + tn[:, None, :]
        done = np.abs(obj_prev[L] - obj) < tol * np.maximum(1.0, np.abs(obj))
        obj_prev[L] = obj
        live = L[~done]
    return [CPDResult(Similarity(float(s[i]), R[i].copy(), t[i].copy()), float(s2[i]), int(its[i]),
                      history[i][-1] if history[i] else np.inf, history[i]) for i in range(S)]


def start_rotations(n_roll: int = 4) -> list[np.ndarray]:
    """Rotations between two PCA frames: long axis kept or flipped, n_roll turns about it.

    Template and target PCA frames agree up to these symmetries: a foot's long
    axis is unambiguous, but its sign is not, and width and height can swap
    (a scan cut at the ankle is about as tall as it is wide).
    """
    flips = (np.eye(3), np.diag([-1.0, -1.0, 1.0]))
    return [rotation_about([1.0, 0.0, 0.0], 2.0 * np.pi * k / n_roll) @ F
            for F in flips for k in range(n_roll)]


def pca_starts(Y: np.ndarray, X: np.ndarray, n_roll: int = 4) -> list[Similarity]:
    """Initial similarities mapping Y's PCA frame onto X's, for every start rotation."""
    cy, Ey, ly = pca_frame(Y)
    cx, Ex, lx = pca_frame(X)
    s = float(np.sqrt(lx[0] / ly[0]))       # long-axis spread: the size measure partial scans keep
    starts = []
    for Q in start_rotations(n_roll):
        R = Ex @ Q @ Ey.T
        starts.append(Similarity(s, R, cx - s * (R @ cy)))
    return starts


@dataclass
class RigidFit:
    transform: Similarity
    score: float           # robust mean symmetric closest-point distance after the fit
    cpd: CPDResult
    n_starts: int
    scores: list
    refined: list = field(default_factory=list)   # every refined start's CPDResult, in order


def symmetric_fit_score(TY: np.ndarray, X: np.ndarray, trim: float = 0.9,
                        tree_x: cKDTree | None = None, X_rev: np.ndarray | None = None) -> float:
    """Mean of the best `trim` fraction of closest-point distances, both directions.

    Trimming keeps outliers and partial overlap from deciding which start wins.
    tree_x: a cKDTree of X if at hand (a scan's tree is the costly one).
    X_rev: the scan points that measure the direction scan -> TY (default all of X; a
    uniform subset of a dense scan says the same for less).
    """
    d1, _, d2, _ = closest_both_ways(X, TY, tree_x, X_rev)
    return 0.5 * (_trimmed_mean(d1, trim) + _trimmed_mean(d2, trim))


def closest_both_ways(X: np.ndarray, TY: np.ndarray, tree_x: cKDTree | None = None,
                      X_rev: np.ndarray | None = None, nearest=None):
    """(d1, j, d2, i): TY's distances to and indices of their closest X, and X_rev's (default
    all of X) to and of their closest TY. The one two-way query behind the symmetric scores
    and pairs; TY's tree is throw-away (it moves every call), so it is built unbalanced.
    nearest: ``two_way_nearest(X, tree_x, X_rev)``, kept over the iterations of one ICP."""
    if nearest is not None:
        return (*nearest[0].query(TY), *nearest[1].query(TY))
    d1, j = (tree_x or cKDTree(X)).query(TY)
    d2, i = cKDTree(TY, balanced_tree=False).query(X if X_rev is None else X_rev)
    return d1, j, d2, i


def two_way_nearest(X: np.ndarray, tree_x: cKDTree | None = None, X_rev: np.ndarray | None = None):
    """The searches of ``closest_both_ways`` for an ICP whose moved points TY change a little
    per iteration (core.warm_nearest: the same pairs, fewer searches)."""
    return (MovingQueries(tree_x or cKDTree(X), X), MovingData(X if X_rev is None else X_rev))


def _trimmed_mean(d, trim):
    k = max(1, int(len(d) * trim))
    return float(np.mean(np.partition(d, k - 1)[:k]))


def multi_start_cpd(X: np.ndarray, Y: np.ndarray, rng: np.random.Generator, *, w: float = 0.1,
                    n_coarse: int = 150, n_fine: int = 200, coarse_iter: int = 20,
                    fine_iter: int = 15, n_roll: int = 4, keep: int = 3,
                    extra_starts: list[Similarity] | None = None, scale: bool = True,
                    select: str = "nll", scale_bounds: tuple | None = None) -> RigidFit:
    """Run CPD from several PCA-based starts on small subsets, refine the best few, keep the best.

    select="nll" ranks by CPD's negative log-likelihood (the trimmed symmetric
    distance, "chamfer", once picked an upside-down fit). The coarse ranking can
    put the right start third on strongly posed feet, so three are refined, on
    200 points each (a scaled ICP polishes the result anyway).
    """
    from .geometry import even_subsample, subsample
    # the template is clean: spread its subset evenly; the scan may hold outliers, which an
    # even (per-voxel) subset would over-represent, so its subset is uniform at random
    Xc = X[subsample(len(X), n_coarse, rng)]
    Yc = Y[even_subsample(Y, n_coarse, rng)]
    starts = pca_starts(Y, X, n_roll=n_roll) + list(extra_starts or [])
    runs = cpd_rigid_many(Xc, Yc, [clip_scale(S, scale_bounds) for S in starts], w=w,
                          max_iter=coarse_iter, tol=1e-5, scale=scale, scale_bounds=scale_bounds)
    coarse = [(_selection_score(select, r, Yc, Xc), r) for r in runs]
    coarse.sort(key=lambda p: p[0])
    Xf = X[subsample(len(X), n_fine, rng)]
    Yf = Y[even_subsample(Y, n_fine, rng)]
    top = [r for _, r in coarse[:keep]]
    fine = cpd_rigid_many(Xf, Yf, [r.transform for r in top], w=w, max_iter=fine_iter, tol=1e-6,
                          scale_bounds=scale_bounds, scale=scale,
                          sigma2=[max(r.sigma2, 1e-6) for r in top])
    best = None
    for rf in fine:
        sc = _selection_score(select, rf, Yf, Xf)
        if best is None or sc < best[0]:
            best = (sc, rf)
    return RigidFit(best[1].transform, best[0], best[1], len(starts), [c[0] for c in coarse], fine)


def _selection_score(select, r: CPDResult, Y, X) -> float:
    if select == "nll":
        return r.objective
    return symmetric_fit_score(r.transform.apply(Y), X)


def icp_scaled(X: np.ndarray, Y: np.ndarray, init: Similarity, max_iter: int = 50,
               tol: float = 1e-7, trim: float = 1.0, tree: cKDTree | None = None,
               scale_bounds: tuple | None = None):
    """Scaled rigid ICP (point-to-point): closest points, Umeyama with scale, repeat.

    trim < 1 keeps only that fraction of the closest pairs each iteration.
    Returns (transform, mean distance, iterations).
    """
    tree = tree or cKDTree(X)
    nearest = MovingQueries(tree, X)
    T = init
    prev = np.inf
    it = 0
    err = np.inf
    for it in range(1, max_iter + 1):
        TY = T.apply(Y)
        d, j = nearest.query(TY)
        keep = np.ones(len(Y), bool)
        if trim < 1.0:
            keep = d <= np.quantile(d, trim)
        err = float(np.mean(d[keep]))
        # solve for the update in the original frame: Y -> X[j]
        T = bounded_similarity(Y[keep], X[j[keep]], scale_bounds)
        if abs(prev - err) < tol * max(err, 1e-12):
            break
        prev = err
    return T, err, it


def bounded_similarity(Y, X, scale_bounds: tuple | None) -> Similarity:
    """weighted_similarity(Y, X), with the scale held within scale_bounds (None = free).

    Outside the bounds the scale is fixed at the nearer bound and the rotation
    and translation are solved again for it.
    """
    T = weighted_similarity(Y, X)
    if scale_bounds is None or scale_bounds[0] <= T.s <= scale_bounds[1]:
        return T
    s = float(np.clip(T.s, *scale_bounds))
    # Umeyama's rotation does not depend on the scale: only the translation is solved again
    mu_y, mu_x = Y.mean(axis=0), X.mean(axis=0)
    return Similarity(s, T.R, mu_x - s * (T.R @ mu_y))


def clip_scale(S: Similarity, scale_bounds: tuple | None) -> Similarity:
    """S with its scale clipped to scale_bounds (a start inside the allowed range)."""
    if scale_bounds is None:
        return S
    return Similarity(float(np.clip(S.s, *scale_bounds)), S.R, S.t)


@dataclass
class Affine:
    """x -> A @ x + t on row vectors: X @ A.T + t."""

    A: np.ndarray
    t: np.ndarray

    def apply(self, X):
        return np.asarray(X, float) @ self.A.T + self.t


def cpd_affine(X: np.ndarray, Y: np.ndarray, w: float = 0.1, max_iter: int = 50, tol: float = 1e-6,
               sigma2: float | None = None, ridge: float = 0.0):
    """Affine CPD (Myronenko and Song 2010, section 5) moving Y onto X; starts at identity.

    ridge > 0 pulls A towards a similarity, i.e. towards the rigid answer it refines.
    Returns (Affine, sigma2, iterations).
    """
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    N, D = X.shape
    M = len(Y)
    X32 = X.astype(np.float32)
    B, t = np.eye(D), np.zeros(D)
    TY = Y.copy()
    if sigma2 is None:
        sigma2 = float(sqdist(Y, X).sum() / (D * M * N))
    obj_prev = np.inf
    it = 0
    for it in range(1, max_iter + 1):
        P, obj = posterior(TY, X32, sigma2, w)
        Pt1, P1 = P.sum(axis=0, dtype=np.float64), P.sum(axis=1, dtype=np.float64)
        Np = float(P1.sum())
        if not Np > 1e-12:
            break                       # every point went to the outlier term: keep the last map
        mu_x, mu_y = Pt1 @ X / Np, P1 @ Y / Np
        Xh, Yh = X - mu_x, Y - mu_y
        XPY = Xh.T @ (P.T @ Yh.astype(np.float32)).astype(np.float64)
        YPY = (Yh * P1[:, None]).T @ Yh
        try:
            if ridge > 0:
                s = np.sqrt(np.trace(XPY.T @ XPY)) / max(np.trace(YPY), 1e-12)
                lam = ridge * np.trace(YPY) / D
                B = (XPY + lam * s * _nearest_rotation(XPY)) @ np.linalg.inv(YPY + lam * np.eye(D))
            else:
                B = XPY @ np.linalg.inv(YPY)
        except np.linalg.LinAlgError:
            break                       # a degenerate (flat or linear) moving set fixes no affine map
        t = mu_x - B @ mu_y
        xPx = float(np.sum(Pt1 * np.sum(Xh * Xh, axis=1)))
        sigma2 = max((xPx - float(np.trace(XPY @ B.T))) / (Np * D), 1e-10)
        TY = Y @ B.T + t
        if abs(obj_prev - obj) < tol * max(1.0, abs(obj)):
            break
        obj_prev = obj
    return Affine(B, t), sigma2, it


def _nearest_rotation(A):
    U, _, Vt = np.linalg.svd(A)
    C = np.ones(3)
    C[2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return (U * C) @ Vt


def icp_affine_symmetric(X: np.ndarray, Y: np.ndarray, init: Affine, max_iter: int = 10,
                         trim: float = 0.9, tol: float = 1e-7, tree_x: cKDTree | None = None,
                         X_rev: np.ndarray | None = None) -> Affine:
    """Polish an affine map of Y onto X with closest points taken both ways.

    Each iteration pairs every y with its closest x and every x with its
    closest y (the worst 1 - trim of each kept out) and solves the linear
    least squares for (A, t). Pairs from both sides keep it from shrinking
    onto part of the target, and it is exact when X equals the mapped Y.
    X_rev: the scan points paired in the direction X -> Y (default all of X).
    """
    tree_x = tree_x or cKDTree(X)
    nearest = two_way_nearest(X, tree_x, X_rev)
    A = init
    prev = np.inf
    for _ in range(max_iter):
        src, dst, err = symmetric_pairs(X, Y, A.apply(Y), trim, tree_x, X_rev, nearest)
        H = np.hstack([src, np.ones((len(src), 1))])
        sol, *_ = np.linalg.lstsq(H, dst, rcond=None)
        A = Affine(sol[:3].T, sol[3])
        if abs(prev - err) < tol:
            break
        prev = err
    return A


def symmetric_pairs(X: np.ndarray, Y: np.ndarray, TY: np.ndarray, trim: float,
                    tree_x: cKDTree | None = None, X_rev: np.ndarray | None = None, nearest=None):
    """Closest-point pairs both ways between X and the moved points TY (= map(Y)).

    Every moved y is paired with its closest x and every x with its closest
    moved y; the worst 1 - trim of each direction are left out. Returns
    (source points in Y's frame, their partners in X, mean kept distance of the
    two directions summed), ready for a least-squares map Y -> X. X_rev: the points of X
    paired in the direction X -> TY (default all of X). nearest: see ``closest_both_ways``.
    """
    Xr = X if X_rev is None else X_rev
    d1, j, d2, i = closest_both_ways(X, TY, tree_x, Xr, nearest)
    k1, k2 = d1 <= np.quantile(d1, trim), d2 <= np.quantile(d2, trim)
    src = np.vstack([Y[k1], Y[i[k2]]])
    dst = np.vstack([X[j[k1]], Xr[k2]])
    return src, dst, float(np.mean(d1[k1]) + np.mean(d2[k2]))
