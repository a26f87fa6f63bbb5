"""Task recognition with a mixture: which of three handovers is under way, reading by reading.

python examples/task_recognition.py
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
    n = 45 if args.small else 120
    data = synthetic_handover(n + 6, n_tasks=3, rng=2)
    labelled = data.demonstrations(range(n))
    train = mixip.DemonstrationSet(list(labelled), labelled.agents)     # the tasks unsaid
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, mixture="gmm",
                                        mixture_params={"n_components": 3},
                                        random_state=0).fit(train)

    def stream(traj: np.ndarray, fraction: float) -> list:
        """Step a session through the first ``fraction`` of ``traj``; its step results."""
        session = model.session()
        phases = np.linspace(0.0, 1.0, len(traj))
        seen = int(fraction * len(traj))
        return [session.step(reading, phase=phase)
                for reading, phase in zip(traj[:seen, :6], phases[:seen], strict=True)]

    def component_after_a_third(traj: np.ndarray) -> tuple[int, np.ndarray]:
        out = stream(traj, 1 / 3)[-1]
        return int(np.argmax(out.responsibilities)), out.responsibilities

    # the components are unlabelled: name each by the task of most of its training demos
    component_of_task = {
        task: np.bincount([component_after_a_third(data.trajectories[j])[0]
                           for j in np.flatnonzero(data.labels[:n] == task)[:5]]).argmax()
        for task in range(3)}
    correct = 0
    for i in range(n, n + 6):
        component, responsibilities = component_after_a_third(data.trajectories[i])
        correct += component == component_of_task[data.labels[i]]
        print(f"demonstration {i}: task {data.labels[i]}, component {component}, "
              f"responsibilities {np.round(responsibilities, 3)}")
    print(f"recognised {correct} of 6 after a third of the movement")

    def draw():
        from mixip.plotting import plot_responsibilities

        return plot_responsibilities(stream(data.trajectories[n], 1.0))

    figure = save_figure(draw, args.out / "task_recognition.png")
    return {"correct": correct, "figure": figure}


if __name__ == "__main__":
    main()
