"""Rigid and affine CPD, scaled ICP, and the multi-start driver."""
import numpy as np
import pytest

from footlandmarks.core.geometry import Similarity, rotation_about
from footlandmarks.core.gmm import posterior
from footlandmarks.core.rigid import (cpd_affine, cpd_rigid, cpd_rigid_many, icp_scaled,
                                      multi_start_cpd, pca_starts, weighted_similarity)


def _random_similarity(rng, angle=0.6):
    R = rotation_about(rng.normal(size=3), angle)
    return Similarity(float(rng.uniform(0.7, 1.4)), R, rng.normal(size=3) * 0.2)


@pytest.fixture
def cloud(rng=np.random.default_rng(1)):
    # an anisotropic blob: no symmetry, so the transform is unique
    X = rng.normal(size=(300, 3)) * [1.0, 0.5, 0.25]
    X[:, 0] += 0.3 * X[:, 1] ** 2
    return X


def test_weighted_similarity_exact(cloud):
    T = _random_similarity(np.random.default_rng(2))
    est = weighted_similarity(cloud, T.apply(cloud))
    assert np.allclose(est.R, T.R, atol=1e-10)
    assert est.s == pytest.approx(T.s, abs=1e-10)
    assert np.allclose(est.t, T.t, atol=1e-10)


def test_cpd_recovers_similarity_noise_free(cloud):
    T = _random_similarity(np.random.default_rng(3))
    X = T.apply(cloud)
    r = cpd_rigid(X, cloud, w=0.0, max_iter=500, tol=1e-12)
    assert np.abs(r.transform.apply(cloud) - X).max() < 1e-6
    assert r.transform.s == pytest.approx(T.s, abs=1e-6)


def test_cpd_with_noise_and_outliers(cloud):
    rng = np.random.default_rng(4)
    T = _random_similarity(rng, angle=0.4)
    X = T.apply(cloud) + rng.normal(scale=0.01, size=cloud.shape)
    lo, hi = X.min(0), X.max(0)
    X = np.vstack([X, rng.uniform(lo, hi, size=(60, 3))])      # 20 % outliers
    r = cpd_rigid(X, cloud, w=0.2, max_iter=300, tol=1e-10)
    size = np.linalg.norm(hi - lo)
    assert np.abs(r.transform.apply(cloud) - T.apply(cloud)).max() < 0.02 * size
    assert r.transform.s == pytest.approx(T.s, rel=0.02)


def test_cpd_does_not_mutate_inputs(cloud):
    X = cloud * 1.1 + 0.05
    Xc, Yc = X.copy(), cloud.copy()
    cpd_rigid(X, cloud, max_iter=5)
    assert np.array_equal(X, Xc) and np.array_equal(cloud, Yc)


def test_affine_cpd_recovers_affine(cloud):
    A = np.array([[1.1, 0.1, 0.0], [0.0, 0.9, 0.05], [0.02, 0.0, 1.05]])
    X = cloud @ A.T + [0.1, -0.2, 0.05]
    aff, _, _ = cpd_affine(X, cloud, w=0.0, max_iter=300, tol=1e-12)
    assert np.abs(aff.apply(cloud) - X).max() < 1e-5


def test_scaled_icp_converges_from_near_start(cloud):
    T = _random_similarity(np.random.default_rng(5), angle=0.1)
    X = T.apply(cloud)
    est, err, _ = icp_scaled(X, cloud, Similarity(T.s * 1.02, T.R, T.t + 0.01), max_iter=200)
    assert err < 1e-6


def test_multi_start_handles_any_rotation(template_2k):
    V, _, _ = template_2k
    rng = np.random.default_rng(6)
    for angle in (0.0, 2.0, 3.1):
        T = Similarity(1.0, rotation_about(rng.normal(size=3), angle), rng.normal(size=3) * 0.05)
        X = T.apply(V)
        fit = multi_start_cpd(X, V, np.random.default_rng(0))
        err = np.linalg.norm(fit.transform.apply(V) - X, axis=1).mean()
        # a wrong start is off by centimetres; CPD on 200-point subsets is good to a few mm,
        # and the scaled ICP that follows it in the pipeline makes it exact
        assert err < 0.006, f"start selection failed for a {angle:.1f} rad rotation"
        polished, _, _ = icp_scaled(X, V, fit.transform, max_iter=50)
        assert np.linalg.norm(polished.apply(V) - X, axis=1).mean() < 1e-6


