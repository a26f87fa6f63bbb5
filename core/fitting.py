"""Basis weights of demonstrations by regularised least squares (thesis eq. 3.2-3.4)."""

from __future__ import annotations

import numpy as np

from .agents import DemonstrationSet
from .interfaces import Basis

__all__ = ["fit_weights", "WeightFit"]


class WeightFit:
    """The weights of every demonstration and the residual of the fit.

    Attributes
    ----------
    weights : ndarray, shape (n_demos, n_dofs * n_basis)
        Combined weight vector of each demonstration, DOF-major and ordered by agent
        (eq. 3.4): ``weights[i, d * N:(d + 1) * N]`` are the weights of DOF ``d``.
    residual_var : ndarray, shape (n_dofs,)
        Mean squared residual of each DOF over all samples of all demonstrations.
    """

    def __init__(self, weights: np.ndarray, residual_var: np.ndarray) -> None:
        self.weights = weights
        self.residual_var = residual_var


def fit_weights(demos: DemonstrationSet, basis: Basis, *, ridge: float = 1e-6) -> WeightFit:
    """Fit the weights of every demonstration and DOF at once.

    Solves ``w = (Phi^T Phi + lambda I)^-1 Phi^T y`` (eq. 3.3 with a ridge term) for all
    DOFs of a demonstration in one solve, and all demonstrations in one batched solve.
    ``lambda = ridge * trace(Phi^T Phi) / N`` scales with the data, so ``ridge`` is unitless;
    it keeps the solve well posed when a demonstration is shorter than the basis or the
    basis functions are narrow. ``ridge=0`` is plain least squares.

    Parameters
    ----------
    demos : DemonstrationSet
        The demonstrations, each with its own length.
    basis : Basis
        The basis, evaluated at each demonstration's normalised phases.
    ridge : float
        Relative ridge strength (>= 0).

    Returns
    -------
    WeightFit
    """
    n_b = basis.n_basis
    grams = np.empty((len(demos), n_b, n_b))
    rhs = np.empty((len(demos), n_b, demos.n_dofs))
    phis = {}
    for i, traj in enumerate(demos):
        length = len(traj)
        if length not in phis:
            phis[length] = basis(demos.phases(i))
        phi = phis[length]
        grams[i] = phi.T @ phi
        rhs[i] = phi.T @ traj
    if ridge > 0:
        lam = ridge * np.trace(grams, axis1=1, axis2=2) / n_b
        grams[:, range(n_b), range(n_b)] += lam[:, None]
    try:
        w = np.linalg.solve(grams, rhs)                     # (n_demos, N, D), eq. 3.3
    except np.linalg.LinAlgError:
        raise np.linalg.LinAlgError(
            "the least-squares fit of the weights is singular (a demonstration is shorter "
            "than the basis or the basis is degenerate); use ridge > 0") from None
    sq_err = np.zeros(demos.n_dofs)
    n_samples = 0
    for i, traj in enumerate(demos):
        resid = traj - phis[len(traj)] @ w[i]
        sq_err += np.sum(resid * resid, axis=0)
        n_samples += len(traj)
    weights = w.transpose(0, 2, 1).reshape(len(demos), demos.n_dofs * n_b)   # eq. 3.4
    return WeightFit(weights, sq_err / n_samples)
