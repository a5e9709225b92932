"""Scans with an open edge: a sole, a hole or a patch the scanner never saw.

A template point whose closest scan point lies on the scan mesh's open edge is beyond the
edge, over a part the scan does not show; pulled to the edge, it would drag the template's
unseen part onto the scan's walls. Such pairs are dropped (Options.skip_open_edge).
"""
import numpy as np
import pytest

from footlandmarks.core import Options, predict_landmarks
from footlandmarks.core.open_edge import scan_edge, visible_past_rim
from footlandmarks.core.correspondences import Matching, TargetSurface, correspondences
from footlandmarks.core.geometry import (faces_within, open_edge_extents, open_edge_vertices, oriented_normals,
                                         rotation_about, vertex_normals)
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.scan_defects import cut_ankle, cut_end, upright, without_sole
from tests.conftest import load_case


def grid_patch(n=11):
    """A flat square mesh over [0, 1]^2 at z = 0, facing up: n x n vertices."""
    u = np.linspace(0.0, 1.0, n)
    X = np.stack(np.meshgrid(u, u, indexing="ij"), axis=-1).reshape(-1, 2)
    X = np.c_[X, np.zeros(len(X))]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    return X, np.r_[np.c_[a, b, c], np.c_[a, c, d]]


def test_open_edge_vertices_are_those_of_edges_one_triangle_uses():
    tetra = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    assert not open_edge_vertices(4, tetra).any()                  # closed
    assert open_edge_vertices(4, tetra[1:]).tolist() == [True, True, True, False]   # a face gone
    X, F = grid_patch()
    on_rim = (X[:, 0] % 1.0 == 0) | (X[:, 1] % 1.0 == 0)
    assert (open_edge_vertices(len(X), F) == on_rim).all()


def test_pairs_onto_the_scans_open_edge_are_dropped():
    X, F = grid_patch()
    target = TargetSurface.build(X, F)
    target.edge = open_edge_vertices(len(X), F)
    inside = np.array([[0.5, 0.5, 0.02], [0.3, 0.7, -0.02]])
    beyond = np.array([[1.2, 0.5, -0.05], [0.5, -0.3, 0.0]])        # past the patch's rim
    V = np.vstack([inside, beyond])
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    _, rho, _, _ = correspondences(V, N, target, Matching(robust=True))
    assert (rho[:2] > 0).all() and (rho[2:] == 0).all()
    target.edge = None                                           # not known, or not skipped
    _, rho, _, _ = correspondences(V, N, target, Matching(robust=True))
    assert (rho > 0).all()


def test_an_open_edge_is_as_wide_as_the_hole_or_the_patch_it_bounds():
    X, F = grid_patch(21)                                        # 1 x 1, vertices 0.05 apart
    keep = np.linalg.norm(X[:, :2] - 0.5, axis=1) > 0.12         # a hole in the middle
    X, F = X[np.flatnonzero(keep)], faces_within(F, keep)
    size = open_edge_extents(X, F)
    outer = (X[:, :2].min(1) == 0.0) | (X[:, :2].max(1) == 1.0)
    assert np.allclose(size[outer], np.sqrt(2.0))                # the patch's rim: its diagonal
    hole = (size > 0) & ~outer
    assert hole.any() and (size[hole] < 0.5).all() and (size[hole] > 0.24).all()
    assert (size[~open_edge_vertices(len(X), F)] == 0).all()


def test_only_a_long_rims_reverse_pairs_keep_their_weight_however_far():
    """A sole's rim (target.rim) is certain surface: a template that slid up a wall away from
    it must still be pulled back, so its reverse pairs escape the robust kernel; the other
    scan points' pairs that far are not trusted."""
    X, F = grid_patch()
    target = TargetSurface.build(X, F)
    V = X[::2] + [0.0, 0.0, 0.3]                                 # the template 0.3 off
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    m = Matching(robust=True, reverse=1.0)
    _, rho_plain, _, _ = correspondences(V, N, target, m)
    target.rim = open_edge_vertices(len(X), F)
    _, rho_rim, _, _ = correspondences(V, N, target, m)
    assert rho_rim.sum() > rho_plain.sum() + 1.0
    target.rim = None
    _, rho_again, _, _ = correspondences(V, N, target, m)
    assert np.allclose(rho_again, rho_plain)


