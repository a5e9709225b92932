"""Real-world inputs: the other foot, other units, stray points, partial scans, not-a-foot."""
import numpy as np
import pytest

from footlandmarks.core import predict_landmarks
from footlandmarks.core.geometry import Similarity, rotation_about, sample_mesh_surface
from footlandmarks.core.landmarks import landmark_error
from footlandmarks.scan_defects import add_floor, add_leg, cut_ankle
from tests.conftest import load_case

FAST = dict(stiffness_schedule=(0.01, 0.1, 1.0), iterations=5)


def mirrored_case(standard_dir, cid):
    """A footbench left foot turned into a right foot (mirrored across its own x = 0 plane)."""
    m, truth = load_case(standard_dir, cid)
    flip = np.array([-1.0, 1.0, 1.0])
    lm = {n: np.array(p) * flip for n, p in truth["landmarks"].items()}
    return m.vertices * flip, lm


def test_right_foot_is_detected_and_named_right(template_2k, standard_dir):
    V, F, lm = template_2k
    X, truth = mirrored_case(standard_dir, "case_013")
    r = predict_landmarks(V, lm, X, template_faces=F, template_side="left", **FAST)
    assert r.side == "mirrored" and r.target_side == "right"
    assert np.linalg.det(r.transform.R) < 0
    err, per = landmark_error(r.landmarks, truth, 1000.0)
    assert err < 10.0, per                                   # medial stays medial on the right foot
    left = predict_landmarks(V, lm, load_case(standard_dir, "case_013")[0].vertices, template_faces=F,
                             template_side="left", **FAST)
    assert left.side == "same" and left.target_side == "left" and left.side_margin > 0.1


def test_side_can_be_forced(template_2k, standard_dir):
    V, F, lm = template_2k
    X, truth = mirrored_case(standard_dir, "case_014")
    r = predict_landmarks(V, lm, X, template_faces=F, side="mirrored", **FAST)
    assert r.side == "mirrored" and np.isnan(r.side_margin)
    assert landmark_error(r.landmarks, truth, 1000.0)[0] < 10.0


@pytest.mark.parametrize("factor", [1000.0, 100.0, 0.001])
def test_scan_in_other_units(template_2k, standard_dir, factor):
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_015")
    r = predict_landmarks(V, lm, m.vertices * factor, template_faces=F, **FAST)
    err = landmark_error(r.landmarks, {n: np.array(p) * factor for n, p in truth["landmarks"].items()},
                         1000.0 / factor)[0]
    assert err < 10.0
    assert any("larger" in w or "smaller" in w for w in r.warnings)


def test_stray_points_and_a_floor_pull_no_landmark_off(template_2k, standard_dir):
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_016")
    X = m.vertices
    rng = np.random.default_rng(0)
    lo, hi = X.min(0) - 0.02, X.max(0) + 0.02
    stray = rng.uniform(lo, hi, size=(len(X) // 10, 3))              # 10 % outliers
    clean = predict_landmarks(V, lm, X, template_faces=F, **FAST)
    noisy = predict_landmarks(V, lm, np.vstack([X, stray]), template_faces=F, **FAST)
    e_clean = landmark_error(clean.landmarks, truth["landmarks"], 1000.0)[0]
    e_noisy = landmark_error(noisy.landmarks, truth["landmarks"], 1000.0)[0]
    assert e_noisy < e_clean + 3.0, (e_clean, e_noisy)


def test_unseen_landmarks_are_flagged(template_2k, standard_dir):
    """Cut the front of the foot off the scan: the toe tips must say they are outside it.
    (Its fit is poor and its flat front end looks like a cap from the wrong pose: it once
    passed for an ankle cut, core.ankle_cut, and came out 91 mm off.)"""
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_017")
    X = m.vertices
    toes = np.array([truth["landmarks"][n] for n in ("big_toe_tip", "toe2_tip", "toe3_tip")]).mean(0)
    heel = np.array(truth["landmarks"]["heel"])
    axis = (toes - heel) / np.linalg.norm(toes - heel)
    keep = (X - heel) @ axis < 0.7 * np.linalg.norm(toes - heel)
    r = predict_landmarks(V, lm, X[keep], template_faces=F, **FAST)
    # the big and second toe tips lie well past the cut; toe3's tip, just past its edge, is
    # extrapolated 5-9 mm from the scan, about the "near" distance, so it is not asserted
    assert not r.landmark_in_scan["big_toe_tip"] and not r.landmark_in_scan["toe2_tip"]
    assert r.landmark_in_scan["heel"] and r.landmark_in_scan["lower_heel"]
    assert r.coverage < 0.95
    assert any("outside the scanned region" in w for w in r.warnings)


def test_a_sphere_is_not_silently_a_foot(template_2k):
    V, F, lm = template_2k
    rng = np.random.default_rng(1)
    S = rng.normal(size=(3000, 3))
    S = 0.12 * S / np.linalg.norm(S, axis=1, keepdims=True)
    r = predict_landmarks(V, lm, S, template_faces=F, **FAST)
    assert r.warnings, "a sphere must come with a warning"


def test_one_landmark_template(template_2k, standard_dir):
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_018")
    r = predict_landmarks(V, {"heel": lm["heel"]}, m.vertices, template_faces=F, **FAST)
    assert list(r.landmarks) == ["heel"]
    assert np.linalg.norm(r.landmarks["heel"] - truth["landmarks"]["heel"]) * 1000 < 15.0


def test_any_pose_and_scale(template_2k, standard_dir):
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_019")
    rng = np.random.default_rng(3)
    T = Similarity(37.0, rotation_about(rng.normal(size=3), 2.9), np.array([500.0, -20.0, 3.0]))
    r = predict_landmarks(V, lm, T.apply(m.vertices), template_faces=F, **FAST)
    moved = {n: T.apply(np.array(p)[None])[0] for n, p in truth["landmarks"].items()}
    assert landmark_error(r.landmarks, moved, 1000.0 / 37.0)[0] < 10.0


def test_a_mesh_given_as_bare_vertices_scores_like_the_mesh(template_5k, standard_dir):
    """A scan exported without its faces: the point-cloud normals take their side from the
    template only where the two agree well. Trusting every side, this case scored 4.3 mm
    as vertices against 2.3 as a mesh (the aligned template's toes faced the other way)."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_010")
    mesh = landmark_error(predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces)
                          .landmarks, truth["landmarks"], 1000.0)[0]
    verts = landmark_error(predict_landmarks(V, lm, m.vertices, template_faces=F).landmarks,
                           truth["landmarks"], 1000.0)[0]
    assert mesh < 3.0 and verts < mesh + 0.5


def test_a_dense_scan_scores_like_a_sparse_one(template_5k, standard_dir):
    """The same foot as 30k scan points instead of a 5k mesh: more points must not pull the
    template off. When the reverse pairs of a dense scan were weighted up to the whole scan
    (6x here), this case scored 3.7 mm as 30k points against 1.8 as the mesh; now 1.7."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_011")
    rng = np.random.default_rng(11)
    dense = sample_mesh_surface(m.vertices, m.faces, 30000, rng)[0] + rng.normal(0.0, 3e-4, (30000, 3))
    mesh = landmark_error(predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces)
                          .landmarks, truth["landmarks"], 1000.0)[0]
    points = landmark_error(predict_landmarks(V, lm, dense, template_faces=F).landmarks,
                            truth["landmarks"], 1000.0)[0]
    assert mesh < 3.0 and points < mesh + 0.5


