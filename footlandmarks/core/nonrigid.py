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
  propagate slowly (ours).
"""
from __future__ import annotations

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


class NodewiseSolver:
    """Energy and solvers for one graph and one set of fitted template points."""

    def __init__(self, graph: DeformationGraph, V: np.ndarray, blend: Blend):
        self.g = graph
        self.V = np.asarray(V, float)
        self.blend = blend
        K = graph.n_nodes
        self.ej, self.ek = graph.edges()
        self.e = graph.nodes[self.ek] - graph.nodes[self.ej]              # n_k - n_j per edge
        self.W = blend.matrix(K)                                            # n x K
        E = len(self.ej)
        self.D = sp.csr_matrix((np.r_[np.ones(E), -np.ones(E)],
                                (np.r_[np.arange(E), np.arange(E)], np.r_[self.ej, self.ek])),
                               shape=(E, K))                               # (T_j - T_k) per edge
        self.L = (self.D.T @ self.D).tocsr()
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
        flat_node = self.blend.idx.ravel()[live]
        flat_vertex = np.repeat(np.arange(n), k)[live]
        flat_slot = np.tile(np.arange(k), n)[live]
        self.batches = []
        for c in range(int(self.colour.max()) + 1):
            J = np.flatnonzero(self.colour == c)
            local = np.full(K, -1, dtype=np.int64)
            local[J] = np.arange(len(J))
            m = local[flat_node] >= 0
            di, ds = flat_vertex[m], flat_slot[m]
            dl = local[flat_node[m]]
            m = local[self.ej] >= 0                    # j predicts its neighbours
            se = np.flatnonzero(m)
            sl = local[self.ej[m]]
            m = local[self.ek] >= 0                    # j is predicted by a neighbour
            pe = np.flatnonzero(m)
            pl = local[self.ek[m]]
            owner = np.r_[dl, sl, pl]
            agg = sp.csr_matrix((np.ones(len(owner)), (owner, np.arange(len(owner)))),
                                shape=(len(J), len(owner)))
            self.batches.append((J, di, ds, dl, se, sl, pe, pl, agg))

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
    def _pairs(self, b, R, T, Vd, c, rho, alpha):
        """Source points y, targets x and weights of every term touching the batch's nodes."""
        J, di, ds, dl, se, sl, pe, pl, agg = b
        nodes = self.g.nodes
        nj = nodes[J]
        # data terms: alpha rho w^2 |R_j y + T_j - x|^2 with x = (c - v')/w + R_j y + T_j
        w = self.blend.w[di, ds]
        yd = self.V[di] - nj[dl]
        cur = np.einsum("nab,nb->na", R[J][dl], yd) + T[J][dl]
        xd = (c[di] - Vd[di]) / w[:, None] + cur
        wd = alpha * rho[di] * w * w
        # j predicts neighbour k: |R_j e_jk + T_j - (e_jk + T_k)|^2
        ys = self.e[se]
        xs = ys + T[self.ek[se]]
        # j predicted by neighbour k (edge k -> j): |T_j - (R_k e_kj + n_k + T_k - n_j)|^2
        ke = self.ej[pe]
        xp = np.einsum("nab,nb->na", R[ke], self.e[pe]) - self.e[pe] + T[ke]
        yp = np.zeros_like(xp)
        y = np.vstack([yd, ys, yp])
        x = np.vstack([xd, xs, xp])
        wt = np.r_[wd, np.ones(len(ys) + len(yp))]
        return y, x, wt, cur, w, yd

    def _solve_batch(self, b, R, T, Vd, c, rho, alpha):
        J, di, ds, dl, se, sl, pe, pl, agg = b
        y, x, wt, cur, w, yd = self._pairs(b, R, T, Vd, c, rho, alpha)
        cols = np.hstack([wt[:, None], wt[:, None] * y, wt[:, None] * x,
                          (wt[:, None, None] * x[:, :, None] * y[:, None, :]).reshape(-1, 9)])
        s = agg @ cols
        Wsum = s[:, 0:1]
        mu_y = s[:, 1:4] / Wsum
        mu_x = s[:, 4:7] / Wsum
        A = s[:, 7:16].reshape(-1, 3, 3) - Wsum[:, :, None] * mu_x[:, :, None] * mu_y[:, None, :]
        Rn = batched_rotation(A)
        Tn = mu_x - np.einsum("nab,nb->na", Rn, mu_y)
        new = np.einsum("nab,nb->na", Rn[dl], yd) + Tn[dl]
        Vd[di] += w[:, None] * (new - cur)
        R[J] = Rn
        T[J] = Tn

    def sweep(self, R, T, Vd, c, rho, alpha):
        """One Gauss-Seidel sweep over all nodes, batch by batch. Updates R, T, Vd in place."""
        for b in self.batches:
            self._solve_batch(b, R, T, Vd, c, rho, alpha)

    def sweep_sequential(self, R, T, Vd, c, rho, alpha):
        """The same sweep one node at a time (reference for tests; slow)."""
        for b in self.batches:
            J, di, ds, dl, se, sl, pe, pl, _ = b
            for l in range(len(J)):
                md, ms, mp = dl == l, sl == l, pl == l
                nd, ns, npp = int(md.sum()), int(ms.sum()), int(mp.sum())
                agg = sp.csr_matrix(np.ones((1, nd + ns + npp)))
                zeros = np.zeros
                sub = (J[l:l + 1], di[md], ds[md], zeros(nd, np.int64),
                       se[ms], zeros(ns, np.int64), pe[mp], zeros(npp, np.int64), agg)
                self._solve_batch(sub, R, T, Vd, c, rho, alpha)

    # ------------------------------------------------------------------ global translations
    def solve_translations(self, R, T, c, rho, alpha, ridge: float = 1e-10):
        """All T at once given R: (L + alpha W^T rho W) T = D^T b + alpha W^T rho (c - base).

        Returns the new deformed points. Exact minimiser over T, so E never rises.
        """
        nodes, idx = self.g.nodes, self.blend.idx
        local = self.V[:, None, :] - nodes[idx]
        base = np.einsum("nk,nka->na", self.blend.w,
                         np.einsum("nkab,nkb->nka", R[idx], local) + nodes[idx])
        b = self.e - np.einsum("eab,eb->ea", R[self.ej], self.e)
        Wr = self.W.multiply(rho[:, None]).tocsr()
        M = (self.L + alpha * (self.W.T @ Wr)).toarray()
        M[np.diag_indices_from(M)] += ridge * max(1.0, float(np.trace(M)) / len(M))
        rhs = self.D.T @ b + alpha * (Wr.T @ (c - base))
        T[:] = sla.cho_solve(sla.cho_factor(M, lower=False, check_finite=False), rhs,
                             check_finite=False)
        return base + self.W @ T
