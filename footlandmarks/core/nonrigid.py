"""The non-rigid ICP energy on a deformation graph, and its solvers.

    E = E_smooth + alpha * E_align
    E_smooth = sum_j sum_{k in nbr(j)} |R_j (n_k - n_j) + n_j + T_j - (n_k + T_k)|^2
    E_align  = sum_i rho_i |v'_i - c_i|^2

c_i and rho_i are the correspondences of the current ICP iteration (the
paper: closest target point, rho = 1). Two solvers, both monotone for fixed
correspondences:

* ``NodewiseSolver.sweep``: the paper's node-by-node closed form (Lu et al.
  2018). Fix every node but j; E restricted to (R_j, T_j) is a weighted
  Procrustes problem. Nodes that share no vertex and no smoothness edge do not
  interact, so they are updated together: a greedy colouring turns one sweep
  into a few dozen vectorised batches, and the result is exactly that of a
  sequential sweep in colour order (``sweep_sequential`` is the reference).
* ``NodewiseSolver.solve_translations``: all T_j at once given the rotations,
  an exact K x K linear least-squares solve. Alternated with sweeps it moves
  the low-frequency part of the deformation that node-local updates only
  propagate slowly (ours: the "hybrid" solver).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from .graph import Blend, DeformationGraph


def greedy_colouring(adjacency: sp.csr_matrix) -> np.ndarray:
    """Colour of each node so that no two adjacent nodes share one (DSatur: the node that
    already sees the most colours goes next, ties by degree).

    Every colour is one batch of a sweep, and a batch costs about the same whatever its
    size, so fewer colours is a faster sweep: on the foot graphs DSatur needs ~10 % fewer
    than largest-degree-first (24 against 27).
    """
    A = adjacency.tocsr()
    n = A.shape[0]
    degree = np.diff(A.indptr).astype(np.int64)
    colour = np.full(n, -1, dtype=np.int64)
    seen = np.zeros((n, n + 1), dtype=bool)      # seen[v, c]: a neighbour of v has colour c
    saturation = np.zeros(n, dtype=np.int64)
    key = saturation * (n + 1) + degree          # ranks by saturation, then degree
    for _ in range(n):
        j = int(np.argmax(key))
        c = int(np.argmin(seen[j]))               # the smallest colour j's neighbours lack
        colour[j] = c
        key[j] = -1
        nb = A.indices[A.indptr[j]:A.indptr[j + 1]]
        new = nb[~seen[nb, c] & (colour[nb] < 0)]
        seen[nb, c] = True
        saturation[new] += 1
        key[new] += n + 1
    return colour


def _horn_maps():
    """Constant maps for Horn's quaternion form: A (9) -> N(A) (16), and q q^T (16) -> R(q) (9)."""
    def n_of(S):                    # S = A^T: sums of source_a target_b
        (xx, xy, xz), (yx, yy, yz), (zx, zy, zz) = S
        return np.array([[xx + yy + zz, yz - zy, zx - xz, xy - yx],
                         [yz - zy, xx - yy - zz, xy + yx, zx + xz],
                         [zx - xz, xy + yx, -xx + yy - zz, yz + zy],
                         [xy - yx, zx + xz, yz + zy, -xx - yy + zz]])

    def r_of(q):
        w, x, y, z = q
        return np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])

    n_map = np.array([n_of(np.eye(9)[i].reshape(3, 3).T).ravel() for i in range(9)])
    e = np.eye(4)                   # R(q) is quadratic in q: its bilinear form, by polarisation
    r_map = np.array([((r_of(e[i] + e[j]) - r_of(e[i] - e[j])) / 4.0).ravel()
                      for i in range(4) for j in range(4)])
    return n_map, r_map


_N_OF_A, _R_OF_QQ = _horn_maps()


def batched_rotation(A: np.ndarray) -> np.ndarray:
    """argmax_R tr(R^T A) over SO(3) for each 3x3 in A.

    Horn (1987): R's unit quaternion is the top eigenvector of a symmetric 4x4 matrix
    linear in A. The same maximiser as the SVD with the det correction (``rotation_svd``,
    tested against it), always a proper rotation, and one small eigh instead of an SVD,
    a determinant and a fix-up: the sweep calls this ~1000 times per scan.
    """
    n = len(A)
    N = (A.reshape(n, 9) @ _N_OF_A).reshape(n, 4, 4)
    q = np.linalg.eigh(N)[1][:, :, 3]
    return ((q[:, :, None] * q[:, None, :]).reshape(n, 16) @ _R_OF_QQ).reshape(n, 3, 3)