@pytest.mark.parametrize("form", ["mesh", "points"])
def test_a_scan_above_max_scan_points_is_registered_on_a_subset(template_5k, standard_dir, form):
    """A scan denser than max_scan_points is thinned to a uniform subset (a mesh keeps its
    oriented normals, taken on the whole mesh); it scores like the whole scan, the caller's
    arrays stay untouched, and a mesh's measurements still come from the whole mesh."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_011")
    X = m.vertices.copy()
    faces = m.faces if form == "mesh" else None
    whole = predict_landmarks(V, lm, X, template_faces=F, target_faces=faces)
    thin = predict_landmarks(V, lm, X, template_faces=F, target_faces=faces, max_scan_points=2500)
    e_whole = landmark_error(whole.landmarks, truth["landmarks"], 1000.0)[0]
    e_thin = landmark_error(thin.landmarks, truth["landmarks"], 1000.0)[0]
    assert np.array_equal(X, m.vertices)
    assert thin.side == "same" and len(thin.deformed_vertices) == len(V)
    assert e_whole < 3.0 and e_thin < e_whole + 0.7
    girth = [r.measurements["ball_girth"].value for r in (whole, thin)]
    assert abs(girth[0] - girth[1]) < 0.005                   # metres: within 5 mm


def sole_only(standard_dir, cid, template_landmarks, thickness=0.03, mirror=False):
    """The bottom 3 cm of a footbench case along the foot's own up direction (a plantar scan)."""
    from footlandmarks.core.rigid import weighted_similarity
    m, truth = load_case(standard_dir, cid)
    names = list(template_landmarks)
    up = weighted_similarity(np.array([template_landmarks[n] for n in names]),
                             np.array([truth["landmarks"][n] for n in names])).R[:, 2]
    X = m.vertices
    h = X @ up
    flip = np.array([-1.0 if mirror else 1.0, 1.0, 1.0])
    return X[h < h.min() + thickness] * flip, {n: np.array(p) * flip for n, p in truth["landmarks"].items()}


@pytest.mark.parametrize("mirror", [False, True])
def test_sole_only_scan_is_aligned_to_the_templates_sole(template_2k, standard_dir, mirror):
    V, F, lm = template_2k
    X, truth = sole_only(standard_dir, "case_019", lm, mirror=mirror)
    r = predict_landmarks(V, lm, X, template_faces=F, **FAST)
    assert r.side == ("mirrored" if mirror else "same")
    assert any("one-sided" in w for w in r.warnings)
    err, per = landmark_error(r.landmarks, truth, 1000.0)
    assert err < 8.0, per                     # before core.partial: 130 mm, turned end to end
    off = predict_landmarks(V, lm, X, template_faces=F, one_sided="off", **FAST)
    assert any("one_sided is off" in w for w in off.warnings)


def test_a_sole_gets_its_side_from_the_pose_that_bends_the_template_least(template_5k,
                                                                           standard_dir):
    """case_010's bottom 3 cm: the rigid stage's slab distance preferred the mirror image
    (46 mm off, side score 0.18); the graph fitted from each of the best rigid poses bends
    the template far less on the right side, and that fit is kept."""
    V, F, lm = template_5k
    X, truth = sole_only(standard_dir, "case_010", lm)
    r = predict_landmarks(V, lm, X, template_faces=F)
    assert r.side == "same" and any("one-sided" in w for w in r.warnings)
    assert landmark_error(r.landmarks, truth, 1000.0)[0] < 12.0          # 8.2 mm
    old = predict_landmarks(V, lm, X, template_faces=F, pick_by_bending=False)
    assert old.side == "mirrored" and old.bending > r.bending            # 0.120 against 0.098


def test_a_sole_is_fitted_short_of_its_open_rim(template_5k, standard_dir):
    """case_026's bottom 3 cm (a plantar scan). Fitted over the whole template, its walls just
    under the scan's open rim were pulled onto the rim and sank into the slab (12.1 mm); with
    the softer stages' data terms short of the rim by rim_band of the slab (the default),
    9.5 mm, and the fit's overall map no longer squashes the template (its smallest singular
    value 0.86 before, 1.00 now). The pose stays that of before. (Measured without the cloud
    border's test, which drops the pairs onto the rim in the winner's stages: with it, the
    default, 9.6 mm, and 11.0 without the band.)"""
    V, F, lm = template_5k
    X, truth = sole_only(standard_dir, "case_026", lm)
    new = predict_landmarks(V, lm, X, template_faces=F, cloud_border=False)
    old = predict_landmarks(V, lm, X, template_faces=F, rim_band=None, cloud_border=False)
    default = predict_landmarks(V, lm, X, template_faces=F)
    e_new, e_old, e_default = (landmark_error(r.landmarks, truth, 1000.0)[0] for r in (new, old, default))
    assert new.side == old.side == default.side == "same"
    assert e_new < 11.0 and e_new < e_old - 1.5
    assert e_default < e_new + 0.5
    assert min(old.stretch) < 0.9 and 0.95 < min(new.stretch)


