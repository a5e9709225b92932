"""Property test: any input either gives a Result or raises the clear FootLandmarksError."""
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from footlandmarks.core import FootLandmarksError, Result, predict_landmarks
from footlandmarks.core.geometry import rotation_about

QUICK = dict(stiffness_schedule=(0.1, 1.0), iterations=2, n_nodes=24, cpd_points=60,
             max_fit_points=200)


@st.composite
def problems(draw):
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(0, 120))
    shape = draw(st.sampled_from(["blob", "plane", "line", "point", "sphere"]))
    V = rng.normal(size=(n, 3)) * [1.0, 0.4, 0.3]
    if shape == "plane":
        V[:, 2] = 0.0
    elif shape == "line":
        V[:, 1:] = 0.0
    elif shape == "point":
        V[:] = 1.0
    elif shape == "sphere":
        V /= np.maximum(np.linalg.norm(V, axis=1, keepdims=True), 1e-12)
    scale = 10.0 ** draw(st.integers(-4, 4))
    R = rotation_about(rng.normal(size=3) + 1e-3, draw(st.floats(0, 3.14)))
    X = (V @ R.T) * scale + rng.normal(size=3)
    corruption = draw(st.sampled_from(["none", "nan", "inf", "outliers", "duplicate", "few"]))
    if corruption == "nan" and len(X):
        X[rng.integers(len(X))] = np.nan
    elif corruption == "inf" and len(X):
        X[rng.integers(len(X)), rng.integers(3)] = np.inf
    elif corruption == "outliers" and len(X):
        X = np.vstack([X, rng.uniform(-5, 5, size=(max(1, len(X) // 5), 3)) * scale])
    elif corruption == "duplicate" and len(X):
        X = np.vstack([X, X])
    elif corruption == "few":
        X = X[:3]
    m = draw(st.integers(0, 4))
    lm = {f"l{i}": V[i] if i < len(V) else np.zeros(3) for i in range(m)}
    return V, lm, X


# derandomize: the same 200 examples every run, so CI fails only when the code changes; to
# hunt for new failing inputs, run it with derandomize=False and max_examples in the thousands
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=True, database=None)
@given(problems())
def test_every_call_returns_a_result_or_raises_the_clear_error(problem):
    V, lm, X = problem
    Vc, Xc = V.copy(), X.copy()
    try:
        r = predict_landmarks(V, lm, X, **QUICK)
    except FootLandmarksError as e:
        assert str(e)                      # a message, not an empty error
    else:
        assert isinstance(r, Result)
        assert np.all(np.isfinite(r.landmark_array))
        assert set(r.landmarks) == set(lm)
    assert np.array_equal(V, Vc, equal_nan=True) and np.array_equal(X, Xc, equal_nan=True)
