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
    """Colour of each node so that no two adjacent nodes share one (largest degree first)."""
    n = adjacency.shape[0]
    A = adjacency.tocsr()
    degree = np.diff(A.indptr)
    colour = np.full(n, -1, dtype=np.int64)
    for j in np.argsort(-degree, kind="stable"):
        used = set(colour[A.indices[A.indptr[j]:A.indptr[j + 1]]].tolist())
        c = 0
        while c in used:
            c += 1
        colour[j] = c
    return colour


def batched_rotation(A: np.ndarray) -> np.ndarray:
    """argmax_R tr(R^T A) over SO(3) for each 3x3 in A (SVD with the det correction)."""
    U, _, Vt = np.linalg.svd(A)
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0] = 1.0
    U[:, :, 2] *= d[:, None]
    return U @ Vt


@dataclass
class _Batch:
    """Precomputed terms of one colour, flat: data pairs, then predictor and predicted pairs."""

    J: np.ndarray        # node ids of the batch
    dl: np.ndarray       # data pairs: owner (index into J)
    vi: np.ndarray       #   vertex index
    wv: np.ndarray       #   blend weight w_ij
    yd: np.ndarray       #   v_i - n_j
    sk: np.ndarray       # j predicts k: neighbour id (owner order follows sl)
    sl: np.ndarray       #   owner
    se: np.ndarray       #   n_k - n_j
    pk: np.ndarray       # j predicted by k: predictor id
    pl: np.ndarray       #   owner
    pe: np.ndarray       #   n_j - n_k
    agg: sp.csr_matrix   # (len(J), pairs) sums every pair into its owner

    def __post_init__(self):
        # the parts that never change, gathered once
        self.jd = self.J[self.dl]                                  # node of each data pair
        self.y = np.vstack([self.yd, self.se, np.zeros_like(self.pe)])
        self.wt = np.ones(len(self.y))
        self.nd = len(self.yd)

    def select(self, l: int) -> "_Batch":
        """The sub-batch of the batch's l-th node alone."""
        md, ms, mp = self.dl == l, self.sl == l, self.pl == l
        n = int(md.sum() + ms.sum() + mp.sum())
        z = np.zeros
        return _Batch(self.J[l:l + 1], z(int(md.sum()), np.int64), self.vi[md], self.wv[md],
                      self.yd[md], self.sk[ms], z(int(ms.sum()), np.int64), self.se[ms],
                      self.pk[mp], z(int(mp.sum()), np.int64), self.pe[mp],
                      sp.csr_matrix(np.ones((1, n))))


