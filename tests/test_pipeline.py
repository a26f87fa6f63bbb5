"""The online session: pipeline order, halting, user handlers and the thesis names."""

import pickle
import types

import numpy as np
import pytest

import mixip


def _stream(handover, i=44):
    traj = handover[i]
    return traj[:, :6], handover.phases(i), traj[:, 6:]


def test_default_pipeline_order(fitted):
    assert fitted.session().pipeline.names == [
        "validate", "phase", "condition", "strategy", "safety", "command"]


def test_session_matches_batch_prediction(fitted, handover):
    rows, phases, _ = _stream(handover)
    s = fitted.session()
    for r, ph in zip(rows[:70], phases[:70], strict=True):
        out = s.step(r, phase=ph)
    batch = fitted.predict(rows[:70], phases=phases[:70], at=[phases[69]])
    np.testing.assert_allclose(out.command, batch.mean[0], atol=1e-9)
    np.testing.assert_allclose(out.command_cov, batch.cov[0], atol=1e-9)
    np.testing.assert_allclose(s.predict(at=phases).mean,
                               fitted.predict(rows[:70], phases=phases[:70], at=phases).mean,
                               atol=1e-9)
    assert out.phase == pytest.approx(phases[69]) and not out.halted


def test_lookahead_commands_ahead(fitted, handover):
    rows, phases, _ = _stream(handover)
    s = fitted.session(lookahead=0.1)
    out = s.step(rows[10], phase=phases[10])
    np.testing.assert_allclose(out.command, s.command_at(phases[10] + 0.1)[0])
    with pytest.raises(ValueError, match=r"lookahead must be a phase offset in \[0, 1\]"):
        fitted.session(lookahead=-1)


@pytest.mark.parametrize(("reading", "kwargs", "reason"), [
    (np.zeros(5), {"phase": 0.1}, r"expected a reading with 6 values \(agent 'leader'\), "
                                  r"got shape \(5,\)"),
    (np.full(6, np.nan), {"phase": 0.1}, "reading contains NaN or inf at index 0"),
    ("abc", {"phase": 0.1}, "reading is not a real numeric array"),
    (np.zeros(6) + 1j, {"phase": 0.1}, "reading is not a real numeric array"),
    (np.full(6, 1e300), {"phase": 0.1}, "implausibly large"),
    (np.zeros(6), {"phase": 0.1, "t": "noon"}, "timestamp t must be a number of seconds"),
    (np.zeros(6), {}, "the 'known' phase estimator needs the phase of every reading"),
    (np.zeros(6), {"phase": 0.2, "t": float("inf")}, "timestamp t must be finite"),
    (np.full(6, 1e12), {"phase": 0.1}, r"reading 0 \(leader\[0\]\) is 1e\+12, outside the "
                                       r"plausible range \[-?[0-9.]+, -?[0-9.]+\]"),
    (np.zeros(6), {"phase": np.array([0.3, 0.4])},
     r"phase must be one number in \[0, 1\], got ndarray of shape \(2,\)"),
    (np.zeros(6), {"phase": [0.3]}, r"phase must be one number in \[0, 1\], got list"),
    (np.zeros(6), {"phase": "half"}, r"phase must be one number in \[0, 1\], got str 'half'"),
    (np.zeros(6), {"phase": True}, r"phase must be one number in \[0, 1\], got bool"),
    (np.zeros(6), {"phase": 2.0}, r"phase must lie in \[0, 1\], got 2.0"),
    (np.zeros(6), {"phase": -1.0}, r"phase must lie in \[0, 1\], got -1.0"),
    (np.zeros(6), {"phase": np.float64(2.0)}, r"phase must lie in \[0, 1\], got 2.0"),
    (np.zeros(6), {"phase": 1e9}, r"phase must lie in \[0, 1\], got 1000000000.0"),
    (np.zeros(6), {"phase": float("nan")}, r"phase must lie in \[0, 1\], got nan"),
])
def test_bad_readings_halt_with_a_reason_and_never_raise(fitted, handover, reading, kwargs,
                                                         reason):
    rows, phases, _ = _stream(handover)
    s = fitted.session()
    good = s.step(rows[5], phase=phases[5], t=0.0)
    out = s.step(reading, **kwargs)
    assert out.halted
    assert out.reason is not None
    import re
    assert re.search(reason, out.reason), out.reason
    np.testing.assert_array_equal(out.command, good.command)   # holds the last safe command
    later = s.step(rows[6], phase=phases[6], t=0.1)
    assert later.halted and later.reason == out.reason          # stays halted until resumed
    s.resume()
    resumed = s.step(rows[7], phase=phases[7], t=0.2)
    assert not resumed.halted and not np.array_equal(resumed.command, good.command)


