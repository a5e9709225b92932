"""Calibrating a template's landmarks from annotated scans (core/calibration.py, the CLI)."""
import json
import os
from types import SimpleNamespace

import numpy as np
import pytest

from footlandmarks.core.calibration import (calibrate, local_map, shrunk_means,
                                            template_offsets)
from footlandmarks.core.errors import InputError
from footlandmarks.core.geometry import rotation_about
from footlandmarks.core.meshio import write_ply


def test_the_mean_offset_is_kept_as_far_as_the_cases_agree():
    rng = np.random.default_rng(0)
    same = np.tile([1.0, -2.0, 0.5], (6, 1))
    scattered = np.array([[1, 0, 0], [-1, 0, 0], [0, 2, 0], [0, -2, 0.0]])
    noisy = same + rng.normal(scale=1.0, size=same.shape)
    shift, share = shrunk_means({"agree": same, "scatter": scattered, "noisy": noisy,
                                 "once": same[:1]})
    assert share["agree"] == 1.0 and np.allclose(shift["agree"], same[0])
    assert np.allclose(shift["scatter"], 0)          # cases scattered around nothing: not moved
    assert 0 < share["noisy"] < 1 and np.allclose(shift["noisy"], noisy.mean(0) * share["noisy"])
    assert share["once"] == 0.0 and np.allclose(shift["once"], 0)   # one case: no spread known
    # nothing but scatter anywhere: nothing moves
    shift, share = shrunk_means({"a": scattered, "b": -scattered})
    assert max(share.values()) == 0.0 and np.allclose(shift["a"], 0)


def test_one_landmark_alone_is_positive_part_james_stein():
    O = np.array([1.0, 0.2, -0.3]) + np.random.default_rng(1).normal(scale=0.5, size=(5, 3))
    m = O.mean(0)
    js = max(1 - O.var(0, ddof=1).sum() / len(O) / (m @ m), 0.0)
    shift, share = shrunk_means({"heel": O})
    assert share["heel"] == pytest.approx(js) and np.allclose(shift["heel"], js * m)


def test_a_landmark_that_agrees_keeps_more_than_one_that_scatters():
    """The spread of the true offsets is pooled over the landmarks; each keeps its mean by its
    own noise: of two equal means the noisier is shrunk more."""
    rng = np.random.default_rng(2)
    base = {n: rng.normal(size=3) for n in "abcdef"}
    tight = {n: base[n] + rng.normal(scale=0.1, size=(4, 3)) for n in base}
    tight["loose"] = base["a"] + rng.normal(scale=1.5, size=(4, 3))
    _, share = shrunk_means(tight)
    assert share["loose"] < 0.8 * min(share[n] for n in base)


def _shift_errors(true, sd, n, draws=300, seed=3):
    """Mean |shift - true| per landmark over random draws of n cases with noise sd."""
    rng = np.random.default_rng(seed)
    names = [f"l{i}" for i in range(len(true))]
    err = np.zeros(len(true))
    for _ in range(draws):
        O = true + rng.normal(scale=sd / np.sqrt(3), size=(n, len(true), 3))
        shift, _ = shrunk_means({nm: O[:, i] for i, nm in enumerate(names)})
        err += [np.linalg.norm(shift[nm] - true[i]) for i, nm in enumerate(names)]
    return err / draws


def _james_stein_errors(true, sd, n, draws=300, seed=3):
    rng = np.random.default_rng(seed)
    err = np.zeros(len(true))
    for _ in range(draws):
        O = true + rng.normal(scale=sd / np.sqrt(3), size=(n, len(true), 3))
        m = O.mean(0)
        share = np.clip(1 - O.var(0, ddof=1).sum(-1) / n / (m * m).sum(-1), 0, 1)
        err += np.linalg.norm(m * share[:, None] - true, axis=1)
    return err / draws


def test_one_landmark_annotated_differently_leaves_the_others_nearly_still():
    """An annotator who differs on the heel alone: the heel is corrected, the eleven others
    (no true offset) pick up little of the heel's spread (0.33 mm; pooling it fully: 0.7)."""
    true = np.zeros((12, 3))
    true[5] = [7.0, 0.0, 0.0]
    err = _shift_errors(true, sd=2.0, n=5)
    assert err[5] < 1.2 and np.delete(err, 5).mean() < 0.45


def test_with_few_scans_the_pooled_spread_steadies_every_landmark():
    """Every landmark off by a similar amount (footbench's kind of offset), three scans: less
    error than each landmark shrunk on its own evidence."""
    true = np.random.default_rng(4).normal(size=(12, 3)) * 1.2
    assert _shift_errors(true, sd=2.5, n=3).mean() < 0.97 * _james_stein_errors(true, sd=2.5, n=3).mean()


def _similarity_part(M):
    """The closest rotation times scale to M (what a rigid stage would have found)."""
    U, S, Wt = np.linalg.svd(M)
    return SimpleNamespace(s=float(S.mean()), R=U @ Wt)


