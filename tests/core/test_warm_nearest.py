"""The nearest-neighbour searches kept over an ICP's iterations answer as a fresh k-d tree does."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from footlandmarks.core.warm_nearest import MovingData, MovingQueries


def _steps(rng, n, count):
    """Point sets moving by small, large and no steps, and once reordered at random."""
    X = rng.normal(size=(n, 3))
    out = [X]
    for step in range(count):
        size = [1e-4, 1e-3, 0.0, 0.3, 1e-2][step % 5]
        X = X + rng.normal(scale=size, size=X.shape)
        if step == count // 2:
            X = X[rng.permutation(n)]            # the same length, other points per row
        out.append(X)
    return out


@pytest.mark.parametrize("seed", range(4))
def test_moving_queries_find_what_a_fresh_search_finds(seed):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(400, 3))
    tree = cKDTree(P)
    near = MovingQueries(tree, P)
    for Q in _steps(rng, 250, 12):
        d, j = near.query(Q)
        d0, j0 = tree.query(Q)
        assert np.array_equal(j, j0) and np.allclose(d, d0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_moving_data_finds_what_a_fresh_tree_finds(seed):
    rng = np.random.default_rng(seed)
    Q = rng.normal(size=(300, 3))
    near = MovingData(Q)
    for V in _steps(rng, 200, 12):
        d, i = near.query(V)
        d0, i0 = cKDTree(V).query(Q)
        assert np.array_equal(i, i0) and np.allclose(d, d0, rtol=0, atol=1e-12)


def test_most_partners_are_kept_when_little_moves_and_ties_are_searched_again():
    rng = np.random.default_rng(7)
    P = rng.normal(size=(500, 3))
    tree = cKDTree(P)
    near = MovingQueries(tree, P)
    Q = P[:100] + 0.01
    near.query(Q)
    calls = []
    real = tree.query

    class Counting:
        n = tree.n

        def query(self, X, k=1):
            calls.append(len(X))
            return real(X, k=k)
    near.tree = Counting()
    near.query(Q + 1e-5)
    assert sum(calls) < 10                       # a 1e-5 step: (almost) nothing searched again
    # a query moved to halfway between two points: a tie, so not kept from the bound (the
    # search again may pick either: both are nearest)
    A = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    near = MovingQueries(cKDTree(A), A)
    near.query(np.array([[0.4, 0.0, 0.0]]))
    calls.clear()
    near.tree = Counting()
    real = cKDTree(A).query
    d, j = near.query(np.array([[0.5, 0.0, 0.0]]))
    assert calls == [1] and d[0] == 0.5 and j[0] in (0, 1)


def test_a_single_point_to_search_is_its_own_nearest():
    near = MovingQueries(cKDTree(np.zeros((1, 3))), np.zeros((1, 3)))
    for Q in (np.ones((4, 3)), 2 * np.ones((4, 3))):
        d, j = near.query(Q)
        assert (j == 0).all() and np.allclose(d, np.linalg.norm(Q, axis=1))
    near = MovingData(np.ones((4, 3)))
    for V in (np.zeros((1, 3)), np.full((1, 3), 0.5)):
        d, i = near.query(V)
        assert (i == 0).all() and np.allclose(d, np.linalg.norm(1 - V[0]))
