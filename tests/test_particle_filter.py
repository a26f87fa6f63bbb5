import numpy as np
import pytest

from mixip.plugins.particle_filter import PhaseParticleFilter
from mixip.plugins.resampling import RESAMPLERS, effective_sample_size

SIGMA = 0.02


def gaussian_log_likelihood(reading):
    # Observation model y = phase^2 + N(0, SIGMA^2): strictly monotone on [0, 1].
    return lambda phases: -0.5 * ((reading - phases**2) / SIGMA) ** 2


def track(pf, seed, n_steps=100, velocity=0.008):
    rng = np.random.default_rng(seed)
    true_phase = 0.0
    for _ in range(n_steps):
        true_phase += velocity
        pf.predict()
        pf.update(gaussian_log_likelihood(true_phase**2 + rng.normal(scale=SIGMA)))
    return true_phase


@pytest.mark.parametrize("resample", sorted(RESAMPLERS))
@pytest.mark.parametrize("seed", range(3))
def test_converges_on_synthetic_problem(resample, seed):
    pf = PhaseParticleFilter(rng=np.random.default_rng(100 + seed), resample=resample)
    true_phase = track(pf, seed)
    assert abs(pf.phase - true_phase) < 0.03
    assert abs(pf.map_phase - true_phase) < 0.05
    assert abs(pf.velocity - 0.008) < 0.004
    assert 0 < pf.phase_std < 0.05
    assert pf.n_resamples > 0


def test_deterministic_with_seeded_rng():
    runs = []
    for _ in range(2):
        pf = PhaseParticleFilter(rng=np.random.default_rng(7))
        track(pf, seed=1, n_steps=30)
        runs.append(pf.state())
    for key, value in runs[0].items():
        np.testing.assert_array_equal(value, runs[1][key])
    other = PhaseParticleFilter(rng=np.random.default_rng(8))
    track(other, seed=1, n_steps=30)
    assert not np.array_equal(other.particles, runs[0]["particles"])


def test_constant_likelihood_keeps_uniform_weights_and_never_resamples():
    pf = PhaseParticleFilter(50, rng=np.random.default_rng(0))
    for _ in range(100):
        pf.predict()
        pf.update(lambda phases: np.full(phases.shape, -3.0))
    np.testing.assert_allclose(pf.weights, 1 / 50)
    assert pf.ess == pytest.approx(50)
    assert pf.n_resamples == 0
    assert np.isfinite(pf.phase) and np.isfinite(pf.phase_std)


def test_all_minus_inf_falls_back_to_uniform_weights():
    pf = PhaseParticleFilter(50, rng=np.random.default_rng(0))
    before = pf.particles
    pf.update(lambda phases: np.full(phases.shape, -np.inf))
    np.testing.assert_allclose(pf.weights, 1 / 50)
    np.testing.assert_array_equal(pf.particles, before)
    assert pf.n_uniform_fallbacks == 1 and pf.n_resamples == 0
    state = pf.state()
    assert all(np.all(np.isfinite(value)) for value in state.values())


def test_partial_minus_inf_removes_particles():
    pf = PhaseParticleFilter(
        100, rng=np.random.default_rng(0), initial_phase=(0.5, 0.2), ess_threshold=1.0
    )
    pf.update(lambda phases: np.where(phases > 0.5, 0.0, -np.inf))
    assert np.all(pf.particles[:, 0] > 0.5 - 0.2)  # survivors, possibly roughened
    assert pf.n_uniform_fallbacks == 0
    # Remaining particles now all ruled out too: fallback instead of NaN.
    pf.update(lambda phases: np.full(phases.shape, -np.inf))
    assert pf.n_uniform_fallbacks == 1
    assert np.isfinite(pf.phase)


def test_resamples_exactly_when_ess_is_below_threshold():
    pf = PhaseParticleFilter(100, rng=np.random.default_rng(3), ess_threshold=0.6)
    rng = np.random.default_rng(4)
    triggered = 0
    for step in range(60):
        pf.predict()
        sharpness = rng.uniform(0.1, 30.0)
        centre = 0.01 * step
        likelihood = lambda phases, c=centre, s=sharpness: -s * np.abs(phases - c)  # noqa: E731
        expected_ess = effective_sample_size(pf.weights * np.exp(likelihood(pf.particles[:, 0])))
        before = pf.n_resamples
        pf.update(likelihood)
        resampled = pf.n_resamples - before
        assert resampled == int(expected_ess < 0.6 * 100)
        if resampled:
            np.testing.assert_allclose(pf.weights, 1 / 100)
        else:
            assert pf.ess == pytest.approx(expected_ess)
        triggered += resampled
    assert 0 < triggered < 60


def test_threshold_zero_never_resamples():
    pf = PhaseParticleFilter(100, rng=np.random.default_rng(0), ess_threshold=0.0)
    track(pf, seed=0, n_steps=30)
    assert pf.n_resamples == 0
    assert 1 <= pf.ess <= 100


def test_roughening_restores_diversity():
    def collapse(pf):
        pf.update(lambda phases: -1e6 * (phases - 0.3) ** 2)  # forces a resampling
        return np.unique(pf.particles[:, 0]).size

    rough = PhaseParticleFilter(200, rng=np.random.default_rng(0), initial_phase=(0.3, 0.1))
    plain = PhaseParticleFilter(
        200, rng=np.random.default_rng(0), initial_phase=(0.3, 0.1), roughening=0.0
    )
    assert collapse(plain) < 20
    assert collapse(rough) > 150


