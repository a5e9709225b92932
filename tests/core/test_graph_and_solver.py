"""Deformation graph weights and blending; the energy and its solvers."""
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial import cKDTree

from footlandmarks.core import nonrigid
from footlandmarks.core.geometry import rotation_about, spatial_order
from footlandmarks.core.graph import build_graph, deform
from footlandmarks.core.nonrigid import NodewiseSolver, batched_rotation, greedy_colouring, rotation_svd


@pytest.fixture(scope="module")
def setup(template_2k):
    V = template_2k[0]
    g = build_graph(V, n_nodes=120, k=10, neighbors=10, rng=np.random.default_rng(0))
    return V, g


def identity(g):
    return np.tile(np.eye(3), (g.n_nodes, 1, 1)), np.zeros((g.n_nodes, 3))


@pytest.mark.parametrize("weighting", ["inverse", "sumner"])
def test_weights_sum_to_one_and_are_positive(setup, weighting):
    V, g = setup
    g.weighting = weighting
    P = V + np.random.default_rng(1).normal(scale=0.005, size=V.shape)   # off-vertex points too
    b = g.blend(P)
    assert b.idx.shape == (len(P), 10)
    assert np.allclose(b.w.sum(axis=1), 1.0)
    assert (b.w >= 0).all()
    g.weighting = "inverse"


def test_inverse_distance_weights_match_the_formula(setup):
    V, g = setup
    p = V[7] + 0.003
    b = g.blend(p[None])
    d = np.linalg.norm(g.nodes[b.idx[0]] - p, axis=1)
    expected = (1 / d) / np.sum(1 / d)
    assert np.allclose(b.w[0], expected)


def test_point_on_a_node_takes_that_node_alone(setup):
    V, g = setup
    b = g.blend(g.nodes[:5])
    assert np.allclose(b.w[:, 0], 1.0) and np.allclose(b.w[:, 1:], 0.0)
    assert np.array_equal(b.idx[:, 0], np.arange(5))


def test_identity_graph_leaves_points_unchanged(setup):
    V, g = setup
    R, T = identity(g)
    P = V + 0.01
    assert np.allclose(deform(P, g.blend(P), g.nodes, R, T), P, atol=1e-15)


def test_common_rigid_motion_moves_points_rigidly(setup):
    V, g = setup
    Rg = rotation_about([0.2, 1.0, 0.3], 0.7)
    t = np.array([0.1, -0.2, 0.3])
    R = np.tile(Rg, (g.n_nodes, 1, 1))
    T = g.nodes @ Rg.T + t - g.nodes            # node j: R(v - n_j) + n_j + T_j = R v + t
    assert np.allclose(deform(V, g.blend(V), g.nodes, R, T), V @ Rg.T + t, atol=1e-12)


def _problem(setup, seed=2):
    V, g = setup
    rng = np.random.default_rng(seed)
    X = V * [1.05, 0.97, 1.02] + rng.normal(scale=0.001, size=V.shape)
    sol = NodewiseSolver(g, V, g.blend(V))
    R, T = identity(g)
    Vd = sol.deformed(R, T)
    _, j = cKDTree(X).query(Vd)
    return sol, R, T, Vd, X[j], np.ones(len(V))


def test_each_batch_update_never_raises_the_energy(setup):
    sol, R, T, Vd, c, rho = _problem(setup)
    alpha = 2000.0
    energies = [sol.energy(R, T, c, rho, alpha, Vd)[0]]
    for _ in range(2):
        sol.sweep(R, T, Vd, c, rho, alpha,
                  after_batch=lambda R, T: energies.append(sol.energy(R, T, c, rho, alpha)[0]))
    assert len(energies) == 2 * len(sol.batches) + 1
    assert all(b <= a * (1 + 1e-10) for a, b in zip(energies, energies[1:]))
    assert energies[-1] < 0.9 * energies[0]                  # and they do lower it
    assert np.allclose(Vd, sol.deformed(R, T), atol=1e-12)   # incremental update is exact


def test_quaternion_rotation_equals_the_svd_one():
    """Horn's eigenvector form gives the same maximiser of tr(R^T A) as the SVD, reflections
    included (det A < 0), and always a proper rotation."""
    rng = np.random.default_rng(5)
    A = rng.normal(size=(500, 3, 3))
    A[:50] = np.array([rotation_about(rng.normal(size=3), 2.0) for _ in range(50)]) * 3.0 \
        + rng.normal(scale=1e-3, size=(50, 3, 3))             # near rotations, the usual case
    R = batched_rotation(A)
    assert np.abs(R - rotation_svd(A)).max() < 1e-9
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert (np.linalg.det(A) < 0).sum() > 100                  # the det-corrected case is covered


def test_single_node_update_is_the_exact_minimiser(setup):
    """Perturbing the updated node's (R_j, T_j) can only raise E."""
    sol, R, T, Vd, c, rho = _problem(setup)
    alpha = 2000.0
    j = int(sol.batches[0].J[0])
    sol.solve_node(j, R, T, Vd, c, rho, alpha)
    e0 = sol.energy(R, T, c, rho, alpha)[0]
    rng = np.random.default_rng(3)
    for _ in range(10):
        R2, T2 = R.copy(), T.copy()
        R2[j] = rotation_about(rng.normal(size=3), 1e-3) @ R[j]
        T2[j] = T[j] + rng.normal(scale=1e-4, size=3)
        assert sol.energy(R2, T2, c, rho, alpha)[0] >= e0 - 1e-12


