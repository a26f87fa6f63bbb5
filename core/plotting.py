"""Figures of predictions (matplotlib, imported when a function is called).

Every function takes an optional ``fig`` to draw into and returns the figure; nothing is
shown or saved (call ``fig.savefig``). Without a display, select a non-interactive
backend first (``matplotlib.use("Agg")``), as the command line does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .prediction import Prediction

__all__ = ["plot_prediction", "agent_groups"]

_Z95 = 1.959963984540054


def _pyplot() -> Any:
    try:
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise RuntimeError("plotting needs matplotlib: pip install 'mixip[plot]'") from exc
    return plt


def agent_groups(dof_names: Sequence[str]) -> list[tuple[str, list[int]]]:
    """Group ``"agent[i]"`` DOF names by agent, in order of first appearance.

    Parameters
    ----------
    dof_names : sequence of str
        E.g. ``Prediction.dof_names``.

    Returns
    -------
    list of (str, list of int)
        Each agent's name and the positions of its DOFs in ``dof_names``.
    """
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(dof_names):
        agent = name.rsplit("[", 1)[0] if name.endswith("]") else name
        groups.setdefault(agent, []).append(i)
    return list(groups.items())


def plot_prediction(prediction: Prediction, *, truth: Any = None, observed: Any = None,
                    observed_phases: Any = None, observed_names: Sequence[str] | None = None,
                    duration: float | None = None, z: float = _Z95, fig: Figure | None = None
                    ) -> Figure:
    """The prediction of every controlled DOF with its band, beside the observed agent.

    One row of panels per agent, one panel per DOF: the observed agent's readings first
    (when given), then each controlled agent's predicted mean, its ``z``-sigma band
    (posterior plus observation noise) and the truth (when given). A dashed line marks the
    last observed phase.

    Parameters
    ----------
    prediction : Prediction
        From :meth:`InteractionPrimitives.predict` (or ``Session.predict``).
    truth : array_like, shape (n_at, Q), optional
        The controlled DOFs' true trajectory at ``prediction.at``.
    observed : array_like, shape (n, P), optional
        The observed agent's readings the prediction was conditioned on (or more of them:
        readings after ``prediction.phase`` are drawn thin, as what was not yet seen).
    observed_phases : array_like, shape (n,), optional
        Their phases (required with ``observed``).
    observed_names : sequence of str, optional
        Names of the observed DOFs (default ``"observed[i]"``).
    duration : float, optional
        Seconds from phase 0 to phase 1: the x axis is then time in seconds.
    z : float
        Half-width of the band in standard deviations (default: 95 %).
    fig : matplotlib Figure, optional
        Drawn into (cleared first); default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
        With ``P + Q`` axes that hold data (unused grid cells are hidden).
    """
    plt = _pyplot()
    at = np.asarray(prediction.at, dtype=float)
    groups = agent_groups(prediction.dof_names)
    if truth is not None:
        truth = np.asarray(truth, dtype=float)
        if truth.shape != prediction.mean.shape:
            raise ValueError(f"truth must have the prediction's shape {prediction.mean.shape} "
                             f"(n_at, Q), got {truth.shape}")
    obs_rows = None
    if observed is not None:
        obs_rows = np.asarray(observed, dtype=float)
        if obs_rows.ndim != 2:
            raise ValueError(f"observed must be the readings, shape (n, P), got "
                             f"{obs_rows.shape}")
        if observed_phases is None:
            raise ValueError("observed needs observed_phases (one phase per reading)")
        obs_phases = np.asarray(observed_phases, dtype=float)
        if obs_phases.shape != (obs_rows.shape[0],):
            raise ValueError(f"expected {obs_rows.shape[0]} observed_phases (one per "
                             f"reading), got shape {obs_phases.shape}")
        names = (list(observed_names) if observed_names is not None
                 else [f"observed[{i}]" for i in range(obs_rows.shape[1])])
        if len(names) != obs_rows.shape[1]:
            raise ValueError(f"expected {obs_rows.shape[1]} observed_names, got {len(names)}")
        groups = [(names[0].rsplit("[", 1)[0] + " (observed)", None)] + groups
    if duration is not None and not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a number of seconds > 0, got {duration!r}")
    scale = 1.0 if duration is None else float(duration)
    x_label = "phase" if duration is None else "time [s]"
    widths = [obs_rows.shape[1] if idx is None else len(idx) for _, idx in groups]
    n_cols = max(widths)
    if fig is None:
        fig = plt.figure(figsize=(2.6 * n_cols + 1.0, 2.3 * len(groups) + 0.8))
    else:
        fig.clear()
    axes = fig.subplots(len(groups), n_cols, sharex=True, squeeze=False)
    low, high = prediction.band(z)
    until = prediction.phase * scale if np.isfinite(prediction.phase) else None
    for row, (agent, idx) in enumerate(groups):
        below = widths[row + 1] if row + 1 < len(groups) else 0   # panels in the next row
        for col in range(n_cols):
            ax = axes[row, col]
            if col >= widths[row]:
                ax.set_visible(False)
                continue
            if idx is None:
                seen = obs_phases <= prediction.phase + 1e-12
                ax.plot(obs_phases[seen] * scale, obs_rows[seen, col], color="k", lw=1.2,
                        label="observed")
                if np.any(~seen):
                    ax.plot(obs_phases[~seen] * scale, obs_rows[~seen, col], color="k",
                            lw=0.6, alpha=0.5, label="not yet observed")
                ax.set_title(names[col], fontsize=9)
            else:
                d = idx[col]
                ax.fill_between(at * scale, low[:, d], high[:, d], color="tab:blue",
                                alpha=0.25, lw=0, label=f"{z:.3g}σ band")
                ax.plot(at * scale, prediction.mean[:, d], color="tab:blue", label="predicted")
                if truth is not None:
                    ax.plot(at * scale, truth[:, d], color="k", lw=0.8, label="true")
                ax.set_title(prediction.dof_names[d], fontsize=9)
            if until is not None:
                ax.axvline(until, color="tab:red", ls="--", lw=0.8, label="observed until")
            if col >= below:                  # the lowest panel of its column
                ax.set_xlabel(x_label)
        axes[row, 0].set_ylabel(agent)
    axes[-1, 0].legend(loc="best", fontsize=7)
    fig.tight_layout()
    return fig
