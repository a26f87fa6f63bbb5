import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp
from scipy.stats import multivariate_normal
from sklearn.metrics import adjusted_rand_score

from mixip.plugins.mppca import (
    MPPCAConvergenceWarning,
    MPPCAResult,
    _Params,
    _run_em,
    choose_latent_dim,
    fit_mppca,
    lowrank_gaussian_logpdf,
    mppca_log_prob,
    ppca_closed_form,
)


def low_rank_data(rng, n, D, latent_scales, noise=0.5, shift=0.0):
    """n samples of a PPCA with orthonormal loadings scaled by latent_scales."""
    basis = np.linalg.qr(rng.normal(size=(D, len(latent_scales))))[0]
    latent = rng.normal(size=(n, len(latent_scales))) * latent_scales
    return latent @ basis.T + noise * rng.normal(size=(n, D)) + shift * rng.normal(size=D)


def clustered_data(rng, n_per_cluster, D, K, separation, L=2):
    blocks = [
        low_rank_data(rng, n_per_cluster, D, [3.0] * L, noise=0.5) + separation * rng.normal(size=D)
        for _ in range(K)
    ]
    return np.vstack(blocks), np.repeat(np.arange(K), n_per_cluster)


def implied_covariance(W, sigma2):
    return sigma2 * np.eye(W.shape[0]) + W @ W.T


# ---------------------------------------------------------------------------------------------
# Densities
# ---------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    D=st.integers(2, 30),
    L=st.integers(1, 6),
    n=st.integers(1, 10),
    log_sigma2=st.floats(-2.0, 2.0),
)
def test_lowrank_logpdf_matches_dense(seed, D, L, n, log_sigma2):
    rng = np.random.default_rng(seed)
    L = min(L, D - 1) if D > 1 else 1
    W = rng.normal(size=(D, L))
    mean = rng.normal(size=D)
    sigma2 = 10.0**log_sigma2
    X = mean + rng.normal(size=(n, D)) * 2.0
    expected = multivariate_normal.logpdf(X, mean, implied_covariance(W, sigma2))
    np.testing.assert_allclose(
        lowrank_gaussian_logpdf(X, mean, W, sigma2), np.atleast_1d(expected), rtol=1e-9, atol=1e-9
    )


def test_lowrank_logpdf_rank_deficient_factor():
    rng = np.random.default_rng(3)
    W = np.zeros((6, 3))
    W[:, 0] = rng.normal(size=6)
    X = rng.normal(size=(4, 6))
    expected = multivariate_normal.logpdf(X, np.zeros(6), implied_covariance(W, 0.7))
    np.testing.assert_allclose(
        lowrank_gaussian_logpdf(X, np.zeros(6), W, 0.7), expected, rtol=1e-12
    )


def test_lowrank_logpdf_rejects_zero_noise():
    with pytest.raises(ValueError, match="sigma2 must be > 0, got 0.0"):
        lowrank_gaussian_logpdf(np.zeros((1, 3)), np.zeros(3), np.ones((3, 1)), 0.0)


def test_mppca_log_prob_matches_dense():
    rng = np.random.default_rng(0)
    X, _ = clustered_data(rng, 20, 12, 3, separation=3.0)
    result = fit_mppca(X, 3, 2, rng=rng)
    dense = np.column_stack(
        [
            np.log(w) + multivariate_normal.logpdf(X, m, C)
            for w, m, C in zip(result.weights, result.means, result.covariances(), strict=True)
        ]
    )
    np.testing.assert_allclose(mppca_log_prob(X, result), dense, rtol=1e-10)
    assert result.covariances().shape == (3, 12, 12)


def test_mppca_log_prob_checks_X():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(20, 5))
    result = fit_mppca(X, 1, 2, rng=0)
    with pytest.raises(ValueError, match=r"X must be a 2-D array of shape \(n_samples, 5\), got"):
        mppca_log_prob(X[:, :4], result)
    with pytest.raises(ValueError, match="X contains NaN or inf"):
        mppca_log_prob(np.full((2, 5), np.nan), result)


# ---------------------------------------------------------------------------------------------
# Closed form and EM
# ---------------------------------------------------------------------------------------------


