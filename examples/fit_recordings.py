"""Fit your recordings: a folder of files, one demonstration each, then predict one.

Writes synthetic recordings first (stand-ins for yours), loads them as a user would,
fits, saves the model, predicts a held-out recording from its first 40 % and plots it.

    python examples/fit_recordings.py --out figures/
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

import mixip
from mixip.datasets import synthetic_handover

try:
    from _common import options, save_figure
except ImportError:  # run from elsewhere
    from examples._common import options, save_figure


def main(argv: list[str] | None = None) -> dict:
    """Run the example (``argv``: the command-line options); return its figures."""
    args = options(__doc__.splitlines()[0], argv)
    n = 20 if args.small else 60
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "recordings"
        folder.mkdir()
        for i, traj in enumerate(synthetic_handover(n, rng=1).trajectories):
            np.savetxt(folder / f"demo_{i}.csv", traj, delimiter=",")   # your files here
        agents = [mixip.Agent("leader", 6), mixip.Agent("follower", 6)]
        demos = mixip.load_demonstrations(folder, agents)
        train, held_out = demos.subset(range(n - 5)), demos.subset(range(n - 5, n))
        model = mixip.InteractionPrimitives(observed="leader", n_basis=15).fit(train)
        model.save(Path(tmp) / "model.npz")
        model = mixip.load_model(Path(tmp) / "model.npz")
    traj, phases = held_out[0], held_out.phases(0)
    seen = int(0.4 * len(traj))
    pred = model.predict(traj[:seen, :6], phases=phases[:seen], at=phases)
    rmse = float(np.sqrt(np.mean((pred.mean[seen:] - traj[seen:, 6:]) ** 2)))
    print(f"fitted {len(train)} recordings; follower RMSE after 40 % observed: {rmse:.4f} rad")
    def draw():
        from mixip.plotting import plot_prediction

        return plot_prediction(pred, truth=traj[:, 6:], observed=traj[:, :6],
                               observed_phases=phases,
                               observed_names=[f"leader[{i}]" for i in range(6)])

    figure = save_figure(draw, args.out / "fit_recordings.png")
    return {"rmse": rmse, "figure": figure}


if __name__ == "__main__":
    main()
