"""Exact nearest neighbours between two point sets of which one moves a little per call.

Every ICP iteration pairs the deformed template with the scan both ways: each template point
with its closest scan point (the template points move), and each pulling scan point with its
closest template point (the set searched moves). Between iterations most points keep their
partner, and a bound proves it without a search: if a point's partner was at distance d1 and
every other candidate at least d2 (the second-nearest distance), and nothing moved by more
than delta since, then the partner's new distance d1' < d2 - delta means it is still the
nearest. Only the points that fail the test are searched again (k = 2, to renew the bound).
The answers are the k-d tree's own (the bound is strict, so a tie is always searched again,
and then may be broken the other way: both are nearest; a kept partner's distance is
recomputed, equal to the tree's to rounding). The bound holds whatever the rows are, so any
sets of the same sizes may follow each other (a new set is searched afresh where its length
differs); it only prunes less where the points jump.

Where the searched set moves, one delta (its largest move) bounds every point's other
candidates; where the queries move, each has its own.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

SLACK = 1e-9         # safety margin on the bound (the working frame's lengths are ~1)


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def _two_nearest(tree: cKDTree, Q: np.ndarray):
    """(nearest distance, its index, second-nearest distance) of each row of Q; with one
    point in the tree the second is at infinity (nothing else can take its place)."""
    if tree.n < 2:
        d, j = tree.query(Q)
        return d, j, np.full(len(Q), np.inf)
    d, j = tree.query(Q, k=2)
    return d[:, 0], j[:, 0], d[:, 1]


def _keep_or_search(d, partner, bound, search):
    """In place: the partners whose new distance d beats the bound on every other candidate
    stay; the rest come from search(rows) -> (d, partner, second-nearest distance)."""
    redo = np.flatnonzero(~(d < bound - SLACK))
    if len(redo):
        d[redo], partner[redo], bound[redo] = search(redo)


class MovingQueries:
    """Nearest points of a fixed set (its k-d tree) for query points that move between calls."""

    def __init__(self, tree: cKDTree, points: np.ndarray):
        self.tree, self.points = tree, points
        self._last = None               # (queries, partner, lower bound on the other distances)

    def query(self, Q: np.ndarray):
        """(d, j) as tree.query(Q) gives them."""
        last = self._last
        if last is None or len(last[0]) != len(Q):
            d, j, d2 = _two_nearest(self.tree, Q)
            self._last = (Q.copy(), j.copy(), d2)
            return d, j
        Q0, j, d2 = last
        d, d2 = _norm(Q - self.points[j]), d2 - _norm(Q - Q0)
        _keep_or_search(d, j, d2, lambda rows: _two_nearest(self.tree, Q[rows]))
        self._last = (Q.copy(), j, d2)
        return d, j.copy()


class MovingData:
    """Nearest points of a set that moves between calls, for fixed query points."""

    def __init__(self, queries: np.ndarray):
        self.queries = queries
        self._last = None               # (points, partner, lower bound on the other distances)

    def query(self, V: np.ndarray, tree: cKDTree | None = None):
        """(d, i): each query's nearest point of V and its distance, as cKDTree(V).query(queries)
        gives them. tree: cKDTree(V) if at hand (else built only when a search is needed)."""
        last = self._last
        if last is None or len(last[0]) != len(V):
            d, i, d2 = _two_nearest(tree or cKDTree(V, balanced_tree=False), self.queries)
            self._last = (V.copy(), i.copy(), d2)
            return d, i
        V0, i, d2 = last
        d, d2 = _norm(self.queries - V[i]), d2 - float(_norm(V - V0).max())
        _keep_or_search(d, i, d2, lambda rows: _two_nearest(tree or cKDTree(V, balanced_tree=False),
                                                            self.queries[rows]))
        self._last = (V.copy(), i, d2)
        return d, i.copy()