def test_an_offset_goes_back_through_the_fits_local_map(template_5k):
    """Under a known affine fit, the scan's error maps back to the template offset that made
    it (to the ridge's 1 %)."""
    V, _, L = template_5k
    M = rotation_about(np.array([0.3, 1.0, 0.2]), 0.7) @ np.diag([1.1, 0.9, 1.05]) * 1000
    t = np.array([5.0, -3.0, 200.0])

    def warp(P):
        return P @ M.T + t
    assert np.allclose(local_map(V, warp(V), L["heel"], prior=M), M)
    delta = {n: np.array([0.004, -0.002, 0.001]) * (i + 1) for i, n in enumerate(L)}
    fit = SimpleNamespace(landmarks={n: warp(p) for n, p in L.items()}, deformed_vertices=warp(V),
                          transform=_similarity_part(M))
    truth = {n: warp(L[n] + delta[n]) for n in L if n != "arch2"}     # one landmark not marked
    got = template_offsets(V, L, fit, truth)
    assert set(got) == set(L) - {"arch2"}
    assert max(np.linalg.norm(got[n] - delta[n]) / np.linalg.norm(delta[n]) for n in got) < 0.03


def test_a_flat_patch_has_a_map_too():
    """On a flat patch the vertices say nothing along the normal: that direction follows the
    rigid stage, and offsets in the plane come back."""
    g = np.linspace(-0.02, 0.02, 21)
    V = np.array([[x, y, 0.0] for x in g for y in g])
    R = rotation_about(np.array([1.0, 2.0, 0.5]), 1.1)
    M = 900 * R @ np.diag([1.1, 0.95, 1.0])
    A = local_map(V, V @ M.T, np.zeros(3), prior=900 * R)
    assert np.all(np.isfinite(A)) and abs(np.linalg.det(A)) > 0
    assert np.allclose(A[:, :2], M[:, :2], rtol=0.02, atol=0.02 * 900)
    assert np.allclose(A[:, 2], 900 * R[:, 2], atol=1e-6 * 900)
    fit = SimpleNamespace(landmarks={"p": np.zeros(3)}, deformed_vertices=V @ M.T,
                          transform=SimpleNamespace(s=900.0, R=R))
    got = template_offsets(V, {"p": np.zeros(3)}, fit, {"p": M @ [0.003, -0.001, 0.0]})
    assert np.linalg.norm(got["p"] - [0.003, -0.001, 0.0]) < 0.02 * 0.0032


def _posed(V, k):
    """The template in another pose and scale, as a scan would come (millimetres)."""
    R = rotation_about(np.array([0.2, 0.3, 1.0]), 0.9 * k + 0.4)
    s = 1000 * (1.0 + 0.04 * k)
    t = np.array([30.0 * k, -50.0, 12.0])
    return lambda P: s * P @ R.T + t


@pytest.fixture(scope="module")
def convention(template_5k):
    """An annotator who puts the heel 7 mm from the template's heel along its surface, on
    three scans of the template posed and scaled."""
    V, F, L = template_5k
    d = np.linalg.norm(V - L["heel"], axis=1)
    other_heel = V[np.argmin(np.abs(d - 0.007))]
    cases = []
    for k in range(3):
        warp = _posed(V, k)
        truth = {n: warp(p) for n, p in L.items()}
        truth["heel"] = warp(other_heel)
        cases.append((f"scan_{k}", warp(V), F, truth))
    return other_heel, cases


def test_calibration_learns_an_annotators_convention(template_5k, convention):
    V, F, L = template_5k
    other_heel, cases = convention
    cal = calibrate(V, L, cases, template_faces=F)
    assert cal.used == ["scan_0", "scan_1", "scan_2"] and cal.left_out == []
    assert np.linalg.norm(cal.landmarks["heel"] - other_heel) < 0.0015       # 1.5 mm of 7
    assert abs(cal.moved["heel"] - 0.007) < 0.0015 and cal.shrink["heel"] > 0.8
    for n in L:
        if n != "heel":
            assert cal.moved[n] < 0.0008, n                    # the others stay put
    assert np.mean(list(cal.estimated_errors.values())) < 0.5 * np.mean(list(cal.case_errors.values()))
    assert all(np.isfinite(p).all() for p in cal.landmarks.values())
    assert np.allclose(L["heel"], template_5k[2]["heel"])       # the caller's landmarks untouched
    assert len(cal.warnings) == 1 and "3 scans only" in cal.warnings[0]   # few scans: said so


def test_enough_scans_bring_no_warning(template_5k, convention, monkeypatch):
    import footlandmarks.core.calibration as calibration
    V, F, L = template_5k
    monkeypatch.setattr(calibration, "FEW_SCANS", 3)
    assert calibrate(V, L, convention[1], template_faces=F).warnings == []


