"""Weight-distribution estimators: one Gaussian over the weights (eq. 3.5-3.7).

With ``labels`` the estimator is supervised: one Gaussian per task label, mixing
proportions the label frequencies.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mixip.hookspecs import hookimpl
from mixip.interfaces import WeightMixture
from mixip.regularisation import check_floor, regularised_covariance, resolved_floor

__all__ = ["GaussianWeights"]


class GaussianWeights:
    """One Gaussian over the weights (eq. 3.5-3.7); one per task label when labels are given.

    Parameters
    ----------
    covariance_floor : "cv" or float
        Relative diagonal floor of :func:`mixip.regularisation.regularised_covariance`.
        ``"cv"`` (default): chosen by :meth:`InteractionPrimitives.fit
        <mixip.InteractionPrimitives.fit>` from the data, by cross-validated prediction
        error (:func:`mixip.regularisation.cross_validated_regularisation`); fitted on its own,
        ``"cv"`` uses :data:`mixip.regularisation.FALLBACK_FLOOR`.
    """

    def __init__(self, covariance_floor: str | float = "cv") -> None:
        self.covariance_floor = check_floor(covariance_floor)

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
        floor = resolved_floor(self.covariance_floor)
        covs = np.array([regularised_covariance(weights[idx], floor)
                         for idx in groups])                                          # eq. 3.7
        alphas = np.array([len(idx) for idx in groups], dtype=float) / len(weights)
        return WeightMixture(alphas, means, covs)


@hookimpl
def mixip_register_mixtures(registry) -> None:
    """Register the built-in weight distributions (this module is the template of the kind)."""
    from .mixture_models import GaussianMixtureWeights, MPPCAWeights  # they import this one

    registry.add("gaussian", GaussianWeights,
                 description="one Gaussian over the weights (one per task label if given)")
    registry.add("gmm", GaussianMixtureWeights,
                 description="Gaussian mixture over the weights by EM (Algorithm 1)")
    registry.add("mppca", MPPCAWeights,
                 description="mixture of probabilistic PCA over the weights (Algorithm 3)")