@pytest.mark.parametrize("bounds, given_sigma2", [(None, False), ((0.8, 1.2), False), (None, True)])
def test_cpd_from_many_starts_at_once_is_each_start_run_alone(cloud, bounds, given_sigma2):
    """The multi-start driver steps all its starts in one stacked E-step; each start must end
    where cpd_rigid from it alone (a stack of one) ends: same transform, variance, likelihood
    and iteration count (the count shows each start stops on its own test, converged ones no
    longer move; the recovery tests above check the iteration itself)."""
    rng = np.random.default_rng(7)
    T = _random_similarity(rng, angle=0.3)
    X = T.apply(cloud[:200]) + rng.normal(scale=0.02, size=(200, 3))
    Y = cloud[50:]
    starts = pca_starts(Y, X)
    sig = [0.05 * (i + 1) for i in range(len(starts))] if given_sigma2 else None
    many = cpd_rigid_many(X, Y, starts, w=0.1, max_iter=40, tol=1e-5, scale_bounds=bounds, sigma2=sig)
    alone = [cpd_rigid(X, Y, init=S, w=0.1, max_iter=40, tol=1e-5, scale_bounds=bounds,
                       sigma2=None if sig is None else sig[i]) for i, S in enumerate(starts)]
    assert len({r.iterations for r in alone}) > 1          # starts that stop at different times
    for a, b in zip(alone, many):
        assert b.iterations == a.iterations
        assert np.allclose(b.transform.matrix(), a.transform.matrix(), rtol=0, atol=1e-9)
        assert b.sigma2 == pytest.approx(a.sigma2, rel=1e-9)
        assert b.objective == pytest.approx(a.objective, rel=1e-9, abs=1e-9)


def test_stacked_posterior_is_the_posterior_of_each_set():
    rng = np.random.default_rng(3)
    X32 = rng.normal(size=(120, 3)).astype(np.float32)
    TY = rng.normal(size=(4, 90, 3))
    s2 = np.array([1.0, 0.1, 1e-3, 1e-5])
    P, nll = posterior(TY, X32, s2, 0.1)
    for i in range(4):
        Pi, nlli = posterior(TY[i], X32, s2[i], 0.1)
        assert np.array_equal(P[i], Pi)
        assert nll[i] == pytest.approx(nlli, rel=1e-14)


def test_posterior_has_no_denormals_and_keeps_its_sums():
    """The E-step never leaves subnormal float32 entries (they make every later operation on
    the kernel 10-20x slower), and the posterior still sums to at most 1 per target point,
    near 1 where the target point is close to the mixture."""
    rng = np.random.default_rng(0)
    Y = rng.normal(size=(150, 3))
    X = np.vstack([Y[:100] + rng.normal(scale=0.001, size=(100, 3)),
                   rng.normal(size=(50, 3)) * 30.0])          # a third far outliers
    for sigma2 in (1e-2, 1e-3, 1e-5):
        P, nll = posterior(Y, X.astype(np.float32), sigma2, 0.1)
        assert np.isfinite(nll)
        tiny = np.finfo(np.float32).tiny
        assert not np.any((P > 0) & (P < tiny))
        col = P.sum(axis=0, dtype=np.float64)
        assert np.all(col <= 1.0 + 1e-5) and np.all(col[:100] > 0.5)


def test_affine_cpd_survives_degenerate_sets():
    """A moving set on a line fixes no affine map, and a target far from it leaves every
    point to the outlier term: the affine CPD stops with the last map instead of raising
    (a fuzzed 24-point scan hit the division by zero once the one-sided test stopped taking
    such sets for soles)."""
    from footlandmarks.core.rigid import cpd_affine
    rng = np.random.default_rng(0)
    line = np.c_[np.linspace(0, 1, 30), np.zeros(30), np.zeros(30)]
    A, s2, _ = cpd_affine(rng.normal(size=(40, 3)), line, w=0.1, max_iter=10)
    assert np.all(np.isfinite(A.A)) and np.isfinite(s2)
    far = rng.normal(size=(40, 3)) + 1e6
    A, _, _ = cpd_affine(far, rng.normal(size=(30, 3)), w=0.5, max_iter=5, sigma2=1e-6)
    assert np.all(np.isfinite(A.A)) and np.all(np.isfinite(A.t))
