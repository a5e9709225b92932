"""A scan sampled much more densely in places (core.scan_density): the pose stages see it through
an evener subset, and evenly sampled scans are left as they were."""
import numpy as np
import pytest

from footlandmarks.core import Options, predict_landmarks
from footlandmarks.core.geometry import normalizing_similarity
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.core.scan_density import even_density, kept_index, neighbour_counts, unevenness
from footlandmarks.scan_defects import cut_ankle, resampled_unevenly
from tests.conftest import load_case


def _case(standard_dir, template_5k, case_id, kind, n=8000, seed=0):
    _, _, lm = template_5k
    m, truth = load_case(standard_dir, case_id)
    return resampled_unevenly(m.vertices, m.faces, truth["landmarks"], lm, kind, n, seed), truth


def _normalised(X):
    return normalizing_similarity(X).apply(X)


@pytest.mark.parametrize("case_id", ["case_004", "case_007"])
def test_evenly_sampled_clouds_read_even(standard_dir, template_5k, case_id):
    X, _ = _case(standard_dir, template_5k, case_id, "even")
    assert even_density(_normalised(X), np.random.default_rng(0)) is None


def test_a_mesh_is_fitted_as_it_is_however_its_vertices_crowd(standard_dir, template_5k):
    """A mesh's vertices crowd where its meshing put them: case_007's decimated mesh (denser
    where it curves) cut 10 cm up and closed by a cap reads 3.0 (uneven from 2.5), but its pose
    stages did better on meshes as they are (docs/method-notes.md), so the answer is the one
    without even_density."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_007")
    X, FX = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.10, cap=True)
    assert FX is not None
    assert even_density(_normalised(X), np.random.default_rng(0)) is not None
    a, b = (predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, even_density=on)
            for on in (True, False))
    assert np.array_equal(a.landmark_array, b.landmark_array)


def test_dense_patches_are_thinned_to_the_rest_and_strays_keep_their_share(standard_dir, template_5k):
    X, _ = _case(standard_dir, template_5k, "case_005", "patches")
    rng = np.random.default_rng(3)
    lo, hi = X.min(axis=0) - 0.02, X.max(axis=0) + 0.02
    strays = rng.uniform(lo, hi, (240, 3))                       # 3 % outliers in the scan's box
    Xs = np.vstack([X, strays])
    Xn = _normalised(Xs)
    before, _ = unevenness(neighbour_counts(Xn))
    found = even_density(Xn, np.random.default_rng(0))
    assert found is not None and before > 4.0
    idx = found.idx
    after, _ = unevenness(neighbour_counts(Xn[idx]))
    assert after < 0.5 * before
    share_before = len(strays) / len(Xs)
    share_after = np.mean(idx >= len(X))
    assert share_after < 2.0 * share_before                      # not raised to half a foot's weight
    assert len(idx) >= 1000
    assert len(np.unique(idx)) == len(idx) and idx.max() < len(Xs)


def test_the_evener_subset_never_drops_below_its_minimum():
    """A flat strip of a foot's length, one half 10x denser than the other: thinned to the sparse
    half's density it would keep about 600 points; it keeps at least MIN_KEPT (1000)."""
    rng = np.random.default_rng(0)
    sparse = rng.uniform([-0.5, -0.2, 0.0], [0.0, 0.2, 0.0], (300, 3))     # a unit-length frame
    dense = rng.uniform([0.0, -0.2, 0.0], [0.5, 0.2, 0.0], (3000, 3))
    found = even_density(np.vstack([sparse, dense]), np.random.default_rng(1))
    assert found is not None
    idx = found.idx
    assert 900 <= len(idx) <= 1300                   # the expectation is 1000: a random draw
    assert np.mean(idx < 300) > 0.2                  # the sparse half: 9 % of the points before
    # the weights: 1 on the sparse half (away from the dense one's reach), on the dense one about
    # 1/10 raised to keep MIN_KEPT: (1000 - 300) / 3000
    assert np.mean(found.weight[:300][sparse[:, 0] < -0.1] == 1.0) > 0.95    # bar a corner's strays
    assert 0.18 < np.median(found.weight[300:]) < 0.28


def test_kept_index_maps_a_subset_through_a_mask():
    keep = np.array([True, False, True, True, False, True])
    idx = np.array([0, 1, 3, 5])
    assert kept_index(idx, keep).tolist() == [0, 2, 3]           # rows 0, 3, 5 of the kept four
    assert (np.flatnonzero(keep)[kept_index(idx, keep)] == idx[keep[idx]]).all()


def test_the_paper_preset_takes_the_scan_as_it_is():
    assert Options().even_density and not Options.paper().even_density


def test_a_scan_with_dense_patches_keeps_its_pose(template_5k, standard_dir):
    """case_010's mesh drawn as 8000 bare points with six patches up to 16x denser than the rest:
    the CPDs' random subsets fell mostly on the patches, and the pose chosen on them was off
    (7.14 mm, the affine CPD's points drawn uniformly); through the evener subset it is found:
    2.67 mm. The affine CPD's points drawn with the template's density (the default,
    core.cpd_sampling) even that stage out by themselves (2.99 without the subset), and
    both together score 2.38."""
    V, F, lm = template_5k
    X, truth = _case(standard_dir, template_5k, "case_010", "patches")
    err = {}
    for on, how in ((True, "uniform"), (False, "uniform"), (True, "template")):
        r = predict_landmarks(V, lm, X, template_faces=F, even_density=on, cpd_sampling=how)
        err[on, how] = landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0]
    assert err[True, "uniform"] < 5.0
    assert err[False, "uniform"] > err[True, "uniform"] + 2.0
    assert err[True, "template"] < 3.5


def test_the_uneven_draws_lie_on_the_foot_and_are_as_dense_as_asked(standard_dir, template_5k):
    """scan_defects.resampled_unevenly (behind tools/scan_defects.py density): points on the
    case's surface (0.3 mm of noise), and the step's dense side as many times denser as asked."""
    from scipy.spatial import cKDTree
    from footlandmarks.scan_defects import upright
    _, _, lm = template_5k
    m, truth = load_case(standard_dir, "case_004")
    g = truth["landmarks"]
    even = resampled_unevenly(m.vertices, m.faces, g, lm, "even", 8000, 0)
    assert even.shape == (8000, 3)
    assert np.median(cKDTree(m.vertices).query(even)[0]) < 0.003        # by the vertices, 2-3 mm apart
    step = resampled_unevenly(m.vertices, m.faces, g, lm, "step", 8000, 0, ratio=10.0)
    Xt, St = upright(m.vertices, g, lm)[0], upright(step, g, lm)[0]
    mid = 0.5 * (Xt[:, 1].min() + Xt[:, 1].max())
    ev = upright(even, g, lm)[0]
    # per unit area (the even draw's share of each side), the dense side's points against the other's
    share = np.mean(ev[:, 1] > mid)
    ratio = (np.mean(St[:, 1] > mid) / share) / (np.mean(St[:, 1] <= mid) / (1 - share))
    assert 8.0 < ratio < 12.5
    with pytest.raises(ValueError, match="kind must be one of"):
        resampled_unevenly(m.vertices, m.faces, g, lm, "stripes")
