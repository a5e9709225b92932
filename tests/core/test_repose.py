"""A fit that bends the template far more than feet bend is done again from the rigid stage's
other poses, and the least bent kept (Options.repose_bending, api._repose): what saves a foot
pointed down, whose likeliest CPD pose is turned end to end."""
import numpy as np
import pytest

import footlandmarks.core.api as api
from footlandmarks.core import Options, predict_landmarks
from footlandmarks.core.geometry import Similarity, normalizing_similarity, rotation_about
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.core.rigid import symmetric_fit_score
from footlandmarks.core.rigid_stage import SAME_POSE, other_poses
from tests.conftest import load_case

END_TO_END = Similarity(1.0, rotation_about(np.array([0.0, 0.0, 1.0]), np.pi), np.zeros(3))


def end_to_end_first(monkeypatch):
    """The rigid stage keeps its pose turned end to end about the template's up axis (as it
    does on strongly plantarflexed feet): heel where the toes are."""
    real = api.rigid_stage

    def wrong(Xn, Vn, opts, method, rng, polish=None, poses=None, even=None):
        T, mirrored, margin, sigma2 = real(Xn, Vn, opts, method, rng, polish, poses, even)
        T = T.compose(END_TO_END)
        if poses is not None:                       # and its distance to the scan with it
            poses[mirrored] = (T, symmetric_fit_score(T.apply(Vn[::3]), Xn))
        return T, mirrored, margin, sigma2
    monkeypatch.setattr(api, "rigid_stage", wrong)


def test_a_pose_turned_end_to_end_is_found_again_by_the_bending(standard_dir, template_5k, monkeypatch):
    V, F, lm = template_5k
    mesh, truth = load_case(standard_dir, "case_001")
    g = {k: np.asarray(v) for k, v in truth["landmarks"].items()}
    plain = predict_landmarks(V, lm, mesh.vertices, template_faces=F, target_faces=mesh.faces)
    assert plain.repose == "" and "repose" not in plain.stage_seconds      # a foot's fit: not needed
    end_to_end_first(monkeypatch)
    # the cut rounds and the leg's crop left out: they look at the wrong pose in their own ways
    kw = dict(template_faces=F, target_faces=mesh.faces, match_cut=False, crop_leg=False)
    stuck = predict_landmarks(V, lm, mesh.vertices, repose_bending=None, **kw)
    found = predict_landmarks(V, lm, mesh.vertices, **kw)
    assert stuck.bending > Options().repose_bending and stuck.repose == ""
    assert landmark_error(stuck.landmarks, g, 1000.0)[0] > 30.0
    assert found.repose == "kept" and found.bending < Options().repose_bending
    assert landmark_error(found.landmarks, g, 1000.0)[0] < 5.0
    assert landmark_error(found.landmarks, plain.landmarks, 1000.0)[0] < 2.0
    assert "repose" in found.stage_seconds
    assert any("other rigid poses were fitted" in w for w in found.warnings)
    assert found.summary()["repose"] == "kept"


def test_the_other_poses_are_unlike_the_kept_one_and_each_other(template_5k):
    """Every pose returned lies SAME_POSE or more from the kept one and from the others of its
    side, best (closest to the scan) first; the scan's true pose is the best one found when the
    kept pose is another, and the kept one's distance is measured on the same points."""
    V, _, _ = template_5k
    S = Similarity(1.1, rotation_about(np.array([0.3, -1.0, 0.5]), 2.2), np.array([0.2, 0.1, -0.3]))
    X = S.apply(V)
    nv, nx = normalizing_similarity(V), normalizing_similarity(X)
    Vn, Xn = nv.apply(V), nx.apply(X)
    truth = nx.compose(S).compose(nv.inverse())          # Vn -> Xn
    kept = (truth.compose(END_TO_END), False)
    opts = Options(side="auto")
    kept_score, poses = other_poses(Xn, Vn, opts, np.random.default_rng(0), kept, 4)
    assert 1 <= len(poses) <= 4
    scores = [p[2] for p in poses]
    assert scores == sorted(scores)
    T, mirrored, score, sigma2 = poses[0]
    assert not mirrored and sigma2 > 0 and score < 0.2 * kept_score     # the truth fits, kept not
    assert np.mean(np.linalg.norm(T.apply(Vn) - truth.apply(Vn), axis=1)) < 0.005
    for i, (Ti, mi, _, _) in enumerate(poses):
        mine = [kept] if not mi else []
        mine += [(Tj, mj) for Tj, mj, _, _ in poses[:i] if mj == mi]
        for Tj, _ in mine:
            assert np.mean(np.linalg.norm(Ti.apply(Vn) - Tj.apply(Vn), axis=1)) > SAME_POSE


