"""The joint phase-weight estimators ``bip`` (EKF) and ``ensemble`` (ensemble Kalman filter)."""

import dataclasses
import json

import numpy as np
import pytest
from conftest import assert_same_mixture_estimate, stream_phase_errors
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import mixip
from mixip.datasets import synthetic_handover
from mixip.gaussian import BlockPosterior, DeferredPosterior
from mixip.plugins.bayesian_ip import (
    MERGE_CHECKS,
    MERGE_EVERY,
    BayesianIP,
    EnsembleBIP,
    JointEKF,
    demonstrated_velocity_prior,
    fixed_velocity_prior,
    merge_cost,
    merge_hypotheses,
    velocity_hypotheses,
    within_components,
)

WIDE = {"min_speed": 0.0, "max_speed": 1e6}      # velocity bounds that do not bind here


@pytest.fixture(scope="module")
def data():
    return synthetic_handover(50, rng=1)


@pytest.fixture(scope="module")
def model(data):
    # a floor of 0.05 keeps every sample covariance of the filters' joint prior positive
    # definite (no conditional-variance correction), so the exact moments can be checked;
    # a given observation noise is the filters' residual r too (noise_scale_ = 1)
    return mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip",
                                       observation_noise=1e-4,
                                       mixture_params={"covariance_floor": 0.05}).fit(
        data.demonstrations(range(40)))


def _tracker(model, name="bip", **params):
    if name == "ensemble":
        params.setdefault("seed", 0)
    estimator = mixip.default_registries().phase.create(name, **params)
    return estimator.start(model)


def _run(tracker, rows):
    return [tracker.update(row) for row in rows]


def test_registered():
    names = mixip.default_registries(refresh=True).phase.names()
    assert {"bip", "ensemble"} <= set(names)


# ----------------------------------------------------------------------------- the EKF
def _interior_filter(model, data, steps=40, **params) -> JointEKF:
    """A filter after ``steps`` readings of a held-out demonstration (non-trivial covariance)."""
    tracker = _tracker(model, **{**WIDE, **params})
    _run(tracker, data.trajectories[44][:steps, :6])
    tracker.filter.predict()
    return tracker.filter


def test_jacobian_matches_central_differences(model, data):
    ekf = _interior_filter(model, data)
    state = ekf.means[:1].copy()
    jac = ekf.jacobian(state)[0]                                   # (P, D)
    h = 1e-6
    numeric = np.empty_like(jac)
    for i in range(state.shape[1]):
        up, down = state.copy(), state.copy()
        up[0, i] += h
        down[0, i] -= h
        numeric[:, i] = (ekf.measure(up)[0] - ekf.measure(down)[0]) / (2 * h)
    np.testing.assert_allclose(jac, numeric, rtol=1e-7, atol=1e-8 * np.abs(jac).max())
    assert np.all(jac[:, 1] == 0.0)                                # the velocity is unobserved


def _dense_update(model, mean, cov, z):
    """The linearised Kalman update of one state with a dense Jacobian (Joseph form)."""
    p = model.n_observed_dofs
    alpha = model.observation_noise_ * 16.0
    tau = np.array([mean[0]])
    w = mean[2:].reshape(p, model.basis_.n_basis)
    jac = np.hstack([(w @ model.basis_.derivative(tau)[0])[:, None], np.zeros((p, 1)),
                     np.kron(np.eye(p), model.basis_(tau))])       # dense J, (P, D)
    resid = z - np.kron(np.eye(p), model.basis_(tau)) @ mean[2:]
    s = jac @ cov @ jac.T + alpha * np.eye(p)
    gain = cov @ jac.T @ np.linalg.inv(s)
    joseph = np.eye(cov.shape[0]) - gain @ jac
    _, logdet = np.linalg.slogdet(2 * np.pi * s)
    return (mean + gain @ resid, joseph @ cov @ joseph.T + alpha * gain @ gain.T,
            -0.5 * (resid @ np.linalg.solve(s, resid) + logdet))


def test_update_equals_dense_linearised_kalman_update(model, data):
    """Every velocity hypothesis (updated together, stacked) is its own dense EKF update."""
    ekf = _interior_filter(model, data)
    means, covs = ekf.means.copy(), ekf.covs.copy()
    assert means.shape[0] == 5                                     # n_velocities
    z = data.trajectories[44][40, :6]
    before = ekf.log_weights.copy()
    loglik = ekf.update(z)
    for h in range(means.shape[0]):
        expected_mean, expected_cov, expected_ll = _dense_update(model, means[h], covs[h], z)
        assert 0.0 < expected_mean[0] < 1.0                        # no clamping involved
        np.testing.assert_allclose(ekf.means[h], expected_mean, rtol=0, atol=1e-10)
        np.testing.assert_allclose(ekf.covs[h], expected_cov, rtol=0,
                                   atol=1e-10 * np.abs(covs[h]).max())
        np.testing.assert_array_equal(ekf.covs[h], ekf.covs[h].T)
        np.testing.assert_allclose(loglik[h], expected_ll, rtol=1e-10)
    np.testing.assert_allclose(ekf.log_weights - before, loglik, rtol=0, atol=1e-12)


def test_forecast_covariance_is_formed_when_read_and_never_edited_after(model, data):
    """``predict`` defers ``F Sigma F^T + Q``; what is read is never changed by ``update``."""
    ekf = _interior_filter(model, data)
    ekf.update(data.trajectories[44][40, :6])
    before = ekf.covs.copy()
    ekf.predict()
    forecast = ekf.covs                                  # formed now, on this read
    f = np.eye(before.shape[1])
    f[0, 1] = 1.0                                        # phase += velocity
    q = np.zeros_like(f)
    q[0, 0], q[1, 1] = ekf._q
    np.testing.assert_allclose(forecast, f @ before @ f.T + q, rtol=0,
                               atol=1e-14 * np.abs(before).max())
    np.testing.assert_array_equal(forecast, np.swapaxes(forecast, 1, 2))
    kept = forecast.copy()
    ekf.update(data.trajectories[44][41, :6])
    np.testing.assert_array_equal(forecast, kept)        # the update wrote a new array
    assert ekf.covs is not forecast


