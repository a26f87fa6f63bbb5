"""The least error any phase estimator can reach on the benchmark family.

The benchmark family (:mod:`mixip.family`) is drawn from a generator whose every random
choice is known: a latent goal, a start pose, a length, rests, a pause, a velocity skew, a
reaction delay and the sensor noise. The *ideal observer* is the Bayesian posterior under
that generator itself, given the observed arm's prefix: its posterior mean of the
controlled arm's remaining trajectory has the least expected squared error that any
predictor of the prefix can have (a library's model of the weights, its basis and its
phase estimator can only do worse, or equal). Comparing it with mixip's true-phase oracle
tells which of the phase-estimation targets can be met at all: where the ideal observer,
not knowing the phase, is more than ``r`` times mixip's true-phase RMSE, no phase
estimator can be within ``r`` of that oracle.

How the posterior is computed (exact up to the quadratures noted):

* The leader's clock ``theta`` (its length ``T``, start rest, end rest, pause, velocity
  skew) is enumerated with its prior probabilities. Lengths and rests are integers and
  enumerated exactly; the skew exponent (``U(0.6, 1.6)``) is a 41-point midpoint rule.
* Given ``theta`` the progress ``s_t`` of every prefix reading is known and a reading is
  linear in the start pose ``delta`` and the latent goal ``x``:
  ``z_t - r = (1 - s_t) delta + s_t A x + eps_t``. The start pose (Gaussian, 0.02 rad)
  and the sensor noise are integrated in closed form (Sherman-Morrison per joint).
* The goal's prior (a uniform cube times a uniform amplitude) is not Gaussian: the
  Gaussian with its moments is integrated in closed form, and the posterior under the true
  prior is reached by importance sampling from that Gaussian posterior (``n_samples``
  draws, common to every ``theta``), with the exact density of ``x = a u``.
* The follower's remaining rows are predicted as the posterior mean of
  ``r_F + s_F(t) g(x)``, with its reaction delay (``U(0, 0.2)``) a 40-point midpoint rule.

Two predictions are scored: ``ideal unknown`` (the clock marginalised: the phase is not
known; its posterior mean phase is scored too, and the runs where it is more than
:data:`LOST` off are counted) and ``ideal known T`` (the length given, which is what the
true phase tells; the rests, pause and skew still marginalised). Both beside mixip's
true-phase oracle (the model ``benchmarks/peers.py`` fits), on the same held-out
demonstrations, with the observed fractions of ``benchmarks/peers.py``.

Run ``python benchmarks/ideal_observer.py --help`` for the options.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

import mixip
import mixip.family
from mixip.family import FAMILY, _arms, _profile

FRACTIONS = (0.3, 0.5, 0.8)
N_BASIS = 15
START_STD = 0.02
N_SKEW = 41
N_DELAY = 40
#: a phase error above this loses the phase (the issue's criterion)
LOST = 0.2
#: theta whose log posterior is this far below the best are dropped (weight < 1e-13)
LOG_CUT = 30.0


def _defaults(settings: dict[str, Any]) -> dict[str, Any]:
    out = {"lengths": (100, 200), "profile": "min-jerk", "follower": "nonlinear",
           "amplitude": (0.8, 1.2), "rest_start": 0.0, "rest_end": 0.0, "pause": 0.0,
           "max_delay": 0.2, "noise_std": 0.01}
    out.update(settings)
    return out


def _floor_probabilities(fraction: float, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Values and probabilities of ``int(U(0, fraction) * n_steps)``."""
    if fraction == 0.0:
        return np.zeros(1, dtype=int), np.ones(1)
    top = fraction * n_steps
    values = np.arange(int(math.ceil(top)))
    lengths = np.minimum(values + 1.0, top) - values
    return values, lengths / top


