"""Weight-distribution estimators: one Gaussian over the weights (eq. 3.5-3.7).

With ``labels`` the estimator is supervised: one Gaussian per task label, mixing
proportions the label frequencies.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mixip.hookspecs import hookimpl
from mixip.interfaces import WeightMixture
from mixip.validation import check_positive_float

__all__ = ["GaussianWeights", "regularised_covariance"]


def regularised_covariance(weights: np.ndarray, floor: float) -> np.ndarray:
    """Sample covariance of the rows of ``weights`` with a relative diagonal floor.

    ``Sigma = S + floor * diag(S) + eps I`` where ``S`` is the unbiased sample covariance
    (eq. 3.7) and ``eps = 1e-10 * mean(diag(S))``. With fewer demonstrations than weights
    ``S`` is singular (rank <= n_demos - 1); the floor, proportional to each weight's own
    variance, makes it positive definite without mixing the scales of different DOFs and
    keeps the posterior from being over-confident outside the span of the demonstrations.

    Parameters
    ----------
    weights : ndarray, shape (n_demos, n_weights)
    floor : float
        Relative diagonal floor (>= 0).

    Returns
    -------
    ndarray, shape (n_weights, n_weights)
    """
    n = weights.shape[0]
    dev = weights - weights.mean(axis=0)
    cov = dev.T @ dev / max(n - 1, 1)
    diag = np.diag(cov).copy()
    eps = 1e-10 * max(float(diag.mean()), 1e-300)
    cov[np.diag_indices_from(cov)] += floor * diag + eps
    return cov


class GaussianWeights:
    """One Gaussian over the weights (eq. 3.5-3.7); one per task label when labels are given.

    Parameters
    ----------
    covariance_floor : float
        Relative diagonal floor of :func:`regularised_covariance`.
    """

    def __init__(self, covariance_floor: float = 0.05) -> None:
        self.covariance_floor = check_positive_float(covariance_floor, "covariance_floor",
                                                     allow_zero=True)

    def params(self) -> dict[str, Any]:
        """Keyword arguments that rebuild this estimator."""
        return {"covariance_floor": self.covariance_floor}

    def fit(self, weights: np.ndarray, *, labels: np.ndarray | None = None,
            rng: np.random.Generator | None = None) -> WeightMixture:
        """Fit the mixture; ``weights`` has shape ``(n_demos, n_weights)``."""
        groups = [np.arange(len(weights))] if labels is None else [
            np.flatnonzero(labels == lab) for lab in np.unique(labels)]
        for lab, idx in zip(np.unique(labels) if labels is not None else [None], groups,
                            strict=True):
            if len(idx) < 2:
                raise ValueError(f"task label {lab} has {len(idx)} demonstration; each task "
                                 f"needs at least 2 to estimate a covariance")
        means = np.array([weights[idx].mean(axis=0) for idx in groups])            # eq. 3.6
        covs = np.array([regularised_covariance(weights[idx], self.covariance_floor)
                         for idx in groups])                                          # eq. 3.7
        alphas = np.array([len(idx) for idx in groups], dtype=float) / len(weights)
        return WeightMixture(alphas, means, covs)


@hookimpl
def mixip_register_mixtures(registry) -> None:
    """Register the built-in weight distributions."""
    registry.add("gaussian", GaussianWeights,
                 description="one Gaussian over the weights (one per task label if given)")
