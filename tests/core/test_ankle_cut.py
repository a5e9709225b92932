"""core.ankle_cut on its own: where a scan cut lower than the template ends, and its cap."""
import numpy as np

import pytest

from footlandmarks.core.ankle_cut import CUT_BELOW, find_cut, template_lid
from footlandmarks.core.geometry import normalizing_similarity
from footlandmarks.core.measurements import foot_frame
from footlandmarks.scan_defects import cut_ankle


def _working(template_2k):
    """The 2k template and its landmarks in its normalised frame (the api's working frame), and up."""
    V, F, lm = template_2k
    n = normalizing_similarity(V)
    names = list(lm)
    L = n.apply(np.array([lm[k] for k in names]))
    Vw = n.apply(V)
    return Vw, F, names, L, foot_frame(dict(zip(names, L)), Vw).up


def _lid(Vw, up, height, spacing=0.01):
    """A flat disk of points across the template at `height` along up (a scanner's cap)."""
    a = np.cross(up, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    h = Vw @ up
    ring = Vw[np.abs(h - height) < 0.01]
    c = ring.mean(axis=0) - ((ring.mean(axis=0) @ up) - height) * up
    r = 0.8 * np.median(np.linalg.norm(ring - c - np.outer((ring - c) @ up, up), axis=1))
    g = np.stack(np.meshgrid(np.arange(-r, r, spacing), np.arange(-r, r, spacing)), -1).reshape(-1, 2)
    g = g[np.linalg.norm(g, axis=1) < r]
    return c + g[:, :1] * a + g[:, 1:] * b


def test_a_scan_as_tall_as_the_template_has_no_cut(template_2k):
    Vw, F, names, L, _ = _working(template_2k)
    assert find_cut(Vw, names, L, Vw.copy(), F) is None


def test_the_template_above_a_lower_scan_is_left_out_and_its_cap_found(template_2k):
    Vw, F, names, L, up = _working(template_2k)
    h = Vw @ up
    cut = h.min() + 0.6 * np.ptp(h)
    below = h <= cut
    lid = _lid(Vw, up, cut)
    X = np.vstack([Vw[below], lid])                 # bare points: normals are estimated
    found = find_cut(Vw, names, L, X)
    assert found is not None and abs(found.below_top - 0.4 * np.ptp(h)) < 0.02
    top = np.percentile(X @ up, 99.8)
    assert np.array_equal(found.template_kept, h <= top - CUT_BELOW)
    assert found.template_kept.sum() < below.sum()  # the rim below the cut is left out too
    cap = found.scan_cap
    n_foot = int(below.sum())
    assert cap is not None and cap[n_foot:].mean() > 0.95 and cap[:n_foot].mean() < 0.05
    open_cut = find_cut(Vw, names, L, Vw[below], None)
    assert open_cut is not None and (open_cut.scan_cap is None or open_cut.scan_cap.sum() < 30)


def test_a_template_without_its_foot_frame_landmarks_is_never_cut(template_2k):
    Vw, F, names, L, up = _working(template_2k)
    h = Vw @ up
    X = Vw[h <= h.min() + 0.5 * np.ptp(h)]
    keep = [i for i, n in enumerate(names) if n != "heel"]
    assert find_cut(Vw, [names[i] for i in keep], L[keep], X) is None


def test_the_find_template_has_no_lid_of_its_own(template_2k, template_5k):
    # its ankle is closed, rounded: a scan as tall is never cropped at it
    for V, F, lm in (template_2k, template_5k):
        names = list(lm)
        L = np.array([lm[k] for k in names])
        assert template_lid(V, F, names, L) is None
        assert template_lid(V, None, names, L) is None          # bare points: normals estimated


@pytest.mark.parametrize("faces", [True, False])
def test_a_template_cut_and_capped_at_its_ankle_has_its_lid_found(template_2k, faces):
    # a scan annotated as a template keeps its scanner's cut and lid (the in-store scans': 10 cm)
    V, F, lm = template_2k
    names = list(lm)
    L = np.array([lm[k] for k in names])
    P, FP = cut_ankle(V, F if faces else None, lm, lm, 0.10, cap=True)
    n_foot = int(((V - V.min(axis=0)) @ np.array([0.0, 0.0, 1.0]) <= 0.10).sum())
    lid = template_lid(P, FP, names, L)
    assert lid is not None and len(lid) == len(P)
    assert lid[n_foot:].mean() > 0.95 and lid[:n_foot].mean() < 0.02
    opened, FO = cut_ankle(V, F if faces else None, lm, lm, 0.10, cap=False)
    assert template_lid(opened, FO, names, L) is None           # an open rim is no lid
