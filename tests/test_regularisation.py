"""The covariance regularisation: closed forms, the cross-validated floor, and its cost."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mixip
from mixip.family import benchmark_family
from mixip.fitting import fit_weights
from mixip.noise import CORRELATION_GRID, WHITE_FRACTION_GRID
from mixip.plugins.bases import GaussianBasis
from mixip.plugins.mixtures import GaussianWeights
from mixip.regularisation import (
    CV_REPEATS,
    FALLBACK_FLOOR,
    FLOOR_GRID,
    FRACTIONS,
    NOISE_SCALE_GRID,
    check_floor,
    covariance_factor,
    cross_validated_regularisation,
    prefix_prediction_errors,
    prefix_stats,
    regularised_covariance,
)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 12), st.integers(1, 9), st.floats(0.0, 1.0), st.integers(0, 2**31 - 1))
def test_regularised_covariance_is_the_closed_form(n, d, floor, seed):
    w = np.random.default_rng(seed).standard_normal((n, d)) * np.arange(1, d + 1)
    s = np.cov(w, rowvar=False, ddof=1).reshape(d, d)
    expected = s + floor * np.diag(np.diag(s)) + 1e-10 * np.mean(np.diag(s)) * np.eye(d)
    np.testing.assert_allclose(regularised_covariance(w, floor), expected, rtol=1e-12,
                               atol=1e-14)


def _problem(n_demos=12, seed=0):
    member = benchmark_family(["narrow-speed"], n_test=1, seed=seed)[0]
    train = member.train.subset(range(n_demos))
    basis = GaussianBasis(6)
    wfit = fit_weights(train, basis)
    return train, basis, wfit, np.arange(6), np.arange(6, 12)


@pytest.mark.parametrize("with_factor", [False, True])
@pytest.mark.parametrize(("rho", "kappa"), [(0.0, 0.0), (0.9, 0.0), (0.9, 0.3)])
def test_prefix_errors_equal_dense_conditioning_on_the_readings(rho, kappa, with_factor):
    """The pseudo-readings of the prefix give exactly the error of conditioning on it.

    With correlated noise the dense reference conditions on the raw readings with the noise
    covariance ``alpha (kappa [i = j] + (1 - kappa) rho^|i - j|)`` per DOF. With the
    covariance's factor (10 demonstrations, 36 pseudo-readings) the systems are solved in
    the demonstrations' coordinates.
    """
    train, basis, wfit, obs_dofs, ctl_dofs = _problem()
    w, n_b = wfit.weights, basis.n_basis
    obs = np.arange(6 * n_b)
    ctl = np.arange(6 * n_b, 12 * n_b)
    x = covariance_factor(w[2:])
    mean, cov = w[2:].mean(0), x @ x.T
    alphas, floors = np.array([1e-3, 4e-3]), np.array([0.0, 0.01])
    stats = [prefix_stats(train[i], basis, obs_dofs, ctl_dofs, correlation=rho,
                          white_fraction=kappa) for i in range(2)]
    factor = x if with_factor else None
    got = prefix_prediction_errors(mean, cov, stats, obs, ctl, alphas, floors,
                                   factor).sum(axis=0)
    expected = np.zeros_like(got)
    for j in range(2):
        c = cov.copy()
        c[obs, obs] += floors[j] * np.diag(cov)[obs]        # the floor on w_o's diagonal
        for i in range(2):
            traj = train[i]
            phi = basis(np.linspace(0, 1, len(traj)))
            for f, frac in enumerate(FRACTIONS):
                n_obs = int(round(frac * len(traj)))
                h = np.kron(np.eye(6), phi[:n_obs])           # rows DOF-major, eq. 3.21
                z = traj[:n_obs, :6].T.ravel()
                lag = np.abs(np.subtract.outer(np.arange(n_obs), np.arange(n_obs)))
                shape = kappa * np.eye(n_obs) + (1.0 - kappa) * rho ** lag
                noise = alphas[j] * np.kron(np.eye(6), shape)
                s = h @ c[np.ix_(obs, obs)] @ h.T + noise
                w_c = mean[ctl] + c[np.ix_(ctl, obs)] @ h.T @ np.linalg.solve(
                    s, z - h @ mean[obs])
                pred = phi[n_obs:] @ w_c.reshape(6, n_b).T
                expected[j, f] += np.mean((pred - traj[n_obs:, 6:]) ** 2)
    np.testing.assert_allclose(got, expected, rtol=1e-9)


def test_the_covariance_factor_reproduces_the_covariance():
    w = np.random.default_rng(3).standard_normal((7, 20)) * np.arange(1, 21)
    x = covariance_factor(w)
    assert x.shape == (20, 7)
    np.testing.assert_allclose(x @ x.T, np.cov(w, rowvar=False), rtol=1e-12, atol=1e-12)
    jitter = 1e-10 * np.mean(np.diag(x @ x.T))
    np.testing.assert_allclose(x @ x.T + jitter * np.eye(20), regularised_covariance(w, 0.0),
                               rtol=1e-12, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 14), st.integers(3, 8), st.integers(1, 3), st.integers(1, 3),
       st.floats(0.0, 0.95), st.booleans(), st.integers(0, 2**31 - 1))
def test_the_factor_path_equals_the_direct_solve(n_f, n_basis, p, q, rho, floored, seed):
    """Solving in the demonstrations' coordinates gives the direct solve's errors.

    With floors among the candidates (the floor's blocks diagonalised) and without (every
    candidate's Gram matrix ``A^T A / alpha``).
    """
    rng = np.random.default_rng(seed)
    basis = GaussianBasis(n_basis)
    m = (p + q) * n_basis
    w = rng.standard_normal((n_f, m)) * rng.uniform(0.05, 1.0, m)
    trajs = []
    for _ in range(2):
        t = int(rng.integers(4, 40))
        phi = basis(np.linspace(0.0, 1.0, t))
        wi = rng.standard_normal(m).reshape(p + q, n_basis)
        trajs.append(phi @ wi.T + 0.05 * rng.standard_normal((t, p + q)))
    obs_dofs, ctl_dofs = np.arange(p), np.arange(p, p + q)
    obs = np.arange(p * n_basis)
    ctl = np.arange(p * n_basis, m)
    stats = [prefix_stats(tr, basis, obs_dofs, ctl_dofs, correlation=rho) for tr in trajs]
    alphas = np.array([1e-3, 1e-2, 1e-3, 0.1])
    floors = np.array([0.0, 0.0, 0.01, 0.1]) if floored else np.zeros(4)
    x = covariance_factor(w)
    mean, cov = w.mean(axis=0), x @ x.T
    direct = prefix_prediction_errors(mean, cov, stats, obs, ctl, alphas, floors)
    low = prefix_prediction_errors(mean, cov, stats, obs, ctl, alphas, floors, x)
    np.testing.assert_allclose(low, direct, rtol=1e-7, atol=1e-12)


def test_cross_validation_is_on_the_grid_and_deterministic():
    train, basis, wfit, obs, ctl = _problem(n_demos=15)
    a = cross_validated_regularisation(list(train), wfit.weights, basis, obs, ctl, 1e-4)
    b = cross_validated_regularisation(list(train), wfit.weights, basis, obs, ctl, 1e-4)
    assert a.floor in FLOOR_GRID and a.noise_scale in NOISE_SCALE_GRID
    assert a.correlation in CORRELATION_GRID and a.white_fraction in WHITE_FRACTION_GRID
    assert (a.floor, a.noise_scale, a.correlation, a.white_fraction) == \
        (b.floor, b.noise_scale, b.correlation, b.white_fraction)
    # every floor and scale with white noise, then every correlation with every white
    # fraction, and every scale, at the floor
    n = (len(FLOOR_GRID) + (len(CORRELATION_GRID) - 1) * len(WHITE_FRACTION_GRID)) \
        * len(NOISE_SCALE_GRID)
    assert a.errors.shape == (n, len(FRACTIONS)) and a.floors.shape == (n,)
    white = a.correlations == 0.0
    assert white.sum() == len(FLOOR_GRID) * len(NOISE_SCALE_GRID)
    assert np.all(a.white_fractions[white] == 0.0)
    white_score = np.max(np.log(a.errors[white] / a.errors[white].min(axis=0)), axis=1)
    white_best = a.floors[white][white_score <= white_score.min() + np.log(1.01)].min()
    assert set(a.floors[~white]) == {white_best}
    np.testing.assert_array_equal(a.errors, b.errors)
    assert np.all(np.isfinite(a.errors)) and np.all(a.errors > 0)
    # the final choice is among the candidates at that floor, scored against each other
    assert a.floor == white_best
    pool = a.floors == a.floor
    errors = a.errors[pool]
    score = np.max(np.log(errors / errors.min(axis=0)), axis=1)
    chosen = np.flatnonzero((a.noise_scales[pool] == a.noise_scale)
                            & (a.correlations[pool] == a.correlation)
                            & (a.white_fractions[pool] == a.white_fraction))[0]
    assert score[chosen] <= score.min() + np.log(1.01)
    tied = np.zeros(a.floors.size, dtype=bool)
    tied[np.flatnonzero(pool)] = score <= score.min() + np.log(1.01)
    assert a.correlation == a.correlations[tied].min()   # the simplest of the tied
    same_rho = tied & (a.correlations == a.correlation)
    assert a.white_fraction == a.white_fractions[same_rho].min()


def test_the_errors_are_over_three_fold_assignments():
    """Every white-noise candidate's error: the geometric mean over the held-out prefixes
    of the three assignments of :data:`CV_REPEATS` (the given order, seeds 1 and 2), each
    conditioned on the other folds' sample covariance with the floor (no jitter)."""
    train, basis, wfit, obs, ctl = _problem(n_demos=15)
    trajs, w = list(train), wfit.weights
    choice = cross_validated_regularisation(trajs, w, basis, obs, ctl, 1e-4)
    assert CV_REPEATS == 3
    white = choice.correlations == 0.0
    n_b, n = basis.n_basis, len(trajs)
    obs_idx = (obs[:, None] * n_b + np.arange(n_b)).ravel()
    ctl_idx = (ctl[:, None] * n_b + np.arange(n_b)).ravel()
    orders = [np.arange(n), np.random.default_rng(1).permutation(n),
              np.random.default_rng(2).permutation(n)]
    per_demo = []
    for order in orders:
        folds = np.empty(n, dtype=int)
        folds[order] = np.arange(n) % 5
        for k in range(5):
            train_w = w[folds != k]
            stats = [prefix_stats(trajs[i], basis, obs, ctl) for i in np.flatnonzero(folds == k)]
            per_demo.append(prefix_prediction_errors(
                train_w.mean(axis=0), np.cov(train_w, rowvar=False), stats, obs_idx,
                ctl_idx, choice.noise_scales[white] * 1e-4, choice.floors[white]))
    expected = np.exp(np.mean(np.log(np.concatenate(per_demo)), axis=0))
    np.testing.assert_allclose(choice.errors[white], expected, rtol=1e-9)   # tiny: 1e-12 max


def test_tasks_too_small_to_cross_validate_get_the_fallback():
    train, basis, wfit, obs, ctl = _problem(n_demos=10)
    choice = cross_validated_regularisation(list(train), wfit.weights, basis, obs, ctl, 1e-4,
                                            groups=np.array([0] * 5 + [1] * 5))
    assert (choice.floor, choice.noise_scale, choice.correlation) == (FALLBACK_FLOOR, 1.0, 0.0)
    assert np.all(np.isnan(choice.errors))


def test_model_records_the_choice_and_uses_it():
    member = benchmark_family(["few"], n_test=2)[0]
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(member.train)
    assert model.covariance_floor_ in FLOOR_GRID and model.noise_scale_ in NOISE_SCALE_GRID
    residual = np.mean(model.residual_var_[model.observed_dofs_])
    assert model.observation_noise_ == pytest.approx(model.noise_scale_ * residual, rel=1e-12)
    fixed = mixip.InteractionPrimitives(observed="leader", n_basis=8, mixture_params={
        "covariance_floor": model.covariance_floor_},
        observation_noise=model.observation_noise_,
        noise_correlation=model.noise_correlation_,
        noise_white_fraction=model.noise_white_fraction_).fit(member.train)
    np.testing.assert_array_equal(model.mixture_.covariances, fixed.mixture_.covariances)
    assert fixed.observation_noise_ == model.observation_noise_
    assert fixed.noise_correlation_ == model.noise_correlation_
    assert fixed.noise_white_fraction_ == model.noise_white_fraction_
    assert fixed.noise_scale_ == 1.0 and np.all(np.isnan(fixed.regularisation_.errors))


def test_saved_model_keeps_the_chosen_floor(tmp_path):
    member = benchmark_family(["few"], n_test=1)[0]
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(member.train)
    model.save(tmp_path / "m.npz")
    loaded = mixip.load_model(tmp_path / "m.npz")
    np.testing.assert_array_equal(loaded.mixture_.covariances, model.mixture_.covariances)
    assert loaded.backends_["mixture"][1].covariance_floor == model.covariance_floor_
    assert loaded.observation_noise_ == model.observation_noise_
    assert loaded.noise_correlation_ == model.noise_correlation_
    assert loaded.noise_white_fraction_ == model.noise_white_fraction_
    assert loaded.covariance_floor_ == model.covariance_floor_
    assert loaded.noise_scale_ == pytest.approx(model.noise_scale_, rel=1e-12)
    assert loaded.regularisation_ is None


def test_constant_controlled_agent_does_not_break_the_choice():
    from mixip.family import reaching_pair

    trajs = reaching_pair(12, rng=2)
    for t in trajs:
        t[:, 6:] = 0.0
    agents = [mixip.Agent("leader", 6), mixip.Agent("follower", 6)]
    model = mixip.InteractionPrimitives(observed="leader", n_basis=6).fit(
        mixip.DemonstrationSet(trajs, agents))
    assert model.covariance_floor_ in FLOOR_GRID


def test_small_tasks_are_not_cross_validated():
    member = benchmark_family(["few"], n_test=1)[0]
    model = mixip.InteractionPrimitives(observed="leader", n_basis=6).fit(
        member.train.subset(range(5)))
    assert (model.covariance_floor_, model.noise_scale_) == (FALLBACK_FLOOR, 1.0)


def test_an_estimator_without_params_cannot_ask_for_cv():
    class Bare:
        covariance_floor = "cv"

        def fit(self, weights, *, labels=None, rng=None):
            raise AssertionError("not reached")

    member = benchmark_family(["few"], n_test=1)[0]
    with pytest.raises(ValueError, match=r"mixture estimator Bare: covariance_floor='cv' "
                                         r"needs a params\(\) method"):
        mixip.InteractionPrimitives(observed="leader", mixture=Bare()).fit(member.train)


def test_floor_validation_messages():
    assert check_floor("cv") == "cv" and check_floor(0) == 0.0
    with pytest.raises(ValueError, match=r"covariance_floor must be 'cv' or a finite number "
                                         r">= 0, got 'auto'"):
        GaussianWeights("auto")
    with pytest.raises(ValueError, match=r"covariance_floor must be a finite number >= 0, "
                                         r"got -1"):
        GaussianWeights(-1)
    w = np.random.default_rng(0).standard_normal((5, 3))
    np.testing.assert_array_equal(GaussianWeights().fit(w).covariances[0],
                                  regularised_covariance(w, FALLBACK_FLOOR))


def _rmse(model, test, fractions=(0.3, 0.5, 0.8)):
    out = []
    for traj in test:
        ph = np.linspace(0, 1, len(traj))
        for frac in fractions:
            n = int(round(frac * len(traj)))
            p = model.n_observed_dofs
            pred = model.predict(traj[:n, :p], phases=ph[:n], at=ph[n:])
            out.append(np.sqrt(np.mean((pred.mean - traj[n:, p:]) ** 2)))
    return np.array(out).reshape(len(test), len(fractions)).mean(axis=0)


@settings(max_examples=4, deadline=None, derandomize=True)
@given(st.integers(0, 10_000))
def test_default_is_within_3_percent_of_unregularised_when_well_conditioned(seed):
    """More demonstrations (120) than weights (36): the default must not pay for regularising.

    Derandomised: the same draws in every run. Scored on 400 held-out demonstrations: on 30
    the ratio moves by a few percent from one draw of them to the next (seeds 6, 7 and 1582
    were 1.037-1.046 at 80 % on 30, 1.024, 1.024 and 0.986 on 400); over seeds 0-31 every
    ratio is at most 1.025 on 400.
    """
    from mixip.family import reaching_pair

    trajs = reaching_pair(520, dofs=3, rng=seed, noise_std=0.005)  # the leader fixes the goal
    agents = [mixip.Agent("leader", 3), mixip.Agent("follower", 3)]
    train = mixip.DemonstrationSet(trajs[:120], agents)
    default = mixip.InteractionPrimitives(observed="leader", n_basis=6).fit(train)
    # the same observation noise: what is compared is the covariance's regularisation
    plain = mixip.InteractionPrimitives(observed="leader", n_basis=6, mixture_params={
        "covariance_floor": 0.0}, observation_noise=default.observation_noise_,
        noise_correlation=default.noise_correlation_,
        noise_white_fraction=default.noise_white_fraction_).fit(train)
    assert np.all(_rmse(default, trajs[120:]) <= 1.03 * _rmse(plain, trajs[120:]))