def test_a_read_of_the_forecast_changes_no_result(model, data):
    """Reading ``covs`` between forecast and update gives the same filter, bit for bit."""
    rows = data.trajectories[44][:60, :6]
    plain, peeked = _tracker(model, **WIDE), _tracker(model, **WIDE)
    for row in rows:
        a = plain.update(row)
        if peeked._started:
            peeked.filter.predict()
            peeked.filter.covs                            # noqa: B018 (forms the forecast)
            peeked.filter.update(row)
            b = peeked._estimate()
        else:
            b = peeked.update(row)
        assert a.phase == b.phase
    np.testing.assert_array_equal(plain.filter.covs, peeked.filter.covs)
    np.testing.assert_array_equal(plain.filter.means, peeked.filter.means)


def test_the_shared_posterior_defers_its_covariances(model, data):
    """The merged weights' covariances are the exact mixture moments, computed when read."""
    tracker = _tracker(model)
    for row in data.trajectories[44][:30, :6]:
        estimate = tracker.update(row)
    post = estimate.posterior
    assert isinstance(post, DeferredPosterior) and post._covs is None
    m = post.means.shape[1]
    assert post.covariance_shape == (1, m, m) and post._covs is None  # the shape is free
    f = tracker.filter
    w = np.exp(f.log_weights - f.log_weights.max())
    w /= w.sum()
    mean = w @ f.means[:, 2:]
    dev = f.means[:, 2:] - mean
    cov = np.einsum("g,gij->ij", w, f.covs[:, 2:, 2:] + dev[:, :, None] * dev[:, None, :])
    eager = merge_hypotheses(f.means, f.covs, f.log_weights, np.zeros(5, int), 1,
                             model.n_observed_dofs, skip=2)
    assert type(eager) is BlockPosterior
    tracker.update(data.trajectories[44][30, :6])        # the filter moves on first
    np.testing.assert_allclose(post.means[0], mean, rtol=0, atol=1e-15)
    np.testing.assert_allclose(post.covs[0], cov, rtol=0, atol=1e-13 * np.abs(cov).max())
    np.testing.assert_array_equal(post.covs, eager.covs)   # the same sums, deferred
    np.testing.assert_array_equal(post.covs[0], post.covs[0].T)
    assert post.covs is post.covs                        # computed once


class _PlainBasis:
    """The model's basis without ``values_and_derivative`` (a plugin's minimal basis)."""

    def __init__(self, basis):
        self._basis = basis
        self.n_basis = basis.n_basis

    def __call__(self, phases):
        return self._basis(phases)

    def derivative(self, phases):
        return self._basis.derivative(phases)


def test_a_basis_without_values_and_derivative_gives_the_same_filter(model, data):
    ekf = _interior_filter(model, data)
    plain = JointEKF.__new__(JointEKF)
    plain.__dict__.update({**ekf.__dict__, "basis": _PlainBasis(ekf.basis)})
    z = data.trajectories[44][40, :6]
    np.testing.assert_allclose(plain.update(z), ekf.update(z), rtol=1e-12)
    np.testing.assert_allclose(plain.means, ekf.means, rtol=0, atol=1e-14)
    np.testing.assert_allclose(plain.covs, ekf.covs, rtol=0, atol=1e-14)


def test_exact_phase_reduces_to_block_conditioning(model, data):
    """With no phase or velocity uncertainty the weights update as condition_reading."""
    exact = {"initial_phase_std": 0.0, "velocity_spread": 0.0, "phase_noise": 0.0,
             "velocity_noise": 0.0, "noise_scale": 1.0, "n_velocities": 1,
             "covariance_floor": None}                  # the model's prior
    tracker = _tracker(model, expected_length=101.0, **exact)
    rows = data.trajectories[41][:30, :6]
    posterior = model.observed_prior_
    alpha = model.observation_noise_
    for i, row in enumerate(rows):
        est = tracker.update(row)
        assert est.phase == pytest.approx(i / 100.0, abs=1e-12)
        assert est.std == 0.0
        posterior = posterior.condition_reading(model.basis_(np.array([i / 100.0]))[0], row,
                                                alpha)
    ekf = tracker.filter
    np.testing.assert_allclose(ekf.means[:, 2:], posterior.means, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ekf.covs[:, 2:, 2:], posterior.covs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ekf.log_weights, posterior.log_weights, rtol=1e-10)


def test_given_phases_reduce_to_batch_conditioning(model, data):
    """batch(rows, phases) observes each phase exactly: the weights match condition_batch.

    (With the velocity independent of the weights; with ``velocity_weights`` the velocity
    the phases imply also informs the weights.)
    """
    tracker = _tracker(model, noise_scale=1.0, velocity_weights=False, n_velocities=1,
                       covariance_floor=None)
    rows = data.trajectories[42][:50, :6]
    phases = np.linspace(0.0, 1.0, len(data.trajectories[42]))[:50]
    out = tracker.batch(rows, phases)
    np.testing.assert_array_equal(out, phases)
    expected = model.observed_prior_.condition_batch(model.basis_(phases), rows,
                                                     model.observation_noise_)
    ekf = tracker.filter
    assert ekf.means[0, 0] == phases[-1] and ekf.covs[0, 0, 0] == 0.0
    np.testing.assert_allclose(ekf.means[:, 2:], expected.means, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ekf.covs[:, 2:, 2:], expected.covs, rtol=0, atol=1e-11)
    np.testing.assert_allclose(ekf.log_weights, expected.log_weights, rtol=1e-9)
    # the velocity was learned from the given phases: the next forecast continues them
    assert ekf.means[0, 1] == pytest.approx(np.diff(phases).mean(), rel=0.05)


def test_covariance_stays_symmetric_psd(model, data):
    tracker = _tracker(model)
    traj = data.trajectories[43][:, :6]
    rows = np.vstack([traj, np.repeat(traj[-1:], 300, axis=0)])   # long past the end
    _run(tracker, rows)
    cov = tracker.filter.covs[0]
    np.testing.assert_array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > -1e-12 * np.abs(cov).max()


