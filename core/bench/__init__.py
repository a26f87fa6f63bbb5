"""Benchmarks behind ``mixip bench`` (DESIGN §4), each beside a same-run baseline.

Every timing is the median over repeated runs; the baseline is the same operation written
as competent plain numpy (dense ``H`` over the full weight vector, ``H Sigma`` formed once,
one ``solve``: :func:`dense_kalman_update`), measured in the same run, so the ratio is
meaningful on a noisy shared machine.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..agents import DemonstrationSet
from ..datasets import synthetic_handover
from ..evaluation import score_held_out
from ..model import InteractionPrimitives

if TYPE_CHECKING:
    from ..pipeline import Session

__all__ = ["BenchRow", "run_benchmarks", "format_table", "median_time", "median_step_time",
           "handler_times", "dense_kalman_update"]


@dataclass(frozen=True)
class BenchRow:
    """One line of the benchmark table."""

    case: str
    value: float
    unit: str
    baseline: float | None = None
    target: str = ""

    @property
    def ratio(self) -> float | None:
        """``baseline / value`` (how many times faster than the baseline)."""
        if self.baseline is None or self.value == 0:
            return None
        return self.baseline / self.value

    def as_dict(self) -> dict:
        """JSON-friendly form, with the ratio."""
        return {**asdict(self), "ratio": self.ratio}


def median_time(fn: Callable[[], object], *, repeats: int = 7, min_time: float = 0.05) -> float:
    """Median seconds per call of ``fn`` over ``repeats`` runs of an auto-sized loop.

    The loop doubles from one call until a run takes ``min_time / 5``; a single call that
    long is already the first run (a fit of seconds is not repeated once more to size it).
    """
    number = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        elapsed = time.perf_counter() - t0
        if elapsed >= min_time / 5 or number >= 1 << 20:
            break
        number *= 2
    samples = [elapsed] if number == 1 else []
    while len(samples) < repeats:
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return float(np.median(samples))


def median_step_time(session: Session, readings: np.ndarray, phases: np.ndarray, *,
                     repeats: int = 7) -> float:
    """Median seconds of one ``session.step``, replaying ``readings`` with their phases.

    ``readings`` has shape ``(n, P)`` and ``phases`` ``(n,)``; the session is reset at the
    start of every pass over them, so each step continues a real movement.
    """
    state = {"i": 0}

    def one_step() -> None:
        i = state["i"] % len(readings)
        if i == 0:
            session.reset()
        session.step(readings[i], phase=phases[i])
        state["i"] += 1

    return median_time(one_step, repeats=repeats)


def handler_times(session: Session, readings: np.ndarray, phases: np.ndarray, *,
                  passes: int = 5) -> dict[str, float]:
    """Median seconds per reading spent in each handler of ``session.pipeline``.

    The readings (``(n, P)``, with their phases ``(n,)``) are replayed ``passes`` times from
    a reset; each pass gives every handler's mean time per reading, and the median over
    the passes is returned, by handler name in pipeline order.
    """
    from ..pipeline import StepContext

    handlers = list(session.pipeline)
    per_pass = np.zeros((passes, len(handlers)))
    clock = time.perf_counter
    for k in range(passes):
        session.reset()
        for reading, phase in zip(readings, phases, strict=True):
            ctx = StepContext(session, reading, float(phase), None)
            for j, handler in enumerate(handlers):
                t0 = clock()
                handler(ctx)
                per_pass[k, j] += clock() - t0
                if ctx.halted:
                    break
    session.reset()
    medians = np.median(per_pass, axis=0) / len(readings)
    return {name: float(t) for name, t in zip(session.pipeline.names, medians, strict=True)}


def dense_kalman_update(mu: np.ndarray, cov: np.ndarray, h: np.ndarray, z: np.ndarray,
                        noise: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Kalman update a competent engineer writes in plain numpy: the baseline.

    Dense ``H`` over the full weight vector; ``H Sigma`` formed once, the gain from one
    ``solve`` (no explicit inverse, no ``K H Sigma`` triple product). ``noise`` is the
    reading noise covariance ``(n, n)``, or a variance (times ``I``).
    """
    noise_cov = noise * np.eye(h.shape[0]) if np.ndim(noise) == 0 else noise
    hs = h @ cov                                                   # (n, M)
    gain = np.linalg.solve(hs @ h.T + noise_cov, hs).T              # (M, n)
    return mu + gain @ (z - h @ mu), cov - gain @ hs


