"""``mixip demo``: the main job on the embedded synthetic handover (DESIGN §4)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from ..datasets import synthetic_handover
from ..evaluation import score_held_out
from ..model import InteractionPrimitives
from . import median_step_time

__all__ = ["run_demo"]


def run_demo(out_dir: str | Path = ".", *, plot: bool = True, seed: int = 0,
             say: Callable[[str], None] = print) -> dict:
    """Fit on 40 synthetic handovers, predict 10 held-out ones, report and plot.

    Parameters
    ----------
    out_dir : str or Path
        Folder for ``mixip-demo.png`` (created if missing).
    plot : bool
        Write the plot (needs matplotlib).
    seed : int
        Seed of the synthetic data.
    say : callable
        Where progress and results are printed.

    Returns
    -------
    dict
        The figures printed: RMSE per observed fraction, prior RMSE, coverage, update rate,
        and the plot path (or ``None``).
    """
    t0 = time.perf_counter()
    say("[1/4] generating 50 synthetic handovers (leader 6 DOF -> follower 6 DOF)")
    data = synthetic_handover(50, rng=seed)
    train, test = data.demonstrations(range(40)), data.demonstrations(range(40, 50))
    say("[2/4] fitting an interaction ProMP on 40 demonstrations (15 Gaussian bases per DOF)")
    t_fit = time.perf_counter()
    model = InteractionPrimitives(observed="leader", n_basis=15).fit(train)
    t_fit = time.perf_counter() - t_fit
    say(f"      fitted in {t_fit * 1e3:.1f} ms; observation noise alpha = "
        f"{model.observation_noise_:.3g} rad^2")
    calibrated = InteractionPrimitives(observed="leader", n_basis=15, calibration="cv",
                                       random_state=seed).fit(train)
    say("[3/4] predicting the follower on 10 held-out demonstrations")
    scores = score_held_out(model, test)
    scores_cal = score_held_out(calibrated, test)
    say(f"      {'observed':>8}  {'RMSE [rad]':>10}  {'prior RMSE':>10}  {'95% band holds':>14}"
        f"  {'calibrated':>10}")
    for s, c in zip(scores, scores_cal, strict=True):
        say(f"      {s.fraction:>8.0%}  {s.rmse:>10.4f}  {s.rmse_prior:>10.4f}  "
            f"{s.coverage:>14.1%}  {c.coverage:>10.1%}")
    say("      (calibrated: the same model fitted with calibration='cv'; same RMSE)")
    per_step = median_step_time(model.session(), test[0][:, :6], test.phases(0), repeats=5)
    say(f"      online: {per_step * 1e6:.0f} us per reading (median) = {1 / per_step:,.0f} Hz")
    path = None
    if plot:
        say("[4/4] plotting the follower predicted from half of the leader, every joint")
        path = _plot(model, test, Path(out_dir))
        say(f"      wrote {path}")
    else:
        say("[4/4] plot skipped")
    say(f"done in {time.perf_counter() - t0:.1f} s")
    return {"scores": [s.__dict__ for s in scores],
            "calibrated_coverage": [c.coverage for c in scores_cal],
            "update_us": per_step * 1e6,
            "fit_ms": t_fit * 1e3, "plot": None if path is None else str(path)}


#: Sampling rate assumed for the synthetic demonstrations' time axis (that of the reference's
#: simulated recordings; the generator itself has no clock).
DEMO_RATE_HZ = 50.0


def _plot(model: InteractionPrimitives, test, out_dir: Path) -> Path:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise RuntimeError("the plot needs matplotlib: pip install 'mixip[plot]' "
                           "(or run with --no-plot)") from exc
    from ..plotting import plot_prediction

    out_dir.mkdir(parents=True, exist_ok=True)
    traj, phases = test[0], test.phases(0)
    obs, ctl = model.observed_dofs_, model.controlled_dofs_
    n = len(traj) // 2
    pred = model.predict(traj[:n, obs], phases=phases[:n], at=phases)
    fig = plot_prediction(pred, truth=traj[:, ctl], observed=traj[:, obs],
                          observed_phases=phases,
                          observed_names=[model.dof_names_[d] for d in obs],
                          duration=(len(traj) - 1) / DEMO_RATE_HZ)
    fig.suptitle(f"mixip demo: the follower predicted from the first half of the leader's "
                 f"movement (held-out demonstration, {DEMO_RATE_HZ:g} Hz)")
    fig.tight_layout()
    path = out_dir / "mixip-demo.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