@pytest.mark.parametrize("cid", ["case_000", "case_005"])
def test_a_sole_closed_by_a_flat_lid_loses_the_lid_and_nothing_else(template_5k, standard_dir, cid):
    """The bottom 3 cm of a case, closed at the cut by a flat lid (cut_ankle's cap; a plantar
    scan made watertight): lid_kept leaves the lid out (all but a few points of its outline,
    and of the walls only points of their top few mm); the same sole left open, and the whole
    foot, keep everything."""
    from footlandmarks.core.partial import flatness
    from footlandmarks.core.scan_cleanup import lid_kept
    from footlandmarks.scan_defects import upright
    V, _, lm = template_5k
    flat_template = flatness(V)                       # what lid_kept needs of the template
    m, truth = load_case(standard_dir, cid)
    P, FP = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.03, cap=True)
    z = upright(P, truth["landmarks"], lm)[0][:, 2]
    lid = z > z.max() - 1e-6
    keep = lid_kept(P, FP, (flatness(P), flat_template))
    assert keep is not None and (keep & lid).sum() <= 0.03 * lid.sum()      # its outline may stay
    assert (~keep & ~lid).sum() <= 0.15 * (~lid).sum()                      # the walls' very top
    assert not np.any(~keep & (z < z.max() - 0.006))
    opened, FO = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.03, cap=False)
    assert lid_kept(opened, FO, (flatness(opened), flat_template)) is None
    assert lid_kept(m.vertices, m.faces, (flatness(m.vertices), flat_template)) is None


def test_a_sole_closed_by_a_flat_lid_is_registered_as_a_sole(template_5k, standard_dir):
    """case_001's bottom 3 cm closed by a lid: registered with its lid, as a whole foot, it
    was 14.1 mm off; without it, as a sole, 10.3 mm (the same sole left open: 10.0), with a
    warning that says so and the lid among the points left out."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_001")
    P, FP = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.03, cap=True)
    r = predict_landmarks(V, lm, P, template_faces=F, target_faces=FP)
    assert any("flat lid" in w for w in r.warnings) and any("one-sided" in w for w in r.warnings)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 11.5
    assert r.scan_kept is not None and 0.5 < 1.0 - r.scan_kept.mean() < 0.95


def test_below_rim_keeps_the_template_short_of_the_slabs_far_face():
    """A 10 x 4 x 1 slab of scan points and a 10 x 4 x 6 box of template points standing on
    it: the template counts as seen up to (1 - band) of the slab's thickness above its floor,
    whichever way the slab's thin axis points, and all of it for a band of 0 up to the rim."""
    from footlandmarks.core.partial import below_rim
    rng = np.random.default_rng(3)
    X = rng.uniform([0, 0, 0], [10, 4, 1], (4000, 3))
    Y = rng.uniform([0, 0, 0], [10, 4, 6], (6000, 3))
    for flip in (1.0, -1.0):
        Xf, Yf = X * [1, 1, flip], Y * [1, 1, flip]
        seen = below_rim(Yf, Xf, 0.3)
        h = Y[:, 2]
        assert np.all(seen[h < 0.65]) and not np.any(seen[h > 0.75])
        rim = np.percentile(X[:, 2], 99.5)        # the slab's axis is a PCA's: not exactly z
        everything = below_rim(Yf, Xf, 0.0)
        assert np.all(everything[h < rim - 0.05]) and not np.any(everything[h > rim + 0.05])


def test_dropping_poses_after_the_first_stiff_stage_keeps_the_sole_s_answer(template_5k,
                                                                            standard_dir,
                                                                            monkeypatch):
    """The pose ranking drops poses bending PRUNE_BENDING times the least after the first
    stiff stage. On case_010's sole the first stage's least bent pose is not the winner (the
    second's is, at 1.4 times the first's least): ranked without dropping any, the answer is
    the same; dropping all but the least bent and the other side's best, it is not."""
    from footlandmarks.core import pose_pick
    V, F, lm = template_5k
    X, _ = sole_only(standard_dir, "case_010", lm)
    pruned = predict_landmarks(V, lm, X, template_faces=F)
    monkeypatch.setattr(pose_pick, "PRUNE_BENDING", float("inf"))
    full = predict_landmarks(V, lm, X, template_faces=F)
    np.testing.assert_array_equal(pruned.landmark_array, full.landmark_array)
    monkeypatch.setattr(pose_pick, "PRUNE_BENDING", 1.0)
    greedy = predict_landmarks(V, lm, X, template_faces=F)
    assert np.abs(greedy.landmark_array - full.landmark_array).max() > 1e-3


def test_bending_tells_a_wrong_pose_and_warns_past_its_limit(template_2k, standard_dir):
    """Result.bending: fitted onto the wrong side (the mirror image of the right pose) the
    graph bends the template about three times as much as on the right one; past
    max_bending the result says so."""
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_002")
    right = predict_landmarks(V, lm, m.vertices, template_faces=F, **FAST)
    wrong = predict_landmarks(V, lm, m.vertices, template_faces=F, side="mirrored", **FAST)
    assert 0.0 < right.bending < 0.1 and wrong.bending > 2.0 * right.bending
    assert not any("bend the template" in w for w in right.warnings)
    flagged = predict_landmarks(V, lm, m.vertices, template_faces=F, max_bending=right.bending / 2,
                                **FAST)
    assert any("bend the template" in w for w in flagged.warnings)
    assert np.isnan(predict_landmarks(V, lm, m.vertices, template_faces=F, method="icp").bending)


def test_real_left_and_right_scans_agree(data_dir):
    """The two real scans of one person: each gets its side, and the right foot's landmarks,
    mirrored onto the left foot, land where the left foot's own are. The real scans are cut
    at the ankle unlike the template, which footbench never tests; an affine step without
    CPD's outlier model once bent the template there (7.6 mm mean, 18 mm at toe 5)."""
    import os
    from footlandmarks.batch import find_template_landmarks
    from footlandmarks.consistency import left_right_consistency
    from footlandmarks.core import Options
    from footlandmarks.core.meshio import read_mesh
    find = os.path.join(data_dir, "find_template")
    t = read_mesh(os.path.join(find, "template.obj"))
    lm = find_template_landmarks(find, t.vertices)
    left = read_mesh(os.path.join(data_dir, "scans", "dupontgu_left_foot.stl"))
    right = read_mesh(os.path.join(data_dir, "scans", "dupontgu_right_foot.stl"))
    rl, rr, dis = left_right_consistency(t.vertices, t.faces, lm, left, right,
                                         Options(template_side="left"))
    assert rl.target_side == "left" and rr.target_side == "right"
    # they are cut (and capped) 10 cm above the floor, the template reaches 15 cm
    from footlandmarks.core.ankle_cut import CUT_WARNING
    assert all(any(w.startswith(CUT_WARNING) for w in r.warnings) for r in (rl, rr))
    d = np.array(list(dis.values())) * 1000.0
    assert d.mean() < 5.0 and d.max() < 9.0, dict(zip(dis, d.round(1)))