def clocks(settings: dict[str, Any]) -> dict[str, np.ndarray]:
    """Every leader clock ``theta`` of a family member with its log prior.

    Returns
    -------
    dict
        ``T``, ``rest0``, ``rest1``, ``pause`` (int arrays), ``exponent`` (float) and
        ``log_prior``, all of shape ``(n_theta,)``.
    """
    s = _defaults(settings)
    lo, hi = s["lengths"]
    if s["profile"] == "skewed":
        exps = 0.6 + (np.arange(N_SKEW) + 0.5) / N_SKEW
    else:
        exps = np.ones(1)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in
                                         ("T", "rest0", "rest1", "pause", "exponent", "lp")}
    for t in range(lo, hi + 1):
        r0, p0 = _floor_probabilities(s["rest_start"], t)
        r1, p1 = _floor_probabilities(s["rest_end"], t)
        pl, pp = _floor_probabilities(s["pause"], t)
        g0, g1, g2, g3 = np.meshgrid(r0, r1, pl, exps, indexing="ij")
        lp = (np.log(p0)[:, None, None, None] + np.log(p1)[None, :, None, None]
              + np.log(pp)[None, None, :, None] - math.log(exps.size)
              - math.log(hi - lo + 1))
        lp = np.broadcast_to(lp, g0.shape)
        rows["T"].append(np.full(g0.size, t))
        rows["rest0"].append(g0.ravel())
        rows["rest1"].append(g1.ravel())
        rows["pause"].append(g2.ravel())
        rows["exponent"].append(g3.ravel())
        rows["lp"].append(lp.ravel())
    out = {k: np.concatenate(v) for k, v in rows.items()}
    out["log_prior"] = out.pop("lp")
    return out


def movement_time(theta: dict[str, np.ndarray], t: np.ndarray) -> np.ndarray:
    """The leader's movement time ``u`` at sample indices ``t``, ``(n_theta, len(t))``.

    One row per clock: the vectorised form of ``mixip.family._movement_clock``.
    """
    r0 = theta["rest0"][:, None]
    pl = theta["pause"][:, None]
    moving = np.maximum(theta["T"] - theta["rest0"] - theta["rest1"] - theta["pause"], 2)
    moving = moving[:, None]
    half = moving // 2
    denom = moving - 1.0
    t = t[None, :]
    u = np.where(t < r0 + half, (t - r0) / denom, (t - r0 - pl) / denom)
    u = np.where((t >= r0 + half) & (t < r0 + half + pl), half / denom, u)
    u = np.where(t < r0, 0.0, u)
    return np.where(t >= r0 + pl + moving, 1.0, u)


def _goal_log_density(x: np.ndarray, amplitude: tuple[float, float]) -> np.ndarray:
    """Log density of ``x = a u``, ``u ~ U([-1, 1]^3)``, ``a ~ U(lo, hi)``; ``x`` (..., 3)."""
    lo, hi = amplitude
    m = np.maximum(np.abs(x).max(axis=-1), lo)
    with np.errstate(divide="ignore"):
        dens = (1.0 / m**2 - 1.0 / hi**2) / (16.0 * (hi - lo))
        return np.where(m < hi, np.log(np.maximum(dens, 0.0)), -np.inf)


