"""Correlated observation noise: exact AR(1) conditioning, online and in batch."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mixip
from mixip.family import benchmark_family
from mixip.gaussian import BlockPosterior
from mixip.noise import CORRELATION_GRID, check_correlation, whiten, whiten_step
from mixip.plugins.bases import GaussianBasis


def _dense_ar1(prior_mean, prior_cov, phis, rows, alpha, rho):
    """Conditioning on the stacked readings with noise covariance alpha rho^|i-j| per DOF."""
    t, p = rows.shape
    h = np.kron(np.eye(p), phis)                                  # DOF-major rows, eq. 3.21
    z = rows.T.ravel()
    lag = np.abs(np.subtract.outer(np.arange(t), np.arange(t)))
    s = h @ prior_cov @ h.T + alpha * np.kron(np.eye(p), rho ** lag)
    gain = prior_cov @ h.T @ np.linalg.inv(s)
    resid = z - h @ prior_mean
    _, logdet = np.linalg.slogdet(2 * np.pi * s)
    loglik = -0.5 * (resid @ np.linalg.solve(s, resid) + logdet)
    return prior_mean + gain @ resid, prior_cov - gain @ h @ prior_cov, loglik


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, 0.99), st.integers(1, 12), st.integers(0, 2**31 - 1))
def test_whitened_conditioning_is_the_exact_ar1_posterior(rho, t, seed):
    rng = np.random.default_rng(seed)
    p, n = 2, 4
    basis = GaussianBasis(n)
    a = rng.standard_normal((p * n, p * n))
    cov = a @ a.T / (p * n) + 0.1 * np.eye(p * n)
    mean = rng.standard_normal(p * n)
    phis = basis(np.sort(rng.uniform(0, 1, t)))
    rows = rng.standard_normal((t, p))
    alpha = 0.05
    prior = BlockPosterior(mean[None], cov[None], np.zeros(1), p)
    w_phis, w_rows, log_jac = whiten(phis, rows, rho)
    got = prior.condition_batch(w_phis, w_rows, alpha).shifted(log_jac)
    exp_mean, exp_cov, exp_loglik = _dense_ar1(mean, cov, phis, rows, alpha, rho)
    np.testing.assert_allclose(got.means[0], exp_mean, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(got.covs[0], exp_cov, rtol=1e-8, atol=1e-9)
    assert got.log_weights[0] == pytest.approx(exp_loglik, rel=1e-8, abs=1e-8)
    # one reading at a time gives the same posterior and likelihood
    step, previous = prior, None
    for phi, z in zip(phis, rows, strict=True):
        w_phi, w_z, jac = whiten_step(phi, z, previous, rho)
        step = step.condition_reading(w_phi, w_z, alpha).shifted(jac)
        previous = (phi, z)
    np.testing.assert_allclose(step.means, got.means, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(step.covs, got.covs, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(step.log_weights, got.log_weights, rtol=1e-8, atol=1e-8)


def test_white_noise_is_left_alone():
    phis, rows = np.ones((3, 2)), np.arange(6.0).reshape(3, 2)
    w_phis, w_rows, jac = whiten(phis, rows, 0.0)
    assert w_phis is phis and w_rows is rows and jac == 0.0


@pytest.fixture(scope="module")
def member():
    return benchmark_family(["narrow-speed"], n_test=2)[0]


def test_session_steps_equal_batch_conditioning(member):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8, noise_correlation=0.9,
                                        observation_noise=1e-3).fit(member.train)
    assert model.noise_correlation_ == 0.9
    traj = member.test[0]
    ph = np.linspace(0.0, 1.0, len(traj))
    session = model.session()
    for i in range(40):
        session.step(traj[i, :6], phase=ph[i])
    batch = model.condition(traj[:40, :6], phases=ph[:40])
    np.testing.assert_allclose(session.posterior.means, batch.means, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(session.posterior.covs, batch.covs, rtol=1e-9, atol=1e-12)
    white = mixip.InteractionPrimitives(observed="leader", n_basis=8, noise_correlation=0.0,
                                        observation_noise=1e-3).fit(member.train)
    # correlated readings carry less information: the posterior is wider
    tr_corr = np.trace(batch.covs[0])
    tr_white = np.trace(white.condition(traj[:40, :6], phases=ph[:40]).covs[0])
    assert tr_corr > tr_white
    # a session started from a prefix continues the whitening from its last reading
    session.assign_cluster(traj[:39, :6], ph[:39])
    session.step(traj[39, :6], phase=ph[39])
    np.testing.assert_allclose(session.posterior.means, batch.means, rtol=1e-9, atol=1e-12)


def test_default_chooses_the_correlation_and_saves_it(member, tmp_path):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(member.train)
    assert model.noise_correlation_ in CORRELATION_GRID
    assert model.regularisation_.correlation == model.noise_correlation_
    model.save(tmp_path / "m.npz")
    loaded = mixip.load_model(tmp_path / "m.npz")
    assert loaded.noise_correlation_ == model.noise_correlation_
    assert loaded.noise_correlation is None
    traj = member.test[1]
    ph = np.linspace(0.0, 1.0, len(traj))
    np.testing.assert_array_equal(
        loaded.predict(traj[:50, :6], phases=ph[:50]).mean,
        model.predict(traj[:50, :6], phases=ph[:50]).mean)


@pytest.mark.parametrize("bad", [-0.1, 1.0, 2, "0.5", True, None])
def test_correlation_validation_message(bad):
    with pytest.raises(ValueError, match=r"noise_correlation must be"):
        check_correlation(bad)


def test_model_rejects_a_bad_correlation(member):
    with pytest.raises(ValueError, match=r"noise_correlation must be in \[0, 1\)"):
        mixip.InteractionPrimitives(observed="leader", noise_correlation=1.0).fit(member.train)