class NodewiseSolver:
    """Energy and solvers for one graph and one set of fitted template points."""

    def __init__(self, graph: DeformationGraph, V: np.ndarray, blend: Blend):
        self.g = graph
        self.V = np.asarray(V, float)
        self.blend = blend
        K = graph.n_nodes
        self.ej, self.ek = graph.edges()
        self.e = graph.nodes[self.ek] - graph.nodes[self.ej]              # n_k - n_j per edge
        E = len(self.ej)
        self.D = sp.csr_matrix((np.r_[np.ones(E), -np.ones(E)],
                                (np.r_[np.arange(E), np.arange(E)], np.r_[self.ej, self.ek])),
                               shape=(E, K))                               # (T_j - T_k) per edge
        self.L = (self.D.T @ self.D).tocsr()
        self._pair_index = None
        self._build_batches()

    # ------------------------------------------------------------------ structure
    def _build_batches(self):
        K = self.g.n_nodes
        n, k = self.blend.idx.shape
        B = sp.csr_matrix((np.ones(n * k), (np.repeat(np.arange(n), k), self.blend.idx.ravel())),
                          shape=(n, K))
        S = sp.csr_matrix((np.ones(len(self.ej)), (self.ej, self.ek)), shape=(K, K))
        adj = ((B.T @ B) + S + S.T).tocsr()
        adj.setdiag(0)
        adj.eliminate_zeros()
        self.colour = greedy_colouring(adj)
        live = self.blend.w.ravel() > 0           # a point on a node has zero weight elsewhere
        f_node = self.blend.idx.ravel()[live]
        f_vert = np.repeat(np.arange(n), k)[live]
        f_w = self.blend.w.ravel()[live]
        nodes = self.g.nodes
        self.batches = []
        for c in range(int(self.colour.max()) + 1):
            J = np.flatnonzero(self.colour == c)
            local = np.full(K, -1, dtype=np.int64)
            local[J] = np.arange(len(J))
            m = local[f_node] >= 0
            dl, vi, wv = local[f_node[m]], f_vert[m], f_w[m]
            yd = self.V[vi] - nodes[J][dl]
            m = local[self.ej] >= 0                    # j predicts its neighbours
            sl, sk, se = local[self.ej[m]], self.ek[m], self.e[m]
            m = local[self.ek] >= 0                    # j is predicted by a neighbour
            pl, pk, pe = local[self.ek[m]], self.ej[m], self.e[m]
            owner = np.r_[dl, sl, pl]
            agg = sp.csr_matrix((np.ones(len(owner)), (owner, np.arange(len(owner)))),
                                shape=(len(J), len(owner)))
            self.batches.append(_Batch(J, dl, vi, wv, yd, sk, sl, se, pk, pl, pe, agg))

    # ------------------------------------------------------------------ energy
    def deformed(self, R: np.ndarray, T: np.ndarray) -> np.ndarray:
        nodes, idx = self.g.nodes, self.blend.idx
        local = self.V[:, None, :] - nodes[idx]
        moved = np.einsum("nkab,nkb->nka", R[idx], local) + nodes[idx] + T[idx]
        return np.einsum("nk,nka->na", self.blend.w, moved)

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
    def _solve_batch(self, b: _Batch, R, T, Vd, c, rho, alpha):
        """Exact minimiser of E over (R_j, T_j) for every node j of one batch.

        Node j's terms, as weighted pairs (y -> x) of min sum w |R y + T - x|^2:
          data:      alpha rho_i w_ij^2 | R_j (v_i - n_j) + T_j - x_i |^2,
                     x_i = (c_i - v'_i) / w_ij + R_j (v_i - n_j) + T_j  (v'_i with j's current part);
          predictor: | R_j (n_k - n_j) + T_j - (n_k - n_j + T_k) |^2;
          predicted: | T_j - (R_k (n_j - n_k) - (n_j - n_k) + T_k) |^2   (y = 0).
        """
        J = b.J
        cur = (R[b.jd] @ b.yd[:, :, None])[:, :, 0] + T[b.jd]
        xd = (c[b.vi] - Vd[b.vi]) / b.wv[:, None] + cur
        xs = b.se + T[b.sk]
        xp = (R[b.pk] @ b.pe[:, :, None])[:, :, 0] - b.pe + T[b.pk]
        x = np.vstack([xd, xs, xp])
        wt = b.wt
        wt[:b.nd] = alpha * rho[b.vi] * b.wv * b.wv
        y = b.y
        wx = wt[:, None] * x
        cols = np.empty((len(y), 16))
        cols[:, 0] = wt
        np.multiply(wt[:, None], y, out=cols[:, 1:4])
        cols[:, 4:7] = wx
        np.multiply(wx[:, :, None], y[:, None, :], out=cols[:, 7:16].reshape(-1, 3, 3))
        s = b.agg @ cols
        Wsum = s[:, 0:1]
        mu_y = s[:, 1:4] / Wsum
        mu_x = s[:, 4:7] / Wsum
        A = s[:, 7:16].reshape(-1, 3, 3) - Wsum[:, :, None] * mu_x[:, :, None] * mu_y[:, None, :]
        Rn = batched_rotation(A)
        Tn = mu_x - (Rn @ mu_y[:, :, None])[:, :, 0]
        new = (Rn[b.dl] @ b.yd[:, :, None])[:, :, 0] + Tn[b.dl]
        Vd[b.vi] += b.wv[:, None] * (new - cur)
        R[J] = Rn
        T[J] = Tn

    def sweep(self, R, T, Vd, c, rho, alpha):
        """One Gauss-Seidel sweep over all nodes, batch by batch. Updates R, T, Vd in place."""
        for b in self.batches:
            self._solve_batch(b, R, T, Vd, c, rho, alpha)

    def sweep_sequential(self, R, T, Vd, c, rho, alpha):
        """The same sweep one node at a time (the paper's loop; reference for tests, slow)."""
        for b in self.batches:
            for l in range(len(b.J)):
                self._solve_batch(b.select(l), R, T, Vd, c, rho, alpha)

    # ------------------------------------------------------------------ global translations
    def solve_translations(self, R, T, c, rho, alpha, ridge: float = 1e-10):
        """All T at once given R: (L + alpha W^T rho W) T = D^T b + alpha W^T rho (c - base).

        Updates T in place and returns the new deformed points. The exact
        minimiser over T, so E never rises.
        """
        nodes, idx, w = self.g.nodes, self.blend.idx, self.blend.w
        local = self.V[:, None, :] - nodes[idx]
        base = np.einsum("nk,nka->na", w, np.einsum("nkab,nkb->nka", R[idx], local) + nodes[idx])
        b = self.e - np.einsum("eab,eb->ea", R[self.ej], self.e)
        K = self.g.n_nodes
        if self._pair_index is None:
            # each point adds rho_i w_ij w_il at (j, l): fixed positions, only the values change
            self._pair_index = (idx[:, :, None] * K + idx[:, None, :]).ravel()
            self._pair_w = (w[:, :, None] * w[:, None, :]).reshape(len(w), -1)
            self._L_dense = self.L.toarray()
        WtW = np.bincount(self._pair_index, weights=(rho[:, None] * self._pair_w).ravel(),
                          minlength=K * K).reshape(K, K)
        M = self._L_dense + alpha * WtW
        M[np.diag_indices_from(M)] += ridge * max(1.0, float(np.trace(M)) / K)
        rw = rho[:, None] * w                                               # (n, k)
        rhs = self.D.T @ b
        resid = c - base
        for a in range(3):
            rhs[:, a] += alpha * np.bincount(idx.ravel(), weights=(rw * resid[:, a:a + 1]).ravel(),
                                             minlength=K)
        T[:] = sla.cho_solve(sla.cho_factor(M, lower=False, check_finite=False), rhs,
                             check_finite=False)
        return base + np.einsum("nk,nka->na", w, T[idx])
