"""Mixture benchmarks of ``mixip bench``: task recognition, hard vs soft, cost vs K."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .bench import BenchRow, median_time
from .datasets import synthetic_handover
from .gaussian import BlockPosterior
from .model import InteractionPrimitives

__all__ = ["benchmark_rows"]


def _recognition(model: InteractionPrimitives, test, fraction: float) -> tuple[float, float]:
    """Accuracy of the most probable component against the labels, and RMSE."""
    comps, errs = [], []
    for traj in test.trajectories:
        ph = np.linspace(0.0, 1.0, len(traj))
        n = max(1, int(round(fraction * len(traj))))
        pred = model.predict(traj[:n, :6], phases=ph[:n], at=ph)
        comps.append(pred.component)
        errs.append(np.sqrt(np.mean((pred.mean - traj[:, 6:]) ** 2)))
    comps = np.array(comps)
    hits = sum(np.bincount(test.labels[comps == c]).max() for c in np.unique(comps))
    return hits / len(comps), float(np.mean(errs))


def benchmark_rows(repeats: int = 7, quick: bool = False,
                   say: Callable[[str], None] = lambda _m: None) -> list[BenchRow]:
    """Run the mixture cases (3-task synthetic handover, unlabelled training)."""
    rows: list[BenchRow] = []
    say("mixtures: recognition and hard vs soft on the 3-task handover")
    train = synthetic_handover(60, n_tasks=3, rng=2)
    demos = train.demonstrations()
    from .agents import DemonstrationSet

    unlabelled = DemonstrationSet(list(demos), demos.agents)
    test = synthetic_handover(30, n_tasks=3, rng=102)
    for name in ("gmm", "mppca"):
        t0 = time.perf_counter()
        soft = InteractionPrimitives(observed="leader", n_basis=15, mixture=name,
                                     random_state=0).fit(unlabelled)
        fit_s = time.perf_counter() - t0
        hard = InteractionPrimitives(observed="leader", n_basis=15, mixture=name,
                                     prediction="hard", random_state=0).fit(unlabelled)
        rows.append(BenchRow(f"{name}: components found by G-means (3 tasks)",
                             soft.mixture_.n_components, "", None, "3"))
        rows.append(BenchRow(f"{name}: fit 60 demos incl. G-means", fit_s * 1e3, "ms"))
        for frac in (0.1, 0.3, 0.5):
            acc, rmse_soft = _recognition(soft, test, frac)
            _, rmse_hard = _recognition(hard, test, frac)
            pct = int(frac * 100)
            rows.append(BenchRow(f"{name}: task recognition at {pct}% observed", acc * 100, "%",
                                 None, ">= 99 % at 30 %" if pct == 30 else ""))
            rows.append(BenchRow(f"{name}: RMSE soft at {pct}% (baseline = hard)", rmse_soft,
                                 "rad", rmse_hard, "soft <= hard"))
    say("mixtures: online update time vs number of components")
    rng = np.random.default_rng(0)
    p, n = 6, 15
    m = p * n
    a = rng.standard_normal((m, m))
    cov = a @ a.T / m + 0.1 * np.eye(m)
    phi = np.exp(-((0.4 - np.linspace(0, 1, n)) ** 2) / (2 / (n - 1) ** 2))
    z = rng.standard_normal(p)
    base = None
    for k in (1, 2, 5, 8):
        post = BlockPosterior(rng.standard_normal((k, m)), np.repeat(cov[None], k, axis=0),
                              np.full(k, -np.log(k)), p)
        t = median_time(lambda post=post: post.condition_reading(phi, z, 1e-3),
                        repeats=repeats)
        base = t if base is None else base
        rows.append(BenchRow(f"update with K={k} components (12 DOF x 15 bases)", t * 1e6, "us",
                             None, "K=5 <= 5x K=1" if k == 5 else ""))
        if k > 1:
            rows.append(BenchRow(f"  K={k} / K=1 update time", t / base, "x"))
    return rows