@pytest.mark.parametrize("dense_limit", [nonrigid.DENSE_SUM_LIMIT, 0])
def test_coloured_sweep_equals_sequential_node_by_node(setup, monkeypatch, dense_limit):
    """The batched moment-form sweep equals the paper's node loop, from any state, with the
    per-batch sums dense (small batches) or sparse (large ones)."""
    monkeypatch.setattr(nonrigid, "DENSE_SUM_LIMIT", dense_limit)
    sol, R, T, Vd, c, rho = _problem(setup)
    assert isinstance(sol.batches[0].agg, np.ndarray) == (dense_limit > 0)
    rng = np.random.default_rng(7)
    R = np.array([rotation_about(rng.normal(size=3), 0.2) for _ in range(len(R))])
    T = rng.normal(scale=0.01, size=T.shape)
    rho = rng.random(len(rho))
    Vd = sol.deformed(R, T)
    R1, T1, V1 = R.copy(), T.copy(), Vd.copy()
    sol.sweep(R1, T1, V1, c, rho, 2000.0)
    sol.sweep_sequential(R, T, Vd, c, rho, 2000.0)
    assert np.allclose(R1, R, atol=1e-10) and np.allclose(T1, T, atol=1e-12)
    assert np.allclose(V1, Vd, atol=1e-12) and np.allclose(V1, sol.deformed(R1, T1), atol=1e-12)


def test_no_two_nodes_in_a_batch_interact(setup):
    sol = _problem(setup)[0]
    n, k = sol.blend.idx.shape
    for b in sol.batches:
        inb = np.zeros(sol.g.n_nodes, bool)
        inb[b.J] = True
        live = sol.blend.w > 0                          # a point on a node has weight 0 elsewhere
        assert ((inb[sol.blend.idx] & live).sum(axis=1) <= 1).all()  # no shared vertex
        assert not (inb[sol.ej] & inb[sol.ek]).any()                # no smoothness edge


def _graph(n, edges):
    i, j = np.array(edges).T
    A = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    return (A + A.T).tocsr()


@pytest.mark.parametrize("n, edges, colours", [
    (6, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0)], 2),        # even cycle: bipartite
    (5, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 0)], 3),                # odd cycle
    (8, [(a, b) for a in range(4) for b in range(4, 8)], 2),         # complete bipartite K4,4
    (4, [(a, b) for a in range(4) for b in range(a + 1, 4)], 4),     # clique
    (3, [(0, 1)], 2),                                                # an isolated node
])
def test_colouring_is_proper_and_optimal_on_small_graphs(n, edges, colours):
    # DSatur is exact on bipartite graphs and cycles; fewer colours = fewer batches per sweep
    A = _graph(n, edges)
    c = greedy_colouring(A)
    r, k = A.nonzero()
    assert (c >= 0).all() and not (c[r] == c[k]).any()
    assert c.max() + 1 == colours


def test_translation_solve_is_exact_and_monotone(setup):
    sol, R, T, Vd, c, rho = _problem(setup)
    sol.sweep(R, T, Vd, c, rho, 2000.0)
    e0 = sol.energy(R, T, c, rho, 2000.0)[0]
    Vd = sol.solve_translations(R, T, c, rho, 2000.0)
    e1 = sol.energy(R, T, c, rho, 2000.0)[0]
    assert e1 <= e0 * (1 + 1e-10)
    assert np.allclose(Vd, sol.deformed(R, T), atol=1e-12)
    # gradient in T is zero at the solution: perturbing any T raises E
    rng = np.random.default_rng(4)
    for _ in range(5):
        T2 = T + rng.normal(scale=1e-5, size=T.shape)
        assert sol.energy(R, T2, c, rho, 2000.0)[0] >= e1 - 1e-12


def test_hybrid_reaches_lower_energy_than_nodewise_in_same_iterations(setup):
    sol, R, T, Vd, c, rho = _problem(setup)
    Ra, Ta, Va = R.copy(), T.copy(), Vd.copy()
    for _ in range(5):
        sol.sweep(Ra, Ta, Va, c, rho, 20.0)
        Vd = sol.solve_translations(R, T, c, rho, 20.0)
        sol.sweep(R, T, Vd, c, rho, 20.0)
    assert sol.energy(R, T, c, rho, 20.0)[0] <= sol.energy(Ra, Ta, c, rho, 20.0)[0]


def test_spatial_order_is_a_permutation_that_keeps_neighbours_together():
    rng = np.random.default_rng(4)
    X = rng.random((4000, 3))
    order = spatial_order(X)
    assert np.array_equal(np.sort(order), np.arange(len(X)))
    step = np.linalg.norm(np.diff(X[order], axis=0), axis=1)
    assert np.median(step) < 0.25 * np.median(np.linalg.norm(np.diff(X, axis=0), axis=1))
    assert np.array_equal(spatial_order(np.ones((5, 3))), np.arange(5))     # all equal: no 0 / 0
    assert len(spatial_order(np.zeros((0, 3)))) == 0


