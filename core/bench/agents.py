"""Multi-agent benchmarks of ``mixip bench``: one-to-all vs one-to-one on the bucket brigade.

For 3, 5 and 8 agents of 6 DOF (40 training, 10 held-out demonstrations, 15 bases per DOF):
fit time and peak memory of the fit, the learned arrays the session keeps, the median
``session.step``, and the RMSE of all controlled agents at 50 % observed, with the true
phase and with the particle filter. Beside mixip's update, the same-run cost of the
thesis's way of updating (dense Kalman updates: one over all agents' weights for
one-to-all, one per link for one-to-one) shows where the thesis's claim that one-to-one is
the faster for many DOFs comes from. The anomaly monitor (thesis §3.3) is scored on a tool
track: false halts per clean held-out reading and injected faults caught within one
reading. Backends are built by registry name only.
"""

from __future__ import annotations

import time
import tracemalloc
from collections.abc import Callable

import numpy as np

from ..chain import link_weight_indices
from ..datasets import synthetic_bucket_brigade, synthetic_handover
from ..model import InteractionPrimitives
from . import BenchRow, dense_kalman_update, median_step_time, median_time

__all__ = ["benchmark_rows", "AGENT_COUNTS", "STRATEGIES"]

AGENT_COUNTS = (3, 5, 8)
STRATEGIES = ("one-to-all", "one-to-one")
_DOFS = 6
_N_BASIS = 15
_FRACTION = 0.5


def _fit(strategy: str, train, phase: str = "known") -> InteractionPrimitives:
    return InteractionPrimitives("agent0", n_basis=_N_BASIS, strategy=strategy,
                                 phase=phase, random_state=0).fit(train)


def _fit_peak_mb(strategy: str, train) -> float:
    """Peak memory allocated while fitting, in MB (numpy reports to tracemalloc)."""
    tracemalloc.start()
    try:
        _fit(strategy, train)
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def _kept_mb(model: InteractionPrimitives) -> float:
    """Learned arrays an online session uses: prior, regression, joint and link mixtures."""
    reg, prior = model._regression, model.observed_prior_
    arrays = [reg.mean_o, reg.mean_c, reg.gain, reg.residual_cov, prior.means, prior.covs,
              model.mixture_.means, model.mixture_.covariances]
    if len(model.links_) > 1:
        arrays += [a for m in model.link_mixtures_ for a in (m.means, m.covariances)]
    return sum(a.nbytes for a in arrays) / 1e6


def _rmse(model: InteractionPrimitives, data, held_out: range, oracle: bool) -> float:
    """Mean RMSE of the controlled agents after streaming half of each held-out movement."""
    errs = []
    for index in held_out:
        traj = data.trajectories[index]
        truth = np.linspace(0.0, 1.0, len(traj))
        stop = int(round(_FRACTION * len(traj)))
        session = model.session()
        for i in range(stop):
            out = session.step(traj[i, :_DOFS], phase=truth[i] if oracle else None)
            if out.halted:
                raise RuntimeError(f"session halted at reading {i}: {out.reason}")
        pred = session.predict(at=truth)
        errs.append(np.sqrt(np.mean((pred.mean - traj[:, _DOFS:]) ** 2)))
    return float(np.mean(errs))


def _prior_rmse(model: InteractionPrimitives, data, held_out: range) -> float:
    """Mean RMSE of the prior mean trajectory (nothing observed): the reference."""
    errs = []
    for index in held_out:
        traj = data.trajectories[index]
        truth = np.linspace(0.0, 1.0, len(traj))
        pred = model.predict(np.empty((0, _DOFS)), phases=np.empty(0), at=truth)
        errs.append(np.sqrt(np.mean((pred.mean - traj[:, _DOFS:]) ** 2)))
    return float(np.mean(errs))


def _dense_h(phi: np.ndarray, first: int, n_weights: int) -> np.ndarray:
    """``H`` reading ``_DOFS`` DOFs whose weights start at index ``first``."""
    h = np.zeros((_DOFS, n_weights))
    for d in range(_DOFS):
        h[d, first + d * _N_BASIS:first + (d + 1) * _N_BASIS] = phi
    return h


