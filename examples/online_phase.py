"""Online phase estimation: the robot is not told how far along the person is.

Streams a held-out movement through a session with the ``bip`` estimator (phase and
weights filtered together) and prints the estimated phase against the truth.

    python examples/online_phase.py
"""

from __future__ import annotations

import numpy as np

import mixip
from mixip.datasets import synthetic_handover

try:
    from _common import options, save_figure
except ImportError:
    from examples._common import options, save_figure


def main(argv: list[str] | None = None) -> dict:
    """Run the example (``argv``: the command-line options); return its figures."""
    args = options(__doc__.splitlines()[0], argv)
    n = 20 if args.small else 50
    data = synthetic_handover(n + 1, rng=3)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=12, phase="bip").fit(
        data.demonstrations(range(n)))
    traj = data.trajectories[n]
    truth = np.linspace(0.0, 1.0, len(traj))
    session = model.session()
    errors, results = [], []
    for i, reading in enumerate(traj[:, :6]):
        out = session.step(reading)                       # no phase given
        results.append(out)
        errors.append(abs(out.phase - truth[i]))
        if i % 40 == 0:
            print(f"reading {i:3d}: phase {out.phase:.3f} ± {out.phase_std:.3f} "
                  f"(truth {truth[i]:.3f})")
    print(f"mean phase error over the movement: {np.mean(errors):.3f}")

    def draw():
        from mixip.plotting import plot_phase

        return plot_phase(results, truth=truth)

    figure = save_figure(draw, args.out / "online_phase.png")
    return {"mean_phase_error": float(np.mean(errors)), "figure": figure}


if __name__ == "__main__":
    main()
