"""Several templates: the better-fitting one is chosen; spread is reported per landmark."""
import numpy as np
import pytest

from footlandmarks.core import Options
from footlandmarks.core.errors import LandmarkError
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.core.templates import Template, predict_with_templates
from tests.conftest import load_case

FAST = Options(stiffness_schedule=(0.01, 0.1, 1.0), iterations=4)


def test_the_template_that_fits_is_chosen(template_2k, standard_dir):
    V, F, lm = template_2k
    rng = np.random.default_rng(0)
    # a clearly worse template: the same foot with 4 mm of noise on every vertex and landmark
    bad = Template("rough", V + rng.normal(scale=0.004, size=V.shape),
                   {n: p + rng.normal(scale=0.004, size=3) for n, p in lm.items()}, F)
    good = Template("find", V, lm, F)
    m, truth = load_case(standard_dir, "case_020")
    multi = predict_with_templates([bad, good], m.vertices, target_faces=m.faces, options=FAST)
    assert multi.chosen == "find"
    assert multi.fit_quality["find"] < multi.fit_quality["rough"]
    assert set(multi.spread) == set(lm) and all(s >= 0 for s in multi.spread.values())
    e_best = landmark_error(multi.best.landmarks, truth["landmarks"], 1000.0)[0]
    e_bad = landmark_error(multi.results["rough"].landmarks, truth["landmarks"], 1000.0)[0]
    assert e_best <= e_bad + 0.5


def test_spread_is_zero_for_identical_templates(template_2k, standard_dir):
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_021")
    multi = predict_with_templates([Template("a", V, lm, F), Template("b", V, lm, F)], m.vertices,
                                   options=FAST)
    assert max(multi.spread.values()) < 1e-9


def test_template_errors():
    with pytest.raises(LandmarkError, match="no templates"):
        predict_with_templates([], np.zeros((30, 3)))
    t = Template("a", np.random.default_rng(0).normal(size=(50, 3)), {"heel": [0, 0, 0]})
    u = Template("b", np.random.default_rng(1).normal(size=(50, 3)), {"toe": [0, 0, 0]})
    with pytest.raises(LandmarkError, match="share no landmark"):
        predict_with_templates([t, u], np.zeros((30, 3)))
    with pytest.raises(LandmarkError, match="unique"):
        predict_with_templates([t, t], np.zeros((30, 3)))


def test_median_combination_is_the_per_landmark_median(template_2k, standard_dir):
    """Three templates (the FIND foot and two perturbed copies): 'median' gives the per-landmark
    median, with distances, seen-flags and measurements recomputed for those points."""
    from footlandmarks.core.errors import InputError
    V, F, lm = template_2k
    rng = np.random.default_rng(3)
    ts = [Template("find", V, lm, F)]
    for i in range(2):
        shift = rng.normal(scale=0.003, size=3)
        ts.append(Template(f"t{i}", V, {n: np.asarray(p) + shift for n, p in lm.items()}, F))
    m, truth = load_case(standard_dir, "case_022")
    multi = predict_with_templates(ts, m.vertices, target_faces=m.faces, options=FAST)
    med = multi.combined("median", m.vertices, m.faces)
    for n in lm:
        P = np.array([r.landmarks[n] for r in multi.results.values()])
        np.testing.assert_allclose(med.landmarks[n], np.median(P, axis=0))
    assert multi.combined("best", m.vertices, m.faces) is multi.best
    assert set(med.landmark_distance) == set(lm) and max(med.landmark_distance.values()) < 0.01
    assert all(med.landmark_in_scan.values())
    assert med.measurements["foot_length"].value == pytest.approx(
        multi.best.measurements["foot_length"].value, abs=0.005)
    assert med.deformed_vertices is multi.best.deformed_vertices
    with pytest.raises(InputError, match="combine"):
        multi.combined("mean", m.vertices)


@pytest.mark.parametrize("form", ["mesh", "points"])
def test_median_of_identical_templates_reports_what_the_registration_saw(template_2k, standard_dir, form):
    """combine='median' recomputes distances and seen-flags against the scan; for a scan above
    max_scan_points that must be the same subset the registration used, so identical templates
    give back exactly the single run's figures."""
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_011")
    faces = m.faces if form == "mesh" else None
    opts = FAST.replace(max_scan_points=2500)
    multi = predict_with_templates([Template("a", V, lm, F), Template("b", V, lm, F)], m.vertices,
                                   target_faces=faces, options=opts)
    med = multi.combined("median", m.vertices, faces)
    for n in lm:
        assert med.landmark_distance[n] == pytest.approx(multi.best.landmark_distance[n], abs=1e-12)
        assert med.landmark_in_scan[n] == multi.best.landmark_in_scan[n]
    ball = [r.measurements["ball_girth"].value for r in (med, multi.best)]
    assert ball[0] == pytest.approx(ball[1], abs=1e-12)
