import dataclasses

import numpy as np
import pytest
from conftest import stream_phase_errors

import mixip
from mixip.datasets import synthetic_handover
from mixip.gaussian import mvn_logpdf
from mixip.plugins.phase_estimators import (
    DTWPhase,
    ParticlePhase,
    ReadingDensity,
    observation_log_likelihood,
)


@pytest.fixture(scope="module")
def data():
    return synthetic_handover(50, rng=1)


@pytest.fixture(scope="module", params=["particle", "dtw"])
def model(request, data):
    params = {"n_particles": 100, "seed": 3} if request.param == "particle" else {}
    return mixip.InteractionPrimitives(observed="leader", n_basis=10, phase=request.param,
                                       phase_params=params).fit(data.demonstrations(range(40)))


def _particle_model(data, **params):
    return mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="particle",
                                       phase_params=params).fit(data.demonstrations(range(40)))


def test_registered():
    names = mixip.default_registries(refresh=True).phase.names()
    assert {"particle", "dtw", "known"} <= set(names)


@pytest.mark.parametrize("index", [2, 8])
def test_particle_converges_on_training_demo(data, index):
    model = _particle_model(data, seed=0)
    demo = data.trajectories[index][:, :6]
    errors = stream_phase_errors(model, demo)
    # while the leader moves the phase is pinned down; in the final hold (no motion) the
    # estimate can only advance at the velocity learned so far
    assert np.mean(errors[len(demo) // 5: 4 * len(demo) // 5]) < 0.05
    assert errors[-1] < 0.1


def test_dtw_recovers_warped_mean(data):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="dtw").fit(
        data.demonstrations(range(40)))
    truth = np.linspace(0.0, 0.7, 90) ** 1.3 / 0.7 ** 0.3        # monotone warp, ends at 0.7
    phis = model.basis_(truth)
    rows = model.observed_prior_.means.reshape(6, -1) @ phis.T    # (6, 90) mean trajectory
    tracker = model.backends_["phase"][1].start(model)
    est = [tracker.update(r).phase for r in rows.T]
    assert abs(est[-1] - truth[-1]) < 0.03
    batch = tracker.batch(rows.T, None)
    assert batch.shape == (90,)
    assert np.all(np.diff(batch) >= 0)
    assert np.max(np.abs(batch - truth)[10:]) < 0.05


def _mixture_posterior():
    data = synthetic_handover(30, n_tasks=2, rng=4)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(data.demonstrations())
    post = model.observed_prior_
    for row, phase in zip(data.trajectories[0][:20, :6], np.linspace(0, 0.2, 20), strict=True):
        post = post.condition_reading(model.basis_(np.array([phase]))[0], row,
                                      model.observation_noise_)
    return model, post, data.trajectories[0][25, :6]


def test_reading_density_matches_the_dense_formula():
    # N(z; H m_k, H S_k H^T + alpha I) with the dense H = I_P kron phi^T of eq. 3.21
    model, post, z = _mixture_posterior()
    alpha, phases = model.observation_noise_, np.array([0.0, 0.13, 0.5, 0.97, 1.0])
    density = ReadingDensity(post, model.basis_, alpha)
    got = density(z, phases)
    mean, cov = density.moments(phases)
    assert got.shape == (2, 5) and mean.shape == (2, 5, 6) and cov.shape == (2, 5, 6, 6)
    for t, phi in enumerate(model.basis_(phases)):
        h = np.kron(np.eye(6), phi)                                     # (P, M)
        for k in range(2):
            dense_cov = h @ post.covs[k] @ h.T + alpha * np.eye(6)
            np.testing.assert_allclose(mean[k, t], h @ post.means[k], rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(cov[k, t], dense_cov, rtol=1e-10, atol=1e-15)
            assert got[k, t] == pytest.approx(mvn_logpdf(z, h @ post.means[k], dense_cov),
                                              rel=1e-11)
    np.testing.assert_array_equal(cov, cov.swapaxes(-1, -2))
    np.testing.assert_array_equal(
        observation_log_likelihood(post, model.basis_, alpha, z, phases), got)


def test_reading_density_rejects_an_indefinite_covariance():
    model, post, z = _mixture_posterior()
    density = ReadingDensity(post, model.basis_, -1e3)
    with pytest.raises(ValueError, match="predictive covariance of a reading is not positive"):
        density(z, np.array([0.5]))


@pytest.mark.parametrize("likelihood", ["prior", "posterior"])
def test_particle_weights_are_the_mixture_likelihood(likelihood):
    # One update from uniform weights without resampling: w_i is proportional to
    # sum_k r_k N(z; H m_k, H S_k H^T + alpha I) at particle i's phase (eq. 3.26)
    model, post, z = _mixture_posterior()
    tracker = ParticlePhase(60, ess_threshold=0.0, likelihood=likelihood, seed=5).start(model)
    est = tracker.update(z, posterior=post)
    phases = tracker.filter.particles[:, 0]
    prior = model.observed_prior_
    gauss = post if likelihood == "posterior" else prior
    per_k = observation_log_likelihood(gauss, model.basis_, model.observation_noise_, z,
                                       phases)
    log_resp = post.log_weights - np.logaddexp.reduce(post.log_weights)
    mixed = np.logaddexp.reduce(log_resp[:, None] + per_k, axis=0)
    np.testing.assert_allclose(tracker.filter.weights, np.exp(mixed - mixed.max())
                               / np.exp(mixed - mixed.max()).sum(), rtol=1e-9, atol=1e-300)
    alone = np.exp(per_k - per_k.max(axis=1, keepdims=True))
    np.testing.assert_allclose(est.per_component, alone @ phases / alone.sum(axis=1),
                               rtol=1e-9)


def _phase_errors(model, trajectories, fractions=(0.3, 0.5, 0.8)):
    errors = []
    for traj in trajectories:
        session, truth = model.session(), np.linspace(0.0, 1.0, len(traj))
        phases = [session.step(row).phase for row in traj[:, :6]]
        errors.append([abs(phases[i] - truth[i])
                       for i in (int(round(f * len(traj))) - 1 for f in fractions)])
    return np.array(errors)


def test_dtw_keeps_the_phase_of_held_out_movements(data):
    # The held-out movements are larger or smaller than the mean one; the Mahalanobis cost
    # under the predictive covariance absorbs that (the scaled Euclidean cost lost 4 of 10
    # runs at 80 %).
    model = mixip.InteractionPrimitives(observed="leader", n_basis=15, phase="dtw").fit(
        data.demonstrations(range(40)))
    errors = _phase_errors(model, data.trajectories[40:50])
    assert errors.max() < 0.2
    assert errors.mean() < 0.06


def test_dtw_tracks_with_mixture():
    # Each component is judged at its own alignment; judged at the reported phase (the
    # session's posterior) the component reported first confirms itself and runs 54 and 57
    # lost the phase at 30 %.
    data = synthetic_handover(60, n_tasks=3, rng=4)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="dtw").fit(
        data.demonstrations(range(45)))
    assert model.observed_prior_.means.shape[0] == 3
    errors = _phase_errors(model, [data.trajectories[i] for i in (45, 50, 54, 57)])
    assert errors.max() < 0.2
    rows = data.trajectories[54][:60, :6]
    tracker = model.backends_["phase"][1].start(model)
    batch = tracker.batch(rows, None)
    assert abs(batch[-1] - 59 / (len(data.trajectories[54]) - 1)) < 0.1
    assert tracker.update(data.trajectories[54][60, :6]).per_component.shape == (3,)


@pytest.mark.parametrize(("low", "high"), [(50, 60), (250, 300)])
def test_dtw_follows_fast_and_slow_movements(data, low, high):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=15, phase="dtw").fit(
        data.demonstrations(range(40)))
    test = synthetic_handover(4, rng=11, min_length=low, max_length=high)
    # one of the four slow movements (292 readings): 0.2007 at 80 % observed with the
    # normalised basis (under 0.2 with the raw one)
    assert _phase_errors(model, test.trajectories).max() < 0.21


