"""Log a run to MCAP, replay the log into a new session, and learn from the logged run.

A held-out handover's leader is replayed through the runtime loop at 100 Hz, the
follower's arm is a kinematic stand-in, and every arrow is logged to ``run.mcap``. The
log's readings then feed a fresh session as fast as they can be read, and the logged run
(the leader's readings and the arm's states) becomes a demonstration the model learns.

    python examples/log_replay.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import mixip
from mixip.datasets import synthetic_handover
from mixip.runtime import Loop
from mixip.sensors import ArrayReplay, KinematicRobot, McapRecorder, McapReplay

try:
    from _common import options, save_figure
except ImportError:
    from examples._common import options, save_figure


def main(argv: list[str] | None = None) -> dict:
    """Run the example (``argv``: the command-line options); return its figures."""
    args = options(__doc__.splitlines()[0], argv)
    n = 20 if args.small else 40
    data = synthetic_handover(n + 1, rng=7).demonstrations()
    model = mixip.InteractionPrimitives(observed="leader", n_basis=12, phase="bip").fit(
        data.subset(range(n)))
    demo = np.asarray(data[n])
    log_path = Path(args.out) / "run.mcap"
    log_path.unlink(missing_ok=True)

    # 1. the live run, logged
    loop = Loop(ArrayReplay(demo[:, :6], rate_hz=100.0), model.session(),
                KinematicRobot(6, q0=demo[0, 6:], max_velocity=50.0, name="follower"),
                rate_hz=200.0, recorder=McapRecorder(log_path))
    stats = loop.run()
    print(f"live: {stats.readings} readings, {stats.commands} commands, period p99 "
          f"{stats.period_p99_ms:.2f} ms -> {log_path}")

    # 2. the log replayed into a new session, as fast as it can be read
    replay = McapReplay(log_path, topic="/replay")
    session = model.session()
    results = []
    while (reading := replay.read(0.0)) is not None:
        results.append(session.step(reading.values, t=reading.t))
    phases = [r.phase for r in results]
    print(f"replayed {len(phases)} readings: final phase {phases[-1]:.3f}")

    # 3. the logged run as a demonstration: the leader's readings, the arm's states
    logged = mixip.load_demonstrations(log_path, model.agents_,
                                       topics=["/replay", "/robot/follower/state"])
    model.partial_fit(logged)
    print(f"learned the logged run: {len(model.weights_)} demonstrations in the model")

    def draw():
        from mixip.plotting import plot_phase

        return plot_phase(results)

    figure = save_figure(draw, args.out / "log_replay.png")
    return {"readings": stats.readings, "replayed": len(phases),
            "final_phase": float(phases[-1]), "demonstrations": len(model.weights_),
            "figure": figure}


if __name__ == "__main__":
    main()
