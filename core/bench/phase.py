"""Benchmarks of the phase estimators in the online session.

Estimators: ``known`` (the oracle: the true phase is passed with every reading),
``particle``, ``dtw``, ``bip`` (a Gaussian sum of five velocity hypotheses), ``bip`` with
one hypothesis (``n_velocities=1``), ``ensemble`` and ``velocity-grid``, each with its
default parameters otherwise: the filters' velocity prior is learned from the training
demonstrations' lengths. Each held-out
movement of the observed
agent is streamed through ``session.step`` reading by reading; after 30 %, 50 % and 80 %
of it the controlled agent's whole trajectory is predicted at the true phases and scored
(RMSE against the truth, beside the oracle's), with the absolute phase error of the last
reading and the number of runs whose phase error exceeds 0.2 (the phase is lost).

- Synthetic handover: 40 training and 50 held-out demonstrations (5 with ``quick``).
- Recorded two-UR5 reaching (``coppelia_ur5_reach``, 150 training and 50 held-out, 10
  with ``quick``; rest rows trimmed), only when the folder of recorded data sets is given:
  ``data_dir`` (``mixip bench --data DIR``), else the environment variable
  ``MIXIP_DATA``. The rows are left out otherwise; nothing else depends on the data.

The update time of each filter is measured on its own (median over repeats). The backends
are built by registry name only: core never imports ``mixip.plugins``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..agents import Agent
from ..datasets import synthetic_handover
from ..loading import load_demonstrations
from ..model import InteractionPrimitives
from ..registry import default_registries
from . import BenchRow

__all__ = ["benchmark_rows", "recorded_data_folder"]

FRACTIONS = (0.3, 0.5, 0.8)
#: label -> (registered phase estimator, its parameters)
ESTIMATORS: dict[str, tuple[str, dict[str, Any] | None]] = {
    "known": ("known", None), "particle": ("particle", None), "dtw": ("dtw", None),
    "bip": ("bip", None), "bip-g1": ("bip", {"n_velocities": 1}),
    "ensemble": ("ensemble", None), "velocity-grid": ("velocity-grid", None)}
_LOST = 0.2
_OBSERVED = slice(0, 6)
_CONTROLLED = slice(6, 12)
DATA_ENV = "MIXIP_DATA"
_UR5 = "coppelia_ur5_reach"


def recorded_data_folder(name: str = _UR5, data_dir: str | Path | None = None
                         ) -> Path | None:
    """The recorded data set ``name`` under ``data_dir`` (else ``$MIXIP_DATA``), or ``None``.

    Never a path derived from where mixip is installed.
    """
    bases = [Path(data_dir).expanduser()] if data_dir is not None else []
    if os.environ.get(DATA_ENV):
        bases.append(Path(os.environ[DATA_ENV]).expanduser())
    for base in bases:
        if (base / name).is_dir():
            return base / name
    return None


def _run(model: InteractionPrimitives, trajectories: Sequence[np.ndarray], oracle: bool
         ) -> tuple[np.ndarray, np.ndarray, float]:
    """Stream every held-out trajectory; score at each fraction.

    Returns
    -------
    rmse, phase_error : ndarray, shape (n_demos, n_fractions)
        RMSE of the controlled agent's predicted mean over the whole trajectory, and the
        absolute phase error of the last reading.
    step_us : float
        Median wall time of one ``session.step``, in microseconds.
    """
    rmse = np.empty((len(trajectories), len(FRACTIONS)))
    error = np.empty_like(rmse)
    times: list[float] = []
    for row, traj in enumerate(trajectories):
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


def _accuracy_rows(label: str,
                   fit: Callable[[str, dict[str, Any] | None], InteractionPrimitives],
                   trajectories: Sequence[np.ndarray], say: Callable[[str], None]
                   ) -> list[BenchRow]:
    """Per estimator and fraction: RMSE (vs the oracle), phase error, runs lost; step time.

    Closes with the best non-oracle estimator's RMSE above the oracle's at each fraction.
    """
    rows: list[BenchRow] = []
    rmses: dict[str, np.ndarray] = {}
    n = len(trajectories)
    for name in ESTIMATORS:
        say(f"{label}: phase estimator {name!r} on {n} held-out demonstrations")
        rmse, error, step_us = _run(fit(*ESTIMATORS[name]), trajectories,
                                    oracle=name == "known")
        rmses[name] = rmse.mean(axis=0)
        oracle = rmses["known"]
        for col, fraction in enumerate(FRACTIONS):
            pct = int(round(fraction * 100))
            value = float(rmses[name][col])
            target = "" if name == "known" else (
                f"oracle {oracle[col]:.4g} rad ({100 * (value / oracle[col] - 1):+.0f} %)")
            rows.append(BenchRow(f"{label}, phase={name}: RMSE at {pct}% observed", value,
                                 "rad", None, target))
            if name == "known":
                continue
            rows.append(BenchRow(f"  {label}, phase={name}: mean |phase error| at {pct}%",
                                 float(error[:, col].mean()), ""))
            rows.append(BenchRow(f"  {label}, phase={name}: runs with phase error > {_LOST} "
                                 f"at {pct}%", float(np.sum(error[:, col] > _LOST)), f"/{n}",
                                 None, "0"))
        rows.append(BenchRow(f"{label}, phase={name}: session.step, median", step_us, "us"))
    oracle = rmses["known"]
    for col, fraction in enumerate(FRACTIONS):
        best = min((rmses[name][col], name) for name in ESTIMATORS if name != "known")
        rows.append(BenchRow(
            f"{label}: best estimator ({best[1]}) above the oracle at "
            f"{int(round(fraction * 100))}%", float(100 * (best[0] / oracle[col] - 1)), "%",
            None, "<= 15 %" if fraction >= 0.5 else ""))
    return rows


def _synthetic_rows(quick: bool, say: Callable[[str], None]
                    ) -> tuple[list[BenchRow], dict[str, InteractionPrimitives], np.ndarray]:
    """Accuracy rows on the synthetic handover; also the fitted models and a trajectory."""
    data = synthetic_handover(90, rng=1)
    train = data.demonstrations(range(40))
    held_out = [data.trajectories[i] for i in (range(40, 45) if quick else range(40, 90))]
    models: dict[str, InteractionPrimitives] = {}

    fitted = InteractionPrimitives(observed="leader", n_basis=15, random_state=0).fit(train)

    def fit(name: str, params: dict[str, Any] | None) -> InteractionPrimitives:
        model = fitted.with_phase(name, params)
        if params is None:
            models[name] = model
        return model

    rows = _accuracy_rows("handover", fit, held_out, say)
    return rows, models, data.trajectories[45][:, _OBSERVED]


def _recorded_rows(quick: bool, say: Callable[[str], None],
                   data_dir: str | Path | None) -> list[BenchRow]:
    folder = recorded_data_folder(_UR5, data_dir)
    if folder is None:
        say(f"recorded data {_UR5} not found (give --data DIR or set {DATA_ENV}); its rows "
            f"are left out")
        return []
    agents = [Agent("UR5l", 6), Agent("UR5c", 6)]
    demos = load_demonstrations(folder, agents, trim_rest=1e-4)
    train = demos.subset(range(150))
    held_out = [demos[i] for i in (range(150, 160) if quick else range(150, 200))]

    fitted = InteractionPrimitives(observed="UR5l", n_basis=15, random_state=0).fit(train)

    def fit(name: str, params: dict[str, Any] | None) -> InteractionPrimitives:
        return fitted.with_phase(name, params)

    return _accuracy_rows("UR5", fit, held_out, say)


def _update_rows(models: dict[str, InteractionPrimitives], readings: np.ndarray,
                 repeats: int, quick: bool) -> list[BenchRow]:
    """Median time of one filter update (forecast + analysis) of each estimator.

    The tracker is fed the readings of one held-out movement in turn, ``repeats`` times
    over, restarting at its first reading; each update is timed on its own and the median
    is reported (a mean over a loop would also count other processes' time slices on a
    shared machine).
    """
    phase = default_registries().phase
    rows = []

    def timed(name: str, case: str, target: str = "", **params) -> BenchRow:
        model = models[name]
        tracker = phase.create(name, **params).start(model)
        prior = model.observed_prior_
        times = []
        for _ in range(repeats):
            tracker.reset()
            for reading in readings:
                t0 = time.perf_counter()
                tracker.update(reading, posterior=prior)
                times.append(time.perf_counter() - t0)
        return BenchRow(f"{case} (6 DOF x 15 bases)", float(np.median(times)) * 1e6, "us",
                        None, target)

    for n in (50, 200) if quick else (50, 200, 1000):
        rows.append(timed("particle", f"particle update, {n} particles", n_particles=n))
    rows.append(timed("bip", "bip update, 5 velocity hypotheses (default)"))
    rows.append(timed("bip", "bip (one EKF) update", "<= 100 us", n_velocities=1))
    for n in (50, 100) if quick else (50, 100, 200):
        rows.append(timed("ensemble", f"ensemble update, {n} members", n_members=n))
    rows.append(timed("velocity-grid", "velocity-grid update, 24 velocities (default)"))
    return rows


def benchmark_rows(repeats: int, quick: bool, say: Callable[[str], None],
                   data_dir: str | Path | None = None) -> list[BenchRow]:
    """Accuracy and speed of the phase estimators in the online session.

    Parameters
    ----------
    repeats : int
        Passes over a held-out movement when timing the filter updates (median of the
        single updates reported).
    quick : bool
        Five (ten recorded) held-out demonstrations instead of fifty, fewer filter sizes.
    say : callable
        Called with a line of text before each group of cases.
    data_dir : str or Path, optional
        Folder holding ``coppelia_ur5_reach`` (default ``$MIXIP_DATA``).

    Returns
    -------
    list of BenchRow
        Per data set, estimator and fraction observed: RMSE of the controlled agent (rad)
        beside the oracle's, mean absolute phase error and number of runs whose error
        exceeds 0.2; per estimator the median ``session.step`` time; the best estimator's
        excess over the oracle; the update time of each filter.
    """
    rows, models, readings = _synthetic_rows(quick, say)
    say("filter update times")
    rows += _update_rows(models, readings, max(3, repeats // 2) if quick else repeats, quick)
    rows += _recorded_rows(quick, say, data_dir)
    return rows
