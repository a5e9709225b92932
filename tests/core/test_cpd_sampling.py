"""The affine CPD's scan points, drawn where the template's vertices crowd relative to the scan's
own density (core.cpd_sampling)."""
import numpy as np
import pytest

from footlandmarks.core import Options, predict_landmarks
from footlandmarks.core.cpd_sampling import template_density_weights, weighted_draw
from footlandmarks.core.errors import InputError
from footlandmarks.core.landmarks import landmark_error
from tests.conftest import load_case


def _sheet(n, rng, dense_share=0.5):
    """n points on the unit square (z = 0), the share dense_share of them on its x < 0.5 half."""
    k = int(n * dense_share)
    left = np.column_stack([rng.uniform(0.0, 0.5, k), rng.uniform(0, 1, k), np.zeros(k)])
    right = np.column_stack([rng.uniform(0.5, 1.0, n - k), rng.uniform(0, 1, n - k), np.zeros(n - k)])
    return np.vstack([left, right])


def _half_means(X, idx, w):
    left = X[idx, 0] < 0.45
    right = X[idx, 0] > 0.55
    return w[left].mean(), w[right].mean()


def test_a_scan_sampled_like_the_template_is_drawn_uniformly():
    """Template and scan the same points: every count ratio is 1, so the CPD's draw is the
    uniform one it replaced, whatever the shape does to the counts."""
    rng = np.random.default_rng(0)
    X = _sheet(3000, rng, dense_share=0.8)
    idx, w = template_density_weights(X, X, rng)
    assert len(idx) == len(X)
    np.testing.assert_allclose(w, 1.0)


def test_the_scan_is_weighed_by_the_templates_density_squared():
    """An evenly sampled scan under a template four times denser on one half: the scan's points
    there weigh (4)^2 = 16 times the others'."""
    rng = np.random.default_rng(1)
    X = _sheet(4000, rng, dense_share=0.5)                 # even
    V = _sheet(5000, rng, dense_share=0.8)                 # 4x denser on the left
    idx, w = template_density_weights(X, V, rng)
    left, right = _half_means(X, idx, w)
    assert 11.0 < left / right < 22.0
    assert abs(w.mean() - 1.0) < 1e-9


def test_a_scan_denser_in_places_is_evened_out():
    """The scan's own density divides out: a scan four times denser on one half, an even template,
    and the dense half's points weigh 1/16 of the others' (together, each half then counts alike)."""
    rng = np.random.default_rng(2)
    X = _sheet(5000, rng, dense_share=0.8)
    V = _sheet(4000, rng, dense_share=0.5)
    idx, w = template_density_weights(X, V, rng)
    left, right = _half_means(X, idx, w)
    assert 1 / 22.0 < left / right < 1 / 11.0


def test_strays_keep_the_median_weight():
    """Outliers far from the skin have almost no neighbours, so their ratio would be huge; they
    get the median weight instead and stay a small share of the draw."""
    rng = np.random.default_rng(3)
    X = _sheet(4000, rng)
    strays = np.column_stack([rng.uniform(0, 1, 100), rng.uniform(0, 1, 100), rng.uniform(0.3, 1.0, 100)])
    Xs = np.vstack([X, strays])
    idx, w = template_density_weights(Xs, X, rng)
    ws = w[idx >= len(X)]
    assert np.allclose(ws, np.median(w[idx < len(X)]))
    drawn = idx[weighted_draw(w, 600, rng)]
    assert np.mean(drawn >= len(X)) < 2.0 * len(strays) / len(Xs)


def test_a_large_scan_is_judged_on_a_subset():
    rng = np.random.default_rng(4)
    X = _sheet(20000, rng)
    idx, w = template_density_weights(X, _sheet(3000, rng), rng)
    assert len(idx) == 8000 and len(np.unique(idx)) == 8000 and idx.max() < len(X)
    assert np.all(w > 0) and abs(w.mean() - 1.0) < 1e-9


def test_weighted_draw_takes_distinct_points_in_proportion():
    rng = np.random.default_rng(5)
    w = np.r_[np.zeros(500), np.ones(500)]
    d = weighted_draw(w, 200, rng)
    assert len(d) == 200 and len(np.unique(d)) == 200 and np.all(np.diff(d) > 0)
    assert d.min() >= 500                                  # weight 0: never drawn
    np.testing.assert_array_equal(weighted_draw(np.ones(50), 80, rng), np.arange(50))


def test_the_paper_preset_and_uniform_draw_as_before():
    assert Options().cpd_sampling == "template"
    assert Options.paper().cpd_sampling == "uniform"


def test_an_unknown_draw_is_refused_clearly(template_2k):
    V, F, lm = template_2k
    with pytest.raises(InputError, match="cpd_sampling must be 'template' or 'uniform'"):
        predict_landmarks(V, lm, V, template_faces=F, cpd_sampling="curvature")


def test_a_cloud_is_fitted_closer_with_the_templates_density(standard_dir, template_5k):
    """case_001, a 5000-point cloud drawn evenly over the skin: with the CPD's points drawn
    uniformly its landmarks are 3.59 mm off (seeds 1, 2: 3.56, 3.83); drawn where the 5k
    template's vertices crowd (its toes, its heel's curve) 2.74 (3.06, 2.69)."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_001")
    assert m.faces is None
    err = {}
    for how in ("template", "uniform"):
        r = predict_landmarks(V, lm, m.vertices, template_faces=F, cpd_sampling=how)
        err[how] = landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0]
    assert err["template"] < 3.2
    assert err["uniform"] > err["template"] + 0.5
