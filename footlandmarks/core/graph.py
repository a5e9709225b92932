"""Embedded deformation graph (Sumner, Schmid and Pauly 2007), as the method states it.

Nodes n_j carry a rotation R_j and a translation T_j. A point v is moved by its
k nearest nodes:

    v' = sum_j w_j(v) [R_j (v - n_j) + n_j + T_j],
    w_j(v) = (1/|v - n_j|) / sum_i (1/|v - n_i|),

and a point that coincides with a node takes that node alone. Node j's
smoothness neighbours are its nearest nodes (the paper: its 10 nearest; ours
takes more, see Options.graph_neighbors).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .geometry import farthest_point_sampling


@dataclass
class Blend:
    """Which nodes move each point, and how much: idx (n, k) node ids, w (n, k) weights summing to 1."""

    idx: np.ndarray
    w: np.ndarray


@dataclass
class DeformationGraph:
    nodes: np.ndarray          # (K, 3)
    node_vertex: np.ndarray    # (K,) template vertex each node was sampled at
    neighbors: np.ndarray      # (K, kn) smoothness neighbours of each node; -1 = none
    k: int                     # nodes per blended point
    weighting: str = "inverse"  # "inverse" (the paper's 1/d) or "sumner" ((1 - d/d_max)^2)

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    def blend(self, P: np.ndarray) -> Blend:
        """Weights of the k nearest nodes for each point in P (inverse distance, or Sumner's)."""
        k = min(self.k, self.n_nodes)
        if self.weighting == "sumner" and k < self.n_nodes:
            # Sumner et al.: w_j = (1 - d_j / d_{k+1})^2, smooth where the 1/d weights have cusps
            d, idx = cKDTree(self.nodes).query(P, k=k + 1)
            d = d.reshape(len(P), k + 1)
            w = (1.0 - d[:, :k] / np.maximum(d[:, k:], 1e-300)) ** 2
            w = np.maximum(w, 1e-12)
            w /= w.sum(axis=1, keepdims=True)
            return Blend(idx.reshape(len(P), k + 1)[:, :k].astype(np.int64), w)
        d, idx = cKDTree(self.nodes).query(P, k=k)
        d = d.reshape(len(P), k)
        idx = idx.reshape(len(P), k)
        exact = d[:, 0] <= 1e-12 * max(1.0, float(np.abs(self.nodes).max()))
        w = 1.0 / np.where(exact[:, None], 1.0, d)
        w[exact] = 0.0
        w[exact, 0] = 1.0          # the paper's special case: a point on a node takes that node alone
        w /= w.sum(axis=1, keepdims=True)
        return Blend(idx.astype(np.int64), w)

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Directed smoothness edges (j, k): node j predicts neighbour k."""
        j = np.repeat(np.arange(self.n_nodes), self.neighbors.shape[1])
        k = self.neighbors.ravel()
        keep = k >= 0
        return j[keep], k[keep]


def build_graph(V: np.ndarray, n_nodes: int = 500, k: int = 10, neighbors: int = 10,
                sampling: str = "fps", rng: np.random.Generator | None = None,
                weighting: str = "inverse") -> DeformationGraph:
    """Sample nodes on the template vertices and connect each to its nearest nodes.

    sampling: "random" (the paper) or "fps" (farthest-point: an even cover at the same count).
    """
    rng = rng or np.random.default_rng(0)
    n_nodes = int(min(n_nodes, len(V)))
    if sampling == "fps":
        node_vertex = farthest_point_sampling(V, n_nodes, rng)
    elif sampling == "random":
        node_vertex = np.sort(rng.choice(len(V), size=n_nodes, replace=False))
    else:
        raise ValueError(f"unknown node sampling {sampling!r}; use 'fps' or 'random'")
    nodes = V[node_vertex].copy()
    kn = min(neighbors, n_nodes - 1)
    _, nb = cKDTree(nodes).query(nodes, k=kn + 1)
    nb = nb.reshape(n_nodes, kn + 1)[:, 1:].astype(np.int64)
    return DeformationGraph(nodes, node_vertex, nb, k, weighting)


def deform(P: np.ndarray, blend: Blend, nodes: np.ndarray, R: np.ndarray, T: np.ndarray) -> np.ndarray:
    """v' = sum_j w_j [R_j (v - n_j) + n_j + T_j] for every point."""
    nj = nodes[blend.idx]                               # (n, k, 3)
    local = P[:, None, :] - nj
    moved = np.einsum("nkab,nkb->nka", R[blend.idx], local) + nj + T[blend.idx]
    return np.einsum("nk,nka->na", blend.w, moved)
