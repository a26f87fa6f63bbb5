"""Correlated observation noise: exact AR(1) (plus white) conditioning, online and in batch."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mixip
from mixip.family import benchmark_family
from mixip.gaussian import BlockPosterior
from mixip.noise import (
    CORRELATION_GRID,
    WHITE_FRACTION_GRID,
    check_correlation,
    check_white_fraction,
    whiten,
    whiten_step,
    whiten_with_state,
    whitening_after,
)
from mixip.plugins.bases import GaussianBasis


def _dense_ar1(prior_mean, prior_cov, phis, rows, alpha, rho, kappa=0.0):
    """Conditioning on the stacked readings with noise covariance
    alpha (kappa [i = j] + (1 - kappa) rho^|i-j|) per DOF."""
    t, p = rows.shape
    h = np.kron(np.eye(p), phis)                                  # DOF-major rows, eq. 3.21
    z = rows.T.ravel()
    lag = np.abs(np.subtract.outer(np.arange(t), np.arange(t)))
    noise = kappa * np.eye(t) + (1.0 - kappa) * rho ** lag
    s = h @ prior_cov @ h.T + alpha * np.kron(np.eye(p), noise)
    gain = prior_cov @ h.T @ np.linalg.inv(s)
    resid = z - h @ prior_mean
    _, logdet = np.linalg.slogdet(2 * np.pi * s)
    loglik = -0.5 * (resid @ np.linalg.solve(s, resid) + logdet)
    return prior_mean + gain @ resid, prior_cov - gain @ h @ prior_cov, loglik


@settings(max_examples=40, deadline=None)
@given(st.floats(0.0, 0.99), st.sampled_from([0.0, 0.3, 1.0]) | st.floats(0.0, 1.0),
       st.integers(1, 12), st.integers(0, 2**31 - 1))
def test_whitened_conditioning_is_the_exact_posterior(rho, kappa, t, seed):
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
    w_phis, w_rows, log_jac = whiten(phis, rows, rho, kappa)
    got = prior.condition_batch(w_phis, w_rows, alpha).shifted(log_jac)
    exp_mean, exp_cov, exp_loglik = _dense_ar1(mean, cov, phis, rows, alpha, rho, kappa)
    np.testing.assert_allclose(got.means[0], exp_mean, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(got.covs[0], exp_cov, rtol=1e-8, atol=1e-9)
    assert got.log_weights[0] == pytest.approx(exp_loglik, rel=1e-8, abs=1e-8)
    # one reading at a time gives the same posterior and likelihood
    step, state = prior, None
    for phi, z in zip(phis, rows, strict=True):
        w_phi, w_z, jac, state = whiten_step(phi, z, state, rho, kappa)
        step = step.condition_reading(w_phi, w_z, alpha).shifted(jac)
    np.testing.assert_allclose(step.means, got.means, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(step.covs, got.covs, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(step.log_weights, got.log_weights, rtol=1e-8, atol=1e-8)
    # the batch's final state continues the whitening where the steps would
    assert whiten_with_state(phis, rows, rho, kappa)[3].count == state.count == t
    np.testing.assert_allclose(whiten_with_state(phis, rows, rho, kappa)[3].phi, state.phi,
                               rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("kappa", [0.0, 0.4])
def test_whitened_readings_have_the_identity_covariance(kappa):
    """L^-1 C L^-T = I for the noise covariance C: whitening is the Cholesky factor's inverse."""
    t, rho = 25, 0.9
    lag = np.abs(np.subtract.outer(np.arange(t), np.arange(t)))
    cov = kappa * np.eye(t) + (1.0 - kappa) * rho ** lag
    chol = np.linalg.cholesky(cov)
    eye = np.eye(t)
    w_eye, _, log_jac = whiten(eye, np.zeros((t, 1)), rho, kappa)
    np.testing.assert_allclose(w_eye, np.linalg.inv(chol), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(w_eye @ cov @ w_eye.T, eye, atol=1e-10)
    assert log_jac == pytest.approx(-np.log(np.diag(chol)).sum(), rel=1e-12)


@pytest.mark.parametrize(("rho", "kappa"), [(0.0, 0.0), (0.8, 0.0), (0.8, 0.3), (0.8, 1.0)])
def test_the_state_alone_is_the_steps_state(rho, kappa):
    rng = np.random.default_rng(4)
    full = alone = None
    for phi, z in zip(rng.standard_normal((6, 4)), rng.standard_normal((6, 2)), strict=True):
        full = whiten_step(phi, z, full, rho, kappa)[3]
        alone = whitening_after(phi, z, alone, rho, kappa)
        assert alone.count == full.count and alone.variance == full.variance
        np.testing.assert_array_equal(alone.phi, full.phi)
        np.testing.assert_array_equal(alone.z, full.z)


def test_the_whitening_is_causal():
    rng = np.random.default_rng(3)
    phis, rows = rng.standard_normal((20, 4)), rng.standard_normal((20, 2))
    full = whiten(phis, rows, 0.8, 0.3)
    part = whiten(phis[:7], rows[:7], 0.8, 0.3)
    np.testing.assert_array_equal(full[0][:7], part[0])
    np.testing.assert_array_equal(full[1][:7], part[1])


@pytest.mark.parametrize(("rho", "kappa"), [(0.0, 0.0), (0.0, 0.5), (0.9, 1.0)])
def test_white_noise_is_left_alone(rho, kappa):
    phis, rows = np.ones((3, 2)), np.arange(6.0).reshape(3, 2)
    w_phis, w_rows, jac = whiten(phis, rows, rho, kappa)
    assert w_phis is phis and w_rows is rows and jac == 0.0


@pytest.fixture(scope="module")
def member():
    return benchmark_family(["narrow-speed"], n_test=2)[0]


@pytest.mark.parametrize("kappa", [0.0, 0.4])
def test_session_steps_equal_batch_conditioning(member, kappa):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8, noise_correlation=0.9,
                                        noise_white_fraction=kappa,
                                        observation_noise=1e-3).fit(member.train)
    assert model.noise_correlation_ == 0.9 and model.noise_white_fraction_ == kappa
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
    assert model.noise_white_fraction_ in WHITE_FRACTION_GRID
    choice = model.regularisation_
    assert choice.correlation == model.noise_correlation_
    assert choice.white_fraction == model.noise_white_fraction_
    # every correlation above 0 was scored with every white fraction, 0 only with 0
    shapes = set(zip(choice.correlations, choice.white_fractions, strict=True))
    assert shapes == {(0.0, 0.0)} | {(r, k) for r in CORRELATION_GRID[1:]
                                     for k in WHITE_FRACTION_GRID}
    model.save(tmp_path / "m.npz")
    loaded = mixip.load_model(tmp_path / "m.npz")
    assert loaded.noise_correlation_ == model.noise_correlation_
    assert loaded.noise_white_fraction_ == model.noise_white_fraction_
    assert loaded.noise_correlation is None and loaded.noise_white_fraction is None
    traj = member.test[1]
    ph = np.linspace(0.0, 1.0, len(traj))
    np.testing.assert_array_equal(
        loaded.predict(traj[:50, :6], phases=ph[:50]).mean,
        model.predict(traj[:50, :6], phases=ph[:50]).mean)