def test_a_phase_given_as_a_0d_array_is_a_number(fitted, handover):
    rows, phases, _ = _stream(handover)
    a, b = fitted.session(), fitted.session()
    np.testing.assert_array_equal(a.step(rows[3], phase=np.float32(0.25)).command,
                                  b.step(rows[3], phase=np.array(np.float32(0.25))).command)


def test_plausible_range_is_the_demonstrations_range_widened(fitted, handover):
    low, high = fitted.observed_range()
    fitted_rows = np.concatenate([fitted.basis_(handover.phases(i))
                                  @ fitted.weights_[i, fitted._obs_idx].reshape(6, -1).T
                                  for i in range(40)])
    # 201 phases against every sample: equal to well within the demonstrations' motion
    np.testing.assert_allclose(low, fitted_rows.min(axis=0), atol=2e-3)
    np.testing.assert_allclose(high, fitted_rows.max(axis=0), atol=2e-3)
    span = float(np.max(high - low))
    s = fitted.session(plausibility=0.5)
    np.testing.assert_allclose(s.plausible[0], low - 0.5 * span)
    np.testing.assert_allclose(s.plausible[1], high + 0.5 * span)
    inside = (high + 0.49 * span)
    assert not s.step(inside, phase=0.5).halted
    out = s.step(high + 0.51 * span, phase=0.5)
    assert out.halted and "plausibility=None" in out.reason
    assert not fitted.session(plausibility=None).step(high + 3 * span, phase=0.5).halted
    with pytest.raises(ValueError, match="plausibility must be a finite number >= 0"):
        fitted.session(plausibility=-1)


def test_a_handler_that_raises_halts_with_its_name(fitted, handover):
    rows, phases, _ = _stream(handover)
    s = fitted.session()

    def broken(ctx):
        raise TypeError("bad operand")

    s.pipeline.insert(broken, after="phase")
    out = s.step(rows[0], phase=phases[0])
    assert out.halted
    assert out.reason == "the 'broken' handler failed (TypeError: bad operand)"


def test_time_going_backwards_halts(fitted, handover):
    rows, phases, _ = _stream(handover)
    s = fitted.session()
    s.step(rows[0], phase=phases[0], t=1.0)
    out = s.step(rows[1], phase=phases[1], t=0.5)
    assert out.halted and out.reason == "timestamp went backwards: t=0.5 after t=1.0"


def test_user_handlers_and_monitors(fitted, handover):
    rows, phases, _ = _stream(handover)
    seen = []

    def log(ctx):
        seen.append(ctx.estimate.phase)

    log.name = "log"

    class StopAfterHalf:
        def check(self, ctx):
            return "past half way" if ctx.estimate.phase > 0.5 else None

    s = fitted.session(monitors=[StopAfterHalf()])
    s.pipeline.insert(log, after="phase")
    assert s.pipeline.names[2] == "log"
    outs = [s.step(r, phase=p, extra=1) for r, p in zip(rows, phases, strict=True)]
    first_halt = next(i for i, o in enumerate(outs) if o.halted)
    assert phases[first_halt] > 0.5 >= phases[first_halt - 1]
    assert outs[first_halt].reason == "StopAfterHalf: past half way"
    np.testing.assert_array_equal(outs[-1].command, outs[first_halt - 1].command)
    assert len(seen) == len(rows)
    with pytest.raises(ValueError, match="already has a handler named 'log'"):
        s.pipeline.insert(log)
    with pytest.raises(ValueError, match="no handler named 'nope'"):
        s.pipeline.insert(lambda c: None, before="nope")
    with pytest.raises(ValueError, match="safety monitor needs a check"):
        fitted.session(monitors=[object()])