def test_a_real_scan_of_both_feet_gives_each_foot_as_scanned_alone(data_dir):
    """The two real scans share one scanner frame (57 mm apart): as one mesh they were
    refused as two parts. Now the left foot comes back (the FIND template is a left foot),
    other_foot=True gives the right one, each as when that foot is registered alone."""
    import os
    from footlandmarks.batch import find_template_landmarks
    from footlandmarks.core.meshio import read_mesh
    find = os.path.join(data_dir, "find_template")
    t = read_mesh(os.path.join(find, "template.obj"))
    lm = find_template_landmarks(find, t.vertices)
    feet = [read_mesh(os.path.join(data_dir, "scans", f"dupontgu_{s}_foot.stl")) for s in ("left", "right")]
    n_left = len(feet[0].vertices)
    X = np.vstack([f.vertices for f in feet])
    FX = np.vstack([feet[0].faces, feet[1].faces + n_left])
    for other, (side, foot) in ((False, ("left", feet[0])), (True, ("right", feet[1]))):
        r = predict_landmarks(t.vertices, lm, X, template_faces=t.faces, target_faces=FX,
                              template_side="left", other_foot=other)
        assert r.target_side == side and r.warnings[0].startswith("the scan held two feet apart")
        mine, others = ((r.scan_kept[n_left:], r.scan_kept[:n_left]) if other
                        else (r.scan_kept[:n_left], r.scan_kept[n_left:]))
        assert not others.any() and mine.mean() > 0.9      # less its cap (core.ankle_cut)
        alone = predict_landmarks(t.vertices, lm, foot.vertices, template_faces=t.faces,
                                  target_faces=foot.faces, template_side="left")
        assert np.abs(r.landmark_array - alone.landmark_array).max() < 5e-4     # metres


def with_leg(standard_dir, cid, template_landmarks, height):
    """A footbench case with `height` (m) of leg added above its ankle (scan_defects.add_leg)."""
    m, truth = load_case(standard_dir, cid)
    return add_leg(m.vertices, truth["landmarks"], template_landmarks, height), truth


def test_a_scan_with_more_leg_than_the_template_is_cropped(template_5k, standard_dir):
    """10 cm of leg above the template's top: the rigid fit and the reverse pairs saw it
    (8.4 mm before); now it is left out, with a warning, and the caller's array is untouched."""
    V, F, lm = template_5k
    X, truth = with_leg(standard_dir, "case_011", lm, 0.10)
    X0 = X.copy()
    r = predict_landmarks(V, lm, X, template_faces=F)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 3.5
    assert any("above the template's top" in w for w in r.warnings)
    assert np.array_equal(X, X0)
    n_foot = len(load_case(standard_dir, "case_011")[0].vertices)    # the leg's points come after
    assert r.scan_kept[:n_foot].mean() > 0.99 and r.scan_kept[n_foot:].mean() < 0.3
    plain = predict_landmarks(V, lm, X, template_faces=F, crop_leg=False)
    assert not any("above the template's top" in w for w in plain.warnings)


@pytest.mark.parametrize("cid,height", [("case_009", 0.10), ("case_000", 0.08)])
def test_a_scan_cut_lower_at_the_ankle_is_fitted_below_the_cut(template_5k, standard_dir, cid, height):
    """Cut 10 or 8 cm above the sole (the template reaches 15 cm), the cut left open: the
    template's extra ankle won the mirrored side and a pitched pose (30 and 32 mm; at 8 cm
    on both sides, so only the pose of the template's lowest part shows the cut). Now the
    template above the cut stays out of the fit, with a warning; every vertex still moves."""
    from footlandmarks.core.ankle_cut import CUT_WARNING
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, cid)
    X, FX = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, height, cap=False)
    X0 = X.copy()
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX)
    err = landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0]
    assert err < 5.0 and r.side == "same"
    assert any(w.startswith(CUT_WARNING) for w in r.warnings)
    assert r.deformed_vertices.shape == V.shape and np.array_equal(X, X0)
    # without the other poses too (Options.repose_bending): at 10 cm those alone find case_009's
    # pose again (2.7 mm), at 8 cm case_000's not (37 mm)
    plain = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, match_cut=False,
                              repose_bending=None)
    assert not any(w.startswith(CUT_WARNING) for w in plain.warnings)
    assert landmark_error(plain.landmarks, truth["landmarks"], 1000.0)[0] > err + 5.0


def test_a_template_cut_and_capped_at_its_ankle_is_cropped_at_its_lid(template_5k, standard_dir):
    """A scan annotated as the template keeps its scanner's cut: case_006 cut and capped 10 cm
    above its sole (its true landmarks as the annotation), onto case_011 whole, which reaches
    15 cm. Its ankle above the lid pulled the lid and the rim up (5.5 mm); now the scan is
    cropped at the lid, which stays out of the fit (3.4 mm), with a warning that says so, and
    neither the template's arrays nor the scan's change."""
    t, t_truth = load_case(standard_dir, "case_006")
    lm = t_truth["landmarks"]
    V, F = cut_ankle(t.vertices, t.faces, lm, template_5k[2], 0.10, cap=True)   # stood up like FIND's
    m, truth = load_case(standard_dir, "case_011")
    V0, X0 = V.copy(), m.vertices.copy()
    r = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces)
    err = landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0]
    assert err < 4.2
    assert any("flat lid" in w for w in r.warnings)
    assert np.array_equal(V, V0) and np.array_equal(m.vertices, X0)
    assert r.deformed_vertices.shape == V.shape
    plain = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces,
                              template_lid=False)
    assert not any("flat lid" in w for w in plain.warnings)
    assert landmark_error(plain.landmarks, truth["landmarks"], 1000.0)[0] > err + 1.5


def test_a_pose_that_fits_poorly_everywhere_is_not_silent(template_5k, standard_dir):
    """case_009 cut and capped 8 cm above its sole (below the ankle bones), seed 1: every
    pose tried fits poorly (no pose shows its cap as a lid), and the one kept (the least bent
    of seven) comes out mirrored and 22 mm off while bending too little for the bending
    warning; the rigid pose's poor distance says so. The same case uncut fits without that warning."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_009")
    X, FX = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.08)
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, seed=1)
    # if this fit ever comes out right, pick another of the 8 cm failures (docs/method-notes.md)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] > 15.0
    assert any("fits the scan poorly in every pose" in w for w in r.warnings)
    whole = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces, seed=1)
    assert not any("fits the scan poorly" in w for w in whole.warnings)
    assert landmark_error(whole.landmarks, truth["landmarks"], 1000.0)[0] < 6.0


def test_a_cut_scan_whose_settled_pose_fits_poorly_tries_both_sides(template_5k, standard_dir):
    """case_009 cut 8 cm above its sole and left open, seed 2: the cut rounds settle on a
    mirrored pose that fits poorly below the cut (33.6 mm off); each round's pose on both
    sides is then fitted and the least bent kept, as when the cut was seen only from the
    low part's pose: the same side, a right fit. It still says the pose may be wrong, and
    that the side was uncertain (the side vote had chosen the other one)."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_009")
    X, FX = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.08, cap=False)
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, seed=2)
    assert r.side == "same"
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 6.0
    assert any("fits the scan poorly in every pose" in w for w in r.warnings)
    assert any("left/right is uncertain" in w for w in r.warnings)   # the other side's pose won
    assert not any("flat cap" in w for w in r.warnings)    # open: its rim's strip is no lid


