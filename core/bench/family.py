"""Benchmark group ``family``: the covariance regularisers on every benchmark family member.

For each member of :func:`mixip.family.benchmark_family` (and the recorded UR5 reaches
when present) the model is fitted with the true phase and each regulariser of
:data:`REGULARISERS`; the median RMSE of the controlled agent's *remaining* trajectory
after 30 / 50 / 80 % of the observed agent's readings
(:func:`mixip.evaluation.score_held_out`) is reported against the unregularised sample
covariance (floor 0), with the coverage of the 95 % band of the default model with
``calibration="cv"``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..agents import Agent, DemonstrationSet
from ..evaluation import HeldOutScore, score_held_out
from ..interfaces import WeightMixture
from ..loading import load_demonstrations
from ..model import InteractionPrimitives
from . import BenchRow

__all__ = ["REGULARISERS", "benchmark_rows"]

FRACTIONS = (0.3, 0.5, 0.8)


class LedoitWolfWeights:
    """One Gaussian with scikit-learn's Ledoit-Wolf shrinkage covariance (for comparison)."""

    def params(self) -> dict[str, Any]:
        """No parameters."""
        return {}

    def fit(self, weights: np.ndarray, *, labels: np.ndarray | None = None,
            rng: np.random.Generator | None = None) -> WeightMixture:
        """Fit on ``weights`` ``(n_demos, n_weights)``."""
        from sklearn.covariance import ledoit_wolf

        n = weights.shape[0]
        cov = ledoit_wolf(weights)[0] * n / (n - 1)
        return WeightMixture(np.ones(1), weights.mean(axis=0)[None], cov[None])


#: label -> InteractionPrimitives keyword arguments
REGULARISERS: dict[str, dict[str, Any]] = {
    "cv floor (default)": {},
    "cv floor, white noise": {"noise_correlation": 0.0},
    "cv floor, no white share": {"noise_white_fraction": 0.0},
    "floor 0": {"mixture_params": {"covariance_floor": 0.0}},
    "floor 1e-3": {"mixture_params": {"covariance_floor": 1e-3}},
    "floor 0.05 (old default)": {"mixture_params": {"covariance_floor": 0.05}},
    "Ledoit-Wolf": {"mixture": LedoitWolfWeights()},
}


def _sets(quick: bool, data_dir: Path | None
          ) -> list[tuple[str, DemonstrationSet, DemonstrationSet]]:
    from ..family import benchmark_family

    names = ["few"] if quick else None
    sets = [(m.name, m.train, DemonstrationSet(m.test, m.train.agents))
            for m in benchmark_family(names, n_test=5 if quick else 20)]
    if data_dir is not None and (data_dir / "coppelia_ur5_reach").is_dir() and not quick:
        ur5 = load_demonstrations(data_dir / "coppelia_ur5_reach",
                                  [Agent("leader", 6), Agent("follower", 6)], trim_rest=1e-4)
        sets.append(("ur5-reach", ur5.subset(range(150)), ur5.subset(range(150, 170))))
    return sets


def _scores(model: InteractionPrimitives, test: DemonstrationSet) -> list[HeldOutScore]:
    return score_held_out(model, test, FRACTIONS, statistic="median")


def _pct(score: HeldOutScore) -> str:
    return f"{int(round(score.fraction * 100))}%"


def _fit(train: DemonstrationSet, **kwargs: Any) -> InteractionPrimitives:
    return InteractionPrimitives(observed="leader", n_basis=15, random_state=0,
                                 **kwargs).fit(train)


def benchmark_rows(repeats: int, quick: bool, say: Callable[[str], None],
                   data_dir: str | Path | None = None) -> list[BenchRow]:
    """Rows of the ``family`` group (``repeats`` is unused: nothing here is timed).

    The recorded UR5 reaches join the family when found under ``data_dir`` (else
    ``$MIXIP_DATA``).
    """
    from .phase import recorded_data_folder

    del repeats
    folder = recorded_data_folder(data_dir=data_dir)
    rows: list[BenchRow] = []
    for name, train, test in _sets(quick, None if folder is None else folder.parent):
        say(f"family member {name}: {len(REGULARISERS)} regularisers, {len(test)} held out")
        plain = _scores(_fit(train, **REGULARISERS["floor 0"]), test)
        for label, kwargs in REGULARISERS.items():
            model = _fit(train, **kwargs)
            rmse = _scores(model, test)
            chosen = (f" (floor {model.covariance_floor_:g})"
                      if label == "cv floor (default)" else "")
            for s, p in zip(rmse, plain, strict=True):
                rows.append(BenchRow(
                    f"{name}, {label}{chosen}: RMSE of the rest at {_pct(s)}",
                    s.rmse, "rad", p.rmse, "baseline = floor 0"))
        for s in _scores(_fit(train, calibration="cv"), test):
            rows.append(BenchRow(f"  {name}, calibration='cv': coverage at {_pct(s)}",
                                 s.coverage * 100, "%", None, "90-98 %"))
    return rows
