"""The template's narrow gaps (core.narrow_gaps, Options.gap_radius): toe gaps a scanner
bridges with a skin are left out of the graph's data terms, so the skin does not drag the toes."""
import numpy as np
import pytest

from footlandmarks.core import predict_landmarks
from footlandmarks.core.correspondences import Matching, TargetSurface, correspondences
from footlandmarks.core.geometry import vertex_normals
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.core.narrow_gaps import narrow_gaps, template_length
from footlandmarks.scan_defects import upright, webbed_toes
from tests.conftest import load_case


def two_planes(gap, n=40, size=1.0):
    """A grid on z = 0 facing up and one on z = gap facing down: a slot `gap` wide."""
    g = np.linspace(0.0, size, n)
    P = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    V = np.vstack([np.c_[P, np.zeros(len(P))], np.c_[P, np.full(len(P), gap)]])
    N = np.vstack([np.tile([0.0, 0.0, 1.0], (len(P), 1)), np.tile([0.0, 0.0, -1.0], (len(P), 1))])
    return V, N


@pytest.mark.parametrize("gap", [0.004, 0.02, 0.1, 0.18])
def test_both_walls_of_a_slot_narrower_than_the_ball_are_in_a_gap(gap):
    V, N = two_planes(gap)
    inner = np.all((V[:, :2] > 0.2) & (V[:, :2] < 0.8), axis=1)   # away from the slot's ends
    assert narrow_gaps(V, N, 0.1)[inner].all()


def test_a_slot_wider_than_the_ball_an_open_plane_and_a_sphere_are_not():
    V, N = two_planes(0.25)
    assert not narrow_gaps(V, N, 0.1).any()
    assert not narrow_gaps(V[:1600], N[:1600], 0.1).any()
    rng = np.random.default_rng(0)
    S = rng.normal(size=(4000, 3))
    S /= np.linalg.norm(S, axis=1, keepdims=True)
    assert not narrow_gaps(S, S, 0.3).any()       # convex: every ball touches from outside
    # normals tilted by some degrees (a mesh's vertex normals are not exact; a ball tangent to a
    # flat surface takes in its points deeper than PENETRATION only past 32 degrees)
    tilt = N[:1600] + rng.normal(0.0, 0.08, (1600, 3))
    assert not narrow_gaps(V[:1600], tilt / np.linalg.norm(tilt, axis=1, keepdims=True), 0.1).any()


def test_the_foot_templates_gaps_are_between_and_under_its_toes(template_5k):
    V, F, lm = template_5k
    gaps = narrow_gaps(V, vertex_normals(V, F), 0.023 * template_length(V))
    toes = np.array([lm[k] for k in lm if k.endswith("_tip")])
    near_toes = np.linalg.norm(V[:, None] - toes[None], axis=2).min(axis=1) < 0.06
    assert 0.02 < gaps.mean() < 0.1
    assert (gaps & near_toes).sum() > 0.85 * gaps.sum()


def test_a_gap_point_pairs_with_nothing_either_way():
    # template points on the scan itself: each pairs with its own scan point both ways, so
    # a passive point's weight drops to zero and no other point's weight changes
    rng = np.random.default_rng(4)
    X = rng.normal(size=(800, 3))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    target = TargetSurface.build(X)
    m = Matching(tangential=0.1, reverse=1.0, robust=True)
    passive = rng.random(len(X)) < 0.1
    c0, rho0, _, _ = correspondences(X, X, target, m)
    c1, rho1, _, _ = correspondences(X, X, target, m, passive=passive)
    assert (rho1[passive] == 0).all() and rho0[passive].min() > 1.0
    np.testing.assert_allclose(rho1[~passive], rho0[~passive])
    np.testing.assert_allclose(c1[~passive], c0[~passive])
    c2, rho2, _, _ = correspondences(X, X, target, m, passive=np.zeros(len(X), bool))
    np.testing.assert_array_equal(rho2, rho0)


@pytest.fixture(scope="module")
def webbed_case(standard_dir, template_5k):
    """case_011 (a mesh) with its toe gaps bridged by an 8 mm closing, as bare points."""
    V, F, lm = template_5k
    mesh, truth = load_case(standard_dir, "case_011")
    g = {k: np.asarray(v, float) for k, v in truth["landmarks"].items()}
    return mesh, webbed_toes(mesh.vertices, mesh.faces, g, lm, 0.008), g, 1000.0


def test_webbed_toes_are_a_skin_between_the_toes_and_nothing_else(webbed_case, template_5k):
    from scipy.spatial import cKDTree
    V, F, lm = template_5k
    mesh, W, g, _ = webbed_case
    added = W[cKDTree(mesh.vertices).query(W)[0] > 1e-9]          # the skin's new points
    lost = cKDTree(W).query(mesh.vertices)[0] > 1e-9               # the vertices under it
    assert len(added) > 20 and 10 < lost.sum() < 0.05 * len(mesh.vertices)
    toes = np.array([g[k] for k in g if k.endswith("_tip")])
    for P in (added, mesh.vertices[lost]):
        assert np.linalg.norm(P[:, None] - toes[None], axis=2).min(axis=1).max() < 0.06
    # the skin lies in the front of the foot, below the ankle: where a scanner misses the gaps
    At = upright(added, g, lm)[0]
    assert At[:, 0].min() > 0.05


def test_a_webbed_scans_toes_are_fitted_without_the_templates_gaps(webbed_case, template_5k):
    V, F, lm = template_5k
    mesh, W, g, to_mm = webbed_case
    err = {}
    for gap_radius in (None, 0.023):
        # the first fit alone: without gap_radius its toes are distorted, and the distortion
        # refit (core/distortion.py) then takes them back as well (2.17 mm)
        r = predict_landmarks(V, lm, W, template_faces=F, gap_radius=gap_radius, refit_distorted=False)
        err[gap_radius] = landmark_error(r.landmarks, g, to_mm)[0]
    whole = landmark_error(predict_landmarks(V, lm, mesh.vertices, template_faces=F,
                                             target_faces=mesh.faces).landmarks, g, to_mm)[0]
    assert err[0.023] < err[None] - 1.0          # measured 4.39 -> 2.81 mm (the whole mesh 1.91)
    assert err[0.023] < whole + 1.5               # most of the skin's 2.5 mm taken back


def test_a_closed_mesh_is_voxelised_to_its_volume():
    from scipy.spatial import ConvexHull
    from footlandmarks.scan_defects import _voxelised
    rng = np.random.default_rng(3)
    P = rng.normal(size=(2000, 3)) * [1.0, 0.6, 0.4]
    P /= np.linalg.norm(P / [1.0, 0.6, 0.4], axis=1, keepdims=True)    # an ellipsoid's surface
    hull = ConvexHull(P)
    inside, lo = _voxelised(P, hull.simplices, 0.02, 0.05)
    assert inside.sum() * 0.02 ** 3 == pytest.approx(hull.volume, rel=0.02)
    centre = np.floor((0.0 - lo) / 0.02).astype(int)
    assert inside[tuple(centre)] and not inside[0, 0, 0]
