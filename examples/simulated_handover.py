"""A simulated tool handover: record expert demonstrations, fit, evaluate in closed loop.

Two UR10 arms in pybullet (``pip install "mixip[sim]"``): the giver's scripted expert
hands a tool over at a random point, and the taker is driven only by the model's
commands through the runtime loop. Handover points within 8 cm of the meeting point
(``radius=0.08``), where a few demonstrations suffice; the full scene's 25 cm is harder
(see the simulators page).

    python examples/simulated_handover.py
"""

from __future__ import annotations

import mixip
import mixip.simulators as sim

try:
    from _common import options, save_figure
except ImportError:
    from examples._common import options, save_figure


def main(argv: list[str] | None = None) -> dict:
    """Run the example (``argv``: the command-line options); return its figures."""
    args = options(__doc__.splitlines()[0], argv)
    n_demos, episodes = (16, 3) if args.small else (40, 20)
    demos = sim.record("handover", n=n_demos, seed=0, radius=0.08)
    print(f"recorded {demos!r}")
    model = mixip.InteractionPrimitives(observed="giver", n_basis=20).fit(demos)
    result = sim.evaluate("handover", model, episodes=episodes, seed=1, known_phase=True,
                          radius=0.08)
    print(f"success {100 * result['success_rate']:.0f} % over {episodes} held-out episodes, "
          f"{result['realtime_factor']:.1f}x real time; gripper to tool at the handover "
          f"{100 * result['mean_handover_distance']:.1f} cm on average")
    for row in result["episodes"]:
        print(f"  episode {row['seed']}: {'success' if row['success'] else row['reason']}")
    # one more held-out episode, filmed with pybullet's tiny renderer (no display needed)
    filmed = sim.evaluate("handover", model, episodes=1, seed=2, known_phase=True,
                          frame_every=0.5, radius=0.08)
    frames, outcome = filmed["frames"][0], filmed["episodes"][0]["reason"]

    def draw():
        from mixip.plotting import plot_frames

        every = max(1, len(frames) // 6)
        return plot_frames(frames[::every][:6],
                           title=f"a held-out closed-loop handover: {outcome}")

    figure = save_figure(draw, args.out / "simulated_handover.png")
    return {"success_rate": result["success_rate"],
            "realtime_factor": result["realtime_factor"], "figure": figure}


if __name__ == "__main__":
    main()
