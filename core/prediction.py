"""The result of a prediction: a (mixture of) Gaussian trajectory distribution(s)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .validation import as_generator, check_int

__all__ = ["Prediction"]


def _psd_sqrt(cov: np.ndarray) -> np.ndarray:
    """A matrix ``S`` with ``S S^T = cov`` for a symmetric PSD ``cov`` (clipped eigh)."""
    vals, vecs = np.linalg.eigh(cov)
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


@dataclass(frozen=True)
class Prediction:
    """Predicted trajectory of the controlled agents.

    Attributes
    ----------
    at : ndarray, shape (n_at,)
        Phases of the prediction.
    mean : ndarray, shape (n_at, Q)
        Predicted mean of the controlled DOFs (noise-free trajectory).
    cov : ndarray, shape (n_at, Q, Q)
        Predicted covariance of the controlled DOFs at each phase (noise-free).
    phase : float
        Phase of the last observed reading (``nan`` when nothing was observed).
    responsibilities : ndarray, shape (K,)
        Posterior over the mixture components given the observation.
    component_means : ndarray, shape (K, n_at, Q)
        Prediction of each component.
    component_covs : ndarray, shape (K, n_at, Q, Q)
    weight_means : ndarray, shape (K, Q * N)
        Posterior means of the controlled agents' weights.
    weight_covs : ndarray, shape (K, Q * N, Q * N)
    basis_rows : ndarray, shape (n_at, N)
        Basis rows at ``at``.
    observation_noise : ndarray, shape (Q,)
        Noise variance of each controlled DOF's readings about its trajectory (the model's
        ``reading_noise_``); add it to the diagonal of ``cov`` for the spread of readings.
    mode : str
        ``"soft"`` (mixture of the conditioned components, moment matched) or ``"hard"``
        (the most probable component only).
    dof_names : tuple of str
        ``"agent[i]"`` name of each controlled DOF.
    """

    at: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    phase: float
    responsibilities: np.ndarray
    component_means: np.ndarray
    component_covs: np.ndarray
    weight_means: np.ndarray
    weight_covs: np.ndarray
    basis_rows: np.ndarray
    observation_noise: np.ndarray
    mode: str
    dof_names: tuple[str, ...]

    @property
    def component(self) -> int:
        """Index of the most probable component (the thesis's ``assign_cluster``)."""
        return int(np.argmax(self.responsibilities))

    def std(self, *, include_noise: bool = False) -> np.ndarray:
        """Standard deviation of each controlled DOF, shape ``(n_at, Q)``."""
        var = np.diagonal(self.cov, axis1=1, axis2=2).copy()
        if include_noise:
            var = var + self.observation_noise
        return np.sqrt(np.clip(var, 0.0, None))

    def band(self, z: float = 1.959963984540054, *,
             include_noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds ``mean -/+ z std``, each shape ``(n_at, Q)``.

        With ``include_noise`` (default) the band is for readings (posterior variance plus
        observation noise), the one whose coverage of held-out data is calibrated.
        """
        s = self.std(include_noise=include_noise)
        return self.mean - z * s, self.mean + z * s

    def sample(self, n: int = 1, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Draw trajectories of the controlled DOFs from the posterior (thesis fig. 3.4).

        Weights are drawn from the conditioned distribution ``N(mu_w+, Sigma_w+)`` of a
        component (drawn by responsibility in ``"soft"`` mode, the most probable one in
        ``"hard"`` mode) and mapped through the basis.

        Returns
        -------
        ndarray, shape (n, n_at, Q)
        """
        n = check_int(n, "n", minimum=1)
        gen = as_generator(rng)
        k = self.responsibilities.shape[0]
        if self.mode == "soft" and k > 1:
            comps = gen.choice(k, size=n, p=self.responsibilities)
        else:
            comps = np.full(n, self.component)
        n_dofs = len(self.dof_names)
        n_b = self.basis_rows.shape[1]
        out = np.empty((n, self.at.shape[0], n_dofs))
        for c in np.unique(comps):
            rows = np.flatnonzero(comps == c)
            root = _psd_sqrt(self.weight_covs[c])
            w = self.weight_means[c] + gen.standard_normal((rows.size, root.shape[1])) @ root.T
            out[rows] = np.einsum("tn,sdn->std", self.basis_rows, w.reshape(-1, n_dofs, n_b))
        return out
