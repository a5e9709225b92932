"""Embedded deformation graph (Sumner, Schmid and Pauly 2007), as the method states it.

Nodes n_j carry a rotation R_j and a translation T_j. A point v is moved by its
k nearest nodes:

    v' = sum_j w_j(v) [R_j (v - n_j) + n_j + T_j],
    w_j(v) = (1/|v - n_j|) / sum_i (1/|v - n_i|),

and a point that coincides with a node takes that node alone. Node j's
smoothness neighbours are its nearest nodes (the paper's k nearest; ours can
drop neighbours that are far apart along the surface, see ``geodesic_prune``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .geometry import farthest_point_sampling


@dataclass
class Blend:
    """Which nodes move each point, and how much: idx (n, k) node ids, w (n, k) weights summing to 1."""

    idx: np.ndarray
    w: np.ndarray

    def matrix(self, n_nodes: int) -> sp.csr_matrix:
        n, k = self.idx.shape
        rows = np.repeat(np.arange(n), k)
        return sp.csr_matrix((self.w.ravel(), (rows, self.idx.ravel())), shape=(n, n_nodes))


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
                faces: np.ndarray | None = None, geodesic_prune: float = 0.0,
                weighting: str = "inverse") -> DeformationGraph:
    """Sample nodes on the template vertices and connect each to its nearest nodes.

    sampling: "random" (the paper) or "fps" (farthest-point: an even cover at the same count).
    geodesic_prune > 0 (ours): drop a neighbour whose distance along the template
    surface exceeds geodesic_prune times its straight-line distance, so that
    adjacent toes, touching in space but far apart on the skin, are not tied together.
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
    if geodesic_prune > 0 and faces is not None and len(faces):
        nb = _prune_by_surface_distance(V, faces, node_vertex, nodes, nb, geodesic_prune)
    return DeformationGraph(nodes, node_vertex, nb, k, weighting)


def _prune_by_surface_distance(V, F, node_vertex, nodes, nb, ratio):
    """Replace neighbours that are far along the mesh with -1 (keeps at least 3 per node)."""
    from scipy.sparse.csgraph import dijkstra
    e = np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    length = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    G = sp.csr_matrix((np.r_[length, length], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                      shape=(len(V), len(V)))
    eu = np.linalg.norm(nodes[nb] - nodes[:, None], axis=2)
    limit = float(eu.max()) * ratio * 1.5
    D = dijkstra(G, directed=False, indices=node_vertex, limit=limit)   # (K, n_vertices)
    geo = D[np.arange(len(nodes))[:, None], node_vertex[nb]]
    bad = geo > ratio * eu
    order = np.argsort(np.where(bad, 1, 0), axis=1, kind="stable")
    bad_sorted = np.take_along_axis(bad, order, axis=1)
    out = np.take_along_axis(nb, order, axis=1)
    bad_sorted[:, :3] = False      # never leave a node with fewer than three neighbours
    out[bad_sorted] = -1
    return out


def deform(P: np.ndarray, blend: Blend, nodes: np.ndarray, R: np.ndarray, T: np.ndarray) -> np.ndarray:
    """v' = sum_j w_j [R_j (v - n_j) + n_j + T_j] for every point."""
    nj = nodes[blend.idx]                               # (n, k, 3)
    local = P[:, None, :] - nj
    moved = np.einsum("nkab,nkb->nka", R[blend.idx], local) + nj + T[blend.idx]
    return np.einsum("nk,nka->na", blend.w, moved)
