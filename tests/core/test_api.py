"""predict_landmarks end to end: identity, units, poses, baselines, footbench accuracy."""
import numpy as np
import pytest

from footlandmarks.core import Options, predict_landmarks
from footlandmarks.core.geometry import Similarity, rotation_about
from footlandmarks.core.landmarks import landmark_error
from tests.conftest import load_case

FAST = dict(stiffness_schedule=(0.01, 0.1, 1.0), iterations=5)


def test_template_onto_itself_gives_landmarks_back(template_2k):
    V, F, lm = template_2k
    r = predict_landmarks(V, lm, V, template_faces=F, target_faces=F)
    err = max(np.linalg.norm(r.landmarks[n] - lm[n]) for n in lm)
    assert err * 1000 < 0.1                      # metres -> mm
    assert r.scale == pytest.approx(1.0, abs=1e-3)


def test_metres_and_millimetres_give_the_same_landmarks(template_2k, standard_dir):
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_001")
    r_m = predict_landmarks(V, lm, m.vertices, template_faces=F, **FAST)
    r_mm = predict_landmarks(V, lm, m.vertices * 1000.0, template_faces=F, **FAST)
    for n in lm:
        assert np.linalg.norm(r_mm.landmarks[n] - 1000.0 * r_m.landmarks[n]) < 0.01   # mm
    # and a template in millimetres against a scan in metres
    lm_mm = {n: p * 1000 for n, p in lm.items()}
    r_t = predict_landmarks(V * 1000, lm_mm, m.vertices, template_faces=F, **FAST)
    for n in lm:
        assert np.linalg.norm(r_t.landmarks[n] - r_m.landmarks[n]) * 1000 < 0.01


def test_any_rigid_pose_of_the_scan(template_2k):
    V, F, lm = template_2k
    rng = np.random.default_rng(7)
    T = Similarity(1.07, rotation_about(rng.normal(size=3), 2.5), np.array([0.3, -0.1, 0.8]))
    X = T.apply(V[rng.permutation(len(V))])
    r = predict_landmarks(V, lm, X, template_faces=F, **FAST)
    truth = {n: T.apply(p[None])[0] for n, p in lm.items()}
    err, _ = landmark_error(r.landmarks, truth, 1000.0)
    assert err < 1.0


def test_inputs_are_never_modified(template_2k, standard_dir):
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_002")
    copies = (V.copy(), F.copy(), {n: p.copy() for n, p in lm.items()}, m.vertices.copy())
    predict_landmarks(V, lm, m.vertices, template_faces=F, **FAST)
    assert np.array_equal(V, copies[0]) and np.array_equal(F, copies[1])
    assert all(np.array_equal(lm[n], copies[2][n]) for n in lm)
    assert np.array_equal(m.vertices, copies[3])


def test_result_carries_diagnostics(template_2k, standard_dir):
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_003")
    r = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces, **FAST)
    assert r.names == list(lm)
    assert r.deformed_vertices.shape == V.shape
    assert set(r.landmark_distance) == set(lm)
    assert all(d >= 0 for d in r.landmark_distance.values())
    assert r.iterations > 0 and np.isfinite(r.energy) and len(r.energy_trace) == 3   # one per stage
    assert r.seconds > 0 and {"rigid", "nonrigid"} <= set(r.stage_seconds)
    assert r.fit_residual < 0.003                       # metres: under 3 mm
    assert np.allclose(r.transform.R @ r.transform.R.T, np.eye(3), atol=1e-9)


def test_landmarks_need_not_be_vertices(template_2k):
    V, F, lm = template_2k
    off = {n + "_off": p + [0.0005, 0.0, 0.0] for n, p in lm.items()}
    r = predict_landmarks(V, off, V, template_faces=F)
    assert max(np.linalg.norm(r.landmarks[n] - off[n]) for n in off) * 1000 < 0.1


@pytest.mark.parametrize("method", ["icp", "cpd"])
def test_baselines_run_through_the_same_api(template_2k, standard_dir, method):
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_004")
    r = predict_landmarks(V, lm, m.vertices, template_faces=F, method=method)
    err, _ = landmark_error(r.landmarks, truth["landmarks"], 1000.0)
    assert r.method == method and err < 30.0


def test_paper_preset_is_reachable():
    p = Options.paper()
    assert (p.n_nodes, p.k, p.alpha, p.graph_neighbors) == (500, 10, 2000.0, 10)
    assert p.node_sampling == "random" and p.solver == "nodewise" and p.stiffness_schedule == (1.0,)
    assert p.tangential == 1.0 and p.reverse == 0.0 and p.max_fit_points is None


