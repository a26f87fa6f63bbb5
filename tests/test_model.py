"""InteractionPrimitives: fitting, prediction and the errors of bad use."""

import numpy as np
import pytest

import mixip
from mixip.fitting import fit_weights
from mixip.plugins.bases import GaussianBasis, VonMisesBasis


def _known_weight_demos(rng, n_demos=6, n_basis=8, dofs=(2, 3)):
    basis = GaussianBasis(n_basis)
    d = sum(dofs)
    true_w = rng.standard_normal((n_demos, d * n_basis))
    trajs = []
    for i in range(n_demos):
        ph = np.linspace(0, 1, 50 + 7 * i)
        trajs.append(basis(ph) @ true_w[i].reshape(d, n_basis).T)
    agents = [mixip.Agent("a", dofs[0]), mixip.Agent("b", dofs[1])]
    return mixip.DemonstrationSet(trajs, agents), basis, true_w


def test_fitting_recovers_known_weights():
    demos, basis, true_w = _known_weight_demos(np.random.default_rng(0))
    fit = fit_weights(demos, basis, ridge=0.0)
    np.testing.assert_allclose(fit.weights, true_w, atol=1e-8)
    assert np.all(fit.residual_var < 1e-20)


def test_fitting_with_ridge_stays_close_and_weights_are_dof_major():
    demos, basis, true_w = _known_weight_demos(np.random.default_rng(1))
    model = mixip.InteractionPrimitives(observed="a", n_basis=8, ridge=1e-9).fit(demos)
    np.testing.assert_allclose(model.weights_, true_w, atol=1e-4)
    assert model.weights_.shape == (6, 5 * 8)


def test_prior_trajectory_distribution_is_phi_sigma_phi(fitted):
    at = np.linspace(0, 1, 5)
    mean, cov = fitted.trajectory_distribution(at)
    phis = fitted.basis_(at)
    d = 12
    mu, sigma = fitted.mixture_.means[0], fitted.mixture_.covariances[0]
    for t, phi in enumerate(phis):
        h = np.kron(np.eye(d), phi[None])
        np.testing.assert_allclose(mean[t], h @ mu, atol=1e-12)
        np.testing.assert_allclose(cov[t], h @ sigma @ h.T, atol=1e-12)
    jmean, jcov = fitted.trajectory_distribution(at, joint=True)
    assert jmean.shape == (5, 12) and jcov.shape == (60, 60)
    np.testing.assert_allclose(jcov[12:24, 12:24], cov[1], atol=1e-12)


def test_predict_equals_dense_conditioning_of_all_weights(fitted, handover):
    traj = handover[45]
    ph = np.linspace(0, 1, len(traj))
    n_obs = len(traj) // 3
    at = np.linspace(0, 1, 9)
    pred = fitted.predict(traj[:n_obs, :6], phases=ph[:n_obs], at=at)
    mu, sigma = fitted.mixture_.means[0], fitted.mixture_.covariances[0]
    n = fitted.basis_.n_basis
    phis = fitted.basis_(ph[:n_obs])
    h = np.vstack([np.hstack([np.kron(np.eye(6), phi[None]), np.zeros((6, 6 * n))])
                   for phi in phis])
    alpha, rho = fitted.observation_noise_, fitted.noise_correlation_
    kappa = fitted.noise_white_fraction_
    lag = np.abs(np.subtract.outer(np.arange(n_obs), np.arange(n_obs)))
    # the readings' noise, time-major rows: alpha (kappa [i = j] + (1 - kappa) rho^|i - j|)
    noise = kappa * np.eye(n_obs) + (1.0 - kappa) * rho ** lag
    s = h @ sigma @ h.T + alpha * np.kron(noise, np.eye(6))
    k = np.linalg.solve(s, h @ sigma).T
    post_mu = mu + k @ (traj[:n_obs, :6].ravel() - h @ mu)
    post_cov = sigma - k @ h @ sigma
    hc = [np.kron(np.eye(6), phi[None]) for phi in fitted.basis_(at)]
    ctl = slice(6 * n, 12 * n)
    for t in range(9):
        np.testing.assert_allclose(pred.mean[t], hc[t] @ post_mu[ctl], atol=1e-8)
        np.testing.assert_allclose(pred.cov[t], hc[t] @ post_cov[ctl, ctl] @ hc[t].T,
                                   atol=1e-9)
    assert pred.phase == pytest.approx(ph[n_obs - 1])