class IdealObserver:
    """The posterior of one family member's generator given a leader prefix.

    Attributes
    ----------
    phase, phase_std : float
        After :meth:`predict`: the posterior mean and std of the last prefix reading's
        phase ``(n - 1) / (T - 1)``.
    """

    def __init__(self, settings: dict[str, Any], n_samples: int = 256, seed: int = 0) -> None:
        self.s = _defaults(settings)
        self.theta = clocks(settings)
        rest_l, rest_f, a_map, b_map, c_map = _arms(6)
        self.rest_l, self.rest_f = rest_l, rest_f
        self.a_map, self.b_map, self.c_map = a_map, b_map, c_map
        lo, hi = self.s["amplitude"]
        self.var_x = (hi**3 - lo**3) / (3.0 * (hi - lo)) / 3.0
        self.xi = np.random.default_rng(seed).standard_normal((n_samples, 3))
        self.delays = self.s["max_delay"] * (np.arange(N_DELAY) + 0.5) / N_DELAY

    def _progress(self, theta: dict[str, np.ndarray], t: np.ndarray) -> np.ndarray:
        u = movement_time(theta, t)
        out = np.empty_like(u)
        for e in np.unique(theta["exponent"]):
            rows = theta["exponent"] == e
            out[rows] = _profile(u[rows], self.s["profile"], float(e))
        return out

    def _follower_progress(self, theta: dict[str, np.ndarray], t: np.ndarray) -> np.ndarray:
        """``E_delay[s_F(t)]`` for every clock, ``(n_theta, len(t))``."""
        u = movement_time(theta, t)
        out = np.zeros_like(u)
        for d in self.delays:
            ud = (u - d) / (1.0 - d)
            for e in np.unique(theta["exponent"]):
                rows = theta["exponent"] == e
                out[rows] += _profile(ud[rows], self.s["profile"], float(e))
        return out / self.delays.size

    def predict(self, prefix: np.ndarray, rows: np.ndarray, known_length: int | None = None
                ) -> np.ndarray:
        """Posterior mean of the follower at sample indices ``rows``, ``(len(rows), 6)``.

        Parameters
        ----------
        prefix : ndarray, shape (n, 6)
            The leader's first ``n`` readings.
        rows : ndarray of int
            Sample indices to predict.
        known_length : int, optional
            Condition on the demonstration's length (the true phase's information).
        """
        theta = self.theta
        if known_length is not None:
            keep = theta["T"] == known_length
            theta = {k: v[keep] for k, v in theta.items()}
        n = prefix.shape[0]
        sigma2 = self.s["noise_std"] ** 2
        sd2 = START_STD**2
        y = prefix - self.rest_l                                        # (n, 6)
        s = self._progress(theta, np.arange(n))                         # (H, n)
        s1, s2 = s.sum(axis=1), np.einsum("ht,ht->h", s, s)
        ys = s @ y                                                      # (H, 6)
        y1, yy = y.sum(axis=0), np.einsum("tj,tj->j", y, y)             # (6,)
        cc = n - 2.0 * s1 + s2
        sc = s1 - s2
        cy = y1[None, :] - ys
        kappa = sd2 / (sigma2 + sd2 * cc)                               # (H,)
        ss = (s2 - kappa * sc * sc) / sigma2
        sy = (ys - kappa[:, None] * sc[:, None] * cy) / sigma2          # (H, 6)
        yq = (yy[None, :] - kappa[:, None] * cy * cy) / sigma2          # (H, 6)
        logdet_c = n * math.log(sigma2) + np.log1p(sd2 * cc / sigma2)
        ata = self.a_map.T @ self.a_map                                 # (3, 3)
        lam = np.eye(3) / self.var_x + ss[:, None, None] * ata          # (H, 3, 3)
        b = sy @ self.a_map                                             # (H, 3)
        lam_chol = np.linalg.cholesky(lam)
        mu = np.linalg.solve(lam, b[..., None])[..., 0]
        log_ml = (-0.5 * yq.sum(axis=1) + 0.5 * np.einsum("hi,hi->h", b, mu)
                  - np.log(np.diagonal(lam_chol, axis1=1, axis2=2)).sum(axis=1)
                  - 1.5 * math.log(self.var_x) - 3.0 * logdet_c)
        logw = theta["log_prior"] + log_ml
        keep = logw > logw.max() - LOG_CUT
        theta = {k: v[keep] for k, v in theta.items()}
        logw, mu, lam_chol = logw[keep], mu[keep], lam_chol[keep]
        # samples of the Gaussian posterior: x = mu + L^-T xi (Lambda = L L^T)
        z = np.linalg.solve(np.swapaxes(lam_chol, 1, 2)[:, None], self.xi[None, :, :, None])
        x = mu[:, None, :] + z[..., 0]                                  # (H, S, 3)
        log_gauss_prior = -0.5 * np.sum(x * x, axis=2) / self.var_x
        log_true = _goal_log_density(x, self.s["amplitude"])
        log_r = log_true - log_gauss_prior                              # up to constants
        log_r_max = np.max(log_r, axis=1, keepdims=True)
        finite = np.isfinite(log_r_max[:, 0])
        r = np.zeros_like(log_r)
        r[finite] = np.exp(log_r[finite] - log_r_max[finite])
        r_sum = r.sum(axis=1)
        logw = np.where(finite & (r_sum > 0), logw + log_r_max[:, 0]
                        + np.log(np.maximum(r_sum, 1e-300)), -np.inf)
        goal = x @ self.b_map.T                                         # (H, S, 6)
        if self.s["follower"] == "nonlinear":
            goal = goal + 0.1 * np.sin(x @ self.c_map.T)
        with np.errstate(invalid="ignore"):
            g_mean = np.einsum("hs,hsj->hj", r, goal) / r_sum[:, None]
        w = np.exp(logw - logw.max())
        w /= w.sum()
        used = w > 0
        theta = {k: v[used] for k, v in theta.items()}
        phase = (n - 1) / (theta["T"] - 1.0)
        self.phase = float(w[used] @ phase)
        self.phase_std = float(np.sqrt(max(w[used] @ (phase - self.phase) ** 2, 0.0)))
        sf = self._follower_progress(theta, np.asarray(rows))          # (H', R)
        return self.rest_f + np.einsum("h,hr,hj->rj", w[used], sf, g_mean[used])


