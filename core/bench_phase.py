"""Benchmarks of the phase estimators in the online session (``known``, ``particle``, ``dtw``).

On the synthetic handover (40 training, 10 held-out demonstrations), each held-out leader
movement is streamed through ``session.step`` reading by reading; after 30 %, 50 % and 80 %
of it the controlled agent's whole trajectory is predicted at the true phases and scored.
``known`` is the oracle (the true phase is passed with every reading). The backends are
built by registry name only: core never imports ``mixip.plugins``.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .bench import BenchRow, median_time
from .datasets import synthetic_handover
from .model import InteractionPrimitives
from .registry import default_registries

__all__ = ["benchmark_rows"]

FRACTIONS = (0.3, 0.5, 0.8)
ESTIMATORS = ("known", "particle", "dtw")
_OBSERVED = slice(0, 6)
_CONTROLLED = slice(6, 12)


def _run(model: InteractionPrimitives, data, held_out: list[int], oracle: bool
         ) -> tuple[np.ndarray, np.ndarray, float]:
    """Stream every held-out demonstration; score at each fraction.

    Returns
    -------
    rmse, phase_error : ndarray, shape (n_demos, n_fractions)
        RMSE of the controlled agent's predicted mean over the whole trajectory, and the
        absolute phase error of the last reading.
    step_us : float
        Median wall time of one ``session.step``, in microseconds.
    """
    rmse = np.empty((len(held_out), len(FRACTIONS)))
    error = np.empty_like(rmse)
    times: list[float] = []
    for row, index in enumerate(held_out):
        traj = data.trajectories[index]
        truth = np.linspace(0.0, 1.0, len(traj))
        stops = [max(1, int(round(f * len(traj)))) for f in FRACTIONS]
        session = model.session()
        for i in range(stops[-1]):
            t0 = time.perf_counter()
            out = session.step(traj[i, _OBSERVED], phase=truth[i] if oracle else None)
            times.append(time.perf_counter() - t0)
            if out.halted:
                raise RuntimeError(f"session halted at reading {i}: {out.reason}")
            if i + 1 in stops:
                col = stops.index(i + 1)
                pred = session.predict(at=truth)
                rmse[row, col] = np.sqrt(np.mean((pred.mean - traj[:, _CONTROLLED]) ** 2))
                error[row, col] = abs(out.phase - truth[i])
    return rmse, error, float(np.median(times)) * 1e6


def _update_rows(model: InteractionPrimitives, data, repeats: int,
                 counts: tuple[int, ...]) -> list[BenchRow]:
    """Median time of one particle-filter update (transition + weighting + resampling)."""
    reading = data.trajectories[45][60, _OBSERVED]
    prior = model.observed_prior_
    rows = []
    for n in counts:
        tracker = default_registries().phase.create("particle", n_particles=n).start(model)
        seconds = median_time(lambda t=tracker: t.update(reading, posterior=prior),
                              repeats=repeats)
        rows.append(BenchRow(f"particle update, {n} particles (6 DOF x 15 bases)",
                             seconds * 1e6, "us"))
    return rows


def benchmark_rows(repeats: int, quick: bool, say: Callable[[str], None]) -> list[BenchRow]:
    """Accuracy and speed of the phase estimators in the online session.

    Parameters
    ----------
    repeats : int
        Timing repeats of the particle update (median reported).
    quick : bool
        Five held-out demonstrations and two particle counts instead of ten and three.
    say : callable
        Called with a line of text before each group of cases.

    Returns
    -------
    list of BenchRow
        Per estimator and fraction observed: RMSE of the controlled agent (rad), mean
        absolute phase error and number of runs whose error exceeds 0.2; per estimator the
        median ``session.step`` time; the particle update time per particle count.
    """
    data = synthetic_handover(50, rng=1)
    train = data.demonstrations(range(40))
    held_out = list(range(40, 45) if quick else range(40, 50))
    rows: list[BenchRow] = []
    oracle_rmse = None
    particle_model = None
    for name in ESTIMATORS:
        say(f"phase estimator {name!r} on {len(held_out)} held-out demonstrations")
        model = InteractionPrimitives(observed="leader", n_basis=15, phase=name).fit(train)
        rmse, error, step_us = _run(model, data, held_out, oracle=name == "known")
        if name == "known":
            oracle_rmse = rmse.mean(axis=0)
        if name == "particle":
            particle_model = model
        for col, fraction in enumerate(FRACTIONS):
            pct = int(round(fraction * 100))
            target = "" if name == "known" else f"oracle {oracle_rmse[col]:.4g} rad"
            rows.append(BenchRow(f"phase={name}: RMSE at {pct}% observed", float(
                rmse[:, col].mean()), "rad", None, target))
            rows.append(BenchRow(f"  phase={name}: mean |phase error| at {pct}%", float(
                error[:, col].mean()), ""))
            rows.append(BenchRow(f"  phase={name}: runs with phase error > 0.2 at {pct}%",
                                 float(np.sum(error[:, col] > 0.2)), f"/{len(held_out)}"))
        rows.append(BenchRow(f"phase={name}: session.step, median", step_us, "us"))
    say("particle update time")
    rows += _update_rows(particle_model, data, max(3, repeats // 2) if quick else repeats,
                         (50, 200) if quick else (50, 200, 1000))
    return rows