# --------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("name", ["bip", "ensemble"])
@pytest.mark.parametrize("index", [2, 8])
def test_converges_on_training_demo(data, name, index):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=15, phase=name,
                                        random_state=0).fit(data.demonstrations(range(40)))
    demo = data.trajectories[index][:, :6]
    errors = stream_phase_errors(model, demo)
    # the phase is normalised time: a demonstration's own time warp is only partly
    # recoverable from its readings, so errors of a few hundredths remain. The ensemble
    # moves its velocity only through sampled covariances: on demo 8 (188 readings, the
    # demonstrated mean is 138) its error is 0.057 to 0.095 over seeds, ensemble sizes
    # and velocity priors (0.100 with the cross-validated observation noise)
    bound = 0.06 if name == "bip" else 0.11
    assert np.mean(errors[len(demo) // 5: 4 * len(demo) // 5]) < bound
    assert errors[-1] < 0.1


@pytest.mark.parametrize("name", ["bip", "ensemble"])
@pytest.mark.parametrize("length", [100, 120, 200])
def test_tracks_the_mean_movement_at_another_speed(model, name, length):
    """The prior mean movement, played in ``length`` readings (150 expected).

    The fixed velocity prior: 200 readings is longer than every training demonstration
    (102 to 194), and the learned prior ties the mean movement to the mean speed.
    """
    truth = np.linspace(0.0, 1.0, length)
    rows = (model.observed_prior_.means.reshape(6, -1) @ model.basis_(truth).T).T
    estimates = _run(_tracker(model, name, expected_length=150.0), rows)
    errors = np.abs([e.phase for e in estimates] - truth)
    # the ensemble at 200 readings: 0.066 with the cross-validated observation noise (the
    # larger alpha moves its sampled velocities more slowly)
    assert errors[length // 3:].max() < (0.07 if name == "ensemble" else 0.05)
    # the ensemble's last phase at 100 readings: 0.038 with the normalised basis
    assert errors[-1] < (0.04 if name == "ensemble" else 0.03)
    v_true = 1.0 / (length - 1)
    assert estimates[-length // 4].velocity == pytest.approx(v_true, rel=0.2)


def test_mixture_responsibilities_follow_the_task():
    tasks = synthetic_handover(40, n_tasks=2, rng=4)
    train = tasks.demonstrations(range(30))
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip").fit(train)
    assert model.observed_prior_.means.shape[0] == 2
    for index in (30, 31, 32, 33):
        tracker = model.backends_["phase"][1].start(model)
        traj = tasks.trajectories[index]
        estimates = _run(tracker, traj[: len(traj) // 2, :6])
        lw = tracker.filter.log_weights                 # the live velocity hypotheses
        resp = np.exp(lw - lw.max())
        resp = np.bincount(tracker.component, weights=resp, minlength=2) / resp.sum()
        assert np.argmax(resp) == tasks.labels[index]
        assert resp.max() > 0.99
        assert estimates[-1].per_component.shape == (2,)
        true_phase = (len(traj) // 2 - 1) / (len(traj) - 1)
        assert abs(estimates[-1].phase - true_phase) < 0.08


def test_pruning_drops_hypotheses_and_changes_nothing_visible():
    """Hypotheses 40 nats below the best weigh < 4e-18: dropping them is invisible."""
    tasks = synthetic_handover(40, n_tasks=2, rng=4)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip").fit(
        tasks.demonstrations(range(30)))
    traj = tasks.trajectories[31][:, :6]
    pruned = model.with_phase("bip", {"retire": None}).backends_["phase"][1].start(model)
    full = model.with_phase("bip", {"prune": None, "retire": None}).backends_["phase"][
        1].start(model)
    sizes = []
    for row in traj[: 2 * len(traj) // 3]:
        a, b = pruned.update(row), full.update(row)
        sizes.append(pruned.filter.log_weights.size)
        assert a.phase == pytest.approx(b.phase, abs=1e-12)
        assert a.std == pytest.approx(b.std, abs=1e-12)
        resp = b.posterior.responsibilities
        np.testing.assert_allclose(a.posterior.responsibilities, resp, rtol=0, atol=1e-12)
        # a component of weight < 1e-12 is now its best hypothesis alone; the others agree
        alive = resp > 1e-12
        np.testing.assert_allclose(a.per_component[alive], b.per_component[alive], rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(a.posterior.means[alive], b.posterior.means[alive],
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(resp @ a.posterior.means[:, :10], resp @ b.posterior.means[
            :, :10], rtol=0, atol=1e-12)
    assert full.filter.log_weights.size == 10                   # K G = 2 x 5, never pruned
    assert sizes[0] == 10 and 2 <= sizes[-1] < 10                # each component keeps one
    assert set(pruned.component.tolist()) == {0, 1}
    with pytest.raises(ValueError, match="prune"):
        mixip.plugins.bayesian_ip.BayesianIP(prune=0.0)


def test_retiring_a_hopeless_task_changes_nothing_but_its_cost():
    """A task 1000 nats below weighs an exact 0: retiring it changes nothing beyond rounding."""
    tasks = synthetic_handover(40, n_tasks=2, rng=4)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip").fit(
        tasks.demonstrations(range(30)))
    traj = tasks.trajectories[31][:, :6]
    retiring = model.backends_["phase"][1].start(model)                 # the default, 1000
    keeping = model.with_phase("bip", {"retire": None}).backends_["phase"][1].start(model)
    loser = 1 - tasks.labels[31]
    frozen_at, since = None, 0
    for row in traj[: 2 * len(traj) // 3]:
        a, b = retiring.update(row), keeping.update(row)
        assert_same_mixture_estimate(a, b)
        assert a.velocity == pytest.approx(b.velocity, rel=1e-12)
        if loser in retiring.retired:
            if frozen_at is None:          # the step it was retired: it was the same then
                frozen_at = a.per_component[loser]
                assert frozen_at == pytest.approx(b.per_component[loser], abs=1e-12)
                lw = keeping.filter.log_weights
                gap = lw.max() - lw[keeping.component == loser].max()
                assert 1000.0 < gap < 2000.0
                assert retiring.retired == {loser: retiring._n_readings}
            # from then on its phase is the forecast of its best hypothesis, no readings
            velocity = retiring._frozen[loser][0][1]
            assert a.per_component[loser] == pytest.approx(
                min(frozen_at + since * velocity, 1.0), abs=1e-14)
            since += 1
            assert a.posterior.log_weights[loser] == -np.inf
            assert set(retiring.component.tolist()) == {1 - loser}
        else:
            np.testing.assert_allclose(a.per_component, b.per_component, rtol=0, atol=1e-12)
    assert frozen_at is not None, "the losing task was never 1000 nats below"
    # its weights posterior is the frozen state's; the band reads it without error
    assert np.all(np.isfinite(a.posterior.covs[loser]))
    with pytest.raises(ValueError, match="retire"):
        BayesianIP(retire=-1.0)


def test_the_winning_task_is_never_retired():
    """With a tiny threshold every rival goes at once, and the best task always stays."""
    tasks = synthetic_handover(40, n_tasks=2, rng=4)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip",
                                        phase_params={"retire": 1e-9}).fit(
        tasks.demonstrations(range(30)))
    tracker = model.backends_["phase"][1].start(model)
    for row in tasks.trajectories[30][:60, :6]:
        estimate = tracker.update(row)
        assert len(tracker.retired) <= 1 and tracker.component.size >= 1
        assert np.isfinite(estimate.phase) and estimate.posterior.responsibilities.max() == 1.0
    tracker.reset()
    assert tracker.retired == {} and tracker.component.size == tracker.filter.means.shape[0]


def test_per_component_phase_of_a_far_task_is_its_own():
    """Weighted within the task, not by responsibilities that are all an exact 0."""
    tasks = synthetic_handover(40, n_tasks=2, rng=4)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip",
                                        phase_params={"retire": None, "prune": None}).fit(
        tasks.demonstrations(range(30)))
    tracker = model.backends_["phase"][1].start(model)
    loser = 1 - tasks.labels[31]
    for row in tasks.trajectories[31][:80, :6]:
        estimate = tracker.update(row)
    f = tracker.filter
    own = tracker.component == loser
    lw = f.log_weights[own]
    assert lw.max() < f.log_weights.max() - 800.0                   # exp underflows to 0
    w = np.exp(lw - lw.max())
    assert estimate.per_component[loser] == pytest.approx(w @ f.means[own, 0] / w.sum(),
                                                          abs=1e-14)
    assert estimate.per_component[loser] > 0.05


# --------------------------------------------------------------------------- ensemble
def test_ensemble_analysis_mean_is_the_kalman_update(model, data):
    """With centred perturbations the analysis mean is the Kalman update of the mean.

    Phases and velocities are then projected member by member (a phase cannot go
    backwards), so the identity is checked on the weights, which are never projected.
    """
    tracker = _tracker(model, "ensemble", n_members=60, seed=5, **WIDE)
    _run(tracker, data.trajectories[44][:40, :6])
    ens = tracker.filter
    ens.predict()
    x = ens.members[0].copy()
    z = data.trajectories[44][40, :6]
    y = ens.measure(ens.members)[0]
    xa, ya = x - x.mean(0), y - y.mean(0)
    c_sz = xa.T @ ya / (len(x) - 1)
    c_zz = ya.T @ ya / (len(x) - 1) + model.observation_noise_ * 16.0 * np.eye(6)
    expected = x.mean(0) + c_sz @ np.linalg.solve(c_zz, z - y.mean(0))
    loglik = ens.update(z)
    np.testing.assert_allclose(ens.members[0, :, 2:].mean(0), expected[2:], rtol=0,
                               atol=1e-10)
    resid = z - y.mean(0)
    _, logdet = np.linalg.slogdet(2 * np.pi * c_zz)
    assert loglik[0] == pytest.approx(-0.5 * (resid @ np.linalg.solve(c_zz, resid) + logdet),
                                      rel=1e-10)


@pytest.mark.parametrize("name", ["bip", "ensemble"])
def test_phase_never_steps_outside_the_velocity_bounds(model, data, name):
    """One reading moves the phase forward by half the slowest to twice the fastest
    demonstrated velocity, until it nears the end (one hypothesis: the weighted mean of
    several can move slower than each of them while their weights shift)."""
    tracker = _tracker(model, name, **({"n_velocities": 1} if name == "bip" else {}))
    v = 1.0 / (model.lengths_ - 1.0)                   # the demonstrations' velocities
    phases = np.array([e.phase for e in _run(tracker, data.trajectories[48][:, :6])])
    steps = np.diff(phases)[phases[1:] < 0.9]          # members clamped at 1 slow the mean
    assert steps.min() >= 0.5 * v.min() - 1e-12
    assert steps.max() <= 2.0 * v.max() + 1e-12


def test_ensemble_is_deterministic_given_a_seed(model, data):
    rows = data.trajectories[45][:40, :6]

    def phases(**kwargs):
        estimator = EnsembleBIP(n_members=30, seed=kwargs.pop("seed", None))
        return np.array([e.phase for e in _run(estimator.start(model, **kwargs), rows)])

    np.testing.assert_array_equal(phases(seed=3), phases(seed=3))
    assert not np.array_equal(phases(seed=3), phases(seed=4))
    np.testing.assert_array_equal(phases(rng=np.random.default_rng(9)), phases(rng=9))
    np.testing.assert_array_equal(phases(seed=3), phases(rng=3))


def test_ensemble_takes_the_model_random_state(data):
    train = data.demonstrations(range(40))

    def first_phases(random_state):
        fitted = mixip.InteractionPrimitives(observed="leader", n_basis=8, phase="ensemble",
                                             phase_params={"n_members": 20},
                                             random_state=random_state).fit(train)
        session = fitted.session()
        return [session.step(row).phase for row in data.trajectories[46][:15, :6]]

    assert first_phases(7) == first_phases(7)
    assert first_phases(7) != first_phases(8)


# ------------------------------------------------------------------------- degenerate
@pytest.mark.parametrize("name", ["bip", "ensemble"])
@pytest.mark.parametrize("level", [0.0, 1e3])
def test_constant_signal_never_gives_nan(model, name, level):
    tracker = _tracker(model, name)
    for est in _run(tracker, np.full((250, 6), level)):
        assert np.isfinite(est.phase) and 0.0 <= est.phase <= 1.0
        assert np.isfinite(est.std) and np.isfinite(est.velocity)
        assert np.all(np.isfinite(est.per_component))


@pytest.mark.parametrize("name", ["bip", "ensemble"])
def test_noise_only_signal_never_gives_nan(model, name):
    rng = np.random.default_rng(0)
    rows = rng.standard_normal((200, 6)) * np.sqrt(model.observation_noise_)
    tracker = _tracker(model, name)
    assert all(np.isfinite(e.phase) and np.isfinite(e.std) for e in _run(tracker, rows))
    assert np.all(np.isfinite(tracker.filter.log_weights))


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=hnp.arrays(np.float64, st.tuples(st.integers(1, 40), st.just(6)),
                       elements=st.floats(-1e3, 1e3)),
       name=st.sampled_from(["bip", "ensemble"]))
def test_any_readings_keep_the_filter_valid(model, rows, name):
    """Whatever the readings: phases in [0, 1], finite, and a symmetric covariance."""
    tracker = _tracker(model, name)
    for est in _run(tracker, rows):
        assert 0.0 <= est.phase <= 1.0 and np.isfinite(est.std)
    assert np.all(np.isfinite(tracker.filter.log_weights))
    if name == "bip":
        cov = tracker.filter.covs[0]
        assert np.all(np.isfinite(cov))
        np.testing.assert_array_equal(cov, cov.T)


@pytest.mark.parametrize("name", ["bip", "ensemble"])
def test_readings_past_the_end_give_phase_one(model, data, name):
    traj = data.trajectories[47][:, :6]
    rows = np.vstack([traj, np.repeat(traj[-1:], len(traj), axis=0)])
    estimates = _run(_tracker(model, name), rows)
    assert estimates[-1].phase == 1.0
    assert all(0.0 <= e.phase <= 1.0 for e in estimates)


@pytest.mark.parametrize("name", ["bip", "ensemble"])
def test_single_reading_and_empty_prefix(model, data, name):
    tracker = _tracker(model, name)
    est = tracker.update(data.trajectories[40][0, :6])
    assert 0.0 <= est.phase <= 0.1 and np.isfinite(est.std)
    one = tracker.batch(data.trajectories[40][:1, :6], None)
    assert one.shape == (1,) and np.isfinite(one[0])
    assert tracker.batch(np.empty((0, 6)), None).shape == (0,)
    assert tracker.batch(np.empty((0, 6)), np.empty(0)).shape == (0,)


def test_bad_readings_and_rows_have_clear_messages(model):
    tracker = _tracker(model)
    with pytest.raises(ValueError, match=r"expected a reading of shape \(6,\), got \(5,\)"):
        tracker.update(np.zeros(5))
    with pytest.raises(ValueError, match="reading contains NaN or inf"):
        tracker.update(np.array([0, 0, np.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match=r"expected observed rows of shape \(n_steps, 6\)"):
        tracker.batch(np.zeros((3, 4)), None)
    with pytest.raises(ValueError, match=r"expected 3 phases \(one per observed row\)"):
        tracker.batch(np.zeros((3, 6)), np.zeros(2))


@pytest.mark.parametrize(("params", "message"), [
    ({"expected_length": 1.0}, r"expected_length must be a finite number in \(1.0, inf\]"),
    ({"velocity_weights": 1}, "velocity_weights must be True or False, got 1"),
    ({"expected_length": float("nan")}, "expected_length must be a finite number"),
    ({"velocity_spread": -0.1}, "velocity_spread must be a finite number >= 0, got -0.1"),
    ({"min_speed": 1.5}, r"min_speed must be a finite number in \[0.0, 1.0\], got 1.5"),
    ({"max_speed": 0.5}, r"max_speed must be a finite number in \[1.0, inf\], got 0.5"),
    ({"initial_phase_std": -1}, "initial_phase_std must be a finite number >= 0"),
    ({"phase_noise": float("inf")}, "phase_noise must be a finite number >= 0"),
    ({"velocity_noise": "0.1"}, "velocity_noise must be a finite number >= 0"),
    ({"noise_scale": 0.0}, "noise_scale must be a finite number > 0, got 0.0"),
])
@pytest.mark.parametrize("cls", [BayesianIP, EnsembleBIP])
def test_bad_parameters_have_clear_messages(cls, params, message):
    with pytest.raises(ValueError, match=message):
        cls(**params)


@pytest.mark.parametrize(("params", "message"), [
    ({"n_members": 1}, "n_members must be an integer >= 2, got 1"),
    ({"n_members": 10.0}, "n_members must be an integer >= 2, got 10.0"),
    ({"seed": -1}, "seed must be an integer >= 0, got -1"),
])
def test_bad_ensemble_parameters_have_clear_messages(params, message):
    with pytest.raises(ValueError, match=message):
        EnsembleBIP(**params)


def test_bad_velocity_hypotheses_have_a_clear_message():
    with pytest.raises(ValueError, match="n_velocities must be an integer >= 1, got 0"):
        BayesianIP(n_velocities=0)


def test_bad_rng_has_a_clear_message(model):
    with pytest.raises(ValueError, match="rng must be a numpy.random.Generator"):
        EnsembleBIP().start(model, rng="seed")


@pytest.mark.parametrize("cls", [BayesianIP, EnsembleBIP])
def test_params_rebuild_the_estimator(cls):
    estimator = cls(expected_length=120.0, noise_scale=4.0, velocity_weights=False)
    params = json.loads(json.dumps(estimator.params()))
    assert cls(**params).params() == estimator.params()


# ------------------------------------------------------------------- velocity prior
def _velocities(model):
    return 1.0 / (model.lengths_ - 1.0)


def test_learned_velocity_prior_is_the_sample_moments(model):
    v = _velocities(model)
    w = model.weights_[:, model._obs_idx]
    prior = demonstrated_velocity_prior(model)
    joint = np.cov(np.column_stack([v, w]), rowvar=False)           # unbiased, (1 + M)^2
    assert prior.means[0] == pytest.approx(v.mean(), rel=1e-12)
    assert prior.variances[0] == pytest.approx(v.var(ddof=1), rel=1e-12)
    np.testing.assert_allclose(prior.cross[0], joint[0, 1:], rtol=1e-10,
                               atol=1e-12 * np.abs(joint[0, 1:]).max())
    assert prior.reference == pytest.approx(v.mean(), rel=1e-12)
    assert prior.spread == pytest.approx(v.std(ddof=1), rel=1e-12)
    assert demonstrated_velocity_prior(model, with_weights=False).cross is None


def test_joint_initial_covariance_is_the_sample_covariance(model):
    """[[var v, c^T], [c, S]]: the demonstrations' moments, S the model's prior (floored)."""
    v = _velocities(model)
    w = model.weights_[:, model._obs_idx]
    ekf = _tracker(model, n_velocities=1, covariance_floor=None).filter
    joint = np.cov(np.column_stack([v, w]), rowvar=False)
    assert ekf.means[0, 1] == pytest.approx(v.mean(), rel=1e-12)
    assert ekf.covs[0, 1, 1] == pytest.approx(v.var(ddof=1), rel=1e-12)
    np.testing.assert_allclose(ekf.covs[0, 1, 2:], joint[0, 1:], rtol=1e-10,
                               atol=1e-12 * np.abs(joint[0, 1:]).max())
    np.testing.assert_array_equal(ekf.covs[0, 2:, 1], ekf.covs[0, 1, 2:])
    np.testing.assert_array_equal(ekf.covs[0, 2:, 2:], model.observed_prior_.covs[0])
    assert np.linalg.eigvalsh(ekf.covs[0, 1:, 1:]).min() > 0.0
    independent = _tracker(model, velocity_weights=False, n_velocities=1,
                           covariance_floor=None).filter
    assert np.all(independent.covs[0, 1, 2:] == 0.0)
    assert independent.covs[0, 1, 1] == pytest.approx(v.var(ddof=1), rel=1e-12)


@pytest.mark.parametrize("floor", [0.0, 0.02])
def test_filters_start_from_the_demonstrations_covariance(model, floor):
    """By default the weights block is the demonstrations' own sample covariance (floor 0).

    The model's prior carries its floor (0.05 here); ``covariance_floor=f`` gives ``S +
    f diag(S) + eps I`` instead, the velocity prior learned against it.
    """
    w = model.weights_[:, model._obs_idx]
    sample = np.cov(w, rowvar=False)
    params = {} if floor == 0.0 else {"covariance_floor": floor}
    ekf = _tracker(model, n_velocities=1, subspace=None, **params).filter
    expected = sample + np.diag(floor * np.diag(sample) + 1e-10 * np.diag(sample).mean())
    np.testing.assert_allclose(ekf.covs[0, 2:, 2:], expected, rtol=1e-12,
                               atol=1e-12 * np.abs(sample).max())
    np.testing.assert_array_equal(ekf.means[0, 2:], model.observed_prior_.means[0])
    assert not np.allclose(ekf.covs[0, 2:, 2:], model.observed_prior_.covs[0])
    assert mixip.default_registries().phase.create("bip").params()["covariance_floor"] == 0.0


def test_covariance_floor_is_checked():
    with pytest.raises(ValueError, match="covariance_floor"):
        mixip.default_registries().phase.create("bip", covariance_floor=-0.1)


def test_learned_prior_per_task():
    """With labels every component gets its own task's velocity moments."""
    tasks = synthetic_handover(40, n_tasks=2, rng=4)
    train = tasks.demonstrations(range(30))
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10).fit(train)
    v = _velocities(model)
    prior = demonstrated_velocity_prior(model)
    labels = np.asarray(tasks.labels[:30])
    marginal = demonstrated_velocity_prior(model, with_weights=False)
    covs = model.observed_prior_.covs
    for k in (0, 1):
        assert prior.means[k] == pytest.approx(v[labels == k].mean(), rel=1e-9)
        assert marginal.variances[k] == pytest.approx(v[labels == k].var(ddof=1), rel=1e-6)
        # 15 demonstrations of 60 weights explain almost all of the velocity's variance:
        # the conditional variance is floored at var / n_k
        explained = prior.cross[k] @ np.linalg.solve(covs[k], prior.cross[k])
        floor = marginal.variances[k] / np.sum(labels == k)
        assert prior.variances[k] == pytest.approx(
            explained + max(marginal.variances[k] - explained, floor), rel=1e-6)


def test_velocity_prior_needs_two_demonstrations_per_component(model):
    """A component no demonstration belongs to has no velocity moments."""
    prior = model.observed_prior_
    far = mixip.gaussian.BlockPosterior(
        np.vstack([prior.means, prior.means + 1e3]), np.repeat(prior.covs, 2, axis=0),
        np.log([0.5, 0.5]), prior.n_dofs)
    fake = dataclasses.replace(model.fitted_, observed_prior=far)
    with pytest.raises(ValueError, match="every mixture component needs at least two "
                                         "demonstrations to learn its velocity prior"):
        demonstrated_velocity_prior(fake)


@pytest.mark.parametrize("cls", [BayesianIP, EnsembleBIP])
def test_model_without_lengths_keeps_the_fixed_prior(model, cls):
    """A model loaded from an older file (no lengths_): N(1/149, (0.3/149)^2)."""
    old = dataclasses.replace(model.fitted_, lengths=None)
    prior = cls().velocity_prior(old)
    assert prior.cross is None and prior.reference == 1.0 / 149.0
    np.testing.assert_array_equal(prior.variances, (0.3 / 149.0) ** 2)
    assert cls(expected_length=101.0).velocity_prior(model).reference == 0.01
    expected = fixed_velocity_prior(1, 101.0, 0.3)
    assert cls(expected_length=101.0).velocity_prior(model).spread == expected.spread


def test_velocity_hypotheses_keep_the_joint_moments(model):
    """The Gaussian sum has the mean and covariance of the joint Gaussian of (v, w)."""
    velocity = demonstrated_velocity_prior(model)
    prior = model.observed_prior_
    same = velocity_hypotheses(prior, velocity, 1)
    np.testing.assert_array_equal(same[0].means, prior.means)
    np.testing.assert_array_equal(same[1], velocity.means)
    np.testing.assert_array_equal(same[3], velocity.cross)
    split, means, stds, cross = velocity_hypotheses(prior, velocity, 5)
    assert split.means.shape == (5, prior.means.shape[1])
    np.testing.assert_allclose(np.exp(split.log_weights), 0.2, rtol=1e-12)
    states = np.column_stack([means, split.means])                  # (G, 1 + M)
    mean = states.mean(axis=0)
    within = np.zeros((states.shape[1],) * 2)
    within[0, 0] = np.mean(stds ** 2)
    within[0, 1:] = within[1:, 0] = cross.mean(axis=0)
    within[1:, 1:] = split.covs.mean(axis=0)
    total = within + (states - mean).T @ (states - mean) / 5
    joint = np.block([[velocity.variances[:, None], velocity.cross],
                      [velocity.cross.T, prior.covs[0]]])
    np.testing.assert_allclose(mean, np.concatenate([velocity.means, prior.means[0]]),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(total, joint, rtol=0, atol=1e-12 * np.abs(joint).max())


def test_velocity_hypotheses_report_one_phase_per_component(model, data):
    tracker = _tracker(model, n_velocities=4)
    assert tracker.filter.means.shape[0] == 4
    est = _run(tracker, data.trajectories[43][:60, :6])[-1]
    assert est.per_component.shape == (1,)
    assert est.per_component[0] == pytest.approx(est.phase, abs=1e-12)


def test_ensemble_is_drawn_from_the_joint_prior(model):
    """Members' velocity-weight covariance is the learned one (to sampling error)."""
    velocity = demonstrated_velocity_prior(model)
    members = _tracker(model, "ensemble", n_members=20000, seed=1).filter.members[0]
    v, w = members[:, 1], members[:, 2:]
    assert v.mean() == pytest.approx(velocity.means[0], rel=0.01)
    assert v.var(ddof=1) == pytest.approx(velocity.variances[0], rel=0.05)
    sample = (w - w.mean(0)).T @ (v - v.mean()) / (len(v) - 1)
    sd = np.sqrt(velocity.variances[0] * np.diag(model.observed_prior_.covs[0]) / len(v))
    assert np.all(np.abs(sample - velocity.cross[0]) < 5 * sd)


@pytest.mark.parametrize("n_velocities", [1, 3])
def test_the_session_adopts_the_filters_posterior(data, n_velocities):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip",
                                        phase_params={"n_velocities": n_velocities}).fit(
        data.demonstrations(range(40)))
    traj = data.trajectories[44]
    session = model.session()
    for row in traj[:30, :6]:
        out = session.step(row)
    assert not out.halted
    tracker = session.tracker
    own = tracker.weights_posterior()
    np.testing.assert_allclose(session.posterior.means, own.means, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(session.posterior.covs, own.covs, rtol=1e-12, atol=1e-18)
    f = tracker.filter
    if n_velocities == 1:
        np.testing.assert_array_equal(own.means, f.means[:, 2:])
        np.testing.assert_array_equal(own.log_weights, f.log_weights)
    else:                                   # moment matching over the velocity hypotheses
        w = np.exp(f.log_weights - f.log_weights.max())
        w /= w.sum()
        mean = w @ f.means[:, 2:]
        np.testing.assert_allclose(own.means[0], mean, rtol=1e-10, atol=1e-12)
        dev = f.means[:, 2:] - mean
        cov = np.einsum("g,gmn->mn", w, f.covs[:, 2:, 2:]) + (w[:, None] * dev).T @ dev
        np.testing.assert_allclose(own.covs[0], cov, rtol=1e-9, atol=1e-14)
        assert own.log_weights[0] == pytest.approx(
            np.log(np.sum(np.exp(f.log_weights - f.log_weights.max()))) + f.log_weights.max())
    np.testing.assert_array_equal(own.covs, own.covs.transpose(0, 2, 1))


def test_without_sharing_the_session_conditions_itself(data):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip",
                                        phase_params={"share_posterior": False}).fit(
        data.demonstrations(range(40)))
    traj = data.trajectories[44]
    session = model.session()
    out = session.step(traj[0, :6])
    expected = model.observed_prior_.condition_reading(
        model.basis_(np.array([out.phase]))[0], traj[0, :6], model.observation_noise_)
    np.testing.assert_allclose(session.posterior.means, expected.means, rtol=1e-12)
    with pytest.raises(ValueError, match="share_posterior must be True or False, got 1"):
        BayesianIP(share_posterior=1)


def _gaussian_log_det(cov):
    return float(np.linalg.slogdet(cov)[1])


def test_merge_cost_is_runnalls_bound_of_the_moment_matched_gaussian():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(2, 4, 4))
    covs = a @ a.transpose(0, 2, 1) + 0.5 * np.eye(4)
    means = rng.normal(size=(2, 4))
    log_w = np.log([0.3, 0.7]) + 5.0
    cost, mean, cov, w = merge_cost(means, covs, log_w)
    np.testing.assert_allclose(w, [0.3, 0.7], rtol=1e-14)
    np.testing.assert_allclose(mean, 0.3 * means[0] + 0.7 * means[1], rtol=1e-13)
    d = means[0] - means[1]
    expected = 0.3 * covs[0] + 0.7 * covs[1] + 0.3 * 0.7 * np.outer(d, d)  # Runnalls eq. 4
    np.testing.assert_allclose(cov, expected, rtol=1e-12)
    assert cost == pytest.approx(0.5 * (_gaussian_log_det(expected) - 0.3 * _gaussian_log_det(
        covs[0]) - 0.7 * _gaussian_log_det(covs[1])), rel=1e-10)
    same, *_ = merge_cost(np.repeat(means[:1], 3, axis=0), np.repeat(covs[:1], 3, axis=0),
                          np.zeros(3))
    assert abs(same) < 1e-12


def test_merge_cost_leaves_out_fixed_coordinates_and_refuses_partly_fixed_ones():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(2, 3, 3))
    inner = a @ a.transpose(0, 2, 1) + np.eye(3)
    covs = np.zeros((2, 4, 4))
    covs[:, :3, :3] = inner                      # the last coordinate is a constant
    means = np.column_stack([rng.normal(size=(2, 3)), np.ones(2)])
    cost, _, cov, _ = merge_cost(means, covs, np.zeros(2))
    reference, *_ = merge_cost(means[:, :3], inner, np.zeros(2))
    assert cost == pytest.approx(reference, rel=1e-12) and np.isfinite(cost)
    assert np.all(cov[3] == 0.0)
    mean = merge_cost(means, covs, np.zeros(2))[1]
    assert mean[3] == 1.0                        # kept exactly, not rounded
    other = means.copy()
    other[1, 3] = 2.0                            # fixed, but at different values
    assert merge_cost(other, covs, np.zeros(2))[0] == np.inf
    covs[0, 0, :] = covs[0, :, 0] = 0.0          # one hypothesis's phase fixed, not the other's
    assert merge_cost(means, covs, np.zeros(2))[0] == np.inf


def test_merging_converged_hypotheses_keeps_the_estimate_of_that_reading(model, data):
    """The moment-matched Gaussian has the component's moments: the estimate is the same."""
    rows = data.trajectories[45][:, :6]
    plain = _tracker(model, merge=None)
    merged = _tracker(model, merge=1e9, merge_drift=None)
    for i, row in enumerate(rows[:3 * MERGE_EVERY]):
        a, b = plain.update(row), merged.update(row)
        if i < MERGE_EVERY - 1:
            assert merged.component.size == 5
            assert a.phase == b.phase
        elif i == MERGE_EVERY - 1:               # merged at this reading
            assert merged.component.size == 1
            assert_same_mixture_estimate(a, b, atol=1e-12)
            np.testing.assert_allclose(b.posterior.covs, a.posterior.covs, rtol=0,
                                       atol=1e-12 * np.abs(a.posterior.covs).max())
            assert b.velocity == pytest.approx(a.velocity, abs=1e-15)
            np.testing.assert_allclose(merged.filter.log_weights,
                                       [np.logaddexp.reduce(plain.filter.log_weights)])
    assert merged.component.size == 1
    assert abs(a.phase - b.phase) < 0.01         # after it: one filter, nearly the same


def _relative_drifts(tracker, rows):
    """Per merge check, the largest change of the hypotheses' log weights relative to the
    best since the check before (the first check: ``inf``), with the tracker's estimates."""
    drifts, last, estimates = [], None, []
    for i, row in enumerate(rows):
        estimates.append(tracker.update(row))
        if (i + 1) % MERGE_EVERY == 0:
            lw = tracker.filter.log_weights
            relative = lw - lw.max()
            drifts.append(np.inf if last is None else float(np.abs(relative - last).max()))
            last = relative
    return np.array(drifts), estimates


def test_merge_waits_until_the_readings_no_longer_tell_the_hypotheses_apart(model, data):
    """With ``merge_drift`` the merge comes at the first check after which the relative log
    weights moved by at most that much over each of the last MERGE_CHECKS checks."""
    rows = data.trajectories[45][:, :6]
    drifts, plain = _relative_drifts(_tracker(model, merge=None), rows)
    held = np.array([drifts[c - MERGE_CHECKS + 1:c + 1].max() if c >= MERGE_CHECKS
                     else np.inf for c in range(drifts.size)])
    threshold = float(held.min())
    first = int(np.argmax(held <= threshold))         # the check that merges
    assert first > MERGE_CHECKS and np.all(held[:first] > threshold)  # the guard waits
    assert drifts[first - 1] <= threshold      # where one check alone would have merged
    tracker = _tracker(model, merge=1e9, merge_drift=threshold)
    at = (first + 1) * MERGE_EVERY - 1                # its reading
    for i, row in enumerate(rows[:at + 1]):
        out = tracker.update(row)
        if i < at:
            assert tracker.component.size == 5
            assert out.phase == plain[i].phase and out.std == plain[i].std
    assert tracker.component.size == 1
    assert_same_mixture_estimate(out, plain[at], atol=1e-12)
    with pytest.raises(ValueError, match="merge_drift must be a finite number > 0"):
        _tracker(model, merge_drift=-1.0)


def test_hypotheses_that_disagree_are_not_merged(model, data):
    tracker = _tracker(model, merge=1e-12)
    for row in data.trajectories[45][:MERGE_EVERY, :6]:
        tracker.update(row)
    assert tracker.component.size == 5
    with pytest.raises(ValueError, match="merge must be a finite number > 0"):
        _tracker(model, merge=0.0)


def test_per_component_phases_are_each_tasks_weighted_phase():
    """From the merged states when the posterior is shared, as within_components has them."""
    tasks = synthetic_handover(40, n_tasks=2, rng=4)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip").fit(
        tasks.demonstrations(range(30)))
    shared = model.backends_["phase"][1].start(model)
    alone = model.with_phase("bip", {"share_posterior": False}).backends_["phase"][1].start(
        model)
    for row in tasks.trajectories[32][:80, :6]:
        a, b = shared.update(row), alone.update(row)
        f = shared.filter
        live = np.unique(shared.component)
        expected = within_components(f.means[:, 0], f.log_weights, shared.component, 2)
        np.testing.assert_allclose(a.per_component[live], expected[live], rtol=0, atol=1e-14)
        np.testing.assert_allclose(a.per_component, b.per_component, rtol=0, atol=1e-14)
