"""How fast can one known-phase ``session.step`` be in numpy? Its floor against the dense update.

Issue: ``session.step`` (12 DOF x 15 bases, phase known) should be at least twice as fast as a
competent dense numpy Kalman update of all 180 weights (:func:`mixip.bench.dense_kalman_update`).
This script measures, interleaved in one process (rounds of each, median over rounds):

- ``dense``: that update;
- ``step``: ``session.step`` (validation, phase, whitened conditioning, the command with its
  covariance, monitors);
- ``floor``: the least a known-phase step must do, written as one function with none of
  the session's glue: the basis row, the whitening of the reading against the ones
  before it (:func:`mixip.noise.whiten_step`), one reading's conditioning of the 90
  observed weights through LAPACK/BLAS directly (the same calls as
  :meth:`mixip.gaussian.BlockPosterior.condition_reading`), and the command's mean only
  (no covariance, no validation, no pipeline).

The ratio ``dense / floor`` bounds what any step written with numpy calls can reach here: the
floor's cost is numpy's and f2py's per-call overhead far more than arithmetic.

    python benchmarks/step_floor.py --rounds 15
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

import mixip
from mixip.bench import _dense_h, dense_kalman_update
from mixip.datasets import synthetic_handover
from mixip.noise import whiten_step


def _floor_step(model: mixip.InteractionPrimitives):
    """The floor's step function and its reset, on the model's prior (one component)."""
    from scipy.linalg import blas, lapack

    potrf, trtri, gemm = lapack.dpotrf, lapack.dtrtri, blas.dgemm
    basis = model.basis_
    fitted = model.fitted_
    prior = fitted.observed_prior
    p, n = prior.n_dofs, prior.n_basis
    m = p * n
    gain, offset, _ = model._regression._point_form(n)
    gain, offset = gain[0], offset[0]
    rho, alpha = float(model.noise_correlation_), float(model.observation_noise_)
    white = float(model.noise_white_fraction_)
    state: dict = {}

    def reset() -> None:
        state.update(mean=prior.means[0], cov=prior.covs[0], whitening=None)

    def step(reading: np.ndarray, phase: float) -> np.ndarray:
        row = basis.row(phase)
        phi, z, _, state["whitening"] = whiten_step(row, reading, state["whitening"], rho,
                                                    white)
        mean, cov = state["mean"], state["cov"]
        cross = phi @ cov.reshape(p, n, m)
        innov = cross.reshape(p, p, n).dot(phi)
        innov.ravel()[::p + 1] += alpha
        chol = potrf(innov, lower=1, clean=1, overwrite_a=1)[0]
        inv_chol = trtri(chol, lower=1)[0]
        v = inv_chol.dot(cross)
        u = inv_chol.dot(z - mean.reshape(p, n).dot(phi))
        state["mean"] = mean = mean + u.dot(v)
        state["cov"] = gemm(-1.0, v.T, v.T, beta=1.0, c=cov.T, trans_b=1).T
        return offset.dot(row) + (row @ gain).dot(mean)            # the command's mean

    return step, reset


def main(argv: Sequence[str] | None = None) -> int:
    """Run the measurement; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--calls", type=int, default=500, help="calls per round and case")
    args = parser.parse_args(argv)
    data = synthetic_handover(50, rng=1)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=15).fit(
        data.demonstrations(range(40)))
    traj = data.trajectories[45]
    readings, phases = traj[:, :6].copy(), np.linspace(0.0, 1.0, len(traj))
    phi = model.basis_(np.array([0.4]))
    h = _dense_h(model, phi)
    z = traj[len(traj) * 2 // 5, :6]
    mu, cov = model.mixture_.means[0], model.mixture_.covariances[0]
    alpha = model.observation_noise_
    session = model.session()
    floor, floor_reset = _floor_step(model)

    def replay(step, reset) -> None:
        for i in range(args.calls):
            k = i % len(readings)
            if k == 0:
                reset()
            step(readings[k], phases[k])

    def dense() -> None:
        for _ in range(args.calls):
            dense_kalman_update(mu, cov, h, z, alpha)

    cases = {
        "dense": dense,
        "step": lambda: replay(lambda r, ph: session.step(r, phase=ph), session.reset),
        "floor": lambda: replay(floor, floor_reset),
    }
    # the floor computes the session's command: check it before timing it
    session.reset()
    floor_reset()
    for k in range(30):
        want = session.step(readings[k], phase=phases[k]).command
        np.testing.assert_allclose(floor(readings[k], phases[k]), want, rtol=1e-10,
                                   atol=1e-12)
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.rounds):
        for name, case in cases.items():
            t0 = time.perf_counter()
            case()
            times[name].append((time.perf_counter() - t0) / args.calls)
    dense = np.array(times["dense"])
    for name, values in times.items():
        values = np.array(values)
        print(f"{name:6s} {np.median(values) * 1e6:8.1f} us   dense / {name} "
              f"{np.median(dense / values):5.2f}x (median over {args.rounds} rounds)")
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
