"""Faces wound inside out or against their neighbours: made consistent and outward for the fit."""
import numpy as np
import pytest

from footlandmarks.core import predict_landmarks
from footlandmarks.core.geometry import faces_within
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.core.winding import consistent_winding, outward_winding, outwardness
from footlandmarks.scan_defects import upright, wind_faces
from tests.conftest import load_case


def _differ(A, B):
    return float(np.mean(np.any(A != B, axis=1)))


def test_a_mixed_winding_is_made_consistent(template_2k):
    """Half the template's faces flipped at random: one consistent winding again (the
    original or its reverse, as the first face had it)."""
    V, F, _ = template_2k
    got = consistent_winding(wind_faces(F, 0.5))
    assert min(_differ(got, F), _differ(got, F[:, ::-1])) == 0.0
    assert np.array_equal(consistent_winding(F), F)


@pytest.mark.parametrize("case", ["case_004", "case_009"])
def test_scans_inside_out_or_mixed_are_turned_outward_and_soles_too(template_5k, standard_dir, case):
    """A decimated foot mesh and its bottom 3 cm (an open bowl): as given they stay as they
    are; inside out or half flipped they come back (all but isolated faces joined to no
    neighbour, under 0.3 %)."""
    _, _, lm = template_5k
    m, truth = load_case(standard_dir, case)
    h = upright(m.vertices, truth["landmarks"], lm)[0][:, 2]
    keep = h <= h.min() + 0.03
    for X, F in ((m.vertices, m.faces), (m.vertices[keep], faces_within(m.faces, keep))):
        assert outwardness(X, F) > 0.1
        assert np.array_equal(outward_winding(X, F), F)
        assert _differ(outward_winding(X, F[:, ::-1]), F) < 0.003
        assert _differ(outward_winding(X, wind_faces(F, 0.5)), F) < 0.003


def test_a_flat_patch_keeps_its_winding():
    """A nearly flat patch (a sole on a glass plate) has no inside: either winding stays."""
    g = np.linspace(0, 1, 12)
    x, y = np.meshgrid(g, g)
    V = np.c_[x.ravel(), y.ravel(), 0.001 * np.sin(7 * x.ravel())]
    i = np.arange(11 * 12).reshape(11, 12)[:, :11].ravel()
    F = np.r_[np.c_[i, i + 1, i + 13], np.c_[i, i + 13, i + 12]]
    for W in (F, F[:, ::-1]):
        assert np.array_equal(outward_winding(V, W), W)


def test_a_scan_or_template_wound_inside_out_fits_as_if_it_were_not(template_5k, standard_dir):
    """The facing test reads the sides of normals from the winding: inside out, it dropped
    ~90 % of the pairs (case_010: 2.34 -> 4.61 mm). Turned outward first, the landmarks are
    the same as from the right winding, the result says so, and the caller's faces are
    unchanged."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_010")
    right = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces, seed=0)
    assert not any("wound" in w for w in right.warnings)
    inside_out = m.faces[:, ::-1].copy()
    before = inside_out.copy()
    scan = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=inside_out, seed=0)
    assert np.array_equal(inside_out, before)
    assert any("scan's faces were wound inside out" in w for w in scan.warnings)
    template = predict_landmarks(V, lm, m.vertices, template_faces=F[:, ::-1], target_faces=m.faces,
                                 seed=0)
    assert any("template's faces are wound inside out" in w for w in template.warnings)
    for r in (scan, template):
        assert np.allclose(r.landmark_array, right.landmark_array, atol=1e-9)
    assert landmark_error(right.landmarks, truth["landmarks"], 1000.0)[0] < 3.5