@pytest.fixture(scope="module")
def soleless(template_5k, standard_dir):
    """case_005 as a scanner sees a foot standing on a floor: no vertex facing down past 17
    degrees (29 % of them), the mesh open there."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_005")
    X, FX = without_sole(m.vertices, m.faces, truth["landmarks"], lm)
    assert 0.6 < len(X) / len(m.vertices) < 0.8
    return X, FX, truth


@pytest.mark.parametrize("max_scan_points", [50000, 3000])
def test_a_scan_missing_its_sole_keeps_the_sole_where_the_foot_has_it(template_5k, soleless,
                                                                      max_scan_points):
    """Before, the template's sole rose into the foot (6.9 mm over twelve such cases, the
    lowest heel point 15-21 mm off, up); with the edge's pairs skipped and the template
    beyond it left out 3.7 (case_005: 7.1 -> 3.6), with the template turned down past the
    rim left out instead 3.8 (its lower heel 5.6 -> 3.3 mm; 20 such meshes 3.62 -> 3.43).
    3000: the scan thinned to a subset, which keeps only some of the edge's vertices."""
    V, F, lm = template_5k
    X, FX, truth = soleless
    opts = Options(max_scan_points=max_scan_points)
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, options=opts)
    err, per = landmark_error(r.landmarks, truth["landmarks"], 1000.0)
    assert err < 5.5 and per["lower_heel"] < 12.0
    assert not r.landmark_in_scan["lower_heel"]


def test_a_scan_cut_at_the_ankle_and_missing_its_sole_keeps_its_sole(template_5k, standard_dir):
    """The usual phone scan: open at 10 cm and no sole. The cut's rim is the cut handling's
    (not skipped); the rest of the edge is. case_005: 6.35 mm before, 3.67 with the edge's
    test, 3.21 with the template turned down past the rim left out."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_005")
    X, FX = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.10, cap=False)
    X, FX = without_sole(X, FX, truth["landmarks"], lm)
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 5.5
    assert any("cut lower at the ankle" in w for w in r.warnings)


def test_cut_end_takes_that_much_off_one_end_square_to_the_foot(template_5k, standard_dir):
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_006")
    x = upright(m.vertices, truth["landmarks"], lm)[0][:, 0]
    for end in ("toes", "heel"):
        X, FX = cut_end(m.vertices, m.faces, truth["landmarks"], lm, 0.03, end)
        xs = upright(X, truth["landmarks"], lm)[0][:, 0]
        if end == "toes":
            assert np.isclose(xs.max(), x[x <= x.max() - 0.03].max()) and xs.min() == x.min()
        else:
            assert np.isclose(xs.min(), x[x >= x.min() + 0.03].min()) and xs.max() == x.max()
        assert len(FX) and FX.max() < len(X) and open_edge_vertices(len(X), FX).any()
    assert cut_end(m.vertices, None, truth["landmarks"], lm, 0.02)[1] is None
    with pytest.raises(ValueError, match="toes"):
        cut_end(m.vertices, m.faces, truth["landmarks"], lm, 0.02, "ankle")


@pytest.mark.parametrize("end, bound", [("toes", 4.0), ("heel", 3.5)])
def test_a_mesh_cut_short_at_one_end_keeps_the_template_s_length_there(template_5k, standard_dir,
                                                                       end, bound):
    """A scanner's field of view (or a platform the foot overhangs) cuts 3 cm off the toes or
    the heel, leaving an open edge: the template past it pairs with nothing and keeps its
    length, so the landmarks there are extrapolated (and flagged) instead of pulled back onto
    the cut. case_006: toes 2.89 mm (5.46 with skip_open_edge off), heel 2.22 (4.54); ten
    such meshes 3.27 / 3.02 (5.66 / 4.52), `tools/scan_defects.py end`."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_006")
    X, FX = cut_end(m.vertices, m.faces, truth["landmarks"], lm, 0.03, end)
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < bound
    assert not r.landmark_in_scan["big_toe_tip" if end == "toes" else "heel"]
    # and it says it covers less of the template (over the whole template: the fit's own points
    # leave the part past the edge out, and said 0.99)
    assert r.coverage < 0.95