def test_a_cut_scan_that_fits_poorly_in_every_pose_keeps_the_pose_bent_least(template_5k,
                                                                              standard_dir):
    """case_022 cut and capped 8 cm above its sole, seed 0: no pose of the whole template
    shows the cut, the low part's does, and every rigid pose below the cut still fits poorly.
    Going back to the first pose gave 202 mm (turned end to end); the fits from the first
    pose and each cut round's poses on both sides are compared by how far the graph bent
    the template, and the least bent is a right pose. Which one depends on the numerics:
    9.1 mm with numpy 1.26, 12.7 with Debian's Blender 4.3.2 (numpy 2.2); the right poses'
    fits score 8-13 mm, the wrong ones 26-202. The result still says the fit is poor, and
    its stage_seconds account for its time: every pose's fit, the leg search and the cut
    rounds (they showed the last pose's fit and the first rigid stage: 5.0 of 7.4 s)."""
    r, error = _cut_and_capped_fit(template_5k, standard_dir, "case_022", 0.08, seed=0)
    assert r.side == "same" and error < 20.0
    assert any("fits the scan poorly in every pose" in w for w in r.warnings)
    assert 0.9 * r.seconds < sum(r.stage_seconds.values()) <= r.seconds


def _cut_and_capped_fit(template_5k, standard_dir, case, height, seed):
    """The fit of a case cut and capped height above its sole, and its error in mm; the cap
    must have been found."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, case)
    X, FX = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, height)
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, seed=seed)
    assert any("flat cap" in w for w in r.warnings)
    return r, landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0]


def test_the_cut_is_looked_for_first_from_the_side_the_low_part_chose(template_5k, standard_dir):
    """case_022 cut and capped 10 cm above its sole (as the real scans are), seed 0: the
    whole template's pose is wrong and shows no cut; the template's low part's fit takes the
    same side, and the cut is looked for from that pose first. Looked for from the whole
    template's side (mirrored) first, every pose after it was turned end to end (207 mm)."""
    r, error = _cut_and_capped_fit(template_5k, standard_dir, "case_022", 0.10, seed=0)
    assert r.side == "same" and error < 8.0
    assert not any("fits the scan poorly" in w for w in r.warnings)


def test_a_cap_the_pose_is_tilted_against_is_found(template_5k, standard_dir):
    """case_020 (a point cloud) cut and capped 8 cm above its sole, seed 1: the poses the cut is looked for
    from are pitched, so the points at the top facing up are only the lid's edge and seed
    no cap; the lid (the one large set of points sharing one normal, and flat) is found
    anyway and left out, and the fit is right (28 mm mirrored when it stayed in)."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_020")
    X, FX = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.08)
    n_foot = len(cut_ankle(m.vertices, None, truth["landmarks"], lm, 0.08, cap=False)[0])
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, seed=1)
    assert r.side == "same" and landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 6.0
    assert any("flat cap" in w for w in r.warnings)
    assert r.scan_kept[:n_foot].mean() > 0.97 and r.scan_kept[n_foot:].mean() < 0.05


@pytest.mark.parametrize("pitch", [0.0, 30.0])
def test_the_tilted_cap_finder_takes_a_lid_and_no_plane_through_the_foot(template_5k, standard_dir,
                                                                        pitch):
    """core.ankle_cut._tilted_cap seen directly, with the foot pitched against up: on the
    capped scan it takes the lid's points and only those; on the same scan left open it
    takes nothing (a plane through the foot's sides holds a strip of points within 1 mm
    too, but their normals fan out)."""
    from footlandmarks.core import ankle_cut
    from footlandmarks.core.geometry import point_cloud_normals
    from footlandmarks.scan_defects import upright
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_020")
    R = rotation_about([0.0, 1.0, 0.0], np.radians(pitch))
    up = np.array([0.0, 0.0, 1.0])
    for cap in (True, False):
        X, FX = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.08, cap=cap)
        n_foot = len(cut_ankle(m.vertices, None, truth["landmarks"], lm, 0.08, cap=False)[0])
        Xp = upright(X, truth["landmarks"], lm)[0] @ R.T
        hs = Xp @ up
        assert FX is None                      # case_020 is a point cloud: estimated normals
        found = ankle_cut._tilted_cap(Xp, point_cloud_normals(Xp), up, hs, float(np.percentile(hs, 99.8)))
        if cap:
            assert found is not None and found[n_foot:].mean() > 0.95 and found[:n_foot].mean() < 0.03   # and the rim
        else:
            assert found is None


def test_an_open_scans_rim_facing_up_is_not_called_a_cap(template_5k, standard_dir):
    """case_009 cut 8 cm above its sole and left open, seen upright: points at the top face
    up (where the cut crosses the instep, 11 % of the scan within 1 mm of one plane), as a
    lid's edge would, but their normals fan out: no lid (the warning used to say a flat cap
    was left out). Capped, the lid is found, and is one."""
    from footlandmarks.core.ankle_cut import find_cut
    from footlandmarks.scan_defects import upright
    V, F, lm = template_5k
    names = list(lm)
    m, truth = load_case(standard_dir, "case_009")
    n_foot = len(cut_ankle(m.vertices, None, truth["landmarks"], lm, 0.08, cap=False)[0])
    for cap in (False, True):
        X, FX = cut_ankle(m.vertices, m.faces, truth["landmarks"], lm, 0.08, cap=cap)
        found = find_cut(V, names, np.array([lm[n] for n in names]),
                         upright(X, truth["landmarks"], lm)[0], FX)
        assert found is not None
        if cap:
            assert found.lid and found.scan_cap[n_foot:].mean() > 0.95
            assert found.scan_cap[:n_foot].mean() < 0.03
        else:
            assert not found.lid


@pytest.mark.parametrize("mesh", [True, False])
def test_the_flat_cap_closing_a_cut_is_left_out(template_5k, standard_dir, mesh):
    """A scanner closes its cut with a flat cap (the real scans do): the cap is no foot
    surface and is left out of the scan, for a mesh (its normals) and bare points (theirs
    estimated); the foot's own points all stay."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_003")
    X, FX = cut_ankle(m.vertices, m.faces if mesh else None, truth["landmarks"], lm, 0.10)
    n_foot = len(cut_ankle(m.vertices, None, truth["landmarks"], lm, 0.10, cap=False)[0])  # lid after
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 5.0
    assert any("cap" in w for w in r.warnings)
    assert r.scan_kept[:n_foot].mean() > 0.98 and r.scan_kept[n_foot:].mean() < 0.05


