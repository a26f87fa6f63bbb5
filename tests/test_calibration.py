"""calibration="cv": the band widened by cross-validated variance scales, the mean untouched."""

import numpy as np
import pytest

import mixip
from mixip.calibration import ANCHORS, Calibration, _coverage_scale, _held_out_errors
from mixip.datasets import synthetic_handover
from mixip.evaluation import score_held_out


@pytest.fixture(scope="module")
def few():
    """15 training demonstrations: the uncalibrated band is badly over-confident."""
    demos = synthetic_handover(40, rng=1).demonstrations()
    return demos.subset(range(15)), demos.subset(range(20, 40))


@pytest.fixture(scope="module")
def pair(few):
    """White noise at the weight fit's residual (1e-4): an over-confident band to calibrate.

    (The defaults choose AR(1) noise and a larger alpha, whose plain band already holds
    0.95 / 0.96 / 0.97 here.)
    """
    train, _ = few
    options = {"n_basis": 12, "random_state": 0, "noise_correlation": 0.0,
               "observation_noise": 1e-4}
    plain = mixip.InteractionPrimitives("leader", **options).fit(train)
    calibrated = mixip.InteractionPrimitives("leader", calibration="cv", **options).fit(train)
    return plain, calibrated


def test_mean_is_unchanged_and_the_covariance_is_scaled_per_dof(pair, few):
    plain, calibrated = pair
    assert plain.calibration_ is None
    cal = calibrated.calibration_
    assert cal.scales.shape == (len(ANCHORS), 6) and np.all(cal.scales > 0.0)
    test = few[1]
    rows, ph = test[0][:50, :6], test.phases(0)
    a = plain.predict(rows, ph[:50], at=ph)
    b = calibrated.predict(rows, ph[:50], at=ph)
    np.testing.assert_array_equal(a.mean, b.mean)
    root = np.sqrt(cal.at(ph[49]))
    np.testing.assert_allclose(b.cov, a.cov * root[None, :, None] * root[None, None, :],
                               rtol=1e-12, atol=1e-18)


def test_calibration_brings_the_band_to_about_95_percent(pair, few):
    plain, calibrated = pair
    before = score_held_out(plain, few[1])
    after = score_held_out(calibrated, few[1])
    # plain: measured 0.84 / 0.86 / 0.89; calibrated on 15 demonstrations, scored on the
    # rest of each held-out one: 0.95 / 0.95 / 0.90
    assert any(abs(s.coverage - 0.95) > 0.03 for s in before), before
    assert all(0.88 <= s.coverage <= 0.98 for s in after), after
    for b, a in zip(before, after, strict=True):
        assert a.rmse == b.rmse


def test_session_commands_are_scaled_like_predictions(pair, few):
    _, calibrated = pair
    traj, ph = few[1][1], few[1].phases(1)
    session = calibrated.session()
    for i in range(40):
        out = session.step(traj[i, :6], phase=ph[i])
    expected = calibrated.predict(traj[:40, :6], ph[:40], at=[ph[39]])
    np.testing.assert_allclose(out.command_cov, expected.cov[0], rtol=1e-9, atol=1e-15)


def test_calibration_is_saved(tmp_path, pair):
    _, calibrated = pair
    calibrated.save(tmp_path / "cal.npz")
    loaded = mixip.load_model(tmp_path / "cal.npz")
    assert loaded.calibration == "cv"
    np.testing.assert_array_equal(loaded.calibration_.scales, calibrated.calibration_.scales)


def test_coverage_scale_solves_for_the_band():
    rng = np.random.default_rng(0)
    var = rng.uniform(0.5, 2.0, 20000)
    err = rng.standard_normal(20000) * np.sqrt(4.0 * var)
    assert _coverage_scale(err, var, 0.0)[0] == pytest.approx(4.0, rel=0.05)
    assert _coverage_scale(0.3 * err, var, 0.0)[0] == pytest.approx(0.36, rel=0.05)  # narrows
    assert _coverage_scale(0.1 * err, var, 0.0) == (pytest.approx(0.1), 1.0)    # bounded
    assert _coverage_scale(err, var, 0.5)[1] == 1.0         # the noise is left alone


def test_noise_scale_when_the_noise_alone_is_too_wide():
    """Errors of N(0, 0.4 r) with a posterior variance of 0.01 r: the posterior's factor is
    at its bound, and the noise factor u solves 0.1 * 0.01 + u = 0.4."""
    rng = np.random.default_rng(1)
    noise = 2e-4
    var = np.full(40000, 0.01 * noise)
    err = rng.standard_normal(40000) * np.sqrt(0.4 * noise)
    s, u = _coverage_scale(err, var, noise)
    assert s == pytest.approx(0.1)
    assert u == pytest.approx(0.4 - 0.001, rel=0.03)
    assert np.mean(err ** 2 <= 1.959963984540054 ** 2 * (s * var + u * noise)) == \
        pytest.approx(0.95, abs=2e-3)


