"""The ``velocity-grid`` phase estimator: exact Kalman filters over a grid of phase velocities."""

import numpy as np
import pytest
from conftest import assert_same_mixture_estimate
from hypothesis import given, settings
from hypothesis import strategies as st

import mixip
from mixip.datasets import synthetic_handover
from mixip.gaussian import BlockPosterior, logsumexp
from mixip.noise import whiten
from mixip.plugins.bayesian_ip import hypotheses_to_keep, merge_hypotheses
from mixip.plugins.velocity_grid import (
    GridPrior,
    VelocityGrid,
    demonstrated_prior,
    fit_noise_covariance,
)
from mixip.regularisation import regularised_covariance


@pytest.fixture(scope="module")
def data():
    return synthetic_handover(50, rng=4)


def _fit(data, **options):
    return mixip.InteractionPrimitives(observed="leader", n_basis=10, **options).fit(
        data.demonstrations(range(40)))


@pytest.fixture(scope="module")
def model(data):
    return _fit(data, observation_noise=2e-4, noise_correlation=0.0)


@pytest.fixture(scope="module")
def correlated(data):
    return _fit(data, observation_noise=2e-4, noise_correlation=0.8)


@pytest.fixture(scope="module")
def partly_white(data):
    return _fit(data, observation_noise=2e-4, noise_correlation=0.9, noise_white_fraction=0.3)


def _expected(tracker, model, rows):
    """Each hypothesis's exact posterior and log weight, recomputed in one batch per filter."""
    start = tracker.prior
    fitted = model.fitted_
    steps = np.arange(rows.shape[0], dtype=float)
    means, covs, log_w = [], [], []
    for c in range(start.n_components):
        own = tracker.component == c
        velocities = tracker.velocities[own]
        prior_lw, prior_means = start.hypotheses(c, velocities)
        for j, v in enumerate(velocities):
            phis = fitted.basis(np.minimum(steps * v, 1.0))
            w_phis, w_rows, jac = whiten(phis, rows, fitted.noise_correlation,
                                         fitted.noise_white_fraction)
            post = BlockPosterior(prior_means[j][None], start.covs[c][None], np.zeros(1),
                                  fitted.n_observed_dofs).condition_batch(
                w_phis, w_rows, fitted.observation_noise)
            means.append(post.means[0])
            covs.append(post.covs[0])
            log_w.append(prior_lw[j] + post.log_weights[0] + jac)
    return np.array(means), np.array(covs), np.array(log_w)


@pytest.mark.parametrize("which", ["model", "correlated", "partly_white"])
def test_each_filter_is_the_exact_posterior_at_its_velocity(request, data, which):
    model = request.getfixturevalue(which)
    rows = data.trajectories[41][:60, :6]
    tracker = VelocityGrid(n_velocities=7, refine=False, prune=None).start(model)
    for row in rows:
        tracker.update(row)
    means, covs, log_w = _expected(tracker, model, rows)
    np.testing.assert_allclose(tracker.means, means, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tracker.covs, covs, rtol=0, atol=1e-11)
    np.testing.assert_allclose(tracker.log_weights, log_w, rtol=1e-10, atol=1e-7)


@pytest.mark.parametrize("which", ["correlated", "partly_white"])
def test_refined_grids_are_exact_too(request, data, which):
    correlated = request.getfixturevalue(which)
    rows = data.trajectories[42][:, :6]
    tracker = VelocityGrid(n_velocities=9, prune=None).start(correlated)
    for row in rows[:150]:
        tracker.update(row)
    assert tracker.n_refinements >= 1
    spacing = np.diff(tracker.velocities)
    assert spacing.max() <= np.diff(tracker.prior.velocities)[0] / 2      # finer than the first
    means, covs, log_w = _expected(tracker, correlated, rows[:150])
    np.testing.assert_allclose(tracker.means, means, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tracker.log_weights, log_w, rtol=1e-10, atol=1e-7)