@pytest.mark.parametrize("defect", ["leg", "floor"])
def test_a_dense_mesh_keeps_its_mesh_when_a_leg_or_floor_goes(template_5k, standard_dir, defect):
    """A mesh denser than max_scan_points is registered on a subset; when a leg is cropped (the
    fit restarts) or a floor left out, the whole mesh loses it too and is what the
    measurements use (on the subset's points the ball girth was 22 mm off the same foot's
    without the defect, instep heights 5 mm)."""
    V, F, lm = template_5k
    m, truth = load_case(standard_dir, "case_004")
    plain = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces)
    g = truth["landmarks"]
    X = add_leg(m.vertices, g, lm, 0.10) if defect == "leg" else add_floor(m.vertices, g, lm)
    r = predict_landmarks(V, lm, X, template_faces=F, target_faces=m.faces, max_scan_points=3000)
    assert any(("above the template's top" if defect == "leg" else "floor") in w for w in r.warnings)
    for name in ("ball_girth", "instep_girth", "instep_height", "foot_length"):
        assert abs(r.measurement_values[name] - plain.measurement_values[name]) < 0.005, name


@pytest.mark.parametrize("height", [0.25, 0.40])
def test_a_scan_with_a_long_leg_is_cropped_from_a_legged_fit(template_5k, standard_dir, height):
    """25 and 40 cm of leg: the template alone, aligned to foot and leg, lay along the leg or
    upside down (295 and 377 mm off; the crop then cut the wrong part, or with 40 cm the scan
    passed for a sole). A template given a leg of its own (core.leg) finds the foot."""
    V, F, lm = template_5k
    X, truth = with_leg(standard_dir, "case_004", lm, height)
    r = predict_landmarks(V, lm, X, template_faces=F)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 5.0
    assert any("above the template's top" in w for w in r.warnings)
    assert not any("flatter" in w for w in r.warnings)


def test_a_long_leg_is_not_taken_for_a_sole(template_2k, standard_dir):
    """By its extents a foot with 40 cm of leg is as flat as a sole (thickness about a tenth
    of its length); but it is closed around its long axis and a sole is open, so only the
    sole is registered as one-sided."""
    from footlandmarks.core.partial import flatness, looks_flat, looks_one_sided
    V, F, lm = template_2k
    legged, _ = with_leg(standard_dir, "case_004", lm, 0.40)
    sole, _ = sole_only(standard_dir, "case_004", lm)
    flat_t = flatness(V)
    assert looks_flat(flatness(legged), flat_t) and looks_flat(flatness(sole), flat_t)
    assert looks_one_sided(sole, flat_t)
    assert not looks_one_sided(legged, flat_t)


def test_two_feet_apart_in_one_scan_give_one_foot_or_a_clear_error(template_2k, standard_dir):
    """Both feet in one scan, 15 cm apart: one template straddled both (80-220 mm off, no
    warning). Now each part is registered and, when both fit like feet, one is kept (here
    two left feet: the better fit) with a warning and the other left out; it scores like
    that foot alone. split_two_feet=False gives the clear error instead, as does a foot
    next to something that is not one. (Stray points are dust, not a part: test_stray_... .)"""
    from footlandmarks.core.errors import InputError
    from footlandmarks.core.two_feet import TWO_FEET_WARNING
    V, F, lm = template_2k
    a, ta = load_case(standard_dir, "case_004")
    b, tb = load_case(standard_dir, "case_011")
    shift = a.vertices.mean(0) - b.vertices.mean(0) + [0.15, 0.15, 0.0]
    both = np.vstack([a.vertices, b.vertices + shift])
    r = predict_landmarks(V, lm, both, template_faces=F, **FAST)
    assert r.warnings[0].startswith(TWO_FEET_WARNING + " apart"), r.warnings
    assert r.feet_in_scan == 2 and r.summary()["feet_in_scan"] == 2
    n_a = len(a.vertices)
    kept_a = r.scan_kept[:n_a].mean() > 0.99
    assert kept_a != (r.scan_kept[n_a:].mean() > 0.99)          # exactly one foot kept
    own, truth = (a, ta["landmarks"]) if kept_a else (b, {k: np.add(v, shift) for k, v in tb["landmarks"].items()})
    alone = predict_landmarks(V, lm, own.vertices + (0 if kept_a else shift), template_faces=F, **FAST)
    e_pair, e_alone = (landmark_error(x.landmarks, truth, 1000.0)[0] for x in (r, alone))
    assert e_pair < e_alone + 1.0, (e_pair, e_alone)
    other = predict_landmarks(V, lm, both, template_faces=F, other_foot=True, **FAST)
    assert (other.scan_kept[:n_a].mean() > 0.99) == (not kept_a)   # the one left out before
    with pytest.raises(InputError, match="2 separate parts"):
        predict_landmarks(V, lm, both, template_faces=F, split_two_feet=False, **FAST)
    box = np.random.default_rng(0).uniform(-0.05, 0.05, (n_a, 3)) * [1.0, 1.0, 0.2] + a.vertices.mean(0) + [0, 0.2, 0]
    with pytest.raises(InputError, match="2 separate parts"):
        predict_landmarks(V, lm, np.vstack([a.vertices, box]), template_faces=F, **FAST)


