"""``bip`` in the demonstrations' subspace of the weights (:mod:`mixip.plugins.weight_subspace`)."""

import numpy as np
import pytest

import mixip
from mixip.datasets import synthetic_handover
from mixip.gaussian import BlockPosterior, CoordinatePosterior
from mixip.interfaces import as_fitted
from mixip.noise import whiten
from mixip.plugins.bases import GaussianBasis
from mixip.plugins.bayesian_ip import BayesianIP, JointEKF, SubspaceEKF
from mixip.plugins.velocity_grid import VelocityGrid, whitened_row_gain
from mixip.plugins.weight_subspace import WeightSubspace

OPTIONS = {"initial_phase": (0.0, 0.02), "process_noise": (1e-4, 5e-5),
           "velocity_bounds": (0.0, 1.0)}


@pytest.fixture(scope="module")
def data():
    return synthetic_handover(40, rng=3)


@pytest.fixture(scope="module")
def model(data):
    """12 demonstrations of 6 x 10 observed weights at floor 0: a prior of rank 11."""
    return mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip",
                                       mixture_params={"covariance_floor": 0}).fit(
        data.demonstrations(range(12)))


def _low_rank_prior(rng, k=2, n_dofs=3, n_basis=8, rank=4):
    """Gaussians over ``n_dofs * n_basis`` weights whose covariances have rank ``rank``."""
    m = n_dofs * n_basis
    factors = rng.normal(size=(k, m, rank)) * 0.3
    return BlockPosterior(rng.normal(size=(k, m)) * 0.5, factors @ factors.transpose(0, 2, 1),
                          np.log(np.full(k, 1.0 / k)), n_dofs)


def test_subspace_of_a_floor_zero_prior_is_the_demonstrations_span(model):
    fitted = as_fitted(model)
    prior = fitted.observed_prior
    sub = WeightSubspace.of(prior, fitted.observation_noise, fitted.basis, 1e-6)
    assert sub.rank == 11                                      # 12 demonstrations
    u = sub.bases[0]
    np.testing.assert_allclose(u.T @ u, np.eye(11), atol=1e-12)
    # what is left out is the prior's jitter: eps I on the orthogonal complement
    values = np.linalg.eigvalsh(sub.rest[0])
    assert values[-1] < 1e-9 * np.linalg.eigvalsh(prior.covs[0])[-1]
    # and nothing of the prior is lost: U U^T Sigma U U^T + R = Sigma
    inner = u.T @ prior.covs[0] @ u
    np.testing.assert_allclose(u @ inner @ u.T + sub.rest[0], prior.covs[0], rtol=0,
                               atol=1e-14 * np.abs(prior.covs[0]).max())


def test_no_subspace_for_a_full_rank_prior(model):
    fitted = as_fitted(model)
    prior = fitted.observed_prior
    floored = BlockPosterior(prior.means, prior.covs + 0.01 * np.eye(prior.covs.shape[1]),
                             prior.log_weights, prior.n_dofs)
    assert WeightSubspace.of(floored, fitted.observation_noise, fitted.basis, 1e-6) is None
    tracker = BayesianIP().start(model)
    assert type(tracker.filter) is SubspaceEKF and tracker.filter.means.shape[1] == 11 + 3


def test_project_then_weights_is_the_identity():
    rng = np.random.default_rng(0)
    prior = _low_rank_prior(rng)
    basis = GaussianBasis(8)
    sub = WeightSubspace.of(prior, 1e-3, basis, 1e-6)
    assert sub.rank == 4
    z, s, _ = sub.project(prior.means, prior.covs, np.arange(2))
    assert np.all(z[:, -1] == 1.0) and np.all(s[:, -1] == 0.0) and np.all(s[:, :, -1] == 0.0)
    back = sub.weights(BlockPosterior(z, s, prior.log_weights, 1))
    np.testing.assert_allclose(back.means, prior.means, rtol=0, atol=1e-14)
    np.testing.assert_allclose(back.covs, prior.covs, rtol=0, atol=1e-14)


