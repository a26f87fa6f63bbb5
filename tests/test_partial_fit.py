"""model.partial_fit: more demonstrations without starting over, equal to a refit."""

import numpy as np
import pytest

import mixip


@pytest.fixture(scope="module")
def demos():
    return mixip.datasets.synthetic_handover(46, rng=8).demonstrations()


def _refit_with_the_same_choices(model, demos, **kwargs):
    return mixip.InteractionPrimitives(
        observed="leader", n_basis=model.n_basis, random_state=model.random_state,
        mixture_params={**(kwargs.pop("mixture_params", {}) or {}),
                        "covariance_floor": model.covariance_floor_},
        observation_noise=model.observation_noise_,
        noise_correlation=model.noise_correlation_,
        noise_white_fraction=model.noise_white_fraction_, **kwargs).fit(demos)


@pytest.mark.parametrize("kwargs", [
    {},
    {"strategy": "one-to-one"},
    {"mixture": "gmm", "mixture_params": {"n_components": 2}},
], ids=["gaussian", "one-to-one", "gmm"])
def test_partial_fit_equals_a_refit_on_all_demonstrations(demos, kwargs):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, random_state=0,
                                        **kwargs).fit(demos.subset(range(30)))
    chosen = (model.covariance_floor_, model.noise_scale_, model.noise_correlation_,
              model.noise_white_fraction_)
    assert model.partial_fit(demos.subset(range(30, 40))) is model
    assert (model.covariance_floor_, model.noise_scale_, model.noise_correlation_,
            model.noise_white_fraction_) == chosen
    refit = _refit_with_the_same_choices(model, demos.subset(range(40)), **dict(kwargs))
    np.testing.assert_array_equal(model.weights_, refit.weights_)
    np.testing.assert_array_equal(model.lengths_, refit.lengths_)
    np.testing.assert_allclose(model.residual_var_, refit.residual_var_, rtol=1e-12)
    np.testing.assert_allclose(model.mixture_.means, refit.mixture_.means, rtol=0, atol=1e-10)
    np.testing.assert_allclose(model.mixture_.covariances, refit.mixture_.covariances,
                               rtol=0, atol=1e-10)
    assert model.observation_noise_ == pytest.approx(refit.observation_noise_, rel=1e-12)
    traj, phases = demos[44], demos.phases(44)
    a = model.predict(traj[:50, :6], phases=phases[:50], at=phases)
    b = refit.predict(traj[:50, :6], phases=phases[:50], at=phases)
    np.testing.assert_allclose(a.mean, b.mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.cov, b.cov, rtol=0, atol=1e-10)
    # sessions see the new state (the plugins' FittedModel was rebuilt)
    assert model.fitted_.observed_weights.shape[0] == 40
    assert model.session().step(traj[0, :6], phase=0.0).halted is False


def test_a_single_gaussian_is_the_sample_moments_of_all_weights(demos):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8, mixture_params={
        "covariance_floor": 0.0}).fit(demos.subset(range(20)))
    model.partial_fit(demos.subset(range(20, 35)))
    w = model.weights_
    sample = np.cov(w, rowvar=False)                                 # eq. 3.7
    sample[np.diag_indices_from(sample)] += 1e-10 * np.mean(np.diag(sample))   # the jitter
    np.testing.assert_allclose(model.mixture_.means[0], w.mean(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.mixture_.covariances[0], sample, rtol=1e-10, atol=1e-14)


def test_partial_fit_refuses_what_it_cannot_do_exactly(demos, tmp_path):
    labelled = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(
        demos.subset(range(20)), labels=[0] * 10 + [1] * 10)
    with pytest.raises(ValueError, match="fitted with task labels, which it does not keep"):
        labelled.partial_fit(demos.subset(range(20, 25)))
    calibrated = mixip.InteractionPrimitives(observed="leader", n_basis=8, calibration="cv",
                                             random_state=0).fit(demos.subset(range(20)))
    with pytest.raises(ValueError, match=r"band is calibrated \(calibration='cv'\)"):
        calibrated.partial_fit(demos.subset(range(20, 25)))
    plain = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(demos.subset(
        range(20)))
    other = mixip.DemonstrationSet([t[:, :6] for t in demos.subset(range(2))],
                                   [mixip.Agent("a", 3), mixip.Agent("b", 3)])
    with pytest.raises(ValueError, match="needs demonstrations of the model's agents"):
        plain.partial_fit(other)
    with pytest.raises(ValueError, match="expects a DemonstrationSet, got list"):
        plain.partial_fit(list(demos))
    plain.save(tmp_path / "m.npz")
    loaded = mixip.load_model(tmp_path / "m.npz")
    assert loaded.supervised_ is False
    loaded.partial_fit(demos.subset(range(20, 25)))
    assert loaded.weights_.shape[0] == 25


def test_a_session_learns_the_interaction_it_just_ran(handover):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8,
                                        mixture_params={"covariance_floor": 1e-3},
                                        observation_noise=1e-3, noise_correlation=0.0)
    model.fit(handover.subset(range(20)))
    reference = mixip.InteractionPrimitives(**model.get_params()).fit(
        handover.subset(range(21)))
    traj, phases = handover[20], handover.phases(20)
    session = model.session(keep=True)
    for row, phase in zip(traj[:, :6], phases, strict=True):
        session.step(row, phase=phase)
    session.step(np.full(6, np.nan), phase=1.0)          # refused: not kept
    assert len(session.readings) == len(traj)
    session.learn(traj[:, 6:])
    np.testing.assert_allclose(model.mixture_.means, reference.mixture_.means, atol=1e-10)
    np.testing.assert_allclose(model.mixture_.covariances, reference.mixture_.covariances,
                               atol=1e-10)
    assert session.readings == [] and not session.halted
    assert session.prior is model.observed_prior_
    out = session.step(traj[0, :6], phase=0.0)
    assert not out.halted


def test_learn_says_what_it_needs(handover):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(
        handover.subset(range(20)))
    with pytest.raises(ValueError, match=r"start it with model.session\(keep=True\)"):
        model.session().learn(np.zeros((3, 6)))
    session = model.session(keep=True)
    with pytest.raises(ValueError, match="at least 2 accepted readings, the session kept 0"):
        session.learn(np.zeros((0, 6)))
    for i in range(3):
        session.step(handover[0][i, :6], phase=i / 100)
    with pytest.raises(ValueError, match=r"finite, shape \(3, 6\), got shape \(3, 5\)"):
        session.learn(np.zeros((3, 5)))