def test_two_soles_in_one_scan_give_one_sole_but_a_soles_own_patches_are_not_parts(template_2k,
                                                                                   standard_dir):
    """A plantar scanner that caught both soles: one template straddled both (110-240 mm off);
    now, as for two whole feet, one sole is kept and the other left out (which one is the
    "template's side" is as unsure as any sole's side), or refused with split_two_feet=False.
    A single sole's heel and ball patches may lie apart too, but each is much shorter than
    the scan: no sole cut of 1-5 cm counts as two."""
    from footlandmarks.core.errors import InputError
    from footlandmarks.core.two_feet import TWO_FEET_WARNING
    from footlandmarks.scan_defects import add_other_foot
    V, F, lm = template_2k
    X, _ = sole_only(standard_dir, "case_011", lm)
    truth = load_case(standard_dir, "case_011")[1]["landmarks"]
    both = add_other_foot(X, truth, X, truth, lm, gap=0.05)      # its mirror, the right sole
    r = predict_landmarks(V, lm, both, template_faces=F, **FAST)
    assert r.warnings[0].startswith(TWO_FEET_WARNING + " apart"), r.warnings
    assert (r.scan_kept[:len(X)].mean() > 0.99) != (r.scan_kept[len(X):].mean() > 0.99)
    with pytest.raises(InputError, match="2 separate parts"):
        predict_landmarks(V, lm, both, template_faces=F, split_two_feet=False, **FAST)
    for thickness in (0.01, 0.03):
        thin, _ = sole_only(standard_dir, "case_004", lm, thickness=thickness)
        one = predict_landmarks(V, lm, thin, template_faces=F, split_two_feet=False, **FAST)
        assert one.scan_kept is None or one.scan_kept.mean() > 0.95      # no InputError, all kept


def test_two_touching_feet_are_cut_apart_and_one_foot_kept(template_2k, standard_dir):
    """Two feet side by side and touching are one part, so they are not refused; one template
    was stretched over both (111 mm off without the leg crop, 265 with it) with only a warning.
    Now such a stretched fit is redone on each side of the cut where the feet touch
    (core.two_feet): the template's own side is kept (side="mirrored": the other foot), the
    other foot's points are left out, and a warning says so; the kept foot scores within
    1.5 mm of the same foot scanned alone (on ten pairs at 5k: 2.3-3.5 mm). Without the
    split the old stretched fit and its warning come back; the foot alone gets neither.
    other_foot=True keeps the other foot, as side="mirrored" does for a left/right pair."""
    from footlandmarks.core.two_feet import TWO_FEET_WARNING
    from footlandmarks.scan_defects import add_other_foot
    V, F, lm = template_2k
    a, ta = load_case(standard_dir, "case_004")
    b, tb = load_case(standard_dir, "case_011")
    both = add_other_foot(a.vertices, ta["landmarks"], b.vertices, tb["landmarks"], lm)
    both0 = both.copy()
    n_a = len(a.vertices)
    alone = predict_landmarks(V, lm, a.vertices, template_faces=F, **FAST)    # the foot by itself
    assert not any("stretched" in w or TWO_FEET_WARNING in w for w in alone.warnings)
    assert alone.feet_in_scan == 1
    r = predict_landmarks(V, lm, both, template_faces=F, **FAST)
    assert r.warnings[0].startswith(TWO_FEET_WARNING) and r.feet_in_scan == 2, r.warnings
    assert not any("stretched the template" in w for w in r.warnings)
    e_alone, e_pair = (landmark_error(x.landmarks, ta["landmarks"], 1000.0)[0] for x in (alone, r))
    assert r.side == "same" and e_pair < e_alone + 1.5, (e_pair, e_alone)
    assert r.scan_kept[:n_a].mean() > 0.95 and r.scan_kept[n_a:].mean() < 0.05
    assert np.array_equal(both, both0)
    mirrored = None
    # a fixed side picks the foot; other_foot then gives the other one with its own side (the
    # caller's side forced onto it gave mirrored landmarks, 60-180 mm off)
    for ask, side, like in ((dict(side="mirrored"), "mirrored", None), (dict(other_foot=True), "mirrored", "m"),
                            (dict(side="same", other_foot=True), "mirrored", "m"),
                            (dict(side="mirrored", other_foot=True), "same", r)):
        other = predict_landmarks(V, lm, both, template_faces=F, **ask, **FAST)
        mirrored = mirrored or other
        assert other.side == side and other.warnings[0].startswith(TWO_FEET_WARNING), ask
        right = side == "mirrored"
        assert (other.scan_kept[:n_a].mean() < 0.05) == right and (other.scan_kept[n_a:].mean() > 0.95) == right
        if like is not None:
            # the same foot on the same side (another foot: 100+ mm; mirrored landmarks 60-180):
            # the median landmark, since the two paths' random draws differ and the big toe's
            # distortion refit (2.0) can run on one of them only (1.97 against 2.04: 23 mm there)
            ref = mirrored if like == "m" else like
            assert np.median(np.linalg.norm(other.landmark_array - ref.landmark_array, axis=1)) < 0.003, ask
    plain = predict_landmarks(V, lm, both, template_faces=F, split_two_feet=False, **FAST)
    assert any("stretched the template" in w for w in plain.warnings), plain.warnings
    assert plain.feet_in_scan == 1                     # not split: one (stretched) fit
    assert landmark_error(plain.landmarks, ta["landmarks"], 1000.0)[0] > 50.0


def test_predict_feet_gives_both_feet_of_a_scan_from_one_pass(template_2k, standard_dir):
    """predict_feet: for two feet, touching or apart, [the foot predict_landmarks gives, the one
    other_foot=True gives], the same Results (landmarks, points kept, warnings) from one pass;
    for one foot, [predict_landmarks' Result]."""
    from footlandmarks.core import predict_feet
    from footlandmarks.scan_defects import add_other_foot
    V, F, lm = template_2k
    a, ta = load_case(standard_dir, "case_004")
    b, tb = load_case(standard_dir, "case_011")
    for gap in (0.0, 0.05):                                    # touching, 5 cm apart
        both = add_other_foot(a.vertices, ta["landmarks"], b.vertices, tb["landmarks"], lm, gap=gap)
        feet = predict_feet(V, lm, both, template_faces=F, **FAST)
        calls = [predict_landmarks(V, lm, both, template_faces=F, other_foot=o, **FAST) for o in (False, True)]
        assert len(feet) == 2 and [f.feet_in_scan for f in feet] == [2, 2]
        assert [f.side for f in feet] == ["same", "mirrored"]
        for f, g in zip(feet, calls):
            np.testing.assert_allclose(f.landmark_array, g.landmark_array, atol=1e-9)
            assert np.array_equal(f.scan_kept, g.scan_kept) and f.warnings == g.warnings
    single = predict_feet(V, lm, a.vertices, template_faces=F, **FAST)
    assert len(single) == 1 and single[0].feet_in_scan == 1 and single[0].scan_kept is None
    np.testing.assert_allclose(single[0].landmark_array,
                               predict_landmarks(V, lm, a.vertices, template_faces=F, **FAST).landmark_array)