def test_recovers_the_velocity_when_the_model_is_true(model):
    """Readings drawn from the model itself: the grid's posterior finds the movement's length."""
    fitted = model.fitted_
    gen = np.random.default_rng(0)
    prior = fitted.observed_prior
    estimator = VelocityGrid(velocity_weights=False, covariance_floor=None)   # the model's own
    for length in (110, 150, 190):
        w = gen.multivariate_normal(prior.means[0], prior.covs[0])
        phases = np.linspace(0.0, 1.0, length)
        clean = (w.reshape(6, -1) @ fitted.basis(phases).T).T
        rows = clean + gen.normal(0.0, np.sqrt(fitted.observation_noise), clean.shape)
        tracker = estimator.start(model)
        for row in rows[:int(0.8 * length)]:
            est = tracker.update(row)
        truth = phases[int(0.8 * length) - 1]
        assert abs(est.phase - truth) < 0.01
        assert abs(est.phase - truth) < 4 * est.std + 1e-3
        assert est.velocity == pytest.approx(1.0 / (length - 1), rel=0.02)


def test_posterior_mass_sums_and_the_estimate_is_its_mean(data, model):
    tracker = VelocityGrid(n_velocities=11).start(model)
    for row in data.trajectories[43][:50, :6]:
        est = tracker.update(row)
    w = np.exp(tracker.log_weights - logsumexp(tracker.log_weights))
    tau = np.minimum((tracker.n_readings - 1) * tracker.velocities, 1.0)
    assert est.phase == pytest.approx(float(w @ tau), abs=1e-12)
    assert est.std == pytest.approx(float(np.sqrt(w @ (tau - w @ tau) ** 2)), abs=1e-12)
    assert est.velocity == pytest.approx(float(w @ tracker.velocities), abs=1e-15)
    post = est.posterior
    assert post.means.shape == (1, 60)
    np.testing.assert_allclose(post.means[0], w @ tracker.means, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 6), st.integers(0, 10_000))
def test_merge_hypotheses_gives_the_mixture_moments(g, seed):
    gen = np.random.default_rng(seed)
    m = 4
    means = gen.normal(size=(2 * g, m))
    factors = gen.normal(size=(2 * g, m, m))
    covs = factors @ np.swapaxes(factors, 1, 2) + np.eye(m)
    log_w = gen.normal(size=2 * g)
    merged = merge_hypotheses(means, covs, log_w, np.repeat([0, 1], g), 2, 2)
    for c in range(2):
        own = slice(c * g, (c + 1) * g)
        w = np.exp(log_w[own] - logsumexp(log_w[own]))
        mean = w @ means[own]
        second = np.einsum("g,gij->ij", w, covs[own] + np.einsum("gi,gj->gij", means[own],
                                                                 means[own]))
        np.testing.assert_allclose(merged.means[c], mean, atol=1e-12)
        np.testing.assert_allclose(merged.covs[c], second - np.outer(mean, mean), atol=1e-10)
        assert merged.log_weights[c] == pytest.approx(logsumexp(log_w[own]))


def test_session_predicts_from_the_grid_posterior(data, model):
    grid_model = model.with_phase("velocity-grid")
    session = grid_model.session()
    tracker = VelocityGrid().start(model)
    for row in data.trajectories[44][:70, :6]:
        session.step(row)
        tracker.update(row)
    at = np.linspace(0.0, 1.0, 25)
    expected = grid_model.predict_from(tracker.weights_posterior(), at)
    np.testing.assert_allclose(session.predict(at=at).mean, expected.mean, atol=1e-10)


def test_batch_gives_smoothed_phases_and_continues(data, model):
    rows = data.trajectories[45][:, :6]
    estimator = VelocityGrid()
    tracker = estimator.start(model)
    phases = tracker.batch(rows[:80], None)
    w = np.exp(tracker.log_weights - logsumexp(tracker.log_weights))
    np.testing.assert_allclose(phases, np.arange(80) * (w @ tracker.velocities), atol=1e-12)
    assert np.all(np.diff(phases) > 0)
    after = tracker.update(rows[80])
    streamed = estimator.start(model)
    for row in rows[:81]:
        est = streamed.update(row)
    assert after.phase == pytest.approx(est.phase, abs=1e-12)
    given_phases = np.linspace(0.0, 0.5, 80)
    np.testing.assert_array_equal(estimator.start(model).batch(rows[:80], given_phases),
                                  given_phases)


