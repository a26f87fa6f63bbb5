"""A custom safety monitor: halt when the commanded joint speed is implausible.

A monitor is any object with ``check(context) -> str | None``; returning a reason halts
the session, which then holds its last safe command until ``session.resume()``.

    python examples/custom_monitor.py
"""

from __future__ import annotations

import numpy as np

import mixip
from mixip.datasets import synthetic_handover

try:
    from _common import options, save_figure
except ImportError:
    from examples._common import options, save_figure


class CommandJump:
    """Halt when the command moves more than ``max_step`` rad between two readings."""

    name = "jump"

    def __init__(self, max_step: float = 0.2) -> None:
        self.max_step = max_step

    def check(self, context) -> str | None:
        """The reason to halt, or ``None``."""
        previous = context.session.last_command
        if context.command is None or not np.all(np.isfinite(previous)):
            return None
        step = float(np.max(np.abs(context.command - previous)))
        return None if step <= self.max_step else f"command jumped {step:.3f} rad"


def main(argv: list[str] | None = None) -> dict:
    """Run the example (``argv``: the command-line options); return its figures."""
    args = options(__doc__.splitlines()[0], argv)
    n = 20 if args.small else 40
    data = synthetic_handover(n + 1, rng=5)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10).fit(
        data.demonstrations(range(n)))
    traj = data.trajectories[n]
    phases = np.linspace(0.0, 1.0, len(traj))
    session = model.session(monitors=[CommandJump(max_step=0.2)])
    commands = [session.step(traj[i, :6], phase=phases[i]).command for i in range(60)]
    jump = session.step(traj[60, :6], phase=0.95)        # a phase glitch: the command jumps
    commands.append(jump.command)
    print(f"halted: {jump.halted} ({jump.reason}); holding {np.round(jump.command[:3], 3)}...")
    session.resume()
    after = session.step(traj[61, :6], phase=phases[61])
    commands.append(after.command)
    print(f"resumed: halted {after.halted}")

    def draw():
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 3.2))
        ax.plot(np.array(commands)[:, :3], lw=1.2)
        ax.axvline(60, color="C3", ls="--", lw=1.0, label=f"halt: {jump.reason}")
        ax.set_xlabel("reading")
        ax.set_ylabel("command [rad]")
        ax.set_title("follower[0..2]: the command held at the halt, resumed after it")
        ax.legend(fontsize=8)
        fig.tight_layout()
        return fig

    figure = save_figure(draw, args.out / "custom_monitor.png")
    return {"halted": jump.halted, "reason": jump.reason, "resumed": not after.halted,
            "figure": figure}


if __name__ == "__main__":
    main()
