"""Exact checks of the block-sparse Gaussian maths against dense closed forms."""

import dataclasses

import numpy as np
import pytest
from conftest import random_spd
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from mixip.gaussian import (
    BlockPosterior,
    DeferredPosterior,
    Regression,
    downdate,
    logsumexp,
    mixture_moments,
    mvn_logpdf,
    trajectory_moments,
)
from mixip.plugins.bases import GaussianBasis


def dense_h(phis: np.ndarray, n_dofs: int) -> np.ndarray:
    """Stacked dense observation matrix (eq. 3.21): rows (t, p), columns (p, n)."""
    return np.vstack([np.kron(np.eye(n_dofs), phi[None, :]) for phi in phis])


def dense_condition(mu, cov, h, z, alpha):
    """Closed-form Gaussian conditioning with an explicit inverse (the reference)."""
    s = h @ cov @ h.T + alpha * np.eye(h.shape[0])
    k = cov @ h.T @ np.linalg.inv(s)
    return mu + k @ (z - h @ mu), cov - k @ h @ cov


problems = st.tuples(st.integers(1, 3), st.integers(2, 6), st.integers(1, 12),
                     st.integers(0, 2**31 - 1), st.floats(1e-4, 1.0))


@settings(max_examples=40, deadline=None)
@given(problems)
def test_batch_conditioning_equals_dense_closed_form(problem):
    p, n, t, seed, alpha = problem
    rng = np.random.default_rng(seed)
    m = p * n
    mu, cov = rng.standard_normal(m), random_spd(rng, m)
    phis = GaussianBasis(n)(rng.uniform(0, 1, t))
    z = rng.standard_normal((t, p))
    prior = BlockPosterior(mu[None], cov[None], np.zeros(1), p)
    post = prior.condition_batch(phis, z, alpha)
    h = dense_h(phis, p)
    ref_mu, ref_cov = dense_condition(mu, cov, h, z.ravel(), alpha)
    np.testing.assert_allclose(post.means[0], ref_mu, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(post.covs[0], ref_cov, rtol=1e-8, atol=1e-9)
    marginal = stats.multivariate_normal(h @ mu, h @ cov @ h.T + alpha * np.eye(t * p))
    np.testing.assert_allclose(post.log_weights[0], marginal.logpdf(z.ravel()), rtol=1e-9)


@settings(max_examples=40, deadline=None)
@given(problems)
def test_sequential_equals_batch(problem):
    p, n, t, seed, alpha = problem
    rng = np.random.default_rng(seed)
    m = p * n
    prior = BlockPosterior(rng.standard_normal((2, m)),
                           np.array([random_spd(rng, m), random_spd(rng, m)]),
                           np.log([0.3, 0.7]), p)
    phis = GaussianBasis(n)(rng.uniform(0, 1, t))
    z = rng.standard_normal((t, p))
    seq = prior
    for phi, reading in zip(phis, z, strict=True):
        seq = seq.condition_reading(phi, reading, alpha)
    batch = prior.condition_batch(phis, z, alpha)
    np.testing.assert_allclose(seq.means, batch.means, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(seq.covs, batch.covs, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(seq.log_weights, batch.log_weights, rtol=1e-9, atol=1e-9)
    assert seq.n_steps == batch.n_steps == t


def test_conditioning_returns_new_objects_and_keeps_the_prior():
    rng = np.random.default_rng(0)
    prior = BlockPosterior(rng.standard_normal((1, 8)), random_spd(rng, 8)[None],
                           np.zeros(1), 2)
    means, covs = prior.means.copy(), prior.covs.copy()
    post = prior.condition_reading(GaussianBasis(4)([0.3])[0], np.ones(2), 0.1)
    assert post is not prior
    np.testing.assert_array_equal(prior.means, means)
    np.testing.assert_array_equal(prior.covs, covs)


def test_covariance_stays_symmetric_psd_after_10000_updates():
    rng = np.random.default_rng(1)
    p, n = 6, 15
    basis = GaussianBasis(n)
    prior = BlockPosterior(np.zeros((1, p * n)), random_spd(rng, p * n)[None], np.zeros(1), p)
    phases = rng.uniform(0, 1, 10_000)
    phis = basis(phases)
    z = rng.standard_normal((10_000, p)) * 0.1
    post = prior
    for phi, reading in zip(phis, z, strict=True):
        post = post.condition_reading(phi, reading, 1e-4)
    cov = post.covs[0]
    np.testing.assert_array_equal(cov, cov.T)
    eig = np.linalg.eigvalsh(cov)
    assert eig.min() > -1e-12 * eig.max()
    batch = prior.condition_batch(phis, z, 1e-4)
    np.testing.assert_allclose(post.means, batch.means, atol=1e-7)
    np.testing.assert_allclose(post.covs, batch.covs, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 3), st.integers(1, 3), st.integers(2, 5), st.integers(0, 2**31 - 1))
def test_regression_equals_full_joint_conditioning(p, q, n, seed):
    """Filtering the observed block and regressing equals conditioning all weights."""
    rng = np.random.default_rng(seed)
    d = p + q
    full_cov = random_spd(rng, d * n)
    full_mu = rng.standard_normal(d * n)
    obs = np.arange(p * n)
    ctl = np.arange(p * n, d * n)
    reg = Regression.from_joint(full_mu[None], full_cov[None], obs, ctl)
    prior = BlockPosterior(full_mu[None, obs], full_cov[np.ix_(obs, obs)][None], np.zeros(1), p)
    phis = GaussianBasis(n)(rng.uniform(0, 1, 4))
    z = rng.standard_normal((4, p))
    post = prior.condition_batch(phis, z, 0.05)
    w_mean, w_cov = reg.predict(post)
    h = np.hstack([dense_h(phis, p), np.zeros((4 * p, q * n))])
    ref_mu, ref_cov = dense_condition(full_mu, full_cov, h, z.ravel(), 0.05)
    np.testing.assert_allclose(w_mean[0], ref_mu[ctl], rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(w_cov[0], ref_cov[np.ix_(ctl, ctl)], rtol=1e-8, atol=1e-9)


def test_trajectory_moments_equal_dense_phi_sigma_phi():
    rng = np.random.default_rng(2)
    d, n = 3, 5
    basis = GaussianBasis(n)
    phis = basis(np.linspace(0, 1, 7))
    mu, cov = rng.standard_normal(d * n), random_spd(rng, d * n)
    mean, per_phase = trajectory_moments(phis, mu[None], cov[None], d)
    _, joint = trajectory_moments(phis, mu[None], cov[None], d, joint=True)
    big_h = np.vstack([np.kron(np.eye(d), phi[None, :]) for phi in phis])   # phase-major rows
    np.testing.assert_allclose(mean[0].ravel(), big_h @ mu, atol=1e-12)
    np.testing.assert_allclose(joint[0], big_h @ cov @ big_h.T, atol=1e-12)
    for t in range(7):
        np.testing.assert_allclose(per_phase[0, t], joint[0][t * d:(t + 1) * d, t * d:(t + 1) * d],
                                   atol=1e-12)


def test_responsibilities_exact_in_high_dimension():
    """A two-component posterior in 240 dimensions keeps exact, non-degenerate weights."""
    rng = np.random.default_rng(4)
    p, n = 12, 20
    m = p * n
    cov = random_spd(rng, m, scale=0.5)
    means = np.stack([np.zeros(m), np.full(m, 0.02)])
    prior = BlockPosterior(means, np.stack([cov, cov]), np.log([0.5, 0.5]), p)
    phis = GaussianBasis(n)(np.array([0.2, 0.4]))
    z = rng.standard_normal((2, p)) * 0.01
    post = prior.condition_batch(phis, z, 1.0)
    h = dense_h(phis, p)
    logs = [stats.multivariate_normal(h @ mu, h @ cov @ h.T + np.eye(2 * p)).logpdf(z.ravel())
            for mu in means]
    exact = np.exp(np.array(logs) - logsumexp(np.array(logs)))
    np.testing.assert_allclose(post.responsibilities, exact, rtol=1e-10)
    assert 0.01 < exact[0] < 0.99


def test_thesis_likelihood_is_a_sum_of_prior_densities():
    rng = np.random.default_rng(5)
    p, n = 2, 4
    cov = random_spd(rng, p * n)
    mu = rng.standard_normal(p * n)
    prior = BlockPosterior(mu[None], cov[None], np.zeros(1), p)
    phis = GaussianBasis(n)(np.array([0.1, 0.5, 0.9]))
    z = rng.standard_normal((3, p))
    got = prior.thesis_log_likelihood(phis, z, 0.1)
    dens = [stats.multivariate_normal(np.kron(np.eye(p), phi[None]) @ mu,
                                      np.kron(np.eye(p), phi[None]) @ cov
                                      @ np.kron(np.eye(p), phi[None]).T + 0.1 * np.eye(p)
                                      ).pdf(zt) for phi, zt in zip(phis, z, strict=True)]
    np.testing.assert_allclose(got[0], np.log(np.sum(dens)), rtol=1e-10)


def test_mvn_logpdf_and_logsumexp():
    rng = np.random.default_rng(6)
    cov = random_spd(rng, 5)
    x, mu = rng.standard_normal(5), rng.standard_normal(5)
    assert mvn_logpdf(x, mu, cov) == pytest.approx(stats.multivariate_normal(mu, cov).logpdf(x),
                                                   rel=1e-12)
    assert logsumexp(np.array([1000.0, 1000.0])) == pytest.approx(1000 + np.log(2))
    assert logsumexp(np.array([-np.inf, -np.inf])) == -np.inf


def test_mixture_moments_match_sampling_free_formula():
    w = np.array([0.25, 0.75])
    means = np.array([[0.0, 1.0], [2.0, -1.0]])
    covs = np.array([np.eye(2), 2 * np.eye(2)])
    mean, cov = mixture_moments(w, means, covs)
    np.testing.assert_allclose(mean, [1.5, -0.5])
    second = sum(wk * (c + np.outer(m, m)) for wk, m, c in zip(w, means, covs, strict=True))
    np.testing.assert_allclose(cov, second - np.outer(mean, mean))


def test_component_log_densities_equal_scipy():
    from mixip.gaussian import component_log_densities

    rng = np.random.default_rng(4)
    means = rng.standard_normal((3, 5))
    covs = np.array([random_spd(rng, 5) for _ in range(3)])
    x = rng.standard_normal((7, 5))
    got = component_log_densities(x, means, covs)
    expected = np.array([[stats.multivariate_normal(m, c).logpdf(xi) for m, c in
                          zip(means, covs, strict=True)] for xi in x])
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    with pytest.raises(np.linalg.LinAlgError, match="the prior covariance is not positive"):
        component_log_densities(x, means, -covs, "prior covariance")


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), k=st.integers(1, 3), p=st.integers(1, 3),
       q=st.integers(1, 3), n=st.integers(2, 5), phase=st.floats(0.0, 1.0))
def test_a_point_of_the_regression_equals_the_trajectory_moments(seed, k, p, q, n, phase):
    """``Regression.predict_at`` (the online command) = eq. 3.15 on ``Regression.predict``."""
    rng = np.random.default_rng(seed)
    d = p + q
    means = rng.standard_normal((k, d * n))
    covs = np.array([random_spd(rng, d * n) for _ in range(k)])
    obs = np.arange(p * n)
    ctl = np.arange(p * n, d * n)
    reg = Regression.from_joint(means, covs, obs, ctl)
    post = BlockPosterior(rng.standard_normal((k, p * n)),
                          np.array([random_spd(rng, p * n, 0.1) for _ in range(k)]),
                          np.log(np.full(k, 1.0 / k)), p)
    phi = GaussianBasis(n)(np.array([phase]))
    point_means, point_covs = reg.predict_at(phi[0], post)
    traj_means, traj_covs = trajectory_moments(phi, *reg.predict(post), q)
    np.testing.assert_allclose(point_means, traj_means[:, 0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(point_covs, traj_covs[:, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(point_covs, point_covs.transpose(0, 2, 1))


def test_deferred_posterior_computes_its_covariances_once_when_read():
    means, covs = np.zeros((2, 6)), np.stack([np.eye(6), 2.0 * np.eye(6)])
    calls = []

    def compute():
        calls.append(1)
        return covs

    post = DeferredPosterior(means, compute, np.zeros(2), 2)
    assert post.covariance_shape == (2, 6, 6) and not calls
    assert post.n_basis == 3 and post.n_steps == 0 and post.low_rank is None
    assert post.covs is covs and post.covs is covs and len(calls) == 1
    conditioned = post.condition_reading(np.ones(3) / 3, np.zeros(2), 0.1)
    eager = BlockPosterior(means, covs, np.zeros(2), 2).condition_reading(
        np.ones(3) / 3, np.zeros(2), 0.1)
    np.testing.assert_array_equal(conditioned.covs, eager.covs)
    replaced = dataclasses.replace(post, log_weights=np.ones(2))     # an array is kept
    assert replaced.covs is covs and len(calls) == 1
    with pytest.raises(ValueError, match="low_rank must be None"):
        DeferredPosterior(means, compute, np.zeros(2), 2, low_rank=object())


def test_downdate_subtracts_v_t_v_in_place_and_refuses_a_copy():
    gen = np.random.default_rng(3)
    a = gen.normal(size=(7, 7))
    cov = a @ a.T + 7.0 * np.eye(7)
    v = gen.normal(size=(2, 7))
    expected = cov - v.T @ v
    out = cov.copy()
    downdate(out, v)
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(out, out.T)
    with pytest.raises(ValueError, match="C-contiguous covariance"):
        downdate(np.asfortranarray(cov)[:, :], v)
