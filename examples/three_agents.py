"""Three agents: a bucket brigade, one-to-all against one-to-one chains (thesis §3.4).

python examples/three_agents.py
"""

from __future__ import annotations

import numpy as np

import mixip
from mixip.datasets import synthetic_bucket_brigade

try:
    from _common import options, save_figure
except ImportError:
    from examples._common import options, save_figure


def main(argv: list[str] | None = None) -> dict:
    """Run the example (``argv``: the command-line options); return its figures."""
    args = options(__doc__.splitlines()[0], argv)
    n = 25 if args.small else 60
    data = synthetic_bucket_brigade(n + 5, n_agents=3, dofs=3, rng=4)
    train = data.demonstrations(range(n))
    scores, models = {}, {}
    for strategy in ("one-to-all", "one-to-one"):
        model = mixip.InteractionPrimitives(observed="agent0", n_basis=8,
                                            strategy=strategy).fit(train)
        errors = []
        for i in range(n, n + 5):
            traj = data.trajectories[i]
            phases = np.linspace(0.0, 1.0, len(traj))
            seen = len(traj) // 2
            pred = model.predict(traj[:seen, :3], phases=phases[:seen], at=phases[seen:])
            errors.append(np.sqrt(np.mean((pred.mean - traj[seen:, 3:]) ** 2)))
        scores[strategy], models[strategy] = float(np.mean(errors)), model
        print(f"{strategy:10s}: agents 1 and 2 predicted from half of agent 0, "
              f"RMSE {scores[strategy]:.4f}")
    traj = data.trajectories[n]
    phases = np.linspace(0.0, 1.0, len(traj))
    seen = len(traj) // 2

    def draw():
        from mixip.plotting import plot_prediction

        pred = models["one-to-all"].predict(traj[:seen, :3], phases=phases[:seen], at=phases)
        return plot_prediction(pred, truth=traj[:, 3:], observed=traj[:, :3],
                               observed_phases=phases,
                               observed_names=[f"agent0[{i}]" for i in range(3)])

    return {**scores, "figure": save_figure(draw, args.out / "three_agents.png")}


if __name__ == "__main__":
    main()