def _dense_h(model: InteractionPrimitives, phis: np.ndarray) -> np.ndarray:
    n_b = phis.shape[1]
    n_all = len(model.dof_names_) * n_b
    rows = []
    for phi in phis:
        block = np.zeros((model.n_observed_dofs, n_all))
        for j, d in enumerate(model.observed_dofs_):
            block[j, d * n_b:(d + 1) * n_b] = phi
        rows.append(block)
    return np.vstack(rows)


def _update_rows(data, n_basis: int, repeats: int) -> list[BenchRow]:
    train = data.demonstrations(range(40))
    model = InteractionPrimitives(observed="leader", n_basis=n_basis).fit(train)
    traj = data.trajectories[45]
    phi = model.basis_(np.array([0.4]))
    z = traj[len(traj) * 2 // 5, :6]
    prior = model.observed_prior_
    alpha = model.observation_noise_
    mu, cov = model.mixture_.means[0], model.mixture_.covariances[0]
    h = _dense_h(model, phi)
    ours = median_time(lambda: prior.condition_reading(phi[0], z, alpha), repeats=repeats)
    dense = median_time(lambda: dense_kalman_update(mu, cov, h, z, alpha), repeats=repeats)
    step = median_step_time(model.session(), traj[:, :6], np.linspace(0, 1, len(traj)),
                            repeats=repeats)
    n_w = 12 * n_basis
    rows = [
        BenchRow(f"sequential update, 12 DOF x {n_basis} bases ({n_w} weights)", ours * 1e6,
                 "us", dense * 1e6, "<= 50 us, >= 2x dense" if n_basis == 15 else ""),
        BenchRow(f"  as rate ({n_basis} bases)", 1.0 / ours, "Hz"),
        BenchRow(f"session.step (validate+condition+command), {n_basis} bases", step * 1e6,
                 "us", dense * 1e6, ">= 2x dense" if n_basis == 15 else ""),
    ]
    if n_basis == 15:
        times = handler_times(model.session(), traj[:, :6], np.linspace(0, 1, len(traj)),
                              passes=repeats)
        rows += [BenchRow(f"  in handler {name!r}", t * 1e6, "us") for name, t in times.items()]
    return rows


def _batch_rows(data, repeats: int) -> list[BenchRow]:
    model = InteractionPrimitives(observed="leader", n_basis=15).fit(data.demonstrations(
        range(40)))
    traj = data.trajectories[46]
    phases = np.linspace(0, 1, len(traj))[:100]
    rows = traj[:100, :6]
    phis = model.basis_(phases)
    prior = model.observed_prior_
    alpha = model.observation_noise_
    mu, cov = model.mixture_.means[0], model.mixture_.covariances[0]
    h = _dense_h(model, phis)
    ours = median_time(lambda: model.predict_from(prior.condition_batch(phis, rows, alpha)),
                       repeats=repeats)
    dense = median_time(lambda: dense_kalman_update(mu, cov, h, rows.ravel(), alpha),
                        repeats=repeats)
    return [BenchRow("batch conditioning + prediction, 100 readings", ours * 1e3, "ms",
                     dense * 1e3, "<= 2 ms")]


def _dense_fit(demos, n_basis: int) -> None:
    """Per-demonstration, per-DOF least squares with pinv and a sample covariance."""
    model = InteractionPrimitives(observed="leader", n_basis=n_basis)
    basis = model._resolve()["basis"][1]
    weights = []
    for i, traj in enumerate(demos):
        phi = basis(demos.phases(i))
        weights.append(np.concatenate([np.linalg.pinv(phi) @ traj[:, d]
                                       for d in range(traj.shape[1])]))
    w = np.array(weights)
    np.cov(w.T)


def _fit_rows(repeats: int, quick: bool) -> list[BenchRow]:
    out = []
    runs = 1 if quick else max(3, repeats // 2)            # quick: one fit of each size
    for n in (40, 200):
        demos = synthetic_handover(n, rng=5).demonstrations()
        ours = median_time(lambda d=demos: InteractionPrimitives(
            observed="leader", n_basis=15).fit(d), repeats=runs, min_time=0.2)
        dense = median_time(lambda d=demos: _dense_fit(d, 15), repeats=runs, min_time=0.2)
        out.append(BenchRow(f"fit {n} demonstrations (12 DOF x 15 bases)", ours * 1e3, "ms",
                            dense * 1e3, "<= 500 ms" if n == 200 else ""))
    return out


def _import_row(repeats: int) -> BenchRow:
    code = "import time; t = time.perf_counter(); import mixip; print(time.perf_counter() - t)"
    times = [float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                  check=True).stdout) for _ in range(max(3, repeats // 2))]
    return BenchRow("import mixip", float(np.median(times)) * 1e3, "ms", None, "<= 300 ms")


def _accuracy_rows(data) -> list[BenchRow]:
    train, test = data.demonstrations(range(40)), data.demonstrations(range(40, 50))
    model = InteractionPrimitives(observed="leader", n_basis=15).fit(train)
    calibrated = InteractionPrimitives(observed="leader", n_basis=15, calibration="cv",
                                       random_state=0).fit(train)
    rows = []
    for s, c in zip(score_held_out(model, test), score_held_out(calibrated, test),
                    strict=True):
        pct = int(round(s.fraction * 100))
        rows.append(BenchRow(f"RMSE at {pct}% observed, true phase [rad]", s.rmse, "rad",
                             s.rmse_prior, "baseline = prior mean"))
        rows.append(BenchRow(f"  coverage of the 95% band at {pct}%", s.coverage * 100, "%",
                             None, "about 95 %"))
        rows.append(BenchRow(f"  coverage at {pct}% with calibration='cv'", c.coverage * 100,
                             "%", None, "about 95 %"))
    return rows


def _parallel_rows(repeats: int, quick: bool) -> list[BenchRow]:
    """``calibration="cv"`` and the choices of ``K`` on 2 processes against ``n_jobs=1``."""
    from joblib import parallel_config

    demos = synthetic_handover(20 if quick else 40, rng=5).demonstrations()

    def fit(n_jobs: int) -> None:
        InteractionPrimitives(observed="leader", n_basis=15, phase="particle",
                              calibration="cv", random_state=0, n_jobs=n_jobs).fit(demos)

    labelled = synthetic_handover(60 if quick else 120, n_tasks=3, rng=1).demonstrations()
    tasks = DemonstrationSet(list(labelled), labelled.agents)   # the tasks to be found

    def choose(selector: str, n_jobs: int) -> None:
        InteractionPrimitives(observed="leader", n_basis=15, mixture="gmm", random_state=0,
                              mixture_params={"n_components": selector,
                                              "n_jobs": n_jobs}).fit(tasks)

    cases = [(f"fit with calibration='cv' (particle), {len(demos)} demonstrations", fit)]
    cases += [(f"gmm with n_components='{sel}', {len(tasks)} demonstrations of 3 tasks",
               lambda n_jobs, sel=sel: choose(sel, n_jobs)) for sel in ("gmeans", "bic", "cv")]
    rows = []
    with parallel_config(backend="loky"):
        fit(2)                                    # start the worker processes once
        for name, job in cases:
            serial = median_time(lambda j=job: j(1), repeats=max(2, repeats // 3), min_time=0.0)
            parallel = median_time(lambda j=job: j(2), repeats=max(2, repeats // 3),
                                   min_time=0.0)
            rows.append(BenchRow(f"{name}, n_jobs=2 (baseline n_jobs=1)", parallel * 1e3, "ms",
                                 serial * 1e3, "speed-up on this machine's cores"))
    return rows


GROUPS = ("core", "family", "mixtures", "phase", "agents", "parallel")


def run_benchmarks(*, repeats: int = 7, quick: bool = False,
                   progress: Callable[[str], None] | None = None,
                   groups: tuple[str, ...] = GROUPS,
                   data_dir: str | Path | None = None) -> list[BenchRow]:
    """Run the benchmark cases of ``groups`` and return the table rows.

    Parameters
    ----------
    repeats : int
        Timing repeats per case (the median is reported).
    quick : bool
        Fewer repeats and shorter loops (for tests and smoke runs).
    progress : callable, optional
        Called with a line of text before each group of cases.
    groups : tuple of str
        Any of ``"core"`` (conditioning, fitting, import, accuracy), ``"family"`` (the
        covariance regularisers on the benchmark family, :mod:`mixip.bench.family`),
        ``"mixtures"``,
        ``"phase"`` (phase estimators), ``"agents"`` (one-to-all vs one-to-one on the
        bucket brigade) and ``"parallel"`` (the calibration's folds on two processes
        against one).
    data_dir : str or Path, optional
        Folder of recorded data sets (e.g. ``coppelia_ur5_reach``) for the ``family`` and
        ``phase`` rows on recorded data; default ``$MIXIP_DATA``; without either those
        rows are left out.
    """
    say = progress or (lambda _msg: None)
    unknown = sorted(set(groups) - set(GROUPS))
    if unknown:
        raise ValueError(f"unknown benchmark groups {unknown}; choose from {list(GROUPS)}")
    if quick:
        repeats = 3
    rows: list[BenchRow] = []
    if "core" in groups:
        rows += _core_rows(repeats, quick, say)
    if "family" in groups:
        from .family import benchmark_rows as family_rows

        rows += family_rows(repeats, quick, say, data_dir)
    if "mixtures" in groups:
        from .mixtures import benchmark_rows

        rows += benchmark_rows(repeats, quick, say)
    if "phase" in groups:
        from .phase import benchmark_rows as phase_rows

        rows += phase_rows(repeats, quick, say, data_dir)
    if "agents" in groups:
        from .agents import benchmark_rows as agent_rows

        rows += agent_rows(repeats, quick, say)
    if "parallel" in groups:
        say("calibration folds and the choice of K on 2 processes")
        rows += _parallel_rows(repeats, quick)
    return rows


def _core_rows(repeats: int, quick: bool, say: Callable[[str], None]) -> list[BenchRow]:
    data = synthetic_handover(50, rng=1)
    rows: list[BenchRow] = []
    for n_basis in (15, 20):
        say(f"sequential update, {n_basis} bases")
        rows += _update_rows(data, n_basis, repeats)
    say("batch conditioning")
    rows += _batch_rows(data, repeats)
    say("fitting")
    rows += _fit_rows(repeats, quick)
    say("import time")
    rows.append(_import_row(repeats))
    say("accuracy on 10 held-out demonstrations")
    rows += _accuracy_rows(data)
    return rows


def format_table(rows: list[BenchRow]) -> str:
    """The rows as an aligned text table."""
    head = f"{'case':<60} {'value':>12}  {'baseline':>12}  {'ratio':>7}  target"
    lines = [head, "-" * len(head)]
    for r in rows:
        base = "" if r.baseline is None else f"{r.baseline:>10.4g} {r.unit:<1}"
        ratio = "" if r.ratio is None else f"{r.ratio:.2f}x"
        lines.append(f"{r.case:<60} {r.value:>9.4g} {r.unit:<3} {base:>12}  {ratio:>7}  "
                     f"{r.target}")
    return "\n".join(lines)