def test_prediction_noise_follows_the_calibration(pair, few):
    _, calibrated = pair
    cal = Calibration(calibrated.calibration_.phases, calibrated.calibration_.scales,
                      np.full_like(calibrated.calibration_.scales, 0.5))
    test = few[1]
    ph = test.phases(0)
    before = calibrated.predict(test[0][:40, :6], ph[:40], at=ph)
    object.__setattr__(calibrated, "calibration_", cal)
    try:
        after = calibrated.predict(test[0][:40, :6], ph[:40], at=ph)
    finally:
        object.__setattr__(calibrated, "calibration_", cal.__class__(
            cal.phases, cal.scales, None))
    np.testing.assert_allclose(after.observation_noise, 0.5 * calibrated.reading_noise_)
    np.testing.assert_array_equal(before.cov, after.cov)
    with pytest.raises(ValueError, match="noise scales of shape"):
        Calibration(cal.phases, cal.scales, np.ones(3))


def test_interpolation_between_anchors():
    cal = Calibration(np.array([0.0, 0.5, 1.0]), np.array([[1.0, 2.0], [3.0, 2.0],
                                                            [5.0, 2.0]]))
    np.testing.assert_allclose(cal.at(0.25), [2.0, 2.0])
    np.testing.assert_allclose(cal.at(float("nan")), [1.0, 2.0])
    np.testing.assert_allclose(cal.at(1.0), [5.0, 2.0])


def test_bad_calibrations_are_named(few):
    with pytest.raises(ValueError, match="calibration must be None or 'cv', got 'bayes'"):
        mixip.InteractionPrimitives("leader", calibration="bayes").fit(few[0])
    with pytest.raises(ValueError, match="phases must increase and scales must be > 0"):
        Calibration(np.array([0.0, 1.0]), np.array([[0.0], [1.0]]))
    with pytest.raises(ValueError, match=r"do not match; expected \(A,\) and \(A, Q\)"):
        Calibration(np.array([0.0, 1.0]), np.ones((3, 2)))


def test_too_few_demonstrations_for_the_folds(few):
    train = few[0]
    with pytest.raises(ValueError, match="needs at least 3 demonstrations .* got 2"):
        mixip.InteractionPrimitives("leader", calibration="cv").fit(train.subset(range(2)))
    labels = np.array([0, 0, 1, 1])
    with pytest.raises(ValueError, match=r"could not be fitted without fold 1 of 4 \(3 "
                                         r"demonstrations left\): task label"):
        mixip.InteractionPrimitives("leader", calibration="cv", random_state=0).fit(
            train.subset(range(4)), labels=labels)


def test_an_estimated_phase_is_calibrated_on_the_session_predictions(few):
    """With an estimated phase the folds' errors are those of a streamed session."""
    train, test = few
    model = mixip.InteractionPrimitives("leader", n_basis=8, phase="bip",
                                        random_state=0).fit(train)
    traj, ph = test[0], test.phases(0)
    errors, variances = [[] for _ in ANCHORS], [[] for _ in ANCHORS]
    _held_out_errors(model, traj, ph, errors, variances)
    session = model.session()
    streamed = 0
    for a, fraction in enumerate(ANCHORS):
        n_obs = min(int(round(fraction * len(traj))), len(traj) - 1)
        for row in traj[streamed:n_obs, :6]:
            session.step(row)
        streamed = max(streamed, n_obs)
        ahead = np.arange(n_obs, len(traj))
        ahead = ahead[::max(1, ahead.size // 50)]
        pred = session.predict(at=ph[ahead])
        np.testing.assert_array_equal(errors[a][0], traj[ahead][:, 6:] - pred.mean)
        np.testing.assert_array_equal(variances[a][0], pred.std(include_noise=False) ** 2)
    # the session's own posterior (bip shares it), not conditioning at the estimated phases
    batch = model.predict(traj[:n_obs, :6], at=ph[ahead])
    assert not np.allclose(batch.mean, pred.mean)


def test_the_band_adds_the_fit_residual_not_the_scaled_alpha(few):
    """The cross-validation may scale alpha for conditioning; the band of readings adds the
    controlled DOFs' own fit residual, so a calibration can narrow it."""
    train, test = few
    model = mixip.InteractionPrimitives("leader", n_basis=12, random_state=0).fit(train)
    controlled = model.residual_var_[model.controlled_dofs_]
    np.testing.assert_array_equal(model.reading_noise_, controlled)
    assert model.noise_scale_ > 1.0            # alpha was scaled: the two differ here
    ph = test.phases(0)
    pred = model.predict(test[0][:40, :6], ph[:40], at=ph)
    np.testing.assert_array_equal(pred.observation_noise, controlled)
    low, high = pred.band()
    half = 1.959963984540054 * np.sqrt(np.diagonal(pred.cov, axis1=1, axis2=2) + controlled)
    np.testing.assert_allclose(high - pred.mean, half, rtol=1e-12)
    np.testing.assert_allclose(pred.mean - low, half, rtol=1e-12)
    given = mixip.InteractionPrimitives("leader", n_basis=12, observation_noise=3e-4).fit(train)
    np.testing.assert_array_equal(given.reading_noise_, np.full(6, 3e-4))