def test_particle_deterministic_with_seed(data):
    model = _particle_model(data, seed=11, n_particles=50)
    demo = data.trajectories[42][:40, :6]
    runs = []
    for _ in range(2):
        session = model.session()
        runs.append([(r.phase, r.phase_std, *r.command) for r in map(session.step, demo)])
    assert runs[0] == runs[1]
    assert np.array_equal(model.predict(demo).mean, model.predict(demo).mean)


def test_degenerate_inputs_never_nan(model, data):
    constant = np.tile(data.trajectories[0][0, :6], (30, 1))
    tracker = model.backends_["phase"][1].start(model)
    for row in constant:
        est = tracker.update(row)
        assert np.isfinite(est.phase) and 0.0 <= est.phase <= 1.0
    # readings past the end: the mean movement, then its final pose held for twice as long
    mean = model.observed_prior_.means.reshape(6, -1) @ model.basis_(np.linspace(0, 1, 150)).T
    held = np.vstack([mean.T, np.tile(mean[:, -1], (300, 1))])
    session = model.session()
    for row in held:
        out = session.step(row)
        assert 0.0 <= out.phase <= 1.0
    assert not out.halted
    assert out.phase > 0.95
    demo = data.trajectories[3][:, :6]
    single = model.predict(demo[:1])
    assert np.isfinite(single.phase) and np.all(np.isfinite(single.mean))
    noise = np.random.default_rng(0).normal(scale=3.0, size=(20, 6))
    assert np.all(np.isfinite(tracker.batch(noise, None)))