def sphere_mesh(n, seed):
    """A unit sphere of n random vertices, triangulated, faces outward."""
    from scipy.spatial import ConvexHull
    P = np.random.default_rng(seed).normal(size=(n, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    F = ConvexHull(P).simplices
    fn = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
    inward = np.einsum("ij,ij->i", fn, P[F].mean(axis=1)) < 0
    F[inward] = F[inward][:, ::-1]
    return P, F


@pytest.mark.parametrize("limit", [-0.3, 0.0])
def test_what_a_scanner_from_above_saw_is_read_off_the_scans_rim(limit):
    """A sphere scanned from above, down to `limit` (its normals' up part; 17 degrees below
    level, and level): the scan ends in a rim there, and of another sphere lying over it the
    vertices facing no further down than the rim are the ones the scanner could have seen.
    In any frame: up is given, the limit is the rim's."""
    R = rotation_about(np.array([1.0, 2.0, 0.5]), 0.7)
    up = R @ np.array([0.0, 0.0, 1.0])
    P, F = sphere_mesh(6000, 0)
    keep = P[:, 2] > limit
    X, FX = P[keep] @ R.T, faces_within(F, keep)
    V, FV = sphere_mesh(3000, 1)
    V = 1.02 * V @ R.T                   # the template: another sampling, a little larger
    vis = visible_past_rim(V, FV, X, FX, open_edge_vertices(len(X), FX), up)
    truth = vertex_normals(V, FV) @ up > limit
    assert (vis == truth).mean() > 0.97
    assert abs(vis.mean() - (1.0 - limit) / 2.0) < 0.03     # the sphere's share above the limit


@pytest.mark.parametrize("max_scan_points", [50000, 2000])
def test_a_scan_with_nothing_facing_down_keeps_the_heel_down(template_5k, standard_dir, max_scan_points):
    """A foot standing on a floor, scanned from above: nothing facing down seen (44 % of the
    vertices gone, the rim at the heel's widest). Which of the template the scan lacks comes
    from the template's normals against the rim's (Options.template_up): case_011 7.34 ->
    3.98 mm, heel 14.5 -> 6.1 (12 such meshes 6.60 -> 4.68); thinned to 2000 points, its rim
    read on the whole mesh, 7.76 -> 4.81. With template_up=None, the closest-point edge test
    alone, as before. (Since the affine CPD draws the scan where the template's vertices crowd,
    core.cpd_sampling, this scan reads 7.74 -> 4.97, heel 14.2 -> 7.3, and thinned 8.25 -> 5.78:
    one of the few it costs, seeds 0-2 +0.4-1.0 mm, with numpy 1.24 6.27 -> 5.25, heel 15.5 ->
    8.7 (3.11 with the uniform draw); ten such meshes 4.72 -> 4.74. The heel is what
    template_up keeps down, so the comparison is on it.)"""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_011")
    X, FX = without_sole(m.vertices, m.faces, truth["landmarks"], lm, facing_down=0.0)
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, max_scan_points=max_scan_points)
    err, per = landmark_error(r.landmarks, truth["landmarks"], 1000.0)
    assert err < 6.5 and per["heel"] < 10.0, per
    if max_scan_points == 50000:                 # (with numpy 1.24: 5.25 against 6.27, heel 8.7 / 15.5)
        off = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, template_up=None)
        off_err, off_per = landmark_error(off.landmarks, truth["landmarks"], 1000.0)
        assert off_err > err + 0.5 and off_per["heel"] > max(12.0, per["heel"] + 4.0), off_per