def test_subspace_ekf_equals_the_full_ekf_on_an_exactly_low_rank_prior():
    """Two components of rank 4 in 24 weights: the filters agree reading for reading."""
    rng = np.random.default_rng(1)
    prior = _low_rank_prior(rng)
    basis = GaussianBasis(8)
    sub = WeightSubspace.of(prior, 1e-3, basis, 1e-6)
    velocity = (np.array([0.02, 0.025]), np.array([0.004, 0.004]))
    cross = 1e-3 * (prior.covs @ rng.normal(size=(2, 24, 1)))[..., 0]   # in the span
    full = JointEKF(prior, basis, 1e-3, initial_velocity=velocity, velocity_cross=cross,
                    **OPTIONS)
    small = SubspaceEKF(prior, sub, np.arange(2), basis, 1e-3, initial_velocity=velocity,
                        velocity_cross=cross, **OPTIONS)
    truth = prior.means[0].reshape(3, 8)
    for t in range(30):
        if t:
            full.predict()
            small.predict()
        z = truth @ basis(np.array([0.021 * t]))[0] + rng.normal(0.0, 0.03, 3)
        np.testing.assert_allclose(small.update(z), full.update(z), rtol=1e-9)
    np.testing.assert_allclose(small.means[:, :2], full.means[:, :2], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(small.covs[:, :2, :2], full.covs[:, :2, :2], rtol=1e-8,
                               atol=1e-14)
    mapped = small.weights(BlockPosterior(small.means[:, 2:], small.covs[:, 2:, 2:],
                                          small.log_weights, 1))
    np.testing.assert_allclose(mapped.means, full.means[:, 2:], rtol=0, atol=1e-10)
    np.testing.assert_allclose(mapped.covs, full.covs[:, 2:, 2:], rtol=0, atol=1e-10)


def test_subspace_jacobian_matches_central_differences():
    rng = np.random.default_rng(2)
    prior = _low_rank_prior(rng, k=1)
    basis = GaussianBasis(8)
    ekf = SubspaceEKF(prior, WeightSubspace.of(prior, 1e-3, basis, 1e-6), np.zeros(1, int),
                      basis, 1e-3, initial_velocity=(0.02, 0.004), **OPTIONS)
    state = ekf.means.copy()
    state[0, 0], state[0, 2:-1] = 0.4, rng.normal(size=4)
    jac = ekf.jacobian(state)[0]
    numeric = np.empty_like(jac)
    for i in range(state.shape[1]):
        up, down = state.copy(), state.copy()
        up[0, i] += 1e-6
        down[0, i] -= 1e-6
        numeric[:, i] = (ekf.measure(up)[0] - ekf.measure(down)[0]) / 2e-6
    np.testing.assert_allclose(jac, numeric, rtol=1e-7, atol=1e-8 * np.abs(jac).max())


@pytest.mark.parametrize("mixture", ["gaussian", "gmm"])
def test_tracker_with_and_without_the_subspace(data, mixture):
    """The default (subspace) and the full filter on a floor-0 model: the same estimates."""
    params = {"covariance_floor": 0} if mixture == "gaussian" else \
        {"covariance_floor": 0, "n_components": 2}
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase="bip",
                                        mixture=mixture, mixture_params=params,
                                        random_state=0).fit(data.demonstrations(range(16)))
    small, full = BayesianIP().start(model), BayesianIP(subspace=None).start(model)
    assert type(small.filter) is SubspaceEKF and type(full.filter) is JointEKF
    for row in data.trajectories[30][:, :6]:
        a, b = small.update(row), full.update(row)
        assert abs(a.phase - b.phase) < 1e-7
        np.testing.assert_allclose(a.per_component, b.per_component, rtol=0, atol=1e-7)
        scale = np.abs(b.posterior.means).max()
        np.testing.assert_allclose(a.posterior.means, b.posterior.means, rtol=0,
                                   atol=1e-6 * scale)
    np.testing.assert_allclose(a.posterior.covs, b.posterior.covs, rtol=0,
                               atol=1e-6 * np.abs(b.posterior.covs).max())
    assert small.retired == full.retired


def test_subspace_parameter_is_checked():
    with pytest.raises(ValueError, match=r"subspace must be a finite number in \(0.0, "
                                         r"0.001\], got 0"):
        BayesianIP(subspace=0)
    assert BayesianIP().params()["subspace"] == 1e-6
    assert BayesianIP(subspace=None).params()["subspace"] is None


@pytest.mark.parametrize(("correlation", "mixture"), [(0.0, "gaussian"), (0.8, "gaussian"),
                                                      (0.0, "gmm")])
def test_velocity_grid_with_and_without_the_subspace(data, correlation, mixture):
    """``velocity-grid`` in the subspace: the same estimates, refinements and retirements."""
    params = {"n_components": 2} if mixture == "gmm" else {}
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, mixture=mixture,
                                        mixture_params=params, noise_correlation=correlation,
                                        random_state=0).fit(data.demonstrations(range(16)))
    small, full = VelocityGrid().start(model), VelocityGrid(subspace=None).start(model)
    assert small.subspace is not None and full.subspace is None
    assert small.means.shape[1] == small.subspace.rank + 1 < full.means.shape[1]
    for row in data.trajectories[31][:, :6]:
        a, b = small.update(row), full.update(row)
        assert abs(a.phase - b.phase) < 1e-7 and abs(a.std - b.std) < 1e-7
        scale = np.abs(b.posterior.means).max()
        np.testing.assert_allclose(a.posterior.means, b.posterior.means, rtol=0,
                                   atol=1e-6 * scale)
    np.testing.assert_allclose(a.posterior.covs, b.posterior.covs, rtol=0,
                               atol=1e-6 * np.abs(b.posterior.covs).max())
    assert small.n_refinements == full.n_refinements >= 1
    assert small.retired.keys() == full.retired.keys()
    np.testing.assert_allclose(small.velocities, full.velocities, rtol=1e-9)