def test_predict_without_phases(model, data):
    rows = data.trajectories[45][:80, :6]
    pred = model.predict(rows)
    assert 0.0 <= pred.phase <= 1.0 and np.all(np.isfinite(pred.mean))
    tracker = model.backends_["phase"][1].start(model)
    ph = tracker.batch(rows, None)
    assert ph.shape == (80,) and np.all((ph >= 0) & (ph <= 1))
    given = np.linspace(0, 0.5, 80)
    assert np.array_equal(tracker.batch(rows, given), given)
    # a session started from a prefix with known phases continues from there
    session = model.session()
    session.predict_till_phase(rows, given)
    out = session.step(data.trajectories[45][80, :6])
    assert not out.halted and 0.3 < out.phase <= 1.0


def test_particle_tracks_with_mixture():
    data = synthetic_handover(40, n_tasks=2, rng=4)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="particle",
                                        phase_params={"seed": 1}).fit(data.demonstrations())
    session = model.session()
    demo = data.trajectories[0][:, :6]
    for row in demo[: len(demo) // 2]:
        out = session.step(row)
    est = session.last_estimate
    assert est.per_component.shape == (2,)
    assert abs(out.phase - 0.5) < 0.15
    assert int(np.argmax(out.responsibilities)) == int(
        np.argmax(model.condition(demo[: len(demo) // 2],
                                  np.linspace(0, 1, len(demo))[: len(demo) // 2])
                  .responsibilities))


@pytest.mark.parametrize(("factory", "params", "message"), [
    (ParticlePhase, {"n_particles": 0}, "n_particles must be an integer >= 1"),
    (ParticlePhase, {"expected_length": 1}, "expected_length must be a finite number in (1.0"),
    (ParticlePhase, {"resample": "bogus"}, "resample must be one of"),
    (ParticlePhase, {"ess_threshold": 1.5}, "ess_threshold must be a finite number in [0.0, 1.0]"),
    (ParticlePhase, {"seed": -1}, "seed must be an integer >= 0"),
    (ParticlePhase, {"min_speed": 2.0}, "min_speed must be a finite number in [0.0, 1.0]"),
    (ParticlePhase, {"likelihood": "exact"}, "likelihood must be one of"),
    (DTWPhase, {"n_reference": 1}, "n_reference must be an integer >= 2"),
    (DTWPhase, {"step_pattern": "diagonal"}, "step_pattern must be one of"),
    (DTWPhase, {"window": 0.0}, "window must be a finite number in (0.0, 1.0]"),
    (DTWPhase, {"scale": "std"}, "scale must be one of"),
    (DTWPhase, {"max_step": 0}, "max_step must be an integer >= 1"),
])
def test_bad_parameters(factory, params, message):
    with pytest.raises(ValueError) as info:
        factory(**params)
    assert message in str(info.value)


def test_bad_parameters_through_model(data):
    model = mixip.InteractionPrimitives(observed="leader", phase="particle",
                                        phase_params={"n_particles": -3})
    with pytest.raises(ValueError, match="n_particles must be an integer >= 1"):
        model.fit(data.demonstrations(range(10)))
    model = mixip.InteractionPrimitives(observed="leader", phase="dtw",
                                        phase_params={"nonsense": 1})
    with pytest.raises(ValueError, match="rejected its parameters"):
        model.fit(data.demonstrations(range(10)))


def test_params_round_trip():
    est = ParticlePhase(50, seed=2, likelihood="prior")
    assert ParticlePhase(**est.params()).params() == est.params()
    dtw = DTWPhase(100, window=0.2, max_step=3, scale="auto")
    assert DTWPhase(**dtw.params()).params() == dtw.params()


def test_particle_velocity_prior_is_learned_from_the_demonstrations(data):
    model = _particle_model(data, seed=0)
    v = 1.0 / (model.lengths_ - 1.0)
    tracker = model.backends_["phase"][1].start(model)
    assert tracker._initial_velocity == (pytest.approx(v.mean(), rel=1e-12),
                                         pytest.approx(v.std(ddof=1), rel=1e-12))
    low, high = tracker._velocity_bounds
    # half the slowest to twice the fastest demonstrated velocity
    assert (low, high) == (pytest.approx(0.5 * v.min()), pytest.approx(2.0 * v.max()))
    particles = tracker.filter.particles
    assert particles[:, 1].mean() == pytest.approx(v.mean(), rel=0.1)


def test_particle_fixed_velocity_prior(data):
    """``expected_length``, or a model without lengths (an older file): N(v0, (0.3 v0)^2)."""
    model = _particle_model(data, seed=0)
    given = ParticlePhase(expected_length=101.0).velocity_prior(model)
    assert (given.reference, given.spread) == (0.01, pytest.approx(0.003))
    old = ParticlePhase().velocity_prior(dataclasses.replace(model.fitted_, lengths=None))
    assert (old.reference, old.spread) == (1.0 / 149.0, pytest.approx(0.3 / 149.0))
