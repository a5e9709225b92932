"""How unevenly a fit stretched the template around each landmark (core.distortion), and the
warning a user gets when a landmark may have slid onto the wrong feature."""
import numpy as np
import pytest

from footlandmarks.core import Options, predict_landmarks
from footlandmarks.core.distortion import landmark_distortion, triangle_stretches
from footlandmarks.core.geometry import Similarity, rotation_about
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.scan_defects import cut_hole
from tests.conftest import load_case

LIMIT = Options().max_distortion


def grid_sheet(n=30, size=0.26):
    """A wavy sheet of triangles (n x n vertices over size x size), for known maps."""
    u = np.linspace(0.0, size, n)
    x, y = np.meshgrid(u, u, indexing="ij")
    V = np.column_stack([x.ravel(), y.ravel(), 0.01 * np.sin(20 * x.ravel()) * np.cos(15 * y.ravel())])
    i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    a, b, c, d = i.ravel(), i.ravel() + 1, i.ravel() + n, i.ravel() + n + 1
    return V, np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])


def test_triangle_stretches_are_the_maps_singular_values():
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 0.8, 0.0], [0.0, 0.0, 0.0]])
    F = np.array([[0, 1, 2], [0, 1, 3]])                  # the second has no area
    A = np.diag([2.0, 0.5, 7.0])                          # in the triangle's plane: 2 and 0.5
    R = rotation_about(np.array([0.2, 1.0, -0.4]), 1.1)
    lo, hi, area = triangle_stretches(V, F, V @ A @ R.T)
    assert np.exp(lo[0]) == pytest.approx(0.5, rel=1e-9) and np.exp(hi[0]) == pytest.approx(2.0, rel=1e-9)
    assert area[0] == pytest.approx(0.4) and area[1] == 0.0
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))


def test_a_similarity_or_an_overall_affine_map_distorts_nothing():
    V, F = grid_sheet()
    L = V[[100, 465, 800]]
    S = Similarity(3.7, rotation_about(np.array([1.0, 2.0, 0.5]), 2.0), np.array([5.0, -1.0, 2.0]))
    mirror = np.diag([-1.0, 1.0, 1.0])
    for D, ML in ((S.apply(V), S.apply(L)), (V @ mirror, L @ mirror),
                  (V @ np.diag([1.3, 0.7, 1.0]) + 0.2, None)):
        assert landmark_distortion(V, F, D, L) == pytest.approx(np.ones(3), abs=1e-6)


def test_a_local_squeeze_is_found_where_it_is_and_nowhere_else():
    """One region squeezed to a third across one way (as a toe drawn onto its neighbour):
    the landmark there reads above the limit, one far from it about 1, with or without faces."""
    V, F = grid_sheet()
    centre = np.array([0.06, 0.06, 0.0])
    w = np.exp(-np.sum((V[:, :2] - centre[:2]) ** 2, axis=1) / (2 * 0.03 ** 2))
    D = V.copy()
    D[:, 1] = centre[1] + (V[:, 1] - centre[1]) * (1.0 - 0.8 * w)
    L = np.array([centre, [0.21, 0.21, 0.0]])
    for faces in (F, None):
        near, far = landmark_distortion(V, faces, D, L)
        assert near > LIMIT and far < 1.1


def test_a_landmark_far_from_the_template_has_no_distortion():
    V, F = grid_sheet()
    out = landmark_distortion(V, F, V * 2.0, np.array([[0.1, 0.1, 0.0], [5.0, 5.0, 5.0]]))
    assert out[0] == pytest.approx(1.0) and np.isnan(out[1])


@pytest.fixture(scope="module")
def spread_toe(template_5k, standard_dir):
    """case_018: the big toe spread 3.6 cm from toe 2; the template's tip slides onto toe 2
    (without the refit)."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_018")
    return predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces,
                             refit_distorted=False), truth


def test_a_big_toe_tip_on_the_wrong_toe_is_warned_about(spread_toe):
    r, truth = spread_toe
    per = landmark_error(r.landmarks, truth["landmarks"], 1000.0)[1]
    assert per["big_toe_tip"] > 15.0          # (31 mm: if it ever comes right, this test must change)
    assert r.landmark_in_scan["big_toe_tip"]  # it lies on the scan: nothing else flags it
    assert r.landmark_distorted["big_toe_tip"] and r.landmark_distortion["big_toe_tip"] > LIMIT
    assert any("distorted the template" in w and "big_toe_tip" in w for w in r.warnings)
    # the heel and the arch, well fitted, are not
    assert not any(r.landmark_distorted[n] for n in ("heel", "lower_heel", "arch1", "arch3"))
    assert r.refit == ""


def test_the_refit_brings_the_big_toe_tip_to_its_toe(template_5k, standard_dir, spread_toe):
    """By default a distorted fit is done again from the rigid pose, with longer stiff stages
    and no affine stage; its energy is lower, so it is kept: 31 -> 7 mm, and no warning."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_018")
    r = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces)
    err, per = landmark_error(r.landmarks, truth["landmarks"], 1000.0)
    assert r.refit == "kept" and r.energy < spread_toe[0].energy and "refit" in r.stage_seconds
    assert per["big_toe_tip"] < 10.0 and err < 4.0                # 7.0 and 3.30 (6.03 before)
    assert not any(r.landmark_distorted.values()) and not any("distorted the template" in w for w in r.warnings)


def test_a_refit_of_higher_energy_is_dropped(template_5k, standard_dir):
    """case_018 with a 3 cm hole at toe 2: the refit ends at a higher energy, so the first fit
    is the answer, landmarks and warning as without the refit."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_018")
    X, FX = cut_hole(m.vertices, m.faces, np.asarray(truth["landmarks"]["toe2_tip"]), 0.03)
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX)
    plain = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, refit_distorted=False)
    assert r.refit == "dropped" and plain.refit == ""
    assert np.array_equal(r.landmark_array, plain.landmark_array) and r.energy == plain.energy
    assert any("distorted the template" in w for w in r.warnings)


def test_the_warning_can_be_turned_off(template_5k, standard_dir, spread_toe):
    V, F, lm = template_5k
    m, _ = load_case(standard_dir, "case_018")
    r = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces, max_distortion=None)
    assert not any("distorted the template" in w for w in r.warnings) and not any(r.landmark_distorted.values())
    assert r.refit == ""                      # nothing warned about: nothing refitted
    assert r.landmark_distortion == pytest.approx(spread_toe[0].landmark_distortion)


def test_well_fitted_feet_are_not_warned_about(template_5k, standard_dir):
    V, F, lm = template_5k
    for cid in ("case_000", "case_020", "case_039"):           # 020 and 039: toe 2 at 1.6-1.75
        m, _ = load_case(standard_dir, cid)
        r = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces)
        assert not any(r.landmark_distorted.values()), (cid, r.landmark_distortion)
        assert all(1.0 <= v < LIMIT for v in r.landmark_distortion.values())
        assert r.refit == ""