def test_prediction_improves_on_the_prior_and_band_is_calibrated(fitted, handover):
    calibrated = mixip.InteractionPrimitives(observed="leader", n_basis=10, calibration="cv",
                                             random_state=0).fit(handover.subset(range(40)))
    rmse_prior, rmse_half, inside = [], [], []
    for traj in handover[40:50]:
        ph = np.linspace(0, 1, len(traj))
        truth = traj[:, 6:]
        prior = fitted.predict(np.empty((0, 6)), at=ph, phases=np.empty(0))
        half = fitted.predict(traj[: len(traj) // 2, :6], phases=ph[: len(traj) // 2], at=ph)
        rmse_prior.append(np.sqrt(np.mean((prior.mean - truth) ** 2)))
        rmse_half.append(np.sqrt(np.mean((half.mean - truth) ** 2)))
        lo, hi = calibrated.predict(traj[: len(traj) // 2, :6], phases=ph[: len(traj) // 2],
                                    at=ph).band()
        inside.append(np.mean((truth >= lo) & (truth <= hi)))
    assert np.mean(rmse_half) < 0.6 * np.mean(rmse_prior)
    assert 0.90 <= np.mean(inside) <= 0.98


def test_prediction_samples_follow_the_posterior(fitted, handover):
    traj = handover[41]
    ph = np.linspace(0, 1, len(traj))
    pred = fitted.predict(traj[:60, :6], phases=ph[:60], at=np.linspace(0, 1, 20))
    samples = pred.sample(4000, rng=0)
    assert samples.shape == (4000, 20, 6)
    np.testing.assert_allclose(samples.mean(axis=0), pred.mean, atol=4 * pred.std().max() / 60)
    np.testing.assert_allclose(samples.std(axis=0), pred.std(), rtol=0.08, atol=1e-4)
    again = pred.sample(3, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(again, pred.sample(3, rng=np.random.default_rng(7)))


def test_vonmises_basis_fits_and_is_periodic(handover):
    model = mixip.InteractionPrimitives(observed="leader", basis="vonmises", n_basis=12)
    model.fit(handover.subset(range(20)))
    vm = VonMisesBasis(12)
    np.testing.assert_allclose(vm([0.0]), vm([1.0]), atol=1e-12)
    assert model.predict(handover[30][:10, :6], phases=np.linspace(0, 0.1, 10)).mean.shape == (
        100, 6)


def test_inputs_are_never_mutated(fitted, handover):
    rows = np.array(handover[42][:30, :6])
    phases = np.linspace(0, 0.2, 30)
    rows_copy, phases_copy = rows.copy(), phases.copy()
    fitted.predict(rows, phases=phases)
    np.testing.assert_array_equal(rows, rows_copy)
    np.testing.assert_array_equal(phases, phases_copy)


def test_supervised_labels_give_one_component_per_task():
    data = mixip.datasets.synthetic_handover(30, n_tasks=3, rng=0)
    demos = data.demonstrations()
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(demos)
    assert model.mixture_.n_components == 3
    np.testing.assert_allclose(model.mixture_.weights, np.bincount(data.labels) / 30)
    # a prefix of a task-2 demonstration is recognised as task 2
    test = mixip.datasets.synthetic_handover(6, n_tasks=3, rng=11)
    for traj, label in zip(test.trajectories, test.labels, strict=True):
        n = len(traj) // 3
        pred = model.predict(traj[:n, :6], phases=np.linspace(0, 1, len(traj))[:n])
        assert pred.component == label


def test_unfitted_model_errors():
    model = mixip.InteractionPrimitives(observed="leader")
    with pytest.raises(mixip.NotFittedError, match=r"not fitted yet; call fit\(demos\) before"):
        model.predict(np.zeros((3, 6)), phases=np.zeros(3))
    with pytest.raises(mixip.NotFittedError, match="before session"):
        model.session()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"observed": "nobody"}, r"observed must name one of the agents \['leader', 'follower'\]"),
    ({"n_basis": 1}, "n_basis must be an integer >= 2, got 1"),
    ({"ridge": -1.0}, "ridge must be a finite number >= 0, got -1.0"),
    ({"observation_noise": 0.0}, "observation_noise must be a finite number > 0"),
    ({"prediction": "mean"}, "prediction must be 'soft' or 'hard', got 'mean'"),
    ({"basis": "gausian"}, r"unknown basis 'gausian'; did you mean 'gaussian'\?"),
    ({"mixture": "gmmm"}, "unknown mixture 'gmmm'"),
    ({"basis_params": {"wdth": 2}}, "basis 'gaussian' rejected its parameters"),
])
def test_bad_parameters_are_named_at_fit(handover, kwargs, message):
    params = {"observed": "leader", **kwargs}
    with pytest.raises(ValueError, match=message):
        mixip.InteractionPrimitives(**params).fit(handover)


