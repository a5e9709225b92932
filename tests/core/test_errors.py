"""Every bad input gets a clear FootLandmarksError (a ValueError), never a traceback from numpy."""
import numpy as np
import pytest

from footlandmarks.core import FootLandmarksError, Options, predict_landmarks
from footlandmarks.core.errors import InputError, LandmarkError


@pytest.fixture(scope="module")
def good(template_2k):
    V, F, lm = template_2k
    return V, F, lm


def call(V, lm, X, **kw):
    return predict_landmarks(V, lm, X, stiffness_schedule=(1.0,), iterations=1, **kw)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((0, 3)), "empty"),
    (np.zeros((1, 3)), "only 1 points"),
    (np.ones((100, 3)), "coincide"),
    (np.random.default_rng(0).random((100, 3)) * 1e-3 + 1e9,
     "span only 0.00.* at 1e\\+09 units from the origin"),
    (np.random.default_rng(0).random((100, 3)) * 1e-12, "span only .*check its units"),
    (np.c_[np.linspace(0, 1, 100), np.linspace(0, 2, 100), np.linspace(0, 3, 100)], "line"),
    (np.c_[np.random.default_rng(0).random((100, 2)), np.zeros(100)], "plane"),
    (np.full((50, 2), 1.0), "(n, 3)"),
    ("not an array", "(n, 3)"),
    (np.ones((100, 3)) * (1 + 1j), "real numbers"),
])
def test_degenerate_targets(good, bad, message):
    V, F, lm = good
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        call(V, lm, bad)


def test_nan_and_inf_coordinates(good):
    V, F, lm = good
    for bad in (np.nan, np.inf, -np.inf):
        X = V.copy()
        X[5, 1] = bad
        with pytest.raises(InputError, match="NaN or infinite"):
            call(V, lm, X)
        with pytest.raises(InputError, match="template: .*NaN or infinite"):
            call(X, lm, V)


def test_landmark_problems(good):
    V, F, lm = good
    with pytest.raises(LandmarkError, match="none given"):
        call(V, {}, V)
    with pytest.raises(LandmarkError, match="none given"):
        call(V, None, V)
    with pytest.raises(LandmarkError, match="NaN"):
        call(V, {"heel": [np.nan, 0, 0]}, V)
    with pytest.raises(LandmarkError, match="three numbers"):
        call(V, {"heel": [0, 0]}, V)
    with pytest.raises(LandmarkError, match="duplicate"):
        call(V, (["heel", "heel"], np.zeros((2, 3))), V)
    with pytest.raises(LandmarkError, match="text name"):
        call(V, {"": [0, 0, 0]}, V)
    with pytest.raises(LandmarkError, match="same coordinates and units"):
        call(V, {"heel": V[0] + 10.0}, V)          # landmarks in another frame


def test_faces_out_of_range(good):
    V, F, lm = good
    bad = F.copy()
    bad[0, 0] = len(V) + 5
    with pytest.raises(InputError, match="do not exist"):
        call(V, lm, V, template_faces=bad)
    with pytest.raises(InputError, match="do not exist"):
        call(V, lm, V, target_faces=-np.ones((3, 3), int))
    with pytest.raises(InputError, match="triangles"):
        call(V, lm, V, template_faces=np.zeros((4, 4), int))


def test_bad_options_and_method(good):
    V, F, lm = good
    with pytest.raises(InputError, match="n_nodes"):
        predict_landmarks(V, lm, V, n_nodes=1)
    with pytest.raises(InputError, match="unknown method"):
        predict_landmarks(V, lm, V, method="magic")
    with pytest.raises(InputError, match="tangential"):
        predict_landmarks(V, lm, V, options=Options(tangential=2.0))
    with pytest.raises(InputError, match="affine_iterations"):
        predict_landmarks(V, lm, V, affine_iterations=0)
    with pytest.raises(InputError, match="max_scan_points"):
        predict_landmarks(V, lm, V, max_scan_points=5)
    for radius in (-0.01, 0.5, float("nan")):
        with pytest.raises(InputError, match="gap_radius must be within"):
            predict_landmarks(V, lm, V, gap_radius=radius)
    for up in [(0, 0, 0), (0, 1), (0, float("nan"), 1), ("z", 0, 1)]:
        with pytest.raises(InputError, match="template_up must be None or a direction"):
            predict_landmarks(V, lm, V, template_up=up)


def test_a_misspelt_or_mistyped_option_is_named(good):
    """A script's typo or wrong kind of value: InputError naming it (it was a TypeError from
    the dataclass, or from a comparison deep in the pipeline), before any work is done."""
    V, F, lm = good
    with pytest.raises(InputError, match=r"unknown option 'n_node' \(did you mean 'n_nodes'\?\)"):
        predict_landmarks(V, lm, V, n_node=300)
    with pytest.raises(InputError, match="unknown option 'frobnicate'; options are: n_nodes"):
        Options().replace(frobnicate=1)
    for bad, message in [(dict(alpha="big"), "alpha must be float, got 'big'"),
                         (dict(n_nodes=True), "n_nodes must be int, got True"),
                         (dict(n_nodes=150.0), "n_nodes must be int"),
                         (dict(side=None), "side must be str"),
                         (dict(robust=2), "robust must be bool"),
                         (dict(seed=-1), "seed must be a whole number >= 0"),
                         (dict(seed=1.5), "seed must be int")]:
        with pytest.raises(InputError, match=message):
            predict_landmarks(V, lm, V, **bad)
    # what scripts and Blender's properties hand in is accepted as it is
    Options(n_nodes=np.int64(150), alpha=np.float32(2000), tol=1, robust=1, skip_open_edge=np.True_,
            stiffness_schedule=[0.1, 1.0], max_fit_points=None, template_up=[0, np.float32(1), 0]).validate()


def test_errors_are_value_errors_with_one_base_class():
    assert issubclass(InputError, FootLandmarksError) and issubclass(FootLandmarksError, ValueError)