def test_footbench_end_to_end_error_bound(template_5k, standard_dir):
    """A few standard cases with default options; the bench figure is ~3.4 mm mean."""
    V, F, lm = template_5k
    errs = []
    for cid in ("case_000", "case_005", "case_010"):
        m, truth = load_case(standard_dir, cid)
        r = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces)
        errs.append(landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0])
    assert np.mean(errs) < 6.0 and max(errs) < 10.0, errs


def test_paper_preset_end_to_end(template_2k, standard_dir):
    V, F, lm = template_2k
    m, truth = load_case(standard_dir, "case_006")
    r = predict_landmarks(V, lm, m.vertices, template_faces=F, options=Options.paper(iterations=10))
    assert landmark_error(r.landmarks, truth["landmarks"], 1000.0)[0] < 15.0


def test_results_are_deterministic_for_a_seed(template_2k, standard_dir):
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_009")
    a = predict_landmarks(V, lm, m.vertices, template_faces=F, seed=3, **FAST)
    b = predict_landmarks(V, lm, m.vertices, template_faces=F, seed=3, **FAST)
    assert np.array_equal(a.landmark_array, b.landmark_array)


def test_progress_advances_through_the_stages(template_2k, standard_dir):
    """What the Blender status bar shows: fractions from 0 to 1, never going back, named stages."""
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_023")
    seen = []
    predict_landmarks(V, lm, m.vertices, template_faces=F, progress=lambda f, s: seen.append((f, s)),
                      **FAST)
    fractions = [f for f, _ in seen]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(b >= a for a, b in zip(fractions, fractions[1:]))
    stages = [s for _, s in seen]
    for name in ("rigid alignment", "affine alignment", "deformation graph", "non-rigid fit", "done"):
        assert name in stages
    assert stages.count("non-rigid fit") >= 3                # it advances during the long part


def test_dense_scans_pair_a_uniform_subset_in_the_polishes():
    """Scan -> template pairs in the ICP polishes use at most POLISH_SCAN_POINTS scan points;
    an ordinary scan keeps all of them and leaves the random stream untouched (so its
    results do not depend on the cap)."""
    from footlandmarks.core import rigid_stage
    n = rigid_stage.POLISH_SCAN_POINTS
    rng = np.random.default_rng(1)
    assert rigid_stage.polish_index(n, rng) is None
    assert rng.random() == np.random.default_rng(1).random()
    idx = rigid_stage.polish_index(2 * n, np.random.default_rng(2))
    assert len(idx) == n and len(np.unique(idx)) == n and idx.min() >= 0 and idx.max() < 2 * n
    assert 0.4 < np.mean(idx >= n) < 0.6                          # uniform: both halves alike


def test_thinning_keeps_each_kept_vertex_its_whole_mesh_normal(template_2k):
    """A mesh above max_scan_points becomes a point subset that carries the normals of the
    whole mesh (oriented, unlike normals estimated from the subset); below the cap the scan
    is passed through as it is."""
    from footlandmarks.core import scan_cleanup
    from footlandmarks.core.geometry import vertex_normals
    V, F, _ = template_2k
    same = scan_cleanup.thinned(V, F, len(V), np.random.default_rng(0))
    assert same[0] is V and same[1] is F and same[2] is None
    P, faces, N = scan_cleanup.thinned(V, F, 500, np.random.default_rng(0))
    assert faces is None and len(P) == len(N) == 500
    rows = {tuple(v): i for i, v in enumerate(V)}
    whole = vertex_normals(V, F)
    assert np.allclose(N, whole[[rows[tuple(p)] for p in P]])
    assert np.mean(np.einsum("ij,ij->i", N, P - V.mean(axis=0)) > 0) > 0.9     # outward


def test_any_option_can_be_set_from_a_command_line():
    """--set OPTION=VALUE (batch, demo, bench): literals parsed, a wrong name or type is a clear
    error, and the batch command turns it into 'error: ...' with exit code 2."""
    import pytest
    from footlandmarks.__main__ import main
    from footlandmarks.core.errors import InputError
    from footlandmarks.core.options import parse_option_pairs
    got = parse_option_pairs(["max_scan_points=None", "alpha=500", "stiffness_schedule=[0.1, 1]",
                              "side=same", "robust=False"])
    assert got == {"max_scan_points": None, "alpha": 500.0, "stiffness_schedule": (0.1, 1),
                   "side": "same", "robust": False}
    assert Options().replace(**got).validate().alpha == 500.0
    for bad, msg in [("nodes=3", "unknown option 'nodes'"), ("n_nodes=2.5", "expected int"),
                     ("max_scan_points=lots", "expected None or int"), ("alpha", "OPTION=VALUE")]:
        with pytest.raises(InputError, match=msg):
            parse_option_pairs([bad])
    with pytest.raises(InputError, match="stiffness_schedule"):
        Options(stiffness_schedule=("a",)).validate()
    assert main(["demo", "--out", "/nonexistent/never", "--set", "n_nodes=lots"]) == 2