def run(names: Sequence[str], n_test: int, n_samples: int, say=print) -> dict[str, Any]:
    """Score the ideal observer and mixip's true-phase oracle on family members."""
    result = {}
    for member in mixip.family.benchmark_family(list(names), n_test=n_test):
        model = mixip.InteractionPrimitives(observed="leader", n_basis=N_BASIS).fit(
            member.train)
        obs = IdealObserver(member.settings, n_samples=n_samples)
        scores: dict[str, list[list[float]]] = {"mixip known": [], "ideal known T": [],
                                                "ideal unknown": []}
        phase_errors: list[list[float]] = []
        for traj in member.test:
            t_len = len(traj)
            truth = np.linspace(0.0, 1.0, t_len)
            stops = [max(1, int(round(f * t_len))) for f in FRACTIONS]
            row: dict[str, list[float]] = {k: [] for k in scores}
            perr = []
            for n in stops:
                target = traj[n:, 6:]
                rows = np.arange(n, t_len)
                pred = model.predict(traj[:n, :6], phases=truth[:n], at=truth).mean[n:]
                preds = {"mixip known": pred,
                         "ideal known T": obs.predict(traj[:n, :6], rows, t_len),
                         "ideal unknown": obs.predict(traj[:n, :6], rows)}
                perr.append(abs(obs.phase - truth[n - 1]))
                for k, p in preds.items():
                    row[k].append(float(np.sqrt(np.mean((p - target) ** 2))))
            for k in scores:
                scores[k].append(row[k])
            phase_errors.append(perr)
        med = {k: np.median(np.array(v), axis=0) for k, v in scores.items()}
        result[member.name] = {k: v.tolist() for k, v in med.items()}
        result[member.name]["per_demo"] = scores
        result[member.name]["phase_error_mean"] = np.mean(phase_errors, axis=0).tolist()
        result[member.name]["phase_errors"] = phase_errors
        lost = (np.array(phase_errors) > LOST).sum(axis=0)
        result[member.name]["lost"] = lost.tolist()
        ref = med["mixip known"]
        say(f"{member.name:16s} " + "  ".join(
            f"{k} " + " ".join(f"{a:.4f}" for a in med[k]) for k in scores))
        say(f"{'':16s} ideal unknown / mixip known: "
            + " ".join(f"{a / b:.3f}" for a, b in zip(med["ideal unknown"], ref, strict=True))
            + "   ideal known T / mixip known: "
            + " ".join(f"{a / b:.3f}" for a, b in zip(med["ideal known T"], ref, strict=True))
            + "   ideal phase error: " + " ".join(
                f"{e:.3f}" for e in result[member.name]["phase_error_mean"])
            + f"   runs with a phase error > {LOST}: " + " ".join(str(v) for v in lost))
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python benchmarks/ideal_observer.py [--sets ...] [--n-test N]``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sets", default=",".join(FAMILY),
                        help="comma list of family members (default: all)")
    parser.add_argument("--n-test", type=int, default=20,
                        help="held-out demonstrations per member (default 20)")
    parser.add_argument("--samples", type=int, default=256,
                        help="importance samples of the goal per clock (default 256)")
    parser.add_argument("--json", help="write every number here")
    args = parser.parse_args(argv)
    result = run(args.sets.split(","), args.n_test, args.samples)
    if args.json:
        with open(args.json, "x") as fh:
            json.dump(result, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