def test_a_case_whose_fit_failed_is_not_learnt_from(template_5k, convention):
    V, F, L = template_5k
    other_heel, cases = convention
    name, X, FX, truth = cases[0]
    wrong = {n: p + np.array([90.0, 0, 0]) for n, p in truth.items()}   # 9 cm off: not this foot
    cal = calibrate(V, L, [*cases, ("misfit", X, FX, wrong)], template_faces=F)
    assert [c for c, _ in cal.left_out] == ["misfit"] and "fit failed" in cal.left_out[0][1]
    assert np.linalg.norm(cal.landmarks["heel"] - other_heel) < 0.0015
    # a worse annotation than the others is still one: 3x the typical case, but a few mm
    sloppy = dict(truth, toe2_tip=truth["toe2_tip"] + np.array([0.0, 25.0, 0.0]))
    cal = calibrate(V, L, [*cases, ("sloppy", X, FX, sloppy)], template_faces=F)
    assert cal.left_out == [] and "sloppy" in cal.used


def test_a_scan_it_cannot_register_is_left_out_with_the_reason(template_5k, convention):
    V, F, L = template_5k
    _, cases = convention
    tiny = ("three_points", np.eye(3), None, cases[0][3])
    cal = calibrate(V, L, [*cases, tiny], template_faces=F)
    assert [c for c, _ in cal.left_out] == ["three_points"] and "point" in cal.left_out[0][1]
    assert cal.used == ["scan_0", "scan_1", "scan_2"]


def test_malformed_annotations_name_their_scan(template_5k, convention):
    from footlandmarks.core.errors import LandmarkError
    V, F, L = template_5k
    _, cases = convention
    name, X, FX, truth = cases[1]
    bad = dict(truth, heel=[np.nan, 0.0, 0.0])
    with pytest.raises(LandmarkError, match="scan_1"):
        calibrate(V, L, [cases[0], (name, X, FX, bad)], template_faces=F)


def test_too_few_usable_cases_is_a_clear_error(template_5k, convention):
    V, F, L = template_5k
    _, cases = convention
    with pytest.raises(InputError, match="at least two annotated scans"):
        calibrate(V, L, cases[:1], template_faces=F)
    unnamed = [(c, X, FX, {"somewhere": p["heel"]}) for c, X, FX, p in cases[:2]] + [
        ("blank", cases[2][1], cases[2][2], {})]
    with pytest.raises(InputError, match="names none of the template's landmarks"):
        calibrate(V, L, unnamed, template_faces=F)


def test_the_command_writes_a_landmark_file_the_template_takes(tmp_path, template_5k, convention,
                                                               capsys):
    from footlandmarks.__main__ import main
    from footlandmarks.core.landmarks import read_landmarks
    V, F, L = template_5k
    other_heel, cases = convention
    write_ply(str(tmp_path / "template.ply"), V, F)
    with open(tmp_path / "template.json", "w") as f:
        json.dump({"landmarks": {n: p.tolist() for n, p in L.items()}}, f)
    scans = tmp_path / "scans"
    scans.mkdir()
    for name, X, FX, truth in cases:
        write_ply(str(scans / f"{name}.ply"), X, FX)
        with open(scans / f"{name}.json", "w") as f:
            json.dump({"landmarks": {n: np.asarray(p).tolist() for n, p in truth.items()}}, f)
    write_ply(str(scans / "unmarked.ply"), cases[0][1], cases[0][2])     # no landmarks beside it
    out = tmp_path / "calibrated.json"
    args = ["calibrate", "--template", str(tmp_path / "template.ply"), "--landmarks",
            str(tmp_path / "template.json"), "--scans", str(scans), "--out", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "no landmark file beside 1 scan(s), left out: unmarked.ply" in text
    assert "heel" in text and "estimated with the calibrated ones" in text
    assert "warning: learnt from 3 scans only" in text
    got = read_landmarks(str(out))
    assert list(got) == list(L) and np.linalg.norm(got["heel"] - other_heel) < 0.0015
    assert json.load(open(out))["calibrated_from"] == ["scan_0", "scan_1", "scan_2"]
    os.remove(scans / "scan_1.json")
    os.remove(scans / "scan_2.json")
    assert main(args) == 2
    assert "at least two scans with their landmarks" in capsys.readouterr().err


def test_progress_is_reported_per_scan_and_a_raise_in_it_stops(template_5k, convention):
    V, F, L = template_5k
    _, cases = convention
    seen = []
    calibrate(V, L, cases[:2], template_faces=F, progress=lambda f, st: seen.append((f, st)))
    fr = [f for f, _ in seen]
    assert fr == sorted(fr) and 0 <= fr[0] and fr[-1] <= 1 and fr[-1] > 0.9
    assert seen[0][1] == "scan_0: starting" and any(st.startswith("scan_1: ") for _, st in seen)

    class Stop(Exception):
        pass

    def stop(f, stage):
        if f > 0.5:
            raise Stop()
    with pytest.raises(Stop):
        calibrate(V, L, cases[:2], template_faces=F, progress=stop)