def rotation_svd(A: np.ndarray) -> np.ndarray:
    """The same as ``batched_rotation`` the textbook way: U diag(1, 1, det(U V^T)) V^T."""
    U, _, Vt = np.linalg.svd(A)
    R = U @ Vt
    neg = np.linalg.det(R) < 0
    if neg.any():
        U[neg, :, 2] *= -1.0
        R[neg] = U[neg] @ Vt[neg]
    return R


def _node_sum(owner: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum the rows of values (m, d) into n owners."""
    return np.stack([np.bincount(owner, weights=values[:, a], minlength=n)
                     for a in range(values.shape[1])], axis=1)


def _split_by(key: np.ndarray, n: int, *arrays):
    """arrays split into n groups by key (stable), as [(a0[group], a1[group], ...)]."""
    order = np.argsort(key, kind="stable")
    bounds = np.searchsorted(key[order], np.arange(n + 1))
    return [tuple(a[order[bounds[c]:bounds[c + 1]]] for a in arrays) for c in range(n)]


DENSE_SUM_LIMIT = 200_000       # entries of a dense per-batch sum matrix (1.6 MB); sparse above


def _sum_matrix(owner: np.ndarray, vals: np.ndarray, n_rows: int):
    """(n_rows, len(owner)) matrix M with M[owner[p], p] = vals[p]: M @ X sums rows into owners.

    Dense while small (a batch has ~6 nodes and ~1500 pairs: a dense product costs a tenth
    of scipy's sparse one, whose call overhead dominates), sparse beyond."""
    if n_rows * len(owner) <= DENSE_SUM_LIMIT:
        M = np.zeros((n_rows, len(owner)))
        M[owner, np.arange(len(owner))] = vals
        return M
    order = np.argsort(owner, kind="stable")
    indptr = np.searchsorted(owner[order], np.arange(n_rows + 1))
    return sp.csr_matrix((vals[order], order, indptr), shape=(n_rows, len(owner)))


@dataclass
class _Batch:
    """One colour's nodes and every pair that involves them, for the moment-form update.

    Data pairs (node j, fitted point i, blend weight w_ij > 0): each point occurs at most
    once per batch (colouring). Smoothness pairs: j predicts neighbour k (``s*``) and j is
    predicted by k (``p*``). ``agg`` sums the rows [data | predictor | predicted] into
    their owner nodes, with w_ij on the data rows and 1 on the others. Vectors y carry a
    trailing 1 ([y, 1]): every sum the update needs is then one 3x4 block sum x [y, 1]^T.
    """

    J: np.ndarray        # node ids of the batch
    dl: np.ndarray       # data pairs: owner (index into J)
    vi: np.ndarray       #   fitted point index (unique within the batch)
    yd1: np.ndarray      #   [v_i - n_j, 1]
    wv1: np.ndarray      #   w_ij [v_i, 1], for the update of v'_i
    sk: np.ndarray       # predictor pairs: neighbour id
    se1: np.ndarray      #   [n_k - n_j, 1]
    pk: np.ndarray       # predicted pairs: predictor id
    pe1: np.ndarray      #   [n_j - n_k, 1]
    agg: object          # (len(J), pairs) ndarray or CSR matrix
    nodes: np.ndarray    # the batch's node positions, (len(J), 3)

    def __post_init__(self):
        # fixed per batch, so made once: flat indices of the points' coordinates, and the
        # pair buffer (predicted pairs have y = 0: only their last column is ever written)
        self.vi3 = (3 * self.vi[:, None] + np.arange(3)).ravel()
        self.cols = np.zeros((len(self.vi) + len(self.sk) + len(self.pk), 3, 4))


class NodewiseSolver:
    """Energy and solvers for one graph and one set of fitted template points.

    Why the "moment form": node j's closed-form update needs only weighted sums over
    its pairs (sum w, sum w y, sum w x, sum w x y^T). For the data pairs the parts that
    depend on the current R_j, T_j and on rho (but not on the other nodes) are sums over
    fixed y = v_i - n_j and are taken once per sweep for all nodes with a sparse product;
    a batch then gathers only the residuals c_i - v'_i of its own points. The result is
    the same exact block minimiser as forming every pair's target (``sweep_sequential``
    does that, node by node, as the reference), at a third of the arithmetic.
    """

    def __init__(self, graph: DeformationGraph, V: np.ndarray, blend: Blend):
        self.g = graph
        self.V = np.asarray(V, float)
        self.blend = blend
        K = graph.n_nodes
        n, k = blend.idx.shape
        self.ej, self.ek = graph.edges()
        self.e = graph.nodes[self.ek] - graph.nodes[self.ej]              # n_k - n_j per edge
        E = len(self.ej)
        self.D = sp.csr_matrix((np.r_[np.ones(E), -np.ones(E)],
                                (np.r_[np.arange(E), np.arange(E)], np.r_[self.ej, self.ek])),
                               shape=(E, K))                               # (T_j - T_k) per edge
        self.L = (self.D.T @ self.D).tocsr()
        rows = np.repeat(np.arange(n), k)
        # W[i, j] = w_ij: v'_i = sum_j w_ij (R_j v_i + tau_j), tau_j = T_j + n_j - R_j n_j
        self.W = sp.csr_matrix((blend.w.ravel(), (rows, blend.idx.ravel())), shape=(n, K))
        self.W.eliminate_zeros()
        self.Wt = self.W.T.tocsr()
        self.W2t = self.Wt.multiply(self.Wt).tocsr()                       # w_ij^2, nodes x points
        self.vv = (self.V[:, :, None] * self.V[:, None, :]).reshape(n, 9)
        self._pair_index = None
        self._build_batches()

    # ------------------------------------------------------------------ structure
    def _build_batches(self):
        K = self.g.n_nodes
        B = (self.W > 0).astype(float)
        S = sp.csr_matrix((np.ones(len(self.ej)), (self.ej, self.ek)), shape=(K, K))
        adj = ((B.T @ B) + S + S.T).tocsr()
        adj.setdiag(0)
        adj.eliminate_zeros()
        self.colour = greedy_colouring(adj)
        n_colours = int(self.colour.max()) + 1
        # per node, fixed sums over its smoothness pairs: [sum y y^T | sum y + constant parts]
        # of x [y, 1]^T, sum y and the pair count (weight 1 each)
        e, ej, ek = self.e, self.ej, self.ek
        self.s_sum = _node_sum(ej, e, K)
        const = np.zeros((K, 3, 4))
        const[:, :, :3] = _node_sum(ej, (e[:, :, None] * e[:, None, :]).reshape(-1, 9), K).reshape(K, 3, 3)
        const[:, :, 3] = self.s_sum - _node_sum(ek, e, K)
        self.const = const.reshape(K, 12)
        self.count = (np.bincount(ej, minlength=K) + np.bincount(ek, minlength=K)).astype(float)
        groups = [np.flatnonzero(self.colour == c) for c in range(n_colours)]
        local = np.zeros(K, dtype=np.int64)      # a node's place within its colour
        for J in groups:
            local[J] = np.arange(len(J))
        Wc = self.Wt.tocoo()                    # live (node, point, weight) triples
        data = _split_by(self.colour[Wc.row], n_colours, Wc.row, Wc.col, Wc.data)
        pred = _split_by(self.colour[ej], n_colours, ej, ek, np.arange(len(ej)))
        pdd = _split_by(self.colour[ek], n_colours, ek, ej, np.arange(len(ek)))
        nodes = self.g.nodes

        def one(v):
            return np.hstack([v, np.ones((len(v), 1))])

        self.batches = []
        for c, J in enumerate(groups):
            f_node, vi, wv = data[c]
            dl = local[f_node]
            j_s, sk, es = pred[c]
            j_p, pk, ep = pdd[c]
            owner = np.r_[dl, local[j_s], local[j_p]]
            vals = np.r_[wv, np.ones(len(j_s) + len(j_p))]
            self.batches.append(_Batch(
                J, dl, vi, one(self.V[vi] - nodes[f_node]), wv[:, None] * one(self.V[vi]),
                sk, one(e[es]), pk, one(e[ep]), _sum_matrix(owner, vals, len(J)), nodes[J]))

    # ------------------------------------------------------------------ energy
    def blended_rotations(self, R: np.ndarray) -> np.ndarray:
        """sum_j w_ij R_j for every fitted point, (n, 3, 3): moves points and normals."""
        return (self.W @ R.reshape(-1, 9)).reshape(-1, 3, 3)

    def deformed(self, R: np.ndarray, T: np.ndarray, RW: np.ndarray | None = None) -> np.ndarray:
        RW = self.blended_rotations(R) if RW is None else RW
        tau = T + self.g.nodes - np.einsum("kab,kb->ka", R, self.g.nodes)
        return np.einsum("nab,nb->na", RW, self.V) + self.W @ tau

    def smooth_energy(self, R: np.ndarray, T: np.ndarray) -> float:
        r = np.einsum("eab,eb->ea", R[self.ej], self.e) - self.e + T[self.ej] - T[self.ek]
        return float(np.sum(r * r))

    def energy(self, R, T, c, rho, alpha, Vd=None) -> tuple[float, float, float]:
        """(E_total, E_smooth, E_align) for the given correspondences."""
        Vd = self.deformed(R, T) if Vd is None else Vd
        ea = float(np.sum(rho * np.sum((Vd - c) ** 2, axis=1)))
        es = self.smooth_energy(R, T)
        return es + alpha * ea, es, ea

    # ------------------------------------------------------------------ node-wise closed form
    def data_moments(self, rho, alpha):
        """Per node j, over its data pairs with weights alpha rho_i w_ij^2 and y = v_i - n_j:
        sum of weight [y, 1][y, 1]^T (K, 4, 4), and alpha rho per point. Fixed during a sweep."""
        nodes = self.g.nodes
        m = self.W2t @ np.hstack([rho[:, None], rho[:, None] * self.V, rho[:, None] * self.vv])
        m *= alpha
        a0, pv, pvv = m[:, 0], m[:, 1:4], m[:, 4:13].reshape(-1, 3, 3)
        a1 = pv - a0[:, None] * nodes
        mom = np.empty((len(a0), 4, 4))
        mom[:, :3, :3] = (pvv - pv[:, :, None] * nodes[:, None, :] - nodes[:, :, None] * pv[:, None, :]
                          + a0[:, None, None] * nodes[:, :, None] * nodes[:, None, :])
        mom[:, :3, 3] = mom[:, 3, :3] = a1
        mom[:, 3, 3] = a0
        return mom, alpha * rho

    def _sweep_tables(self, rho, alpha):
        """What every batch of one sweep gathers per node, in one row: data moments (16),
        smoothness constants (12), mean y (3), 1 / total weight (1); and alpha rho per point."""
        mom, arho = self.data_moments(rho, alpha)
        K = len(mom)
        wsum = mom[:, 3, 3] + self.count
        mu_y = (mom[:, :3, 3] + self.s_sum) / wsum[:, None]
        return np.hstack([mom.reshape(K, 16), self.const, mu_y, 1.0 / wsum[:, None]]), arho

    def _solve_batch(self, b: _Batch, G, Vd, c, arho, table):
        """Exact minimiser of E over (R_j, T_j) for every node j of one batch.

        G (K, 3, 4) holds [R_j | T_j]. Node j's terms, as weighted pairs (y -> x) of
        min sum wt |R y + T - x|^2:
          data:      wt = alpha rho_i w_ij^2, y = v_i - n_j,
                     x = (c_i - v'_i) / w_ij + R_j y + T_j   (v'_i with j's current part);
          predictor: wt = 1, y = n_k - n_j, x = n_k - n_j + T_k;
          predicted: wt = 1, y = 0, x = R_k (n_j - n_k) - (n_j - n_k) + T_k.
        With q_i = alpha rho_i (c_i - v'_i) the data part of sum wt x [y, 1]^T is
          sum_i w_ij q_i [v_i - n_j, 1]^T + [R_j | T_j] (data moments of ``data_moments``),
        so a batch touches each of its pairs once.
        """
        J, vi = b.J, b.vi          # ndarray.take: several times faster than fancy indexing,
        # and as a method without np.take's Python wrapper (~8 calls a batch, ~15 ms a case)
        p = table.take(J, axis=0)
        mom, const = p[:, :16].reshape(-1, 4, 4), p[:, 16:28].reshape(-1, 3, 4)
        mu_y, inv_w = p[:, 28:31], p[:, 31:]
        GJ = G.take(J, axis=0)
        q = arho.take(vi)[:, None] * (c.take(vi, axis=0) - Vd.take(vi, axis=0))
        nd, ns = len(vi), len(b.sk)
        cols = b.cols
        np.multiply(q[:, :, None], b.yd1[:, None, :], out=cols[:nd])
        Tk = G[:, :, 3].take(b.sk, axis=0)
        np.multiply(Tk[:, :, None], b.se1[:, None, :], out=cols[nd:nd + ns])
        cols[nd + ns:, :, 3] = np.einsum("pab,pb->pa", G.take(b.pk, axis=0), b.pe1)
        S = (b.agg @ cols.reshape(-1, 12)).reshape(-1, 3, 4)
        S += GJ @ mom
        S += const
        Sx = S[:, :, 3]
        A = S[:, :, :3] - Sx[:, :, None] * mu_y[:, None, :]
        Gn = np.empty_like(GJ)
        Rn = Gn[:, :, :3] = batched_rotation(A)
        Gn[:, :, 3] = Sx * inv_w - np.einsum("jab,jb->ja", Rn, mu_y)
        # v'_i moves by w_ij (dR_j v_i + dtau_j), dtau_j = dT_j - dR_j n_j
        step = Gn - GJ
        step[:, :, 3] -= np.einsum("jab,jb->ja", step[:, :, :3], b.nodes)
        dV = np.einsum("pab,pb->pa", step.take(b.dl, axis=0), b.wv1)
        Vd.reshape(-1)[b.vi3] += dV.ravel()
        G[J] = Gn

    def sweep(self, R, T, Vd, c, rho, alpha, after_batch=None):
        """One Gauss-Seidel sweep over all nodes, batch by batch. Updates R, T, Vd in place.

        after_batch: optional callable(R, T) after each batch (R, T then current; slower)."""
        if not Vd.flags.c_contiguous:
            raise ValueError("sweep updates Vd in place: it must be C-contiguous")
        table, arho = self._sweep_tables(rho, alpha)
        G = np.concatenate([R, T[:, :, None]], axis=2)
        for b in self.batches:
            self._solve_batch(b, G, Vd, c, arho, table)
            if after_batch is not None:
                R[:], T[:] = G[:, :, :3], G[:, :, 3]
                after_batch(R, T)
        R[:], T[:] = G[:, :, :3], G[:, :, 3]

    def solve_node(self, j: int, R, T, Vd, c, rho, alpha):
        """The exact update of node j alone, from its pairs' targets as the method states it
        (the paper's loop body; the reference the batched sweep is tested against)."""
        nodes = self.g.nodes
        col = self.Wt.getrow(j)
        vi, w = col.indices, col.data
        yd = self.V[vi] - nodes[j]
        xd = (c[vi] - Vd[vi]) / w[:, None] + yd @ R[j].T + T[j]
        nb, pr = self.ek[self.ej == j], self.ej[self.ek == j]
        ys = nodes[nb] - nodes[j]
        xs = ys + T[nb]
        yp = np.zeros((len(pr), 3))
        ep = nodes[j] - nodes[pr]
        xp = np.einsum("pab,pb->pa", R[pr], ep) - ep + T[pr]
        y, x = np.vstack([yd, ys, yp]), np.vstack([xd, xs, xp])
        wt = np.r_[alpha * rho[vi] * w * w, np.ones(len(nb) + len(pr))]
        mu_y, mu_x = wt @ y / wt.sum(), wt @ x / wt.sum()
        A = ((x - mu_x) * wt[:, None]).T @ (y - mu_y)
        Rn = rotation_svd(A[None])[0]          # the textbook rotation: an independent check
        Tn = mu_x - Rn @ mu_y
        Vd[vi] += w[:, None] * ((yd @ Rn.T + Tn) - (yd @ R[j].T + T[j]))
        R[j], T[j] = Rn, Tn

    def sweep_sequential(self, R, T, Vd, c, rho, alpha):
        """The same sweep one node at a time in colour order (the paper's loop; slow)."""
        for b in self.batches:
            for j in b.J:
                self.solve_node(int(j), R, T, Vd, c, rho, alpha)

    # ------------------------------------------------------------------ global translations
    def solve_translations(self, R, T, c, rho, alpha, ridge: float = 1e-10, RW=None):
        """All T at once given R: (L + alpha W^T rho W) T = D^T b + alpha W^T rho (c - base).

        Updates T in place and returns the new deformed points. The exact
        minimiser over T, so E never rises. RW: ``blended_rotations(R)`` if at hand.
        """
        K = self.g.n_nodes
        base = self.deformed(R, np.zeros_like(T), RW)                    # the points with T = 0
        b = self.e - np.einsum("eab,eb->ea", R[self.ej], self.e)
        if self._pair_index is None:
            # each point adds rho_i w_ij w_il at (j, l): fixed positions, only the values change
            idx, w = self.blend.idx, self.blend.w
            self._pair_index = (idx[:, :, None] * K + idx[:, None, :]).ravel()
            self._pair_w = (w[:, :, None] * w[:, None, :]).reshape(len(w), -1)
            self._L_dense = self.L.toarray()
        WtW = np.bincount(self._pair_index, weights=(rho[:, None] * self._pair_w).ravel(),
                          minlength=K * K).reshape(K, K)
        M = self._L_dense + alpha * WtW
        M[np.diag_indices_from(M)] += ridge * max(1.0, float(np.trace(M)) / K)
        rhs = self.D.T @ b + alpha * (self.Wt @ (rho[:, None] * (c - base)))
        T[:] = sla.cho_solve(sla.cho_factor(M, lower=False, check_finite=False), rhs,
                             check_finite=False)
        return base + self.W @ T