def test_smoothed_phases_predict_better_than_filtered(data, model):
    """``model.predict`` without phases uses the smoothed phases of the whole prefix."""
    grid_model = model.with_phase("velocity-grid")
    errors = []
    for i in range(40, 50):
        traj = data.trajectories[i]
        n = int(0.5 * len(traj))
        truth = np.linspace(0.0, 1.0, len(traj))
        phases = grid_model.backends_["phase"][1].start(grid_model).batch(traj[:n, :6], None)
        errors.append(np.abs(phases - truth[:n]).mean())
    assert np.median(errors) < 0.02


def test_mixture_recognises_the_task():
    tasks = synthetic_handover(48, n_tasks=3, rng=5)
    labels = np.asarray(tasks.labels)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10,
                                        phase="velocity-grid").fit(
        tasks.demonstrations(range(36)), labels=labels[:36])
    right = 0
    for i in range(36, 48):
        traj = tasks.trajectories[i]
        session = model.session()
        for row in traj[:int(0.3 * len(traj)), :6]:
            out = session.step(row)
        right += int(np.argmax(out.responsibilities) == labels[i])
    assert right == 12


def test_retiring_a_hopeless_task_changes_nothing_but_its_cost():
    """A task 1000 nats below weighs an exact 0: retiring it changes nothing beyond rounding."""
    tasks = synthetic_handover(48, n_tasks=3, rng=5)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10).fit(
        tasks.demonstrations(range(36)), labels=tasks.labels[:36])
    traj = tasks.trajectories[40][:, :6]
    retiring = VelocityGrid().start(model)                              # the default, 1000
    keeping = VelocityGrid(retire=None).start(model)
    first = {}
    for row in traj[: 2 * len(traj) // 3]:
        a, b = retiring.update(row), keeping.update(row)
        assert_same_mixture_estimate(a, b)
        for c, velocity in retiring.retired.items():
            assert c != tasks.labels[40]
            assert a.posterior.log_weights[c] == -np.inf
            assert a.per_component[c] == pytest.approx(
                min((retiring.n_readings - 1) * velocity, 1.0), abs=1e-14)
            if c not in first:                # retired now: it was the same a reading ago
                first[c] = retiring.n_readings
                lw = keeping.log_weights
                assert lw.max() - lw[keeping.component == c].max() > 1000.0
                assert a.per_component[c] == pytest.approx(b.per_component[c], abs=1e-12)
        live = [c for c in range(3) if c not in retiring.retired]
        np.testing.assert_allclose(a.per_component[live], b.per_component[live], rtol=0,
                                   atol=1e-12)
    assert len(first) == 2, "both rival tasks should fall 1000 nats below"
    assert set(retiring.component.tolist()) == {tasks.labels[40]}
    assert np.all(np.isfinite(a.posterior.covs))
    with pytest.raises(ValueError, match="retire"):
        VelocityGrid(retire=0.0)


def test_pruning_changes_nothing_visible(data, model):
    rows = data.trajectories[46][:, :6]
    kept = VelocityGrid(prune=None).start(model)
    pruned = VelocityGrid(prune=20.0).start(model)
    for row in rows:
        a, b = kept.update(row), pruned.update(row)
        assert b.phase == pytest.approx(a.phase, abs=1e-7)
    assert pruned.velocities.size < kept.velocities.size


def test_fixed_prior_without_lengths(model):
    start = VelocityGrid(expected_length=120.0, n_velocities=5).start(model).prior
    v0 = 1.0 / 119.0
    # mean +/- 3 std (spread 0.3), at least a quarter of the mean
    np.testing.assert_allclose(start.velocities, np.linspace(0.25 * v0, 1.9 * v0, 5))
    assert isinstance(start, GridPrior)


def test_bad_readings_and_parameters(model):
    tracker = VelocityGrid().start(model)
    with pytest.raises(ValueError, match=r"expected a reading of shape \(6,\), got \(5,\)"):
        tracker.update(np.zeros(5))
    with pytest.raises(ValueError, match="reading contains NaN or inf"):
        tracker.update(np.full(6, np.nan))
    with pytest.raises(ValueError, match=r"expected observed rows of shape \(n_steps, 6\)"):
        tracker.batch(np.zeros((3, 4)), None)
    with pytest.raises(ValueError, match="expected 3 phases"):
        tracker.batch(np.zeros((3, 6)), np.zeros(2))
    cases = [({"n_velocities": 0}, "n_velocities"), ({"min_speed": 0.0}, r"min_speed .*\(0"),
             ({"max_speed": 0.5}, "max_speed"), ({"bandwidth": -1.0}, "bandwidth"),
             ({"refine": "yes"}, "refine must be True or False"),
             ({"prune": 0.0}, "prune"), ({"expected_length": 1.0}, "expected_length")]
    for params, message in cases:
        with pytest.raises(ValueError, match=message):
            VelocityGrid(**params)


def test_registered_and_saved(tmp_path, data):
    assert "velocity-grid" in mixip.default_registries(refresh=True).phase.names()
    model = _fit(data, phase="velocity-grid", phase_params={"n_velocities": 12})
    path = tmp_path / "grid.json"
    model.save(path)
    loaded = mixip.load_model(path)
    rows = data.trajectories[47][:40, :6]
    a, b = model.session(), loaded.session()
    for row in rows:
        out_a, out_b = a.step(row), b.step(row)
    assert out_b.phase == out_a.phase
    np.testing.assert_array_equal(out_b.command, out_a.command)


def test_demonstrations_of_one_length(data):
    """Equal lengths: no velocity spread to learn; the grid spans +/- 10 % and still works."""
    trajs = [t[:100] for t in data.trajectories[:30]]
    demos = mixip.DemonstrationSet(trajs, data.demonstrations().agents)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10,
                                        phase="velocity-grid").fit(demos)
    tracker = model.backends_["phase"][1].start(model)
    v = 1.0 / 99.0
    np.testing.assert_allclose(tracker.velocities[[0, -1]], [0.9 * v, 1.1 * v])
    for row in trajs[0][:80, :6]:
        est = tracker.update(row)
    assert np.isfinite(est.phase) and abs(est.phase - 79 / 99) < 0.05


