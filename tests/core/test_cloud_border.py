"""Holes and borders of bare point clouds (core.cloud_border, Options.cloud_border).

A cloud has no open edge to read, but a pair does show it: a template point beside its closest
scan point, with nothing of the scan further that way, lies past the cloud's border. Such pairs
are dropped, and the template over a hole is left out of the data terms, as a mesh's beyond its
open edge is.
"""
import numpy as np
import pytest

from footlandmarks.core import predict_landmarks
from footlandmarks.core.cloud_border import MIN_BESIDE, beyond, beyond_after_fit, over_holes
from footlandmarks.core.correspondences import Matching, TargetSurface, correspondences
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.scan_defects import cut_hole
from tests.conftest import load_case


def sphere_cloud(n, rng, radius=1.0):
    """n points spread at random over a sphere (a closed surface, like a whole foot)."""
    P = rng.normal(size=(n, 3))
    return radius * P / np.linalg.norm(P, axis=1, keepdims=True)


def plane_cloud(n, rng, hole=0.0):
    """n random points on the unit square at z = 0, without those within `hole` of its centre."""
    P = np.c_[rng.uniform(0.0, 1.0, (n, 2)), np.zeros(n)]
    return P[np.linalg.norm(P[:, :2] - 0.5, axis=1) > hole]


def flags_for(V, target, **kw):
    _, j = target.tree.query(V)
    return beyond(V, j, target, **kw)


def test_points_over_a_hole_lie_beyond_and_points_over_the_surface_do_not():
    rng = np.random.default_rng(0)
    target = TargetSurface.build(plane_cloud(6000, rng, hole=0.2), border=True)
    # spacing ~0.007: the hole's centre lies 0.2 beside its rim, the surface's points under v
    over_hole = np.array([[0.5, 0.5, 0.0], [0.45, 0.55, 0.01], [0.55, 0.5, -0.01]])
    over_surface = np.array([[0.2, 0.2, 0.05], [0.8, 0.3, -0.08], [0.5, 0.12, 0.02],
                             [0.85, 0.85, 0.3]])               # far above the plane: still over it
    flags = flags_for(np.vstack([over_hole, over_surface]), target)
    assert flags.tolist() == [True] * 3 + [False] * 4
    # a dense cloud's spacing is finer than a fit's misfit: nothing nearer than MIN_BESIDE counts
    near_rim = np.array([[0.5, 0.5 - 0.2 + 0.6 * MIN_BESIDE, 0.0]])
    assert not flags_for(near_rim, target).any()


def test_a_closed_clouds_pairs_are_beyond_only_at_its_sampling_gaps():
    rng = np.random.default_rng(1)
    target = TargetSurface.build(sphere_cloud(5000, rng), border=True)
    for scale in (0.9, 0.97, 1.03, 1.15):        # inside and outside, a few to 15 % off
        V = sphere_cloud(3000, rng, scale)
        # random sampling leaves gaps 2.5 spacings wide here and there, tiny holes: about 1 %
        assert flags_for(V, target).mean() < 0.02, scale


def test_pairs_past_a_clouds_border_are_dropped_and_only_where_asked():
    rng = np.random.default_rng(2)
    P = plane_cloud(6000, rng, hole=0.2)
    V = np.array([[0.5, 0.5, 0.0], [0.3, 0.3, 0.01]])       # over the hole, over the surface
    N = np.tile([0.0, 0.0, 1.0], (2, 1))
    _, rho, _, _ = correspondences(V, N, TargetSurface.build(P, border=True), Matching(robust=True))
    assert rho[0] == 0 and rho[1] > 0
    _, rho, _, _ = correspondences(V, N, TargetSurface.build(P), Matching(robust=True))
    assert (rho > 0).all()
    # a mesh's own edge is exact: no cloud border is kept for it
    assert TargetSurface.build(P, np.array([[0, 1, 2]]), border=True).border is None


def test_the_template_over_a_hole_is_found_and_one_past_the_clouds_end_is_not():
    rng = np.random.default_rng(3)
    S = sphere_cloud(8000, rng)
    cap = S[:, 2] > np.cos(np.radians(25))                # a hole 25 degrees round the pole
    target = TargetSurface.build(S[~cap], border=True)
    V = sphere_cloud(4000, rng, 1.005)
    holes = over_holes(V, target)
    up = V[:, 2] / np.linalg.norm(V, axis=1)
    assert holes.sum() > 30
    assert (up[holes] > np.cos(np.radians(25))).all()      # all of it over the hole
    assert not over_holes(V, TargetSurface.build(S, border=True)).any()      # no hole, none
    # a rim all round is a hole's whatever its size: the template past a cloud's open end (a
    # foot open at the ankle, or below) is over one too
    half = over_holes(V, TargetSurface.build(S[S[:, 2] < 0], border=True))
    assert half.sum() > 300 and (V[half, 2] > 0).all()
    # a template bulging out over a closed cloud (its toe past the scan's) is over the surface
    bump = V * (1.0 + 0.3 * np.clip((V[:, 0] - 0.9) * 10, 0, 1))[:, None]
    assert not over_holes(bump, TargetSurface.build(S, border=True)).any()


def test_after_the_stiff_stages_a_few_flags_are_not_worth_a_new_fit():
    rng = np.random.default_rng(4)
    target = TargetSurface.build(sphere_cloud(5000, rng), border=True)
    few = beyond_after_fit(sphere_cloud(4000, rng, 1.01), target)
    assert few is None or few.mean() < 0.02                  # the sampling's own gaps
    assert beyond_after_fit(sphere_cloud(4, rng, 1.01), target) is None
    holed = TargetSurface.build(plane_cloud(6000, rng, hole=0.2), border=True)
    g = np.linspace(0.3, 0.7, 40)
    V = np.c_[np.stack(np.meshgrid(g, g), -1).reshape(-1, 2), np.zeros(1600)]
    out = beyond_after_fit(V, holed)
    assert out is not None and out.sum() > 100


@pytest.fixture(scope="module")
def heel_hole(template_5k, standard_dir):
    """case_011 as bare points with a 3 cm hole where its heel is, with and without cloud_border."""
    V, F, lm = template_5k
    mesh, truth = load_case(standard_dir, "case_011")
    P, _ = cut_hole(mesh.vertices, mesh.faces, truth["landmarks"]["heel"], 0.03)
    fits = {cb: predict_landmarks(V, lm, P, template_faces=F, cloud_border=cb) for cb in (True, False)}
    return fits, truth


def test_a_cloud_with_a_hole_at_the_heel_keeps_its_heel(heel_hole):
    fits, truth = heel_hole
    err = {cb: landmark_error(r.landmarks, truth["landmarks"], 1000.0) for cb, r in fits.items()}
    # measured: heel 9.8 mm without, 2.5 with; the case 3.46 -> 2.55 mm
    assert err[True][1]["heel"] < 0.5 * err[False][1]["heel"]
    assert err[True][0] < err[False][0]
    assert not fits[True].landmark_in_scan["heel"]              # and it says it did not see it


def test_a_whole_cloud_is_fitted_as_before(template_5k, standard_dir):
    V, F, lm = template_5k
    mesh, truth = load_case(standard_dir, "case_000")          # one of the suite's clouds
    assert mesh.faces is None
    e = [landmark_error(predict_landmarks(V, lm, mesh.vertices, template_faces=F, cloud_border=cb).landmarks,
                        truth["landmarks"], 1000.0)[0] for cb in (True, False)]
    assert abs(e[0] - e[1]) < 0.1                               # 3.20 and 3.19 mm
