"""Safety monitors (thesis §3.3): watchdog, joint limits, tool anomaly, fuzzed sessions."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mixip
from mixip.datasets import synthetic_handover
from mixip.plugins.safety import AnomalyMonitor, JointLimits, Watchdog


@pytest.fixture(scope="module")
def tools():
    """Tool = first 3 leader joints + small noise, for 60 synthetic handovers."""
    data = synthetic_handover(60, rng=0)
    rng = np.random.default_rng(1)
    return [tr[:, :3] + 0.01 * rng.standard_normal((len(tr), 3)) for tr in data.trajectories]


def test_registered():
    names = mixip.default_registries().safety.names()
    assert {"watchdog", "limits", "anomaly"} <= set(names)


def test_anomaly_factory_needs_data(fitted):
    with pytest.raises(ValueError, match="pass tool_trajectories="):
        fitted.session(monitors=["anomaly"])


def test_watchdog_stale_and_range(fitted, handover):
    row = handover[0][10, :6]
    s = fitted.session(monitors=[Watchdog(timeout=0.5, low=-10, high=row.max() + 0.1)],
                       plausibility=None)
    assert not s.step(row, phase=0.1, t=0.0).halted
    out = s.step(row, phase=0.1, t=0.8)
    assert out.halted and out.reason == ("watchdog: stale reading: 0.8 s since the last one "
                                         "(timeout 0.5 s)")
    s.resume()
    bad = row.copy()
    bad[3] = 7.2
    out = s.step(bad, phase=0.1, t=0.9)
    assert out.reason == f"watchdog: reading 3 is 7.2, above the limit {row.max() + 0.1:.4g}"
    s.resume()
    out = s.step(row, phase=0.1, t=None)
    assert out.halted and "needs t=" in out.reason


def test_limits_clamp_and_halt(fitted, handover):
    row = handover[0][60, :6]
    free = fitted.session().step(row, phase=0.4, t=0.0).command
    s = fitted.session(monitors=[JointLimits(-10, free[0] - 0.1)])
    out = s.step(row, phase=0.4, t=0.0)
    assert not out.halted and out.command.max() <= free[0] - 0.1 + 1e-12
    s = fitted.session(monitors=[JointLimits(-10, free[0] - 0.1, mode="halt")])
    out = s.step(row, phase=0.4, t=0.0)
    assert out.halted and out.reason.startswith("limits: follower[0] command")
    s = fitted.session(monitors=[JointLimits(-10, 10, max_velocity=0.01)])
    first = s.step(handover[0][0, :6], phase=0.0, t=0.0).command
    out = s.step(row, phase=0.4, t=1.0)
    assert np.all(np.abs(out.command - first) <= 0.01 + 1e-12)
    s = fitted.session(monitors=[JointLimits(-10, 10, max_velocity=0.01, mode="halt")])
    s.step(handover[0][0, :6], phase=0.0, t=0.0)
    assert "/s, above its limit" in s.step(row, phase=0.4, t=1.0).reason


def test_anomaly_matches_chi2_rule(tools):
    from scipy.stats import chi2

    mon = AnomalyMonitor.fit(tools[:40], n_basis=10, threshold=0.99)
    mean, cov = mon.predictive(0.3)
    assert mon.quantile == pytest.approx(chi2.ppf(0.99, 3))
    y = mean + np.linalg.cholesky(cov) @ np.array([0.0, 0.0, np.sqrt(mon.quantile) * 1.01])
    assert mon.is_anomaly(y, 0.3)
    y = mean + np.linalg.cholesky(cov) @ np.array([0.0, 0.0, np.sqrt(mon.quantile) * 0.99])
    assert not mon.is_anomaly(y, 0.3)
    # the equivalent density threshold of the thesis
    from scipy.stats import multivariate_normal
    assert multivariate_normal(mean, cov).pdf(y) > mon.density_threshold(0.3)


def test_anomaly_targets(tools):
    """>= 99 % of 8-sigma tool jumps caught within one reading, <= 1 % false halts."""
    mon = AnomalyMonitor.fit(tools[:40], n_basis=10, threshold=0.999)
    rng = np.random.default_rng(2)
    false = total = caught = faults = 0
    for tr in tools[40:]:
        phases = np.linspace(0.0, 1.0, len(tr))
        flags = [mon.is_anomaly(y, p) for y, p in zip(tr, phases, strict=True)]
        false, total = false + sum(flags), total + len(flags)
        for _ in range(10):
            s = int(rng.integers(len(tr) - 1))
            _, cov = mon.predictive(phases[s])
            u = rng.standard_normal(3)
            jump = 8.0 * np.linalg.cholesky(cov) @ (u / np.linalg.norm(u))
            faults += 1
            caught += mon.is_anomaly(tr[s] + jump, phases[s]) or mon.is_anomaly(
                tr[s + 1] + jump, phases[s + 1])
    assert false / total <= 0.01
    assert caught / faults >= 0.99


def test_anomaly_in_session(tools, handover):
    mon = AnomalyMonitor.fit(tools[:40], n_basis=10)
    data = synthetic_handover(60, rng=0)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10).fit(
        data.demonstrations(range(40)))
    s = model.session(monitors=[mon])
    tr, tool = data.trajectories[45], tools[45]
    ph = np.linspace(0, 1, len(tr))
    assert not s.step(tr[5, :6], phase=ph[5], tool=tool[5]).halted
    out = s.step(tr[6, :6], phase=ph[6], tool=tool[6] + 1.0)
    assert out.halted and out.reason.startswith("anomaly: tool position is unlikely")
    s.resume()
    assert "no tool position" in s.step(tr[7, :6], phase=ph[7]).reason
    s.resume()
    assert "expected a tool position with 3" in s.step(tr[7, :6], phase=ph[7], tool=[1]).reason


BAD = st.one_of(
    st.just(None), st.text(max_size=5), st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8).filter(
        lambda v: len(v) != 6),                     # six finite values may be a good reading
    st.lists(st.sampled_from([np.nan, np.inf, -np.inf]), min_size=6, max_size=6),
    st.lists(st.floats(1e200, 1e308), min_size=6, max_size=6),
)
TIMES = st.one_of(st.floats(-1.0, 0.0), st.floats(2.0, 100.0), st.just(float("nan")))


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(bad=BAD, bad_t=TIMES, bad_is_time=st.booleans())
def test_fuzz_bad_input_halts_and_resumes(fitted, handover, bad, bad_t, bad_is_time):
    """Bad readings and timestamps never raise, always halt with a reason; resume works.

    The watchdog runs before the phase (so an out-of-range reading never reaches the
    posterior); huge values are out of its range.
    """
    s = fitted.session(monitors=[JointLimits(-100, 100)])
    s.pipeline.insert(Watchdog(timeout=1.0, low=-50, high=50), before="phase")
    tr = handover[0]
    good = s.step(tr[10, :6], phase=0.1, t=1.0)
    assert not good.halted
    if bad_is_time:
        out = s.step(tr[11, :6], phase=0.11, t=bad_t + (1.0 if bad_t > 0 else 0.0))
    else:
        out = s.step(bad, phase=0.11, t=1.1)
    assert out.halted and out.reason
    np.testing.assert_array_equal(out.command, good.command)
    s.resume()
    after = s.step(tr[12, :6], phase=0.12, t=s.last_t + 0.1 if s.last_t else 1.2)
    assert not after.halted and np.all(np.isfinite(after.command))


def test_halted_session_holds_last_safe_command(fitted, handover):
    s = fitted.session(monitors=[Watchdog(timeout=0.5)])
    tr = handover[0]
    safe = s.step(tr[10, :6], phase=0.1, t=0.0).command
    assert s.step(tr[11, :6], phase=0.11, t=5.0).halted
    out = s.step(tr[40, :6], phase=0.4, t=5.1)
    np.testing.assert_array_equal(out.command, safe)


@pytest.mark.parametrize("reading, t", [(np.full(6, 1e308), 0.1), (np.zeros(6), "x"),
                                        (np.zeros(6) + 1j, 0.1)])
def test_core_step_never_raises(fitted, reading, t):
    out = fitted.session().step(reading, phase=0.1, t=t)
    assert out.halted