def test_touching_feet_cut_finds_the_contact_and_leaves_single_feet_whole(standard_dir, template_2k):
    """core.two_feet.touching_feet: a cut for two feet touching (or pressed 5 mm into each
    other), each foot's points on one side; most single feet are not cut (33 of the 40
    standard ones have no two foot-shaped sides), and one that is (case_017, cut along its length) is still not taken
    for two feet: its halves, registered, lie no closer to it than the whole foot's fit."""
    from footlandmarks.core.api import _one_of_two_feet
    from footlandmarks.core.two_feet import touching_feet
    from footlandmarks.scan_defects import add_other_foot
    V, F, lm = template_2k
    single, _ = load_case(standard_dir, "case_017")
    assert touching_feet(single.vertices) is not None
    whole = predict_landmarks(V, lm, single.vertices, template_faces=F, **FAST)
    assert _one_of_two_feet(whole.options, V, lm, single.vertices, F, None, None, whole=whole) is None
    for i in (4, 8, 12):
        a, ta = load_case(standard_dir, f"case_{i:03d}")
        b, tb = load_case(standard_dir, f"case_{i + 1:03d}")
        assert touching_feet(a.vertices) is None and touching_feet(b.vertices) is None
        for gap in (0.0, -0.005):
            lab = touching_feet(add_other_foot(a.vertices, ta["landmarks"], b.vertices, tb["landmarks"],
                                               lm, gap=gap))
            assert lab is not None
            n_a = len(a.vertices)
            own = max((lab[:n_a] == j).mean() + (lab[n_a:] != j).mean() for j in (0, 1)) / 2
            assert own > 0.95, (i, gap, own)


@pytest.mark.parametrize("cid, n_floor", [("case_004", 5000), ("case_004", 750), ("case_009", 750),
                                          ("case_000", 5000)])
def test_a_floor_the_scan_caught_is_left_out(template_2k, standard_dir, cid, n_floor):
    """A foot standing on a scanned floor (40 x 24 cm, the part under the foot occluded): the
    floor set the length normalisation and the rigid fit (99 mm for 004); now it is left
    out, with a warning, and a clean scan's own flat sole is not taken for a floor. Sparse
    floors (10-11 % of the scan) ranked below the foot's own planes (004 with 8 candidates,
    009 until one-sided planes went first: missed); 000's dense one left a ring round the
    toes, which slid into it, until the whole floor went."""
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, cid)
    X = add_floor(m.vertices, truth["landmarks"], lm, n=n_floor)
    r = predict_landmarks(V, lm, X, template_faces=F, **FAST)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 6.0
    assert any("floor" in w for w in r.warnings)
    n = len(m.vertices)                            # the floor's points come after the foot's
    assert r.scan_kept[:n].mean() > 0.99 and r.scan_kept[n:].mean() < 0.05
    clean = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces, **FAST)
    assert not any("floor" in w for w in clean.warnings) and clean.scan_kept is None


def test_a_scan_with_a_floor_and_a_leg_reports_both(template_5k, standard_dir):
    """The floor is left out first, then the leg crop restarts the fit: the result must still
    say that a floor was left out (the restart sees the scan without it)."""
    V, F, lm = template_5k
    X, truth = with_leg(standard_dir, "case_011", lm, 0.10)
    foot = load_case(standard_dir, "case_011")[0].vertices
    r = predict_landmarks(V, lm, add_floor(X, truth["landmarks"], lm, foot=foot), template_faces=F)
    assert any("floor" in w for w in r.warnings)
    assert any("above the template's top" in w for w in r.warnings)
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 5.0


def test_the_added_defects_leave_the_foot_where_it_was(template_2k, standard_dir):
    """scan_defects (behind the leg, floor and hole tests and tools/scan_defects.py) only adds
    or removes points: the foot's own points stay put, a leg stands above the ankle, a floor
    lies under the sole outside the footprint, a hole takes exactly the points in its ball
    and leaves valid faces."""
    from footlandmarks.scan_defects import cut_hole, upright
    _, _, lm = template_2k
    m, truth = load_case(standard_dir, "case_004")                 # a mesh case
    X, g = m.vertices, truth["landmarks"]
    Xt, _ = upright(X, g, lm)
    legged, tilted = add_leg(X, g, lm, 0.2), add_leg(X, g, lm, 0.2, tilt_deg=25)
    assert np.allclose(legged[:len(X)], X, atol=1e-12) and np.allclose(tilted[:len(X)], X, atol=1e-12)
    leg_t, tilt_t = upright(legged[len(X):], g, lm)[0], upright(tilted[len(X):], g, lm)[0]
    assert len(leg_t) > 0 and (leg_t[:, 2] >= Xt[:, 2].max() - 1e-9).all()
    fwd = np.asarray(lm["toe2_tip"]) - np.asarray(lm["heel"])
    assert (tilt_t.mean(axis=0) - leg_t.mean(axis=0)) @ fwd > 0      # leaning towards the toes
    floored = add_floor(X, g, lm, n=2000)
    floor_t = upright(floored[len(X):], g, lm)[0]
    assert 0 < len(floor_t) < 2000 and np.all(np.abs(floor_t[:, 2] - (Xt[:, 2].min() - 0.001)) < 0.002)
    P, F = cut_hole(X, m.faces, g["heel"], 0.03)
    gone = np.linalg.norm(X - np.asarray(g["heel"]), axis=1) <= 0.03
    assert len(P) == len(X) - gone.sum() > 0 and F.max() < len(P) and len(F) < len(m.faces)
    assert np.linalg.norm(P - np.asarray(g["heel"]), axis=1).min() > 0.03
    from footlandmarks.scan_defects import add_noise
    assert abs(np.std(add_noise(X, 0.002) - X) - 0.002) < 2e-4
    low, low_f = cut_ankle(X, m.faces, g, lm, 0.09, cap=False)
    assert len(low) < len(X) and upright(low, g, lm)[0][:, 2].max() <= Xt[:, 2].min() + 0.09
    assert low_f.max() < len(low)
    capped, cap_f = cut_ankle(X, m.faces, g, lm, 0.09)
    assert np.allclose(capped[:len(low)], low) and cap_f.max() < len(capped) and len(cap_f) > len(low_f)
    lid = upright(capped[len(low):], g, lm)[0]
    assert len(lid) > 50 and np.allclose(lid[:, 2], Xt[:, 2].min() + 0.09)
    from footlandmarks.core.geometry import vertex_normals
    up = upright(capped, g, lm)[0]
    assert (vertex_normals(up, cap_f[len(low_f):])[len(low):, 2] > 0.99).all()    # facing up