def test_mesh_surface_samples_lie_on_the_mesh_evenly_by_area():
    """sample_mesh_surface: points on the triangles, spread by area (a unit cube's six faces
    get a sixth each), with unit outward normals blended from the vertices."""
    from footlandmarks.core.geometry import sample_mesh_surface
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    P, N = sample_mesh_surface(V, F, 6000, np.random.default_rng(0))
    on_face = np.isclose(P, 0.0) | np.isclose(P, 1.0)
    assert on_face.any(axis=1).all() and (P >= -1e-12).all() and (P <= 1 + 1e-12).all()
    counts = [(np.isclose(P[:, a], side)).sum() for a in range(3) for side in (0.0, 1.0)]
    assert all(abs(c - 1000) < 120 for c in counts)
    assert np.allclose(np.linalg.norm(N, axis=1), 1.0)
    assert (np.einsum("ij,ij->i", N, P - 0.5) > 0).all()          # outward


def test_a_fit_resumed_between_stages_equals_one_fit_of_all_stages(template_2k):
    # the sole's pose ranking fits the stiff stages of each pose and resumes only the best
    # one: resuming must give exactly the fit in one go, and leave the first call's state alone
    from footlandmarks.core.correspondences import Matching, TargetSurface
    from footlandmarks.core.registration import Stage, fit_graph
    V, F = template_2k[0], template_2k[1]
    V = (V - V.mean(0)) / np.linalg.norm(np.ptp(V, axis=0))
    X = V @ rotation_about([0, 0, 1], 0.05).T * [1.05, 0.97, 1.0] + 0.01
    target = TargetSurface.build(X, F)
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    g = build_graph(V, n_nodes=60, k=6, neighbors=12, rng=np.random.default_rng(1), weighting="sumner")
    m = Matching(tangential=0.1, reverse=1.0)
    coarse = np.arange(0, len(V), 3)
    stages = [Stage(2.0, 6, m, True, points=coarse), Stage(50.0, 3, m, True), Stage(500.0, 3, m, True)]
    R1, T1, tr1, _ = fit_graph(g, V, N, target, stages, tol=1e-9)
    Ra, Ta, tra, _ = fit_graph(g, V, N, target, stages[:1], tol=1e-9)
    kept = (Ra.copy(), Ta.copy(), list(tra.energy), tra.bending)
    R2, T2, tr2, _ = fit_graph(g, V, N, target, stages[1:], tol=1e-9, start=(Ra, Ta, tra))
    np.testing.assert_array_equal(R2, R1)
    np.testing.assert_array_equal(T2, T1)
    assert tr2.energy == tr1.energy and tr2.stage_iterations == tr1.stage_iterations
    assert tr2.iterations == tr1.iterations and tr2.bending == tr1.bending
    assert np.abs(T1).max() > 1e-3                  # it did move
    np.testing.assert_array_equal(Ra, kept[0])
    np.testing.assert_array_equal(Ta, kept[1])
    assert tra.energy == kept[2] and tra.bending == kept[3] and len(tra.energy) == 1


@pytest.mark.parametrize("k", [150, 600, 1500])
def test_even_subsample_counts_cells_the_same_with_a_bitmap_or_a_sort(template_2k, monkeypatch, k):
    """The bisection counts occupied cells with a bitmap on small grids and a sort on fine
    ones; both must give the same subset (the subset decides every later random draw), and
    the subset must be spread: about k points, at most one per cell."""
    from footlandmarks.core import geometry
    V, _, _ = template_2k
    rng = np.random.default_rng(3)
    X = np.vstack([V, V[:500] + rng.normal(scale=1e-3, size=(500, 3))])   # duplicates in cells
    fast = geometry.even_subsample(X, k, np.random.default_rng(k))
    monkeypatch.setattr(geometry, "BITMAP_CELLS", 0)
    slow = geometry.even_subsample(X, k, np.random.default_rng(k))
    assert np.array_equal(fast, slow)
    assert abs(len(fast) - k) <= 0.05 * k + 1 and len(np.unique(fast)) == len(fast)


def test_occupied_cells_are_the_distinct_cells_either_way(monkeypatch):
    from footlandmarks.core import geometry
    rng = np.random.default_rng(8)
    offsets = np.abs(rng.normal(size=(3000, 3))) * [3.0, 1.0, 0.2]
    offsets[:40] = offsets[40:80]                              # shared cells
    for h in (0.003, 0.05, 0.4, 5.0):
        keys = np.floor(offsets / h).astype(np.int64)
        truth = len(np.unique(keys, axis=0))
        monkeypatch.setattr(geometry, "BITMAP_CELLS", 1 << 22)
        assert geometry.occupied_cells(offsets, h) == truth
        monkeypatch.setattr(geometry, "BITMAP_CELLS", 0)
        assert geometry.occupied_cells(offsets, h) == truth
