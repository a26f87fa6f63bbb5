"""Accuracy metrics of predictions on held-out demonstrations (DESIGN §4).

RMSE of the controlled agents' predicted trajectory still to come (the readings after the
last observed one) against the truth after a fraction of the observed agent's movement,
and coverage of the 95 % band (posterior variance plus observation noise) over the same
readings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .agents import DemonstrationSet
from .model import InteractionPrimitives

__all__ = ["HeldOutScore", "score_held_out"]


@dataclass(frozen=True)
class HeldOutScore:
    """Scores of one observed fraction, averaged over held-out demonstrations.

    Attributes
    ----------
    fraction : float
        Fraction of each demonstration observed.
    rmse : float
        RMSE of the predicted controlled DOFs over the rest of the trajectory (mean or
        median over demonstrations).
    rmse_prior : float
        The same for the unconditioned prior mean (the reference).
    coverage : float
        Fraction of true controlled samples of the rest inside the predicted 95 % band
        (mean over demonstrations).
    """

    fraction: float
    rmse: float
    rmse_prior: float
    coverage: float


def score_held_out(model: InteractionPrimitives, demos: DemonstrationSet,
                   fractions: Sequence[float] = (0.3, 0.5, 0.8), *,
                   statistic: str = "mean") -> list[HeldOutScore]:
    """Predict each held-out demonstration from a prefix with its true phases and score it.

    Parameters
    ----------
    model : InteractionPrimitives
        A fitted model.
    demos : DemonstrationSet
        Held-out demonstrations with the model's agents.
    fractions : sequence of float
        Observed fractions in (0, 1).
    statistic : {"mean", "median"}
        How the demonstrations' RMSEs are summarised.

    Returns
    -------
    list of HeldOutScore
    """
    if statistic not in ("mean", "median"):
        raise ValueError(f"statistic must be 'mean' or 'median', got {statistic!r}")
    summary = np.mean if statistic == "mean" else np.median
    obs, ctl = model.observed_dofs_, model.controlled_dofs_
    scores = []
    for frac in fractions:
        rmse, rmse_prior, inside = [], [], []
        for i, traj in enumerate(demos):
            phases = demos.phases(i)
            n_obs = min(max(1, int(round(frac * len(traj)))), len(traj) - 1)
            truth = traj[n_obs:, ctl]
            pred = model.predict(traj[:n_obs, obs], phases=phases[:n_obs], at=phases[n_obs:])
            prior = model.predict(np.empty((0, obs.size)), phases=np.empty(0),
                                  at=phases[n_obs:])
            rmse.append(np.sqrt(np.mean((pred.mean - truth) ** 2)))
            rmse_prior.append(np.sqrt(np.mean((prior.mean - truth) ** 2)))
            lo, hi = pred.band()
            inside.append(np.mean((truth >= lo) & (truth <= hi)))
        scores.append(HeldOutScore(float(frac), float(summary(rmse)),
                                   float(summary(rmse_prior)), float(np.mean(inside))))
    return scores