@pytest.mark.parametrize("bad", [-0.1, 1.0, 2, "0.5", True, None])
def test_correlation_validation_message(bad):
    with pytest.raises(ValueError, match=r"noise_correlation must be"):
        check_correlation(bad)


@pytest.mark.parametrize("bad", [-0.1, 1.5, "0.5", False, None, float("nan")])
def test_white_fraction_validation_message(bad):
    with pytest.raises(ValueError, match=r"noise_white_fraction must be"):
        check_white_fraction(bad)


def test_model_rejects_a_bad_white_fraction(member):
    with pytest.raises(ValueError, match=r"noise_white_fraction must be in \[0, 1\]"):
        mixip.InteractionPrimitives(observed="leader", noise_white_fraction=2.0).fit(
            member.train)


def test_a_fixed_shape_is_kept_and_the_others_chosen(member):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8, noise_correlation=0.8,
                                        noise_white_fraction=0.3).fit(member.train)
    assert (model.noise_correlation_, model.noise_white_fraction_) == (0.8, 0.3)
    choice = model.regularisation_
    assert set(choice.correlations) == {0.8} and set(choice.white_fractions) == {0.3}
    assert len(set(zip(choice.floors, choice.noise_scales, strict=True))) > 1


def test_model_rejects_a_bad_correlation(member):
    with pytest.raises(ValueError, match=r"noise_correlation must be in \[0, 1\)"):
        mixip.InteractionPrimitives(observed="leader", noise_correlation=1.0).fit(member.train)
