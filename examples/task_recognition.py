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
    train = data.demonstrations(range(n))
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, mixture="gmm",
                                        mixture_params={"n_components": 3},
                                        random_state=0).fit(train)
    correct = 0
    for i in range(n, n + 6):
        traj = data.trajectories[i]
        phases = np.linspace(0.0, 1.0, len(traj))
        session = model.session()
        for reading, phase in zip(traj[: len(traj) // 3, :6], phases, strict=False):
            out = session.step(reading, phase=phase)
        component = int(np.argmax(out.responsibilities))
        # components are unlabelled: compare with the component of the task's training demos
        same_task = [j for j in range(n) if data.labels[j] == data.labels[i]]
        expected = np.bincount([model.predict(data.trajectories[j][:30, :6],
                                              phases=np.linspace(0, 1, len(
                                                  data.trajectories[j]))[:30]).component
                                for j in same_task[:5]]).argmax()
        correct += component == expected
        print(f"demonstration {i}: task {data.labels[i]}, component {component}, "
              f"responsibilities {np.round(out.responsibilities, 3)}")
    print(f"recognised {correct} of 6 after a third of the movement")
    return {"correct": correct}


if __name__ == "__main__":
    main()