def test_fit_rejects_things_that_are_not_demonstration_sets():
    with pytest.raises(ValueError, match="fit expects a DemonstrationSet"):
        mixip.InteractionPrimitives(observed="leader").fit([np.zeros((5, 12))] * 3)


@pytest.mark.parametrize(("rows", "phases", "message"), [
    (np.zeros((4, 5)), np.zeros(4), r"expected observed_rows with 6 columns \(agent 'leader'\)"
                                    r", got 5"),
    (np.zeros(6), np.zeros(1), r"expected observed_rows of shape \(n, m\)"),
    (np.full((2, 6), np.nan), np.zeros(2), "observed_rows contains a non-finite value"),
    (np.zeros((4, 6)), np.zeros(3), "expected 4 phases"),
    (np.zeros((2, 6)), np.array([0.1, 1.5]), r"phases must lie in \[0, 1\]"),
    (np.zeros((2, 6)), None, "phases=None needs a phase estimator"),
])
def test_predict_errors_name_the_problem(fitted, rows, phases, message):
    with pytest.raises(ValueError, match=message):
        fitted.predict(rows, phases=phases)


def test_at_out_of_range(fitted):
    with pytest.raises(ValueError, match=r"at must lie in \[0, 1\]"):
        fitted.predict(np.zeros((1, 6)), phases=[0.0], at=[2.0])


@pytest.mark.parametrize("phase", ["bip", "particle"])
def test_with_phase_equals_fitting_with_that_estimator(handover, phase):
    train = handover.subset(range(30))
    fitted = mixip.InteractionPrimitives("leader", n_basis=8, random_state=3).fit(train)
    swapped = fitted.with_phase(phase)
    direct = mixip.InteractionPrimitives("leader", n_basis=8, phase=phase,
                                         random_state=3).fit(train)
    assert swapped.phase == phase and fitted.phase == "known"
    assert swapped.weights_ is fitted.weights_            # shared, not refitted
    traj = handover[35]
    a, b = swapped.session(), direct.session()
    for row in traj[:40, :6]:
        out_a, out_b = a.step(row), b.step(row)
        assert out_a.phase == out_b.phase
    np.testing.assert_array_equal(a.predict().mean, b.predict().mean)
    assert fitted.session().step(traj[0, :6], phase=0.0).phase == 0.0   # the original is kept


def test_with_phase_refuses_a_calibrated_model(handover):
    model = mixip.InteractionPrimitives("leader", n_basis=8, calibration="cv",
                                        random_state=0).fit(handover.subset(range(20)))
    with pytest.raises(ValueError, match="calibrated with its own phase estimator"):
        model.with_phase("bip")
    with pytest.raises(mixip.NotFittedError, match="before with_phase"):
        mixip.InteractionPrimitives("leader").with_phase("bip")


@pytest.mark.parametrize("phase", [0.0, 1.0])
def test_the_prior_mean_does_not_droop_at_the_ends(handover, phase):
    """The demo plot's predicted mean drooped at phase 1 with the raw basis (eq. 3.12): at
    the ends only half of the bumps remain and their sum falls. The default (normalised)
    basis ends where the demonstrations do; the raw one falls short by a wide margin."""
    train = handover.subset(range(40))
    end = np.mean([traj[0 if phase == 0.0 else -1] for traj in train], axis=0)
    errors = {}
    for normalize in (True, False):
        model = mixip.InteractionPrimitives(observed="leader", n_basis=15,
                                            basis_params={"normalize": normalize}).fit(train)
        mean, _ = model.trajectory_distribution([phase])
        errors[normalize] = float(np.max(np.abs(mean[0] - end)))
    assert errors[True] < 0.01
    assert errors[False] > 3 * errors[True]
