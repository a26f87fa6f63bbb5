"""Why the handovers are in task space: the taker's TCP at the grasp, predicted in each space.

Records the same expert episodes of ``handover`` (or ``--scene handover-tools``) twice,
with the arms' DOFs their joint angles (``space="joint"``) and their TCPs' position and
yaw (``space="task"``, the default); fits a known-phase model on the first ``--demos`` of
each; and, on each of the ``--held-out`` others, conditions on the giver's movement up to
the moment the taker's TCP is nearest its grasp point and predicts the taker there. The
error is the distance of the predicted TCP (from the forward kinematics of the predicted
joints, in joint space) to the grasp point (the giver's TCP plus the tool's length, the
episode's own), against the scene's grasp tolerance of 3 cm.

    python benchmarks/handover_space.py --demos 60 --held-out 15 --n-basis 30
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

import mixip
import mixip.simulators as sim
from mixip.simulators.handover import GRIP


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default="handover", choices=["handover", "handover-tools"])
    parser.add_argument("--demos", type=int, default=60)
    parser.add_argument("--held-out", type=int, default=15)
    parser.add_argument("--n-basis", type=int, default=30)
    parser.add_argument("--jobs", type=int, default=None)
    args = parser.parse_args(argv)
    n = args.demos + args.held_out
    scene = sim.make(args.scene)
    giver, taker = scene.layout["giver"], scene.layout["taker"]
    scene.close()
    offset = np.array([2 * GRIP[0], 0.0, 0.0])       # giver's TCP to the taker's grasp point
    errors: dict[str, list[float]] = {}
    for space in ("joint", "task"):
        demos = sim.record(args.scene, n=n, seed=0, n_jobs=args.jobs, space=space)
        train = mixip.DemonstrationSet(list(demos)[:args.demos], demos.agents)
        model = mixip.InteractionPrimitives(
            observed="giver", n_basis=args.n_basis, phase="known",
            mixture="gaussian" if args.scene == "handover" else "gmm",
            random_state=0).fit(train)
        p = demos.agents[0].dofs
        errors[space] = []
        for trajectory in list(demos)[args.demos:]:
            if space == "task":
                giver_tcp, taker_tcp = trajectory[:, :3], trajectory[:, p:p + 3]
            else:
                giver_tcp = np.array([giver.tcp(q)[:3, 3] for q in trajectory[:, :p]])
                taker_tcp = np.array([taker.tcp(q)[:3, 3] for q in trajectory[:, p:]])
            grasp = giver_tcp + offset
            k = int(np.argmin(np.linalg.norm(taker_tcp - grasp, axis=1)))
            phases = np.linspace(0.0, 1.0, len(trajectory))
            mean = model.predict(trajectory[:k + 1, :p], phases[:k + 1], at=[phases[k]]).mean[0]
            predicted = mean[:3] if space == "task" else taker.tcp(mean)[:3, 3]
            errors[space].append(float(np.linalg.norm(predicted - grasp[k])))
        e = np.array(errors[space]) * 100
        print(f"{args.scene} space={space:5s}: the taker's TCP at the grasp predicted to "
              f"{np.median(e):.2f} cm (median; max {e.max():.2f} cm; within 3 cm: "
              f"{np.mean(e <= 3.0):.0%}) over {args.held_out} held-out demonstrations, "
              f"{args.demos} to fit, {args.n_basis} bases", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
