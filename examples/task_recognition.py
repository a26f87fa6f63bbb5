"""Task recognition with a mixture: which of three handovers is under way, reading by reading.

python examples/task_recognition.py
"""

from __future__ import annotations

import numpy as np

import mixip
from mixip.datasets import synthetic_handover

try:
    from _common import options
except ImportError:
    from examples._common import options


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

    def component_after_a_third(traj: np.ndarray) -> tuple[int, np.ndarray]:
        session = model.session()
        phases = np.linspace(0.0, 1.0, len(traj))
        for reading, phase in zip(traj[: len(traj) // 3, :6], phases, strict=False):
            out = session.step(reading, phase=phase)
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
    return {"correct": correct}


if __name__ == "__main__":
    main()
