"""Mixture benchmarks of ``mixip bench``.

Task recognition, hard vs soft prediction, update cost vs K, and responsibilities that stay
exact in hundreds of dimensions.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..datasets import synthetic_handover
from ..gaussian import BlockPosterior, LowRank
from ..interfaces import WeightMixture
from ..model import InteractionPrimitives
from . import BenchRow, median_time

__all__ = ["benchmark_rows", "ResponsibilityCase", "responsibility_case"]


class _KnownMixture:
    """A mixture estimator that returns a given mixture whatever the weights."""

    def __init__(self, mixture: WeightMixture) -> None:
        self.mixture = mixture

    def fit(self, weights: np.ndarray, *, labels: np.ndarray | None = None,
            rng: np.random.Generator | None = None) -> WeightMixture:
        """Return the given mixture (``weights`` only fix the dimension, which must match)."""
        if weights.shape[1] != self.mixture.means.shape[1]:
            raise ValueError(f"expected weights with {self.mixture.means.shape[1]} columns, "
                             f"got {weights.shape[1]}")
        return self.mixture

    def params(self) -> dict[str, Any]:
        """No parameters."""
        return {}


@dataclass(frozen=True)
class ResponsibilityCase:
    """Two Gaussian components and an observed prefix with known exact responsibilities.

    Attributes
    ----------
    model : InteractionPrimitives
        Fitted, with the two-component mixture over all weights.
    readings : ndarray, shape (T, P)
        The observed prefix.
    phases : ndarray, shape (T,)
        Its phases.
    exact : ndarray, shape (2,)
        Responsibilities from ``scipy.stats.multivariate_normal.logpdf`` of the stacked
        readings under each component, and ``logsumexp``.
    log_likelihoods : ndarray, shape (2,)
        ``log p(readings | k)`` from scipy.
    log10_det : float
        ``log10`` of the determinant of the readings' predictive covariance.
    """

    model: InteractionPrimitives
    readings: np.ndarray
    phases: np.ndarray
    exact: np.ndarray
    log_likelihoods: np.ndarray
    log10_det: float


def responsibility_case(n_basis: int = 40, n_readings: int = 40, target: float = 0.88,
                        seed: int = 0) -> ResponsibilityCase:
    """Build the case of DESIGN §3: an exact answer of ``[target, 1 - target]`` in high dimension.

    Two components with equal mixing weights share a random covariance over the
    ``12 * n_basis`` weights of the synthetic handover (6 observed DOFs: ``6 * n_basis``
    observed weights, 240 by default); the second mean is the first moved along a random
    direction, by the distance that makes ``p(k = 1 | readings)`` equal ``target``. The
    ``n_readings`` readings (phases 0 to 0.3) are drawn from the first component. The exact
    responsibilities are computed independently of mixip: a dense ``H``, scipy's Gaussian
    log density of the ``6 * n_readings`` stacked readings, and ``logsumexp``.

    Parameters
    ----------
    n_basis : int
        Basis functions per DOF.
    n_readings : int
        Readings in the prefix.
    target : float
        Exact responsibility of the first component, in (0.5, 1).
    seed : int
        Seed of the covariance, the means and the readings.

    Returns
    -------
    ResponsibilityCase
    """
    from scipy.special import logsumexp
    from scipy.stats import multivariate_normal

    if not 0.5 < target < 1:
        raise ValueError(f"target must be in (0.5, 1), got {target!r}")
    rng = np.random.default_rng(seed)
    demos = synthetic_handover(4, rng=seed).demonstrations()
    p, n_all, alpha = 6, 12 * n_basis, 1e-4
    a = rng.standard_normal((n_all, n_all)) / np.sqrt(n_all)
    cov = 0.05 * (a @ a.T + 0.1 * np.eye(n_all))
    mean = 0.5 * rng.standard_normal(n_all)
    step = rng.standard_normal(n_all)
    phases = np.linspace(0.0, 0.3, n_readings)

    def fitted(means: np.ndarray) -> InteractionPrimitives:
        k = means.shape[0]
        mixture = WeightMixture(np.full(k, 1.0 / k), means, np.repeat(cov[None], k, axis=0))
        return InteractionPrimitives(observed="leader", n_basis=n_basis,
                                     mixture=_KnownMixture(mixture),
                                     observation_noise=alpha).fit(demos)

    phis = fitted(mean[None]).basis_(phases)
    obs = np.arange(p * n_basis)                       # the leader's weights come first
    h = np.zeros((n_readings * p, p * n_basis))        # stacked readings, phase-major
    for t in range(n_readings):
        for d in range(p):
            h[t * p + d, d * n_basis:(d + 1) * n_basis] = phis[t]
    pred_cov = h @ cov[np.ix_(obs, obs)] @ h.T + alpha * np.eye(n_readings * p)
    z = rng.multivariate_normal(h @ mean[obs], pred_cov)
    # log p(z | 1) - log p(z | 2) = -s b + s^2 a / 2 for the second mean moved by s * step
    chol = np.linalg.cholesky(pred_cov)
    r = np.linalg.solve(chol, z - h @ mean[obs])
    g = np.linalg.solve(chol, h @ step[obs])
    aa, bb, gap = g @ g, r @ g, np.log(target / (1 - target))
    s = (bb + np.sqrt(bb * bb + 2 * aa * gap)) / aa
    means = np.stack([mean, mean + s * step])
    loglik = np.array([multivariate_normal(h @ m[obs], pred_cov).logpdf(z) for m in means])
    log_post = np.log(0.5) + loglik
    exact = np.exp(log_post - logsumexp(log_post))
    log10_det = float(np.linalg.slogdet(pred_cov)[1] / np.log(10))
    return ResponsibilityCase(fitted(means), z.reshape(n_readings, p), phases, exact, loglik,
                              log10_det)


def _responsibility_rows() -> list[BenchRow]:
    case = responsibility_case()
    n_obs = case.model.observed_prior_.means.shape[1]
    ours = case.model.condition(case.readings, phases=case.phases).responsibilities
    return [
        BenchRow(f"responsibilities in {n_obs} dims: max |mixip - exact|",
                 float(np.max(np.abs(ours - case.exact))), "", None,
                 "<= 1e-9 (exact: scipy logpdf + logsumexp)"),
        BenchRow("  p(k=1 | readings), mixip (baseline = exact)", float(ours[0]), "",
                 float(case.exact[0]), f"{case.exact[0]:.2f}, not 0.50"),
        BenchRow("  log10 det of the readings' predictive covariance",
                 case.log10_det, "", None, "< -308: a density-space det is 0.0"),
    ]


def _recognition(model: InteractionPrimitives, test, fraction: float) -> tuple[float, float]:
    """Accuracy of the most probable component against the labels, and RMSE."""
    comps, errs = [], []
    for traj in test.trajectories:
        ph = np.linspace(0.0, 1.0, len(traj))
        n = max(1, int(round(fraction * len(traj))))
        pred = model.predict(traj[:n, :6], phases=ph[:n], at=ph)
        comps.append(pred.component)
        errs.append(np.sqrt(np.mean((pred.mean - traj[:, 6:]) ** 2)))
    comps = np.array(comps)
    hits = sum(np.bincount(test.labels[comps == c]).max() for c in np.unique(comps))
    return hits / len(comps), float(np.mean(errs))


def benchmark_rows(repeats: int = 7, quick: bool = False,
                   say: Callable[[str], None] = lambda _m: None) -> list[BenchRow]:
    """Run the mixture cases (3-task synthetic handover, unlabelled training)."""
    say("mixtures: exact responsibilities in high dimension")
    rows = _responsibility_rows()
    say("mixtures: recognition and hard vs soft on the 3-task handover")
    train = synthetic_handover(60, n_tasks=3, rng=2)
    demos = train.demonstrations()
    from ..agents import DemonstrationSet

    unlabelled = DemonstrationSet(list(demos), demos.agents)
    test = synthetic_handover(30, n_tasks=3, rng=102)
    for name in ("gmm", "mppca"):
        t0 = time.perf_counter()
        soft = InteractionPrimitives(observed="leader", n_basis=15, mixture=name,
                                     random_state=0).fit(unlabelled)
        fit_s = time.perf_counter() - t0
        hard = InteractionPrimitives(observed="leader", n_basis=15, mixture=name,
                                     prediction="hard", random_state=0).fit(unlabelled)
        rows.append(BenchRow(f"{name}: components found by G-means (3 tasks)",
                             soft.mixture_.n_components, "", None, "3"))
        rows.append(BenchRow(f"{name}: fit 60 demos incl. G-means", fit_s * 1e3, "ms"))
        for frac in (0.1, 0.3, 0.5):
            acc, rmse_soft = _recognition(soft, test, frac)
            _, rmse_hard = _recognition(hard, test, frac)
            pct = int(frac * 100)
            rows.append(BenchRow(f"{name}: task recognition at {pct}% observed", acc * 100, "%",
                                 None, ">= 99 % at 30 %" if pct == 30 else ""))
            rows.append(BenchRow(f"{name}: RMSE soft at {pct}% (baseline = hard)", rmse_soft,
                                 "rad", rmse_hard, "soft <= hard"))
    say("mixtures: online update time vs number of components")
    rng = np.random.default_rng(0)
    p, n = 6, 15
    m = p * n
    a = rng.standard_normal((m, m))
    cov = a @ a.T / m + 0.1 * np.eye(m)
    phi = np.exp(-((0.4 - np.linspace(0, 1, n)) ** 2) / (2 / (n - 1) ** 2))
    z = rng.standard_normal(p)
    base = None
    for k in (1, 2, 5, 8):
        post = BlockPosterior(rng.standard_normal((k, m)), np.repeat(cov[None], k, axis=0),
                              np.full(k, -np.log(k)), p)
        t = median_time(lambda post=post: post.condition_reading(phi, z, 1e-3),
                        repeats=repeats)
        base = t if base is None else base
        rows.append(BenchRow(f"update with K={k} components (12 DOF x 15 bases)", t * 1e6, "us",
                             None, "K=5 <= 5x K=1" if k == 5 else ""))
        if k > 1:
            rows.append(BenchRow(f"  K={k} / K=1 update time", t / base, "x"))
    rows += _update_vs_dofs_rows(repeats)
    say("mixtures: batch conditioning with the low-rank (PPCA) form")
    return rows + _low_rank_rows(repeats)


def _update_vs_dofs_rows(repeats: int) -> list[BenchRow]:
    """One online update with K = 1 and K = 5 components as the observed DOFs grow."""
    rng = np.random.default_rng(1)
    n = 15
    phi = np.exp(-((0.4 - np.linspace(0, 1, n)) ** 2) / (2 / (n - 1) ** 2))
    rows = []
    for p in (3, 12, 24):
        m = p * n
        a = rng.standard_normal((m, m))
        cov = a @ a.T / m + 0.1 * np.eye(m)
        z = rng.standard_normal(p)
        for k in (1, 5):
            post = BlockPosterior(rng.standard_normal((k, m)), np.repeat(cov[None], k, axis=0),
                                  np.full(k, -np.log(k)), p)
            t = median_time(lambda post=post, z=z: post.condition_reading(phi, z, 1e-3),
                            repeats=repeats)
            rows.append(BenchRow(f"update with K={k}, {p} observed DOF x {n} bases", t * 1e6,
                                 "us"))
    return rows


def _low_rank_rows(repeats: int) -> list[BenchRow]:
    """Batch conditioning of one PPCA component, low-rank form vs dense, as ``M`` grows.

    ``Sigma = diag(noise) + F F^T`` with ``L = 10`` factors, 100 readings of ``P`` DOFs with
    20 bases each (``M = 20 P``); the baseline is the same call on the dense covariance.
    """
    rng = np.random.default_rng(5)
    n, latent, steps = 20, 10, 100
    phis = np.exp(-((np.linspace(0, 0.6, steps)[:, None] - np.linspace(0, 1, n)) ** 2)
                  / (2 / (n - 1) ** 2))
    rows = []
    for p in (6, 20):
        m = p * n
        form = LowRank(rng.uniform(0.01, 0.1, (1, m)), rng.standard_normal((1, m, latent)))
        mean = rng.standard_normal((1, m))
        readings = rng.standard_normal((steps, p))
        fast = BlockPosterior(mean, form.dense(), np.zeros(1), p, low_rank=form)
        dense = BlockPosterior(mean, form.dense(), np.zeros(1), p)
        t_fast = median_time(lambda b=fast, r=readings: b.condition_batch(phis, r, 1e-3),
                             repeats=repeats)
        t_dense = median_time(lambda b=dense, r=readings: b.condition_batch(phis, r, 1e-3),
                              repeats=repeats)
        rows.append(BenchRow(f"PPCA batch conditioning, M = {m} weights, L = {latent}",
                             t_fast * 1e3, "ms", t_dense * 1e3, "baseline = dense covariance"))
    return rows