def test_a_fit_that_bends_but_fits_closely_is_not_fitted_again(standard_dir, template_5k,
                                                               monkeypatch):
    """Bending past repose_bending alone does not start the other poses (a template unlike the
    scan bends more everywhere): the rigid pose must fit poorly too (api.REPOSE_DISTANCE)."""
    V, F, lm = template_5k
    mesh, _ = load_case(standard_dir, "case_001")
    calls = []
    real = api._repose
    monkeypatch.setattr(api, "_repose", lambda *a, **k: calls.append(1) or real(*a, **k))
    r = predict_landmarks(V, lm, mesh.vertices, template_faces=F, target_faces=mesh.faces,
                          repose_bending=0.01)
    assert r.bending > 0.01 and r.repose == "" and calls == []


def test_repose_bending_is_checked():
    with pytest.raises(ValueError, match="repose_bending"):
        Options(repose_bending=0.0).validate()
    assert Options.paper().repose_bending is None


def test_two_touching_feet_are_cut_in_two_without_trying_other_poses(standard_dir, template_5k,
                                                                       monkeypatch):
    """One template over two touching feet bends far more than a foot's fit (0.4-0.5), but the
    cure is the cut between them, not another pose: the other poses' five seconds are spent
    only where the cut finds no two feet."""
    from footlandmarks.scan_defects import add_other_foot
    V, F, lm = template_5k
    mesh, truth = load_case(standard_dir, "case_000")
    other, other_truth = load_case(standard_dir, "case_001")
    g = {k: np.asarray(v) for k, v in truth["landmarks"].items()}
    og = {k: np.asarray(v) for k, v in other_truth["landmarks"].items()}
    X = add_other_foot(mesh.vertices, g, other.vertices, og, lm, 0.0)
    calls = []
    real = api._repose
    monkeypatch.setattr(api, "_repose", lambda *a, **k: calls.append(a[0].bending) or real(*a, **k))
    r = predict_landmarks(V, lm, X, template_faces=F)
    assert r.feet_in_scan == 2 and r.repose == "" and calls == []
    assert landmark_error(r.landmarks, g, 1000.0)[0] < 6.0


def test_poses_far_farther_from_the_scan_than_the_fits_own_are_not_fitted(standard_dir, template_5k,
                                                                         monkeypatch):
    """The other poses' graph fits (a second or more each) are made only for poses within
    api.REPOSE_CLOSER of the fit's own rigid distance: a template of another foot than the
    scan's bends past the gate on most scans and fits poorly in every pose, and no pose much
    farther than the first has won. Here the true pose (which wins when fitted, the first test)
    is made to look farther than that, so the end-to-end fit stays, with no further fit."""
    V, F, lm = template_5k
    mesh, _ = load_case(standard_dir, "case_001")
    end_to_end_first(monkeypatch)
    real_others, real_deformation, real_repose = api.other_poses, api._deformation, api._repose
    seen, fits, inside = [], [], []

    def far(*a, **k):
        kept_score, poses = real_others(*a, **k)
        seen.append((kept_score, [p[2] for p in poses]))
        return min(p[2] for p in poses) / (1.01 * api.REPOSE_CLOSER), poses
    monkeypatch.setattr(api, "other_poses", far)
    monkeypatch.setattr(api, "_deformation",
                        lambda *a, **k: (inside and fits.append(1)) or real_deformation(*a, **k))
    monkeypatch.setattr(api, "_repose",
                        lambda *a, **k: inside.append(1) or real_repose(*a, **k))
    r = predict_landmarks(V, lm, mesh.vertices, template_faces=F, target_faces=mesh.faces,
                          match_cut=False, crop_leg=False)
    assert len(seen) == 1 and min(seen[0][1]) < seen[0][0]      # the truth did fit closer
    assert r.repose == "dropped" and fits == [] and r.bending > Options().repose_bending