def test_predict_dynamics_and_clipping():
    pf = PhaseParticleFilter(
        100,
        rng=np.random.default_rng(0),
        initial_phase=(0.5, 0.0),
        initial_velocity=(0.05, 0.0),
        process_noise=(0.0, 0.0),
    )
    pf.predict(dt=2.0)
    np.testing.assert_allclose(pf.particles, np.tile([0.6, 0.05], (100, 1)))
    for _ in range(20):
        pf.predict()
    np.testing.assert_array_equal(pf.particles[:, 0], 1.0)
    assert pf.phase == 1.0 and pf.velocity == pytest.approx(0.05)


def test_velocity_stays_within_bounds():
    pf = PhaseParticleFilter(
        300, rng=np.random.default_rng(0), process_noise=(0.01, 0.5), velocity_bounds=(0.0, 0.02)
    )
    for _ in range(10):
        pf.predict()
        velocities = pf.particles[:, 1]
        assert velocities.min() >= 0.0 and velocities.max() <= 0.02
        assert 0.0 <= pf.particles[:, 0].min() and pf.particles[:, 0].max() <= 1.0


def test_global_numpy_state_untouched():
    np.random.seed(99)  # noqa: NPY002 - the legacy global state is what is checked
    before = np.random.get_state(legacy=False)  # noqa: NPY002
    for resample in RESAMPLERS:
        pf = PhaseParticleFilter(rng=np.random.default_rng(0), resample=resample)
        track(pf, seed=0, n_steps=20)
        pf.reset()
    after = np.random.get_state(legacy=False)  # noqa: NPY002
    np.testing.assert_array_equal(before["state"]["key"], after["state"]["key"])
    assert before["state"]["pos"] == after["state"]["pos"]


def test_properties_are_copies_and_reset_clears():
    pf = PhaseParticleFilter(20, rng=np.random.default_rng(0))
    pf.particles[:] = 5.0
    pf.weights[:] = 5.0
    assert pf.particles.max() <= 1.0 and pf.weights.sum() == pytest.approx(1)
    pf.update(lambda phases: phases.__setitem__(slice(None), 7.0) or np.zeros(20))
    assert pf.particles[:, 0].max() <= 1.0  # the callable received a copy
    track(pf, seed=0, n_steps=10)
    pf.reset(initial_phase=(0.4, 0.0))
    assert pf.n_updates == 0 and pf.n_resamples == 0
    np.testing.assert_array_equal(pf.particles[:, 0], 0.4)
    np.testing.assert_allclose(pf.weights, 1 / 20)


def test_custom_resampler_and_its_validation():
    calls = []

    def keep_first(weights, rng):
        calls.append(weights.shape)
        return np.zeros(weights.size, dtype=int)

    pf = PhaseParticleFilter(10, rng=np.random.default_rng(0), resample=keep_first)
    pf.update(lambda phases: -1e6 * (phases - phases[0]) ** 2)
    assert calls == [(10,)]
    bad = PhaseParticleFilter(10, rng=np.random.default_rng(0), resample=lambda w, rng: [0, 1])
    with pytest.raises(ValueError, match=r"resample must return 10 integer indices in \[0, 10\)"):
        bad.update(lambda phases: -1e6 * (phases - phases[0]) ** 2)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_particles": 0}, "n_particles must be an integer >= 1, got 0"),
        ({"n_particles": 2.5}, "n_particles must be an integer >= 1, got 2.5"),
        ({"initial_phase": (1.5, 0.1)}, r"initial_phase must be \(mean, std\) with mean in"),
        ({"initial_phase": (0.5, -0.1)}, r"initial_phase must be \(mean, std\)"),
        ({"initial_phase": (0.5,)}, "initial_phase must be a pair of finite numbers"),
        ({"initial_velocity": (0.5, 0.1)}, r"initial_velocity .* mean in \[0.0, 0.1\]"),
        ({"process_noise": (0.1, -1.0)}, "process_noise must be non-negative"),
        ({"process_noise": (np.nan, 1.0)}, "process_noise must be a pair of finite numbers"),
        ({"resample": "wheels"}, "resample must be one of"),
        ({"ess_threshold": 1.5}, r"ess_threshold must be in \[0, 1\], got 1.5"),
        ({"roughening": -0.1}, "roughening must be a finite non-negative number"),
        ({"velocity_bounds": (0.1, 0.0)}, "velocity_bounds must be \\(low, high\\) with low <="),
    ],
)
def test_constructor_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PhaseParticleFilter(rng=np.random.default_rng(0), **kwargs)


def test_rng_must_be_a_generator():
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator"):
        PhaseParticleFilter(rng=np.random.RandomState(0))  # noqa: NPY002


def test_call_errors():
    pf = PhaseParticleFilter(10, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="dt must be a finite positive number, got 0.0"):
        pf.predict(0.0)
    with pytest.raises(ValueError, match=r"must return an array of shape \(10,\), got \(9,\)"):
        pf.update(lambda phases: np.zeros(9))
    with pytest.raises(ValueError, match="log_likelihood returned NaN or \\+inf"):
        pf.update(lambda phases: np.full(10, np.nan))
    with pytest.raises(ValueError, match="log_likelihood returned NaN or \\+inf"):
        pf.update(lambda phases: np.full(10, np.inf))
    assert pf.n_updates == 0
