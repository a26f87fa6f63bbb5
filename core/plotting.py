"""Figures of predictions, phase estimates, responsibilities and the weights (matplotlib).

matplotlib is imported when a function is called.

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

    from .model import InteractionPrimitives
    from .pipeline import StepResult
    from .prediction import Prediction

__all__ = ["plot_prediction", "plot_phase", "plot_responsibilities", "plot_weights_pca",
           "plot_component_sweep", "plot_frames", "agent_groups", "SWEEP_METRICS"]

_Z95 = 1.959963984540054


def _pyplot() -> Any:
    try:
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise RuntimeError("plotting needs matplotlib: pip install 'mixip[plot]'") from exc
    return plt


def _figure(plt: Any, fig: Figure | None, size: tuple[float, float]) -> Figure:
    """``fig`` cleared, or a new figure of ``size`` (inches) when it is ``None``."""
    if fig is None:
        return plt.figure(figsize=size)
    fig.clear()
    return fig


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
    fig = _figure(plt, fig, (2.6 * n_cols + 1.0, 2.3 * len(groups) + 0.8))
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


def _trace(results: Sequence[StepResult], what: str) -> tuple[np.ndarray, str]:
    """The x axis of a run of steps: their timestamps when every one has one, else indices."""
    if len(results) == 0:
        raise ValueError(f"{what} needs the StepResults of at least one session.step")
    if not all(hasattr(r, "phase") and hasattr(r, "responsibilities") for r in results):
        raise ValueError(f"{what} takes the StepResults that session.step returned")
    times = [r.t for r in results]
    if all(t is not None for t in times):
        return np.asarray(times, dtype=float), "time [s]"
    return np.arange(len(results), dtype=float), "reading"


def plot_phase(results: Sequence[StepResult], *, truth: Any = None, z: float = _Z95,
               fig: Figure | None = None) -> Figure:
    """The phase estimate of every step with its ``z``-sigma band, beside the true phase.

    Parameters
    ----------
    results : sequence of StepResult
        What ``session.step`` returned, in order (x axis: their ``t`` when every step had
        one, else the reading index).
    truth : array_like, shape (n_steps,), optional
        The true phase of each reading.
    z : float
        Half-width of the band in standard deviations (default: 95 %), clipped to [0, 1].
    fig : matplotlib Figure, optional
        Drawn into (cleared first); default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
        One axes: the estimate (a line), its band (a filled area) and the truth (a line).
    """
    plt = _pyplot()
    x, x_label = _trace(results, "plot_phase")
    phase = np.array([r.phase for r in results], dtype=float)
    std = np.nan_to_num(np.array([r.phase_std for r in results], dtype=float))
    if truth is not None:
        truth = np.asarray(truth, dtype=float)
        if truth.shape != phase.shape:
            raise ValueError(f"truth must hold one phase per step, shape {phase.shape}, got "
                             f"{truth.shape}")
    fig = _figure(plt, fig, (6.4, 3.2))
    ax = fig.subplots()
    ax.fill_between(x, np.clip(phase - z * std, 0, 1), np.clip(phase + z * std, 0, 1),
                    color="tab:blue", alpha=0.25, lw=0, label=f"{z:.3g}σ band")
    ax.plot(x, phase, color="tab:blue", label="estimated")
    if truth is not None:
        ax.plot(x, truth, color="k", lw=0.8, ls="--", label="true")
    for i in np.flatnonzero([r.halted for r in results])[:1]:
        ax.axvline(x[i], color="tab:red", lw=0.8, label="halted")
    ax.set_xlabel(x_label)
    ax.set_ylabel("phase")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    return fig


def plot_responsibilities(results: Sequence[StepResult], *,
                          names: Sequence[str] | None = None,
                          fig: Figure | None = None) -> Figure:
    """The posterior over the mixture components after every step, stacked (eq. 3.32).

    Parameters
    ----------
    results : sequence of StepResult
        What ``session.step`` returned, in order.
    names : sequence of str, optional
        A name per component (default ``"component k"``).
    fig : matplotlib Figure, optional
        Drawn into (cleared first); default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
        One axes with a filled area per component; the areas add up to 1 at every step.
    """
    plt = _pyplot()
    x, x_label = _trace(results, "plot_responsibilities")
    resp = np.array([r.responsibilities for r in results], dtype=float)    # (n, K)
    k = resp.shape[1]
    labels = list(names) if names is not None else [f"component {i}" for i in range(k)]
    if len(labels) != k:
        raise ValueError(f"expected {k} names (one per component), got {len(labels)}")
    fig = _figure(plt, fig, (6.4, 3.2))
    ax = fig.subplots()
    ax.stackplot(x, resp.T, labels=labels, alpha=0.8)
    ax.set_xlabel(x_label)
    ax.set_ylabel("responsibility")
    ax.set_ylim(0, 1)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return fig


#: What :func:`plot_component_sweep` can draw: attribute, scale and axis label.
SWEEP_METRICS = {"rmse": (1.0, "RMSE of the follower [rad]"),
                 "accuracy": (100.0, "task recognition [%]"),
                 "fit_time": (1e3, "fit time [ms]"),
                 "update_time": (1e6, "update per reading [µs]")}
_STYLES = ("-", "--", ":", "-.")


def plot_component_sweep(sweeps: Sequence[Any],
                         metrics: Sequence[Sequence[str]] = (("rmse", "accuracy"),
                                                             ("fit_time", "update_time")),
                         *, title: str | None = None, fig: Figure | None = None) -> Figure:
    """Mixture estimators against the number of components ``K`` (thesis figs. 6.1, 6.4, 6.7).

    Parameters
    ----------
    sweeps : sequence of KSweep
        From :func:`mixip.bench.plots.sweep_components`: each has ``mixture``, ``n_tasks``,
        ``ks`` and the arrays named in :data:`SWEEP_METRICS`, shape ``(n_k,)``.
    metrics : sequence of sequence of str
        The grid of panels, rows of :data:`SWEEP_METRICS` keys; e.g. ``[["rmse"]]`` for
        figure 6.1 alone.
    title : str, optional
        The figure's title.
    fig : matplotlib Figure, optional
        Drawn into (cleared first); default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
        One axes per metric; in each, one line per sweep (colour: estimator, style: task
        count) and a dotted vertical line at each true task count. The first axes holds the
        legend.
    """
    plt = _pyplot()
    if not sweeps:
        raise ValueError("plot_component_sweep needs at least one sweep, got none")
    grid = [list(row) for row in metrics]
    if not grid or not all(grid) or len({len(row) for row in grid}) != 1:
        raise ValueError(f"metrics must be a non-empty rectangular grid of names, got "
                         f"{metrics!r}")
    unknown = sorted({m for row in grid for m in row} - set(SWEEP_METRICS))
    if unknown:
        raise ValueError(f"unknown metrics {unknown}; expected some of {list(SWEEP_METRICS)}")
    fig = _figure(plt, fig, (5.0 * len(grid[0]) + 0.5, 3.6 * len(grid) + 0.4))
    axes = fig.subplots(len(grid), len(grid[0]), squeeze=False)
    mixtures = list(dict.fromkeys(s.mixture for s in sweeps))
    tasks = list(dict.fromkeys(s.n_tasks for s in sweeps))
    for r, row in enumerate(grid):
        for c, metric in enumerate(row):
            ax, (scale, label) = axes[r, c], SWEEP_METRICS[metric]
            for s in sweeps:
                ax.plot(s.ks, np.asarray(getattr(s, metric)) * scale, marker="o", ms=4,
                        color=f"C{mixtures.index(s.mixture)}",
                        ls=_STYLES[tasks.index(s.n_tasks) % len(_STYLES)],
                        label=f"{s.mixture}, {s.n_tasks} tasks")
            for n in tasks:
                ax.axvline(n, color="0.7", lw=0.8, ls=":", zorder=0)
            ax.set_xlabel("number of components K")
            ax.set_ylabel(label)
            ax.set_xticks(sorted({int(k) for s in sweeps for k in s.ks}))
            if metric == "accuracy":
                ax.set_ylim(0, 105)
            if metric == "fit_time":
                ax.set_yscale("log")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    if title is not None:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_frames(frames: Sequence[tuple[float, Any]], *, title: str | None = None,
                fig: Figure | None = None) -> Figure:
    """Images side by side, each titled with its time (a strip of a simulated episode).

    Parameters
    ----------
    frames : sequence of (float, array_like)
        ``(t, image)`` pairs; images ``(height, width, 3)`` (uint8 or floats in [0, 1]),
        e.g. from :meth:`mixip.simulators.scene.Scene.frames`.
    title : str, optional
        The figure's title.
    fig : matplotlib Figure, optional
        Drawn into (cleared first); default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
        One axes per frame, without ticks, titled ``"t = ... s"``.
    """
    plt = _pyplot()
    if not frames:
        raise ValueError("plot_frames needs at least one (t, image) frame, got none")
    images = []
    for i, (t, image) in enumerate(frames):
        arr = np.asarray(image)
        if arr.ndim != 3 or arr.shape[2] not in (3, 4):
            raise ValueError(f"frame {i}: an image must have shape (height, width, 3 or 4), "
                             f"got {arr.shape}")
        images.append((float(t), arr))
    height, width = images[0][1].shape[:2]
    panel = 2.6
    fig = _figure(plt, fig, (panel * len(images), panel * height / width + 0.6))
    axes = fig.subplots(1, len(images), squeeze=False)[0]
    for ax, (t, image) in zip(axes, images, strict=True):
        ax.imshow(image)
        ax.set_title(f"t = {t:.1f} s", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    if title is not None:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_weights_pca(model: InteractionPrimitives, *, labels: Any = None,
                     fig: Figure | None = None) -> Figure:
    """The training demonstrations' weights on their first three principal components.

    The reference's plot option: each demonstration's weight vector (all agents, eq. 3.4)
    projected onto the three leading principal components of the centred weights, coloured
    by its most responsible mixture component (or by ``labels``), with the components'
    means projected as crosses.

    Parameters
    ----------
    model : InteractionPrimitives
        A fitted model.
    labels : array_like of int, shape (n_demos,), optional
        Colour by these (e.g. the true tasks) instead of the components.
    fig : matplotlib Figure, optional
        Drawn into (cleared first); default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
        One 3-D axes: a scatter per colour and one of the component means.
    """
    from .gaussian import component_log_densities

    plt = _pyplot()
    model._check_fitted("plot_weights_pca")
    w = np.asarray(model.weights_, dtype=float)
    mix = model.mixture_
    if labels is None:
        dens = component_log_densities(w, mix.means, mix.covariances)
        colour = np.argmax(dens + np.log(np.maximum(mix.weights, 1e-300)), axis=1)
        legend = "component"
    else:
        colour = np.asarray(labels)
        if colour.shape != (w.shape[0],):
            raise ValueError(f"labels must hold one label per training demonstration, "
                             f"shape ({w.shape[0]},), got {colour.shape}")
        legend = "label"
    centre = w.mean(axis=0)
    _, sing, vt = np.linalg.svd(w - centre, full_matrices=False)
    axes_ = vt[:3]
    if axes_.shape[0] < 3:                   # fewer than 4 demonstrations: pad with zeros
        axes_ = np.vstack([axes_, np.zeros((3 - axes_.shape[0], w.shape[1]))])
    scores = (w - centre) @ axes_.T
    means = (mix.means - centre) @ axes_.T
    share = sing[:3] ** 2 / max(float(np.sum(sing ** 2)), 1e-300)
    fig = _figure(plt, fig, (5.6, 4.8))
    ax = fig.add_subplot(projection="3d")
    for value in np.unique(colour):
        pts = scores[colour == value]
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=14, label=f"{legend} {value}")
    ax.scatter(means[:, 0], means[:, 1], means[:, 2], marker="x", s=60, color="k",
               label="component means")
    for i, name in enumerate(("set_xlabel", "set_ylabel", "set_zlabel")):
        pct = 100 * share[i] if i < share.size else 0.0
        getattr(ax, name)(f"PC{i + 1} ({pct:.0f} %)")
    ax.legend(loc="upper left", fontsize=7)
    return fig
