"""Closed-loop success of models fitted on recorded expert demonstrations, per scene.

For each scene: record ``--demos`` expert demonstrations (seed ``--seed``), fit one model
per phase estimator (the true phase, ``particle``, ``bip``), and run ``--episodes`` held-out
closed-loop episodes each (evaluation seeds, disjoint from the recording's). Prints one
line per (scene, phase) and, with ``--json``, writes every figure and episode row.

    python benchmarks/simulators.py --episodes 100 --demos 60
    python benchmarks/simulators.py --scenes handover --phases known --episodes 10
    python benchmarks/simulators.py --speedup --demos 20 --episodes 20
    python benchmarks/simulators.py --scenes handover --space joint   # the joint angles
    python benchmarks/simulators.py --scenes handover-tools --phases bip bip:prune=None

A phase ``NAME:KEY=VALUE[:KEY=VALUE...]`` passes ``phase_params`` to the estimator (values
read as Python literals).

``--jobs N`` records and evaluates on N processes (the results are the same); ``--speedup``
instead times recording and evaluation on ``n_jobs=1`` and on every core, in the same run,
and prints the ratio.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence

import mixip
import mixip.simulators as sim
from mixip.simulators.cli import scene_param

MIXTURES = {"handover": "gaussian", "handover-tools": "gmm", "high-five": "gaussian",
            "mobile-meet": "gaussian", "brigade": "gaussian"}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", nargs="+", default=list(MIXTURES), choices=list(MIXTURES))
    parser.add_argument("--phases", nargs="+", default=["known", "particle", "bip"])
    parser.add_argument("--demos", type=int, default=60)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--n-basis", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=None,
                        help="episodes on this many processes (-1: every core)")
    parser.add_argument("--speedup", action="store_true",
                        help="time recording and evaluation serially and on every core")
    parser.add_argument("--space", choices=["task", "joint"], default=None,
                        help="the handover scenes' DOFs (default: the scenes' own, task)")
    parser.add_argument("--json", help="write the results to this file")
    args = parser.parse_args(argv)
    if args.speedup:
        return speedup(args)
    results = []
    for name in args.scenes:
        start = time.perf_counter()
        params = {"space": args.space} if args.space and name.startswith("handover") else {}
        demos = sim.record(name, n=args.demos, seed=args.seed, n_jobs=args.jobs, **params)
        print(f"{name}: recorded {len(demos)} demonstrations in "
              f"{time.perf_counter() - start:.0f} s", flush=True)
        for spec in args.phases:
            phase, *pairs = spec.split(":")
            model = mixip.InteractionPrimitives(
                observed=demos.agents[0].name, n_basis=args.n_basis, phase=phase,
                phase_params=dict(scene_param(pair) for pair in pairs),
                mixture=MIXTURES[name], random_state=args.seed).fit(demos)
            result = sim.evaluate(name, model, episodes=args.episodes, seed=args.seed,
                                  known_phase=phase == "known", n_jobs=args.jobs, **params)
            dropped = sum(r["dropped"] for r in result["episodes"])
            print(f"{name:15s} phase {spec:9s} success {result['success_rate']:6.1%}  "
                  f"dropped {dropped:3d}  handover distance "
                  f"{result['mean_handover_distance'] * 100:5.2f} cm  realtime "
                  f"x{result['realtime_factor']:5.1f}  {result['control_rate_hz']:6.0f} "
                  f"ticks/s  ({args.episodes} episodes, {args.demos} demos)", flush=True)
            results.append({"scene": name, **params, "phase": spec, "mixture": MIXTURES[name],
                            "demos": args.demos, "n_basis": args.n_basis, **result})
    if args.json:
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump(results, out, indent=1,
                      default=lambda v: None if isinstance(v, float) and math.isnan(v) else v)
    return 0


def speedup(args: argparse.Namespace, repeats: int = 3) -> int:
    """Median wall time of recording and of evaluation, ``n_jobs=1`` against ``-1``."""
    from statistics import median

    from joblib import cpu_count

    def timed(job) -> float:
        start = time.perf_counter()
        job()
        return time.perf_counter() - start

    for name in args.scenes:
        demos = sim.record(name, n=args.demos, seed=args.seed)
        model = mixip.InteractionPrimitives(observed=demos.agents[0].name,
                                            n_basis=args.n_basis, mixture=MIXTURES[name],
                                            random_state=args.seed).fit(demos)
        jobs = {"record": lambda n_jobs, name=name: sim.record(
                    name, n=args.demos, seed=args.seed, n_jobs=n_jobs),
                "evaluate": lambda n_jobs, name=name, model=model: sim.evaluate(
                    name, model, episodes=args.episodes, seed=args.seed, known_phase=True,
                    n_jobs=n_jobs)}
        for what, job in jobs.items():
            job(-1)                                   # start the worker processes once
            serial, parallel = [], []
            for _ in range(repeats):                  # interleaved: same load on both
                serial.append(timed(lambda j=job: j(1)))
                parallel.append(timed(lambda j=job: j(-1)))
            count = args.demos if what == "record" else args.episodes
            print(f"{name:15s} {what:8s} {count} episodes: n_jobs=1 {median(serial):6.1f} s, "
                  f"n_jobs=-1 ({cpu_count()} cores) {median(parallel):6.1f} s, speed-up "
                  f"x{median(serial) / median(parallel):.2f} (medians of {repeats})",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
