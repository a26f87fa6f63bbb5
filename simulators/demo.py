"""``mixip demo --scene NAME``: record, fit and evaluate a simulated scene, headless.

Records expert demonstrations (on every core), fits a model with the ``bip`` phase
estimator, runs held-out closed-loop episodes in which the controlled arm follows only the
session's commands, and writes a strip of frames of one of them (pybullet's tiny renderer:
no display needed). About 40 s on two cores.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from mixip.validation import check_int

__all__ = ["run_scene_demo"]

#: Demonstrations, basis functions and held-out episodes of the demo.
DEMOS, N_BASIS, EPISODES = 40, 30, 6


def run_scene_demo(scene: str = "handover", out_dir: str | Path = ".", *, plot: bool = True,
                   seed: int = 0, say: Callable[[str], None] = print) -> dict:
    """Record, fit and evaluate ``scene``; write ``mixip-demo-<scene>.png``.

    Parameters
    ----------
    scene : str
        A registered scene with one observed and one controlled agent.
    out_dir : str or Path
        Folder for the strip (created if missing).
    plot : bool
        Film one more held-out episode and write the strip (needs matplotlib).
    seed : int
        Seed of the recording and of the evaluation.
    say : callable
        Where progress and results are printed.

    Returns
    -------
    dict
        ``success_rate``, ``realtime_factor``, ``mean_handover_distance``, the number of
        demonstrations and episodes, and the strip's path (or ``None``).
    """
    import mixip

    from . import evaluate, make, record
    from .video import write_strip

    seed = check_int(seed, "seed", minimum=0)
    make(scene).close()                              # an unknown name fails here, at once
    start = time.perf_counter()
    say(f"[1/4] recording {DEMOS} expert demonstrations of {scene!r} (50 Hz, every core)")
    demos = record(scene, n=DEMOS, seed=seed, n_jobs=-1)
    say(f"      {demos!r} in {time.perf_counter() - start:.0f} s")
    observed = demos.agents[0].name
    say(f"[2/4] fitting: {N_BASIS} bases per DOF, phase estimated by 'bip', {observed} "
        f"observed")
    model = mixip.InteractionPrimitives(observed=observed, n_basis=N_BASIS, phase="bip",
                                        random_state=seed).fit(demos)
    say(f"[3/4] {EPISODES} held-out closed-loop episodes: the controlled arm follows only the "
        f"session's commands")
    result = evaluate(scene, model, episodes=EPISODES, seed=seed, n_jobs=-1)
    for row in result["episodes"]:
        say(f"      episode {row['seed'] % 10**6:06d}: "
            f"{'success' if row['success'] else 'failure'} ({row['reason']})")
    say(f"      success {result['success_rate']:.0%}, {result['realtime_factor']:.1f}x real "
        f"time per core")
    path = None
    if plot:
        path = Path(out_dir) / f"mixip-demo-{scene}.png"
        say("[4/4] filming one more held-out episode")
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            import matplotlib
        except ImportError as exc:
            raise RuntimeError("the strip needs matplotlib: pip install 'mixip[plot]' (or run "
                               "with --no-plot)") from exc
        matplotlib.use("Agg")                      # headless, as the command line is
        filmed = evaluate(scene, model, episodes=1, seed=seed + 1, frame_every=0.25)
        write_strip(filmed["frames"][0], path, count=8, overwrite=True,
                    title=f"mixip demo --scene {scene}: a held-out closed-loop episode, "
                          f"phase estimated ({filmed['episodes'][0]['reason']})")
        say(f"      wrote {path}")
    else:
        say("[4/4] strip skipped")
    say(f"done in {time.perf_counter() - start:.0f} s")
    return {"success_rate": result["success_rate"],
            "realtime_factor": result["realtime_factor"],
            "mean_handover_distance": result["mean_handover_distance"],
            "demonstrations": len(demos), "episodes": EPISODES,
            "plot": None if path is None else str(path)}