def _thesis_update_time(model: InteractionPrimitives, reading: np.ndarray, phase: float,
                        repeats: int) -> float:
    """Median time of the thesis's per-reading update for the model's strategy.

    One-to-all: one dense update of the joint over every agent's weights. One-to-one: a
    dense update of each link's pair, the first on the reading, each later one on its
    input agent's predicted position (predicted covariance added to the noise).
    """
    phi = model.basis_(np.array([phase]))[0]
    alpha = model.observation_noise_ * np.eye(_DOFS)
    if len(model.links_) == 1:
        mu, cov = model.mixture_.means[0], model.mixture_.covariances[0]
        h = _dense_h(phi, 0, mu.size)
        return median_time(lambda: dense_kalman_update(mu, cov, h, reading, alpha), repeats=repeats)
    pairs = [(m.means[0], m.covariances[0]) for m in model.link_mixtures_]
    n_pair = pairs[0][0].size
    h_in = _dense_h(phi, 0, n_pair)
    h_out = _dense_h(phi, n_pair // 2, n_pair)
    orders = [link_weight_indices(model.agents_, link, _N_BASIS)[1][0] == 0
              for link in model.links_]
    if not all(orders):
        raise ValueError("the thesis-style timing assumes each link's input agent comes first")

    def chained() -> None:
        z, noise = reading, alpha
        for mu, cov in pairs:
            m, c = dense_kalman_update(mu, cov, h_in, z, noise)
            z, noise = h_out @ m, h_out @ c @ h_out.T + alpha

    return median_time(chained, repeats=repeats)


def _anomaly_rows(quick: bool) -> list[BenchRow]:
    """False halts and caught faults of the registered ``"anomaly"`` monitor.

    The tool is a 3-DOF track that follows the leader's first joints with 0.01 rad noise
    (synthetic handover); the monitor learns it from 40 demonstrations. Every held-out
    reading is checked clean; then, at 10 random readings per run, a jump of 8 standard
    deviations (in a random direction, in the predicted covariance's metric) is injected
    and counts as caught when the monitor flags that reading or the next.
    """
    from ..registry import default_registries

    data = synthetic_handover(50 if quick else 60, rng=0)
    rng = np.random.default_rng(1)
    tools = [tr[:, :3] + 0.01 * rng.standard_normal((len(tr), 3)) for tr in data.trajectories]
    monitor = default_registries().safety.create("anomaly", tool_trajectories=tools[:40],
                                                 n_basis=10, threshold=0.999)
    false = total = caught = faults = 0
    for track in tools[40:]:
        phases = np.linspace(0.0, 1.0, len(track))
        false += sum(monitor.is_anomaly(y, p) for y, p in zip(track, phases, strict=True))
        total += len(track)
        for s in rng.integers(len(track) - 1, size=10):
            cov = monitor.predictive(phases[s])[1]
            u = rng.standard_normal(3)
            jump = 8.0 * np.linalg.cholesky(cov) @ (u / np.linalg.norm(u))
            faults += 1
            caught += bool(monitor.is_anomaly(track[s] + jump, phases[s])
                           or monitor.is_anomaly(track[s + 1] + jump, phases[s + 1]))
    return [BenchRow(f"anomaly monitor: false halts per clean reading ({total} readings)",
                     100.0 * false / total, "%", None, "<= 1 %"),
            BenchRow(f"anomaly monitor: 8-sigma tool faults caught within one reading "
                     f"({faults})", 100.0 * caught / faults, "%", None, ">= 99 %")]


def benchmark_rows(repeats: int, quick: bool, say: Callable[[str], None]) -> list[BenchRow]:
    """Both strategies on the bucket brigade with 3, 5 and 8 agents.

    Parameters
    ----------
    repeats : int
        Timing repeats (medians reported).
    quick : bool
        3 and 5 agents only, five held-out demonstrations, the fit timed once, no
        particle-filter runs.
    say : callable
        Called with a line of text before each group of cases.

    Returns
    -------
    list of BenchRow
    """
    rows: list[BenchRow] = []
    counts = AGENT_COUNTS[:2] if quick else AGENT_COUNTS
    held_out = range(40, 45) if quick else range(40, 50)
    for n_agents in counts:
        say(f"bucket brigade, {n_agents} agents of {_DOFS} DOF")
        data = synthetic_bucket_brigade(50, n_agents=n_agents, dofs=_DOFS, rng=n_agents)
        train = data.demonstrations(range(40))
        traj = data.trajectories[45]
        reading, phase = traj[len(traj) // 2, :_DOFS], 0.5
        oracle = None
        for strategy in STRATEGIES:
            label = f"{n_agents} agents, {strategy}"
            t0 = time.perf_counter()
            model = _fit(strategy, train)
            fit_s = (time.perf_counter() - t0 if quick       # quick: that one fit
                     else median_time(lambda s=strategy, d=train: _fit(s, d),
                                      repeats=max(3, repeats // 2), min_time=0.2))
            rows.append(BenchRow(f"{label}: fit 40 demonstrations", fit_s * 1e3, "ms"))
            rows.append(BenchRow(f"  {label}: peak memory of the fit",
                                 _fit_peak_mb(strategy, train), "MB"))
            rows.append(BenchRow(f"  {label}: learned arrays kept", _kept_mb(model), "MB"))
            step = median_step_time(model.session(), traj[:, :_DOFS],
                                    np.linspace(0.0, 1.0, len(traj)), repeats=repeats)
            thesis = _thesis_update_time(model, reading, phase, repeats)
            rows.append(BenchRow(f"  {label}: session.step (baseline: thesis's dense "
                                 f"update)", step * 1e6, "us", thesis * 1e6))
            rmse = _rmse(model, data, held_out, oracle=True)
            if oracle is None:
                oracle = rmse
                rows.append(BenchRow(f"{n_agents} agents: RMSE of the prior mean (nothing "
                                     f"observed)", _prior_rmse(model, data, held_out), "rad"))
            rows.append(BenchRow(f"  {label}: RMSE at 50% observed, true phase", rmse, "rad",
                                 oracle, "baseline = one-to-all, true phase"))
            if not quick:
                t0 = time.perf_counter()
                particle = _rmse(_fit(strategy, train, "particle"), data, held_out,
                                 oracle=False)
                say(f"  {label}: particle runs took {time.perf_counter() - t0:.1f} s")
                rows.append(BenchRow(f"  {label}: RMSE at 50% observed, particle phase",
                                     particle, "rad", oracle,
                                     "within 20% of one-to-all true phase"
                                     if n_agents == 3 else ""))
    say("anomaly monitor on a tool track")
    return rows + _anomaly_rows(quick)