def test_fit_noise_covariance_is_the_ridge_fits_error_covariance():
    """``r G^-1 Phi^T Phi G^-1`` per DOF, mass-weighted, and what repeated fits scatter by."""
    basis = mixip.default_registries().basis.create("gaussian", n_basis=6)
    lengths, masses, r = np.array([40, 55, 40]), np.array([1.0, 3.0, 0.0]), 0.02
    got = fit_noise_covariance(basis, lengths, masses, r, 2, ridge=1e-3)
    want = np.zeros((6, 6))
    for length, mass in zip(lengths, masses, strict=True):
        phi = basis(np.linspace(0.0, 1.0, length))
        gram = phi.T @ phi
        g_inv = np.linalg.inv(gram + 1e-3 * np.trace(gram) / 6 * np.eye(6))
        want += mass * r * g_inv @ gram @ g_inv
    want /= masses.sum()
    np.testing.assert_allclose(got, np.kron(np.eye(2), want), rtol=1e-12, atol=0)
    # the scatter of the weights mixip fits to noisy readings of one trajectory
    from mixip.fitting import fit_weights
    rng = np.random.default_rng(0)
    clean = np.column_stack([np.sin(np.linspace(0.0, 3.0, 50)), np.linspace(0.0, 1.0, 50)])
    demos = mixip.DemonstrationSet(
        [clean + rng.normal(0.0, np.sqrt(r), (50, 2)) for _ in range(4000)],
        [mixip.Agent("a", 1), mixip.Agent("b", 1)])
    w = fit_weights(demos, basis, ridge=1e-3).weights
    expected = fit_noise_covariance(basis, np.array([50]), np.ones(1), r, 2, ridge=1e-3)
    np.testing.assert_allclose(np.cov(w.T), expected, rtol=0.1,
                               atol=0.1 * np.abs(expected).max())


