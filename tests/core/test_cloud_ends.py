"""A bare point cloud cut short at the toes or the heel (core.cloud_ends): its end is a wall,
whose last ring stands for a mesh's open edge."""
import numpy as np
import pytest

from footlandmarks.core import predict_landmarks
from footlandmarks.core.cloud_ends import cut_ends
from footlandmarks.core.correspondences import TargetSurface
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.scan_defects import add_noise, cut_end
from tests.conftest import load_case


def ellipsoid_cloud(n=6000, seed=0, outliers=0):
    """Points on an ellipsoid 1 x 0.4 x 0.3 long along x (a foot's proportions, rounded ends),
    spread about evenly over its area, and `outliers` uniform in its box."""
    rng = np.random.default_rng(seed)
    abc = np.array([0.5, 0.2, 0.15])
    P = rng.normal(size=(8 * n, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    # keep each direction in proportion to the area it maps to (the ellipsoid's normal's length)
    g = np.linalg.norm(P / abc, axis=1) * abc.prod()
    P = P[rng.random(len(P)) < g / g.max()][:n] * abc
    if outliers:
        P = np.vstack([P, rng.uniform(-abc, abc, (outliers, 3)) * 1.1])
    return P


def ends_of(P):
    t = TargetSurface.build(P, border=True)
    return cut_ends(P, t.normals, t.border.neighbours, t.spacing, np.array([1.0, 0.0, 0.0])), t.spacing


@pytest.mark.parametrize("outliers", [0, 300])
def test_a_cloud_with_round_ends_has_no_cut_end(outliers):
    assert ends_of(ellipsoid_cloud(outliers=outliers))[0] is None


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_an_end_cut_square_off_is_found_and_its_ring_is_the_cut(sign):
    """The section 0.15 in from one end (its walls within 25-35 degrees of the axis): found at
    that end only, the ring on the cut's plane and going most of the way round it."""
    P = ellipsoid_cloud()
    P = P[sign * P[:, 0] <= 0.35]
    found, spacing = ends_of(P)
    assert found is not None
    ring, ends = found
    assert ends == [sign]
    h = sign * P[:, 0]
    assert (h[ring] > 0.35 - 3 * spacing).all()               # on the cut, nowhere else
    last = h > 0.35 - spacing                                  # the section's last row of points
    assert ring[last].mean() > 0.7
    # going round: the ring's points leave no wide angular gap about the axis
    a = np.sort(np.arctan2(P[ring, 2], P[ring, 1]))
    assert np.degrees(np.diff(np.r_[a, a[0] + 2 * np.pi]).max()) < 45


def test_an_end_cut_through_outliers_is_still_told():
    P = ellipsoid_cloud(outliers=300)
    found, _ = ends_of(P[P[:, 0] <= 0.35])
    assert found is not None and found[1] == [1.0]


@pytest.mark.parametrize("end, length, landmark, bound, tip", [("toes", 0.02, "big_toe_tip", 3.9, 9.0),
                                                                ("heel", 0.03, "heel", 4.2, 10.0)])
def test_a_cloud_cut_short_at_one_end_keeps_the_template_s_length_there(template_5k, standard_dir, end,
                                                                        length, landmark, bound, tip):
    """case_007's vertices without their faces, 2 cm off the toes / 3 cm off the heel: the
    template past the cut pairs with nothing, and its end is extrapolated (and flagged) instead
    of pulled back onto the cut's last ring. Measured: toes 3.25 mm, the big toe's tip 4.4 (4.61
    and 15.5 without cut_ends); heel 3.09, the heel 3.4 (5.50 and 19.0)."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_007")
    X, _ = cut_end(m.vertices, m.faces, truth["landmarks"], lm, length, end)
    r = predict_landmarks(V, lm, X, template_faces=F)
    err, per = landmark_error(r.landmarks, truth["landmarks"], 1000.0)
    assert err < bound and per[landmark] < tip
    assert not r.landmark_in_scan[landmark]


@pytest.mark.parametrize("case, tip", [("case_037", 10.0), ("case_016", 12.0)])
def test_a_random_cloud_cut_short_at_the_toes_is_found(template_5k, standard_dir, case, tip):
    """Random-sampled clouds 3 cm off the toes whose wall did not read as one.

    case_037: the template's principal axis at the rigid pose leans 12-22 degrees off the
    section, so the end's band across that axis held too little of the wall (0.45 facing across)
    and the cut was missed: the template's toes pulled onto the last ring, 7.17 mm, the big toe's
    tip 31.7. Along the ring's own plane the band is wall: found, 3.18 mm, the tip 4.8, flagged.

    case_016: its normals scatter so that the band faced across the axis at 0.26 (0.47 along the
    ring's plane), under the half a wall needs: missed, 8.37 mm, the tip 26.2. The band spans 0.47
    of the cloud's width across its plane (a round end's cap at most 0.32): a section, found;
    3.53 mm, the tip 7.9, flagged."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, case)
    assert m.faces is None
    X, _ = cut_end(m.vertices, None, truth["landmarks"], lm, 0.03, "toes")
    r = predict_landmarks(V, lm, X, template_faces=F)
    err, per = landmark_error(r.landmarks, truth["landmarks"], 1000.0 if truth["units"] == "m" else 1.0)
    assert not r.landmark_in_scan["big_toe_tip"]
    assert err < 4.5 and per["big_toe_tip"] < tip


def test_a_noisy_whole_cloud_is_not_read_as_cut_by_its_span(template_5k, standard_dir):
    """case_004's vertices with 3 mm of noise: the noise leaves points with nothing ahead at both
    ends, their plane tilts at random, and a band along a tilted plane spans a round end too
    (0.75 of the width). Read as cut there, the template's heel was left out and the fit went
    5.06 mm off; the span is only trusted on a smooth cloud: 2.74 mm, as before it."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_004")
    X = add_noise(m.vertices, 0.003)
    r = predict_landmarks(V, lm, X, template_faces=F)
    err, _ = landmark_error(r.landmarks, truth["landmarks"], 1000.0 if truth["units"] == "m" else 1.0)
    assert err < 3.5
    assert all(r.landmark_in_scan.values())
