import numpy as np
import pytest

import mixip
from mixip.datasets import synthetic_handover
from mixip.plugins.phase_estimators import DTWPhase, ParticlePhase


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
    truth = np.linspace(0.0, 1.0, len(demo))
    session = model.session()
    errors = []
    for row, phase in zip(demo, truth, strict=True):
        out = session.step(row)
        assert not out.halted, out.reason
        assert np.isfinite(out.phase_std)
        errors.append(abs(out.phase - phase))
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
    dtw = DTWPhase(100, window=0.2)
    assert DTWPhase(**dtw.params()).params() == dtw.params()
