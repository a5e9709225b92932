"""Scans holding the same point twice: split mesh vertices, triangle soups, points written twice.

Before they were merged, such a scan's point spacing came out 0 (the nearest other point of
a duplicate is its twin), so every test scaled by it misfired: a point cloud written twice
"covered 0 % of the template", "fitted poorly" and had every landmark "outside the scanned
region"; a mesh split along a seam had an open edge there (its landmarks near it unseen); a
triangle soup had 12 % of its faces "wound inside out".
"""
import numpy as np
import pytest

from footlandmarks.core import predict_landmarks
from footlandmarks.core.api import working_scan
from footlandmarks.core.geometry import median_spacing, separate_parts
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.core.scan_cleanup import welded
from footlandmarks.scan_defects import add_floor
from scipy.spatial import cKDTree
from tests.conftest import load_case

FAST = dict(stiffness_schedule=(0.01, 0.1, 1.0), iterations=5)


def split_along_half(X, F):
    """The mesh with the vertices of its first half of faces written again for those faces:
    a seam through the middle of the surface, as an OBJ with per-part vertices has."""
    h = len(F) // 2
    used = np.unique(F[:h])
    twin = np.full(len(X), -1)
    twin[used] = len(X) + np.arange(len(used))
    return np.r_[X, X[used]], np.r_[twin[F[:h]], F[h:]]


def test_welded_merges_exact_twins_into_their_first_occurrence():
    rng = np.random.default_rng(3)
    X = rng.random((500, 3))
    assert welded(X, None) is None                      # nothing to merge: the scan as given
    Y = np.r_[X, X[[7, 2, 7]], [[0.0, -0.0, 0.0], [0.0, 0.0, 0.0]]]
    F = np.array([[500, 501, 1], [502, 503, 504]])
    W, FW, rep = welded(Y, F)
    assert len(W) == 501 and np.array_equal(W[:500], X)   # first occurrences, caller's order
    assert np.array_equal(W[rep], Y)                      # every caller point maps to its twin
    assert list(rep[500:]) == [7, 2, 7, 500, 500]         # -0.0 is 0.0
    assert np.array_equal(FW, [[7, 2, 1], [7, 500, 500]])
    assert not np.shares_memory(W, Y)


def test_spacing_and_parts_do_not_count_a_points_own_twin():
    rng = np.random.default_rng(0)
    X = rng.random((2000, 3))
    one = median_spacing(cKDTree(X), X)
    D = np.r_[X, X, X]
    assert median_spacing(cKDTree(D), D) == pytest.approx(one)
    assert median_spacing(cKDTree(np.zeros((30, 3))), np.zeros((30, 3))) == 0.0
    # two clusters far apart stay two big parts, written twice as well (as scan_cleanup counts
    # feet: parts of a quarter of the points; with a spacing of 0 every point was its own part)
    A = np.r_[X * 0.1, X * 0.1 + [1.0, 0.0, 0.0]]
    for P in (A, np.r_[A, A]):
        sizes = np.bincount(separate_parts(P, 8.0))
        assert np.sum(sizes >= 0.25 * len(P)) == 2 and sizes[:2].sum() > 0.99 * len(P)


def test_a_mesh_with_split_vertices_gives_the_meshs_answer(template_5k, standard_dir):
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_010")
    whole = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces)
    Xs, Fs = split_along_half(m.vertices, m.faces)
    split = predict_landmarks(V, lm, Xs, template_faces=F, target_faces=Fs)
    assert not split.warnings and all(split.landmark_in_scan.values())
    assert np.allclose(split.landmark_array, whole.landmark_array, atol=1e-12)
    assert split.scan_kept is None
    soup = m.vertices[m.faces].reshape(-1, 3)            # every triangle with its own corners
    r = predict_landmarks(V, lm, soup, template_faces=F, target_faces=np.arange(len(soup)).reshape(-1, 3))
    assert not r.warnings
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 4.0
    W, FW, _ = working_scan(soup, np.arange(len(soup)).reshape(-1, 3))
    assert len(W) == len(m.vertices) and len(FW) == len(m.faces)


def test_a_point_cloud_written_twice_is_the_point_cloud(template_2k, standard_dir):
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_004")
    once = predict_landmarks(V, lm, m.vertices, template_faces=F, **FAST)
    twice = predict_landmarks(V, lm, np.repeat(m.vertices, 2, axis=0), template_faces=F, **FAST)
    assert not twice.warnings and twice.coverage == once.coverage
    assert np.allclose(twice.landmark_array, once.landmark_array, atol=1e-12)


def test_scan_kept_covers_every_point_the_caller_gave(template_2k, standard_dir):
    """A floor left out of a scan whose points are all written twice: scan_kept still has one
    entry per caller point, and a twin is kept exactly when its first occurrence is."""
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_004")
    X = add_floor(m.vertices, truth["landmarks"], lm, n=5000)
    order = np.random.default_rng(1).permutation(2 * len(X))
    X2 = np.r_[X, X][order]
    r = predict_landmarks(V, lm, X2, template_faces=F, **FAST)
    assert any("floor" in w for w in r.warnings)
    assert r.scan_kept.shape == (len(X2),)
    src = order % len(X)                                # which point of X each one is
    every, some = np.ones(len(X), bool), np.zeros(len(X), bool)
    np.logical_and.at(every, src, r.scan_kept)
    np.logical_or.at(some, src, r.scan_kept)
    assert np.array_equal(every, some)                  # both copies kept, or neither
    n = len(m.vertices)                                 # the floor's points come after the foot's
    assert some[:n].mean() > 0.99 and some[n:].mean() < 0.05