def test_a_template_lying_on_its_side_gets_its_up_from_its_landmarks(template_5k, standard_dir):
    """The FIND template turned to stand along -y (a Y-up file): template_up's default z is then
    90 degrees from the up of its landmarks' sole frame, which is taken instead (60 degrees or
    more apart). case_011 with nothing facing down: 5.34 mm (4.45 with the right axis given,
    7.55 with the edge's test alone)."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_011")
    X, FX = without_sole(m.vertices, m.faces, truth["landmarks"], lm, facing_down=0.0)
    R = rotation_about(np.array([1.0, 0.0, 0.0]), np.pi / 2)
    V, lm = V @ R.T, {n: np.asarray(p) @ R.T for n, p in lm.items()}
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 6.5


@pytest.mark.parametrize("shape", ["sphere", "bowl", "torus"])
def test_normals_given_either_side_come_out_on_one(shape):
    """geometry.oriented_normals: normals with random sides come out all on the same side of
    the surface, outward, on a closed sphere, an open bowl (a scan without its sole) and a
    torus, whose inner side faces the centroid (outward from it turns that side in, as it
    turned the toes' tops down)."""
    rng = np.random.default_rng(3)
    P = rng.normal(size=(3000, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    if shape == "bowl":
        P = P[P[:, 2] > -0.2]
        truth = P.copy()
    elif shape == "torus":
        a, b = rng.uniform(0, 2 * np.pi, (2, 6000))
        truth = np.c_[np.cos(b) * np.cos(a), np.cos(b) * np.sin(a), np.sin(b)]
        P = 2.0 * np.c_[np.cos(a), np.sin(a), np.zeros(6000)] + 0.7 * truth
    else:
        truth = P.copy()
    flips = np.where(rng.random(len(P)) < 0.5, -1.0, 1.0)[:, None]
    N = oriented_normals(P, truth * flips)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", N, truth)), 1.0)
    assert (np.einsum("ij,ij->i", N, truth) > 0).all()


def test_bare_points_open_below_lose_the_template_turned_down_past_their_lowest_normal(template_5k,
                                                                                        standard_dir):
    """No edge to know on bare points, but a cloud with nothing facing down still shows the
    scanner's lowest view in its normals once their sides agree (oriented_normals): case_011
    as bare points 11.26 -> 3.98 mm (heel 20.0 -> 5.9; 12 such clouds 10.91 -> 4.90). A whole
    foot's cloud shows its sole and is fitted as before (the template's sole lies within a few
    spacings of it), to the digit."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_011")
    X, _ = without_sole(m.vertices, m.faces, truth["landmarks"], lm, facing_down=0.0)
    r = predict_landmarks(V, lm, X, template_faces=F)
    err, per = landmark_error(r.landmarks, truth["landmarks"], 1000.0)
    assert err < 5.5 and per["heel"] < 10.0, per
    whole, truth = load_case(standard_dir, "case_000")          # a point-cloud case
    assert whole.faces is None
    a = predict_landmarks(V, lm, whole.vertices, template_faces=F)
    b = predict_landmarks(V, lm, whole.vertices, template_faces=F, template_up=None)
    assert all(np.array_equal(a.landmarks[n], b.landmarks[n]) for n in lm)


def test_a_thinned_mesh_knows_its_open_edge_from_the_whole_mesh():
    X, F = grid_patch(41)
    keep = np.random.default_rng(0).permutation(len(X))[:400]
    edge = scan_edge(X[keep], None, X, F)
    rim = np.minimum(X[keep, :2], 1.0 - X[keep, :2]).min(axis=1)
    assert edge[rim == 0].all() and not edge[rim > 0.06].any()
    assert scan_edge(X[keep], None, X[keep], None) is None            # a point cloud: not known
    closed = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    assert scan_edge(np.eye(4)[:, :3], closed, None, None) is None


def test_a_triangle_soup_is_not_taken_for_all_edge(template_2k, standard_dir):
    """An STL read without merging its vertices: every triangle has its own three, so every
    vertex lies on an edge one triangle uses. No edge is known then; the fit is as without
    skip_open_edge (with every pair skipped nothing would be fitted)."""
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_004")
    soup = m.vertices[m.faces].reshape(-1, 3)
    faces = np.arange(len(soup)).reshape(-1, 3)
    assert scan_edge(soup, faces, soup, faces) is None
    r = predict_landmarks(V, lm, soup, template_faces=F, target_faces=faces)
    off = predict_landmarks(V, lm, soup, template_faces=F, target_faces=faces,
                            options=Options(skip_open_edge=False))
    assert all(np.allclose(r.landmarks[n], off.landmarks[n]) for n in lm)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 6.0
