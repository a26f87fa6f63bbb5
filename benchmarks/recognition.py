"""Supervised task recognition against the dense reference, over several training sets.

The hard case of ``tests/test_recognition.py`` (two agents of 24 DOFs, 4 overlapping tasks,
10 demonstrations per task, 6 bases) with training seeds ``1 .. --seeds`` and, per training
set, ``--held-out`` demonstrations per task (seeds ``101 ..``). Per training set it prints
the accuracy of mixip (supervised, defaults) and of the reference (per task: full sample
covariance plus a small ridge, the exact prefix likelihood with the model's noise) at 30 /
50 / 80 % observed, then the points where mixip is at least as good and the mean
difference. With 40 held-out demonstrations one demonstration is 2.5 points: use many.

    python benchmarks/recognition.py --seeds 6 --held-out 60
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

import mixip

TESTS = Path(__file__).resolve().parents[1] / "tests" / "test_recognition.py"


def _reference_module():
    """``tests/test_recognition.py`` (its data, reference and scoring), as a module."""
    spec = importlib.util.spec_from_file_location("mixip_recognition_reference", TESTS)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=6, help="training sets (seeds 1..N)")
    parser.add_argument("--held-out", type=int, default=60,
                        help="held-out demonstrations per task and training set")
    args = parser.parse_args(argv)
    if not TESTS.exists():
        print(f"needs the repository's tests folder ({TESTS} is missing)", file=sys.stderr)
        return 2
    ref = _reference_module()
    diffs = []
    with threadpool_limits(limits=1, user_api="blas"):
        for seed in range(1, args.seeds + 1):
            train, labels, agents = ref.overlapping_reaches(10, rng=seed)
            test, test_labels, _ = ref.overlapping_reaches(args.held_out, rng=100 + seed)
            model = mixip.InteractionPrimitives("leader", n_basis=ref.N_BASIS).fit(
                mixip.DemonstrationSet(train, agents), labels=labels)
            dense = ref.DenseReference(model.basis_, train, labels, 24,
                                       model.observation_noise_)
            ours = ref.model_accuracy(model, test, test_labels,
                                      dict(enumerate(np.unique(labels))))
            theirs = ref.reference_accuracy(dense, test, test_labels)
            diffs.append(ours - theirs)
            print(f"training seed {seed}: mixip {np.round(ours, 3)}  reference "
                  f"{np.round(theirs, 3)}  (floor {model.covariance_floor_}, noise scale "
                  f"{model.noise_scale_}, correlation {model.noise_correlation_})", flush=True)
    diffs = np.array(diffs)
    print(f"mixip at least as good at {int(np.sum(diffs >= 0))} of {diffs.size} points; "
          f"mean difference at 30 / 50 / 80 %: {np.round(diffs.mean(axis=0), 3)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