def test_velocity_grid_subspace_parameter_is_checked():
    with pytest.raises(ValueError, match=r"subspace must be a finite number in \(0.0, "
                                         r"0.001\], got 0.01"):
        VelocityGrid(subspace=0.01)
    assert VelocityGrid().params()["subspace"] == 1e-6


@pytest.mark.parametrize("kappa", [0.0, 0.3, 0.7])
@pytest.mark.parametrize("rho", [0.5, 0.8, 0.95])
def test_whitened_row_gain_bounds_the_whitened_rows(rho, kappa):
    """No whitened row of a movement at a velocity up to ``max_step`` exceeds the bound."""
    basis = GaussianBasis(12)
    reach = float(np.max(np.sum(basis(np.linspace(0, 1, 1001)) ** 2, axis=1)))
    gain = whitened_row_gain(basis, rho, 0.05, kappa)
    # the worst case: (1 + rho)^2 over the least innovation variance, >= 1 - rho^2 (1 - kappa)
    assert 1.0 <= gain <= (1 + rho) ** 2 / (1 - rho * rho * (1 - kappa))
    for v in (0.003, 0.011, 0.05):
        phis = basis(np.minimum(np.arange(int(1.3 / v)) * v, 1.0))
        white, _, _ = whiten(phis, np.zeros((phis.shape[0], 1)), rho, kappa)
        assert np.max(np.sum(white ** 2, axis=1)) <= gain * reach
    assert whitened_row_gain(basis, 0.0, 0.05, kappa) == 1.0
    assert whitened_row_gain(basis, rho, 0.05, 1.0) == 1.0


@pytest.mark.parametrize("name", ["velocity-grid", "bip"])
def test_a_posterior_read_later_is_the_one_of_its_reading(data, name):
    """The deferred covariances of an estimate do not follow the filters' later readings."""
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase=name,
                                        mixture_params={"covariance_floor": 0},
                                        random_state=0).fit(data.demonstrations(range(16)))
    rows = data.trajectories[31][:40, :6]
    if name == "bip":
        assert type(BayesianIP().start(model).filter) is SubspaceEKF
    else:
        assert VelocityGrid().start(model).subspace is not None
    session, kept = model.session(), []
    for row in rows:
        kept.append(session.step(row))
    fresh = model.session()
    for row, result in zip(rows, kept, strict=True):
        np.testing.assert_array_equal(result.command_cov, fresh.step(row).command_cov)


@pytest.mark.parametrize("name", ["bip", "velocity-grid"])
def test_commands_from_the_coordinates_equal_those_from_the_weights(data, name):
    """A session maps a subspace filter's coordinates to the command: the same means."""
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, phase=name,
                                        mixture="gmm", mixture_params={"n_components": 2},
                                        random_state=0).fit(data.demonstrations(range(16)))
    session = model.session()
    regression = model._regression
    for i, row in enumerate(data.trajectories[31][:60, :6]):
        out = session.step(row)
        post = session.posterior
        if i == 0:
            assert isinstance(post, CoordinatePosterior) and post.coordinates is not None
            np.testing.assert_allclose(
                (post.affine @ post.coordinates[..., None])[..., 0], post.means, rtol=0,
                atol=1e-13 * np.abs(post.means).max())
        plain = regression.controlled_means(post, 10)              # through the weights
        phi = session.basis_row(out.phase)
        expected = model._combined_mean(post.responsibilities, plain @ phi)
        np.testing.assert_allclose(out.command, expected, rtol=0,
                                   atol=1e-11 * np.abs(expected).max())


@pytest.mark.parametrize("n_velocities", [1, 5])
def test_the_shared_posterior_is_over_the_weights(model, data, n_velocities):
    """With one hypothesis or several, a subspace filter hands over weights, not coordinates."""
    tracker = BayesianIP(n_velocities=n_velocities).start(model)
    assert type(tracker.filter) is SubspaceEKF
    m = model.observed_prior_.means.shape
    for row in data.trajectories[20][:5, :6]:
        post = tracker.update(row).posterior
        assert post.means.shape == m and post.covs.shape == (*m, m[1])
        np.testing.assert_allclose((post.affine @ post.coordinates[..., None])[..., 0],
                                   post.means, rtol=0, atol=1e-13 * np.abs(post.means).max())
    session = model.with_phase("bip", {"n_velocities": n_velocities}).session()
    assert not session.step(data.trajectories[20][0, :6]).halted


def test_a_coordinate_posterior_needs_both_its_coordinates_and_their_map():
    means, covs = np.zeros((1, 4)), np.zeros((1, 4, 4))
    with pytest.raises(ValueError, match="give both coordinates and affine, or neither"):
        CoordinatePosterior(means, covs, np.zeros(1), 2, coordinates=np.zeros((1, 3)))
    plain = CoordinatePosterior(means, covs, np.zeros(1), 2)
    assert plain.affine is None and plain.coordinates is None