def test_thesis_names(fitted, handover):
    rows, phases, _ = _stream(handover)
    s = fitted.session()
    assert s.assign_cluster(rows[:50], phases[:50]) == 0
    traj, phase = s.predict_till_phase(rows[:50], phases[:50], 25)
    assert traj.shape == (25, 6) and phase == pytest.approx(phases[49])
    expected = fitted.predict(rows[:50], phases=phases[:50], at=np.linspace(0, phase, 25)).mean
    np.testing.assert_allclose(traj, expected, atol=1e-12)
    cmd = s.predict_at_phase(phases[50], rows[50])
    full = fitted.predict(rows[:51], phases=phases[:51], at=[phases[50]])
    np.testing.assert_allclose(cmd, full.mean[0], atol=1e-9)


def test_mixture_session_tracks_responsibilities_online():
    data = mixip.datasets.synthetic_handover(30, n_tasks=3, rng=2)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(data.demonstrations())
    test = mixip.datasets.synthetic_handover(3, n_tasks=3, rng=9)
    for traj, label in zip(test.trajectories, test.labels, strict=True):
        s = model.session()
        phases = np.linspace(0, 1, len(traj))
        for r, p in zip(traj[: len(traj) // 3, :6], phases, strict=False):
            out = s.step(r, phase=p)
        assert int(np.argmax(out.responsibilities)) == label
        batch = model.condition(traj[: len(traj) // 3, :6], phases[: len(traj) // 3])
        np.testing.assert_allclose(out.responsibilities, batch.responsibilities, atol=1e-9)


def test_steps_run_with_the_blas_threads_limited(fitted, handover):
    from threadpoolctl import threadpool_info

    seen = []

    def spy(ctx):
        seen.append(max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"))

    spy.name = "spy"
    def threads():
        return max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")

    row = handover[0][10, :6]
    outside = threads()
    with fitted.session() as session:
        session.pipeline.insert(spy, before="condition")
        session.step(row, phase=0.1)
        other = fitted.session()           # a second limiting session shares the limit
        session.close()
        assert threads() == 1               # ... and holds it
        other.close()
    assert threads() == outside
    free = fitted.session(blas_threads=None)
    free.pipeline.insert(spy, before="condition")
    free.step(row, phase=0.1)
    assert seen == [1, outside]
    dropped = fitted.session()
    assert threads() == 1
    del dropped                             # garbage collected: the limit is given back
    assert threads() == outside
    with pytest.raises(ValueError, match="blas_threads must be an integer >= 1, got 0"):
        fitted.session(blas_threads=0)


def test_a_posterior_of_the_wrong_shape_from_a_phase_estimator_halts(fitted, handover):
    from mixip.interfaces import PhaseEstimate

    class Broken:
        def update(self, reading, *, phase=None, t=None, posterior=None):
            return PhaseEstimate(0.1, 0.0, posterior=types.SimpleNamespace(
                means=np.zeros((1, 3)), covs=np.zeros((1, 3, 3))))

        def batch(self, rows, phases):
            return np.zeros(len(rows))

    session = fitted.session()
    session.tracker = Broken()
    out = session.step(handover[0][5, :6])
    assert out.halted
    m = fitted.observed_prior_.means.shape
    assert out.reason == (f"the phase estimator's posterior has means of shape (1, 3); "
                          f"expected {m} (the model's components and observed weights)")


@pytest.mark.parametrize("prediction", ["soft", "hard"])
def test_command_covariance_equals_the_prediction(prediction):
    data = mixip.datasets.synthetic_bucket_brigade(30, n_agents=4, dofs=3, rng=2)
    train = data.demonstrations(range(25))
    model = mixip.InteractionPrimitives("agent0", n_basis=7, prediction=prediction).fit(
        train, labels=np.arange(25) % 2)
    traj = data.trajectories[27]
    ph = np.linspace(0, 1, len(traj))
    session = model.session()
    for i in range(35):
        out = session.step(traj[i, :3], phase=ph[i])
    pred = model.predict(traj[:35, :3], ph[:35], at=[ph[34]])
    np.testing.assert_allclose(out.command, pred.mean[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.command_cov, pred.cov[0], rtol=1e-8, atol=1e-14)
    np.testing.assert_array_equal(out.command_cov, out.command_cov.T)


@pytest.mark.parametrize("prediction", ["soft", "hard"])
def test_command_mean_alone_equals_the_command(prediction):
    """``command_mean_at`` (the loop's extrapolated command) is ``command_at``'s mean."""
    data = mixip.datasets.synthetic_bucket_brigade(30, n_agents=4, dofs=3, rng=2)
    model = mixip.InteractionPrimitives("agent0", n_basis=7, prediction=prediction).fit(
        data.demonstrations(range(25)), labels=np.arange(25) % 2)
    traj = data.trajectories[27]
    ph = np.linspace(0, 1, len(traj))
    session = model.session()
    for i in range(20):
        out = session.step(traj[i, :3], phase=ph[i])
        # each step's own posterior: the means computed once per posterior are never stale
        np.testing.assert_allclose(out.command, session.command_at(ph[i])[0], rtol=1e-12,
                                   atol=1e-14)
    assert session.responsibilities.min() > 1e-6            # both components matter
    for phase in (0.0, ph[19], 0.5, 0.93, 1.0):
        mean, _ = session.command_at(phase)
        np.testing.assert_allclose(session.command_mean_at(phase), mean, rtol=1e-12,
                                   atol=1e-14)


def test_the_command_covariance_is_computed_only_when_read_and_is_its_steps(
        fitted, handover, monkeypatch):
    rows, phases, _ = _stream(handover)
    session = fitted.session()
    calls = []
    cls = type(fitted._regression)
    original = cls.predict_at

    def counted(self, phi, posterior):
        calls.append(1)
        return original(self, phi, posterior)

    monkeypatch.setattr(cls, "predict_at", counted)
    first = session.step(rows[20], phase=phases[20])
    expected = session.command_at(phases[20])[1]               # this moment's covariance
    calls.clear()
    for r, ph in zip(rows[21:40], phases[21:40], strict=True):
        out = session.step(r, phase=ph)
    assert calls == []                                         # 20 steps, no covariance
    np.testing.assert_array_equal(first.command_cov, expected)        # its own step's
    assert len(calls) == 1
    first.command_cov[0, 0] = -1.0                             # a copy on each read
    np.testing.assert_array_equal(first.command_cov, expected)
    assert len(calls) == 1                                     # computed once
    np.testing.assert_array_equal(out.command_cov, session.last_command_cov)
    np.testing.assert_array_equal(out.command_cov, session.command_at(phases[39])[1])
    with pytest.raises(ValueError, match="a CommandBand needs either its value or a compute"):
        mixip.pipeline.CommandBand()
    again = pickle.loads(pickle.dumps(session.step(rows[40], phase=phases[40])))
    np.testing.assert_array_equal(again.command_cov, session.last_command_cov)


def test_a_handler_can_set_the_command_covariance(fitted, handover):
    rows, phases, _ = _stream(handover)
    session = fitted.session()
    q = fitted.n_controlled_dofs

    def widen(context):
        context.command_cov = context.command_cov * 4.0

    widen.name = "widen"
    session.pipeline.insert(widen, after="strategy")
    out = session.step(rows[20], phase=phases[20])
    np.testing.assert_allclose(out.command_cov, 4.0 * session.command_at(phases[20])[1],
                               rtol=1e-12)
    assert out.command_cov.shape == (q, q)