def test_subtracting_the_fit_noise_from_the_demonstrations_covariance(data):
    model = _fit(data)
    fitted = model.fitted_
    w = fitted.observed_weights
    noise = fit_noise_covariance(fitted.basis, fitted.lengths, np.ones(len(w)),
                                 fitted.observation_noise / fitted.noise_scale,
                                 fitted.n_observed_dofs, ridge=fitted.ridge)
    lam, vec = np.linalg.eigh(regularised_covariance(w, 0.0) - noise)
    want = (vec * np.maximum(lam, 1e-6 * lam.max())) @ vec.T
    want[np.diag_indices_from(want)] += 1e-10 * np.diag(want).mean()
    got = demonstrated_prior(fitted, 0.0, subtract_fit_noise=True).covs[0]
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-12 * np.abs(want).max())
    assert np.linalg.eigvalsh(got).min() > 0
    assert np.trace(got) < np.trace(demonstrated_prior(fitted, 0.0).covs[0])
    tracker = VelocityGrid(subtract_fit_noise=True, velocity_weights=False).start(model)
    np.testing.assert_allclose(tracker.prior.covs[0], got, rtol=1e-12, atol=0)
    # the model's covariance (covariance_floor=None) and an old model file take it as it is
    floored = VelocityGrid(covariance_floor=None, velocity_weights=False).start(model)
    np.testing.assert_array_equal(floored.prior.covs, fitted.observed_prior.covs)
    with pytest.raises(ValueError, match="subtract_fit_noise must be True or False"):
        VelocityGrid(subtract_fit_noise=1)
    import dataclasses
    old = dataclasses.replace(fitted, lengths=None)
    with pytest.raises(ValueError, match="subtract_fit_noise needs the demonstrations' len"):
        demonstrated_prior(old, 0.0, subtract_fit_noise=True)


def test_the_filters_start_from_the_demonstrations_covariance(data):
    """Default: the demonstrations' own covariance (floor 0), not the model's floored one."""
    model = _fit(data, mixture_params={"covariance_floor": 0.05})
    fitted = model.fitted_
    w = fitted.observed_weights
    for floor in (0.0, 0.3):
        own = demonstrated_prior(fitted, floor)
        np.testing.assert_allclose(own.covs[0], regularised_covariance(w, floor), rtol=1e-12,
                                   atol=1e-15)
        np.testing.assert_array_equal(own.means, fitted.observed_prior.means)
    default = VelocityGrid(velocity_weights=False, subtract_fit_noise=False).start(model)
    np.testing.assert_allclose(default.prior.covs, demonstrated_prior(fitted, 0.0).covs,
                               rtol=1e-12, atol=1e-15)
    floored = VelocityGrid(velocity_weights=False, covariance_floor=None).start(model)
    np.testing.assert_array_equal(floored.prior.covs, fitted.observed_prior.covs)
    assert not np.allclose(default.prior.covs, floored.prior.covs)
    # two tasks: each component's responsibility-weighted covariance about its own mean
    tasks = synthetic_handover(40, n_tasks=2, rng=4)
    two = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(
        tasks.demonstrations(range(30)))
    fitted2 = two.fitted_
    prior2, w2 = fitted2.observed_prior, fitted2.observed_weights
    log_r = prior2.log_weights + np.array([
        [-0.5 * (x - m) @ np.linalg.solve(c, x - m) - 0.5 * np.linalg.slogdet(c)[1]
         for m, c in zip(prior2.means, prior2.covs, strict=True)] for x in w2])
    r = np.exp(log_r - logsumexp(log_r, axis=1)[:, None])
    got = demonstrated_prior(fitted2, 0.0)
    for k in range(2):
        dev = w2 - prior2.means[k]
        d = r[:, k].sum() - (r[:, k] ** 2).sum() / r[:, k].sum()
        want = (r[:, k, None] * dev).T @ dev / d
        want[np.diag_indices_from(want)] += 1e-10 * np.diag(want).mean()
        np.testing.assert_allclose(got.covs[k], want, rtol=1e-7, atol=1e-14)
    with pytest.raises(ValueError, match="covariance_floor must be a finite number >= 0"):
        VelocityGrid(covariance_floor=-0.1)


def test_hypotheses_to_keep_prunes_but_keeps_every_components_best():
    log_w = np.array([0.0, -50.0, -1.0, -60.0, -45.0])
    component = np.array([0, 0, 1, 1, 2])
    np.testing.assert_array_equal(hypotheses_to_keep(log_w, component, 40.0),
                                  [True, False, True, False, True])
    assert hypotheses_to_keep(log_w, component, 100.0) is None        # nothing to drop
    assert hypotheses_to_keep(np.array([0.0, -50.0]), np.array([0, 1]), 40.0) is None