def test_closed_form_is_eigendecomposition():
    rng = np.random.default_rng(1)
    X = low_rank_data(rng, 80, 10, [4.0, 2.0], shift=3.0)
    mean, W, sigma2 = ppca_closed_form(X, 2)
    eigvals = np.linalg.eigvalsh(np.cov(X.T, bias=True))[::-1]
    np.testing.assert_allclose(mean, X.mean(axis=0))
    assert sigma2 == pytest.approx(eigvals[2:].mean(), rel=1e-10)  # eq. 3.45
    np.testing.assert_allclose(np.linalg.eigvalsh(W.T @ W)[::-1], eigvals[:2] - sigma2)


@pytest.mark.parametrize("shape", [(60, 40), (30, 90)])  # n > D and n < D
def test_k1_equals_closed_form(shape):
    n, D = shape
    rng = np.random.default_rng(7)
    X = low_rank_data(rng, n, D, [6.0, 5.0, 4.0], noise=0.5, shift=2.0)
    mean, W, sigma2 = ppca_closed_form(X, 3)
    expected = implied_covariance(W, sigma2)

    result = fit_mppca(X, 1, 3, rng=rng, tol=1e-12)
    np.testing.assert_allclose(result.means[0], mean, rtol=1e-10)
    np.testing.assert_allclose(result.covariances()[0], expected, rtol=1e-6, atol=1e-6 * sigma2)

    # From a random factor and noise variance EM still reaches the ML solution.
    start = _Params(np.ones(1), X.mean(axis=0)[None], rng.normal(size=(1, D, 3)), np.ones(1))
    params, trace, converged = _run_em(X, start, 500, 1e-13, 1e-10)
    assert converged
    fitted = implied_covariance(params.factors[0], params.noise_variances[0])
    np.testing.assert_allclose(fitted, expected, rtol=1e-6, atol=1e-6 * sigma2)
    closed_form_ll = multivariate_normal.logpdf(X, mean, expected).sum()
    assert trace[-1] == pytest.approx(closed_form_ll, rel=1e-10)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(12, 60),
    D=st.integers(3, 40),
    K=st.integers(1, 4),
    L=st.integers(1, 5),
    init=st.sampled_from(["kmeans", "random"]),
)
def test_em_log_likelihood_is_monotone(seed, n, D, K, L, init):
    rng = np.random.default_rng(seed)
    L = min(L, D - 1)
    X, _ = clustered_data(rng, n // K, D, K, separation=1.0, L=L)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MPPCAConvergenceWarning)
        result = fit_mppca(X, K, L, rng=rng, max_iter=30, tol=1e-10, init=init)
    ll = result.log_likelihood
    assert ll.shape == (result.n_iter,)
    assert np.all(np.diff(ll) >= -1e-9 * np.abs(ll[:-1]))
    # The recorded trace is the log-likelihood of the returned parameters.
    assert ll[-1] == pytest.approx(logsumexp(mppca_log_prob(X, result), axis=1).sum(), rel=1e-12)
    assert result.weights.sum() == pytest.approx(1.0)
    assert np.all(result.noise_variances >= 1e-10)


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_recovers_separated_clusters(seed):
    rng = np.random.default_rng(seed)
    X, labels = clustered_data(rng, 40, 100, 3, separation=3.0)
    result = fit_mppca(X, 3, 2, rng=rng)
    assert result.converged
    predicted = mppca_log_prob(X, result).argmax(axis=1)
    assert adjusted_rand_score(labels, predicted) == 1.0
    np.testing.assert_allclose(np.sort(result.weights), [1 / 3] * 3, atol=1e-6)


def test_result_is_deterministic_and_leaves_global_state_alone():
    rng = np.random.default_rng(5)
    X, _ = clustered_data(rng, 30, 20, 2, separation=2.0)
    global_state = np.random.get_state()[1].copy()  # noqa: NPY002 - checking it is untouched
    first = fit_mppca(X, 2, 2, rng=123, init="random")
    second = fit_mppca(X, 2, 2, rng=np.random.default_rng(123), init="random")
    np.testing.assert_array_equal(np.random.get_state()[1], global_state)  # noqa: NPY002
    np.testing.assert_array_equal(first.means, second.means)
    np.testing.assert_array_equal(first.log_likelihood, second.log_likelihood)
    assert isinstance(first, MPPCAResult)


def test_small_clusters_are_floored_not_nan():
    # 3 components of 4 points each with L = 5: every local covariance is rank deficient.
    rng = np.random.default_rng(2)
    X, _ = clustered_data(rng, 4, 30, 3, separation=5.0)
    result = fit_mppca(X, 3, 5, rng=rng, min_noise_variance=1e-6)
    assert np.all(np.isfinite(result.log_likelihood))
    np.testing.assert_allclose(result.noise_variances, 1e-6)


def test_degenerate_component_is_kept():
    rng = np.random.default_rng(4)
    X = low_rank_data(rng, 50, 8, [2.0], noise=0.3)
    far = _Params(
        np.array([0.5, 0.5]),
        np.vstack([X.mean(axis=0), np.full(8, 1e3)]),
        np.zeros((2, 8, 1)),
        np.ones(2),
    )
    params, trace, converged = _run_em(X, far, 50, 1e-10, 1e-10)
    assert converged
    np.testing.assert_array_equal(params.means[1], far.means[1])
    assert 0.0 < params.weights[1] < 1e-300
    assert np.all(np.diff(trace) >= 0.0)


def test_convergence_warning():
    rng = np.random.default_rng(0)
    X, _ = clustered_data(rng, 30, 20, 2, separation=0.5)
    with pytest.warns(MPPCAConvergenceWarning, match=r"did not converge in 1 iterations.*change"):
        result = fit_mppca(X, 2, 2, rng=rng, max_iter=1, tol=0.0)
    assert not result.converged
    assert result.n_iter == 1


def test_choose_latent_dim():
    rng = np.random.default_rng(0)
    X = low_rank_data(rng, 200, 30, [10.0, 5.0, 3.0], noise=0.05)
    assert choose_latent_dim(X, energy=0.95) == 3
    assert choose_latent_dim(X, energy=0.5) == 1
    assert choose_latent_dim(X, energy=0.95, max_dim=2) == 2
    assert choose_latent_dim(X, energy=1.0) == 29
    assert choose_latent_dim(np.ones((5, 4))) == 1
    with pytest.raises(ValueError, match="energy must satisfy 0 < energy <= 1, got 0.0"):
        choose_latent_dim(X, energy=0.0)
    with pytest.raises(ValueError, match=r"max_dim must be < the dimension D \(30\), got 30"):
        choose_latent_dim(X, max_dim=30)


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------

X40 = np.random.default_rng(0).normal(size=(40, 90))


@pytest.mark.parametrize(
    ("X", "kwargs", "message"),
    [
        (
            X40,
            {"n_components": 41},
            r"n_components must be <= the number of samples \(40\), got 41",
        ),
        (X40, {"n_components": 0}, "n_components must be an integer >= 1, got 0"),
        (X40, {"n_components": 2.0}, "n_components must be an integer >= 1, got 2.0"),
        (X40, {"latent_dim": 90}, r"latent_dim must be < the dimension D \(90\), got 90"),
        (X40, {"latent_dim": 0}, "latent_dim must be an integer >= 1, got 0"),
        (
            np.zeros(3),
            {},
            r"X must be a finite 2-D array of shape \(n_samples, n_features\), got shape \(3,\)",
        ),
        (np.where(np.eye(40, 90) > 0, np.nan, X40), {}, "X contains NaN or inf"),
        (np.where(np.eye(40, 90) > 0, np.inf, X40), {}, "X contains NaN or inf"),
        (X40[:1], {"n_components": 1}, "X must have at least 2 samples, got 1"),
        (
            np.repeat(X40[:2], 5, axis=0),
            {"n_components": 3},
            r"n_components must be <= the number of distinct samples \(2\), got 3",
        ),
        (X40, {"max_iter": 0}, "max_iter must be an integer >= 1, got 0"),
        (X40, {"tol": -1.0}, "tol must be a finite number >= 0, got -1.0"),
        (X40, {"min_noise_variance": 0.0}, "min_noise_variance must be a finite number > 0"),
        (X40, {"init": "kmeans++"}, "init must be 'kmeans' or 'random', got 'kmeans\\+\\+'"),
        (X40, {"rng": None}, "rng must be a numpy.random.Generator or an int seed, got None"),
    ],
)
def test_fit_mppca_errors(X, kwargs, message):
    arguments = {"n_components": 2, "latent_dim": 3, "rng": 0} | kwargs
    with pytest.raises(ValueError, match=message):
        fit_mppca(X, **arguments)


def test_closed_form_errors():
    with pytest.raises(ValueError, match=r"latent_dim must be < the dimension D \(90\), got 90"):
        ppca_closed_form(X40, 90)
    with pytest.raises(ValueError, match="latent_dim must be an integer >= 1, got 0"):
        ppca_closed_form(X40, 0)
