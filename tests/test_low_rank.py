"""The low-rank form diag(noise) + F F^T (mixture of PPCA) in conditioning and regression."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

import mixip
from mixip.datasets import synthetic_handover
from mixip.gaussian import BlockPosterior, LowRank, Regression
from mixip.interfaces import WeightMixture


def _low_rank(rng, k, m, latent, noise_scale=1.0):
    noise = noise_scale * rng.uniform(0.05, 1.0, (k, m))
    return LowRank(noise, rng.standard_normal((k, m, latent)))


@settings(max_examples=40, deadline=None)
@given(p=st.integers(1, 4), n=st.integers(2, 8), latent=st.integers(1, 6),
       steps=st.integers(1, 12), k=st.integers(1, 3), noise_scale=st.sampled_from([1e-4, 1.0]),
       seed=st.integers(0, 2**31 - 1))
def test_low_rank_batch_conditioning_equals_dense(p, n, latent, steps, k, noise_scale, seed):
    rng = np.random.default_rng(seed)
    m = p * n
    form = _low_rank(rng, k, m, latent, noise_scale)
    means = rng.standard_normal((k, m))
    log_w = np.log(rng.dirichlet(np.ones(k)))
    dense = BlockPosterior(means, form.dense(), log_w, p)
    fast = BlockPosterior(means, form.dense(), log_w, p, low_rank=form)
    phis = rng.uniform(0.0, 1.0, (steps, n))
    readings = rng.standard_normal((steps, p))
    a = dense.condition_batch(phis, readings, 0.03)
    b = fast.condition_batch(phis, readings, 0.03)
    scale = np.abs(a.covs).max()
    np.testing.assert_allclose(b.covs, a.covs, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(b.means, a.means, rtol=1e-7, atol=1e-8 * np.abs(a.means).max())
    np.testing.assert_allclose(b.log_weights, a.log_weights, rtol=1e-9, atol=1e-7)
    assert b.low_rank is None


def test_low_rank_marginal_likelihood_equals_scipy():
    rng = np.random.default_rng(3)
    p, n, latent = 3, 6, 2
    form = _low_rank(rng, 1, p * n, latent)
    mean = rng.standard_normal((1, p * n))
    prior = BlockPosterior(mean, form.dense(), np.zeros(1), p, low_rank=form)
    phis = rng.uniform(0, 1, (5, n))
    readings = rng.standard_normal((5, p))
    h = np.zeros((5 * p, p * n))
    for t in range(5):
        for d in range(p):
            h[t * p + d, d * n:(d + 1) * n] = phis[t]
    cov = h @ form.dense()[0] @ h.T + 0.1 * np.eye(5 * p)
    expected = stats.multivariate_normal(h @ mean[0], cov).logpdf(readings.ravel())
    got = prior.condition_batch(phis, readings, 0.1).log_weights[0]
    assert got == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_low_rank_regression_equals_dense(seed):
    rng = np.random.default_rng(seed)
    k, m, latent = 2, 30, 4
    form = _low_rank(rng, k, m, latent)
    means = rng.standard_normal((k, m))
    obs, ctl = np.arange(0, 12), np.arange(12, 30)
    dense = Regression.from_joint(means, form.dense(), obs, ctl)
    fast = Regression.from_joint(means, form.dense(), obs, ctl, form)
    np.testing.assert_allclose(fast.gain, dense.gain, rtol=1e-8, atol=1e-11)
    np.testing.assert_allclose(fast.residual_cov, dense.residual_cov, rtol=1e-8, atol=1e-11)


@pytest.fixture(scope="module")
def tasks():
    data = synthetic_handover(70, n_tasks=3, rng=4)
    demos = data.demonstrations()
    return demos.subset(range(60)), demos.subset(range(60, 70))


@pytest.mark.parametrize("labelled", [False, True])
def test_mppca_model_uses_the_low_rank_form_and_predicts_as_dense(tasks, labelled):
    train, test = tasks
    model = mixip.InteractionPrimitives("leader", n_basis=10, mixture="mppca",
                                        mixture_params={"n_components": 3, "latent_dim": 5},
                                        random_state=0)
    model.fit(train, labels=train.labels if labelled else None)
    form = model.mixture_.low_rank
    assert form is not None and form.factors.shape[:2] == model.mixture_.means.shape
    np.testing.assert_allclose(form.dense(), model.mixture_.covariances, rtol=1e-10,
                               atol=1e-14)
    dense = mixip.InteractionPrimitives("leader", n_basis=10)
    mix = model.mixture_
    dense._set_fitted(model.agents_, model.backends_, model.links_, model.weights_,
                      model.residual_var_, [WeightMixture(mix.weights, mix.means,
                                                          mix.covariances)])
    dense.observation_noise_ = model.observation_noise_
    dense.noise_correlation_ = model.noise_correlation_
    dense.noise_white_fraction_ = model.noise_white_fraction_
    dense._build_fitted()
    rows, ph = test[0][:40, :6], test.phases(0)
    a = model.predict(rows, ph[:40], at=ph)
    b = dense.predict(rows, ph[:40], at=ph)
    np.testing.assert_allclose(a.responsibilities, b.responsibilities, atol=1e-9)
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(a.cov, b.cov, rtol=1e-6, atol=1e-12)


def test_low_rank_form_survives_saving(tmp_path, tasks):
    train, _ = tasks
    model = mixip.InteractionPrimitives("leader", n_basis=8, mixture="mppca",
                                        mixture_params={"n_components": 2},
                                        random_state=1).fit(train)
    model.save(tmp_path / "m.npz")
    loaded = mixip.load_model(tmp_path / "m.npz")
    np.testing.assert_array_equal(loaded.mixture_.low_rank.factors,
                                  model.mixture_.low_rank.factors)
    assert loaded.observed_prior_.low_rank is not None


def test_bad_low_rank_forms_are_named():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"factors must have shape \(2, 5, L\)"):
        LowRank(np.ones((2, 5)), np.ones((2, 4, 1)))
    with pytest.raises(ValueError, match="noise variances must be positive"):
        LowRank(np.zeros((1, 3)), np.ones((1, 3, 1)))
    form = _low_rank(rng, 1, 4, 2)
    with pytest.raises(ValueError, match="disagrees with the covariances' diagonals"):
        WeightMixture(np.ones(1), np.zeros((1, 4)), np.eye(4)[None], form)
    with pytest.raises(ValueError, match=r"low-rank form of shape \(1, 4\) for a mixture of "
                                         r"shape \(1, 3\)"):
        WeightMixture(np.ones(1), np.zeros((1, 3)), np.eye(3)[None], form)
