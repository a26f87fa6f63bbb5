"""Joint estimation of phase, phase velocity and weights: Bayesian interaction primitives.

Two phase estimators that filter the phase *jointly* with the observed agent's weights,
instead of estimating the phase first and conditioning the weights at it:

``bip`` (Campbell & Ben Amor, CoRL 2017, "Bayesian Interaction Primitives")
    An extended Kalman filter (:class:`JointEKF`) over the state
    ``s = [tau, tau_dot, w_o]`` (phase, phase change per reading, the observed agent's
    ``M = P N`` weights, DOF-major as everywhere in mixip). The weights are static; the
    phase follows a constant-velocity model with process noise on phase and velocity
    (the transition of thesis eq. 3.23 made linear-Gaussian)::

        tau_t = tau_{t-1} + tau_dot_{t-1} + eta_tau,   tau_dot_t = tau_dot_{t-1} + eta_v

    and a reading is ``z = h(s) + eps = H_tau w_o + eps``, ``eps ~ N(0, alpha I_P)``, with
    ``H_tau = I_P kron phi(tau)^T`` (eq. 3.21-3.22). The measurement Jacobian is::

        J = [ (I_P kron phi'(tau)^T) w_o ,  0 ,  I_P kron phi(tau)^T ]     (P x (M + 2))

    ``phi'`` from ``basis.derivative``. The update is the Kalman update of eq. 3.17-3.19 on
    the joint state with ``J`` in place of ``H``; ``J Sigma`` is formed from the rows of
    ``Sigma`` block by block (never a dense ``H``), the innovation covariance is ``P x P``
    and the covariance is downdated as ``Sigma - V^T V`` with ``V = L^-1 J Sigma`` (``L``
    the Cholesky factor of the innovation covariance), which is exactly symmetric and
    positive semi-definite up to rounding.

``ensemble`` (ensemble BIP: Campbell, Stepputtis & Ben Amor, RSS 2019)
    An ensemble Kalman filter (:class:`JointEnsemble`) over the same state: ``E`` members
    drawn from the prior, forecast through the same transition (with sampled process
    noise), and analysed with the *stochastic* ensemble Kalman update with perturbed
    observations (Burgers, van Leeuwen & Evensen 1998): each member moves by
    ``C_sz C_zz^-1 (z + eps_e - h(s_e))`` with the ensemble cross-covariance ``C_sz`` and
    ``C_zz = cov(h(s_e)) + alpha I_P``. The nonlinear measurement is evaluated on the
    members directly, so no Jacobian is needed. The perturbations ``eps_e ~ N(0, alpha
    I_P)`` are centred (their ensemble mean removed), so the analysis mean is exactly the
    Kalman update of the forecast mean with the ensemble covariances.

Velocity prior
--------------
The initial velocity is learned from the training demonstrations (BIP learns its phase
velocity prior from them): a demonstration of ``T_i`` readings has the velocity
``v_i = 1 / (T_i - 1)``, and :func:`demonstrated_velocity_prior` gives each component
the sample mean and variance of the ``v_i`` and their sample covariance ``c_k`` with the
observed weights. The filters start from the joint Gaussian ``[[var_k, c_k^T], [c_k,
S_k]]`` over ``(tau_dot, w_o)``, so as the readings pin the weights down the velocity
follows. With ``n_velocities > 1`` the EKF splits it into a Gaussian sum of velocity
hypotheses (:func:`velocity_hypotheses`). A model without ``lengths_`` (loaded from an
older file), or a given ``expected_length``, uses the fixed prior
:func:`fixed_velocity_prior`.

Mixtures
--------
Both keep one filter (one ensemble) per mixture component, started from that component's
weight Gaussian. The responsibilities are the filters' own: ``log r_k`` accumulates
``log alpha_k`` plus the log density of each reading under component ``k``'s predictive
distribution, ``N(z; h(s_k), J Sigma_k J^T + alpha I_P)`` for ``bip`` (the EKF's
innovation likelihood) and ``N(z; mean_e h(s_e), C_zz)`` for ``ensemble``, normalised with a
log-sum-exp (thesis eq. 3.33, in log space). These account for each component's phase
uncertainty, which the session's responsibilities (conditioned at one point phase) do
not; the ``posterior`` the session passes is therefore not used. One filter per component
(rather than one over the mixture) is used because the Kalman update is linear: a single
gain over a multi-modal prior pulls the members of different tasks toward one another.
The reported phase is the responsibility-weighted mean of the components' phases and its
std includes their spread (moment matching): it is continuous when the responsibilities
cross, and equals the winning component's phase once one dominates. ``per_component``
holds each component's phase.

Constraints
-----------
The phase is normalised time. After every forecast and analysis the estimate (or every
member) is projected: the velocity onto ``[v_min, v_max] = [min_speed, max_speed] * v0``,
the phase onto ``previous + [v_min, v_max]`` (``previous`` the phase before the forecast:
one reading never moves it backwards) and onto [0, 1]; the covariance is kept (estimate
projection). A component of ``bip`` whose forecast phase reaches 1 has ended its
movement: ``tau = 1`` is imposed as a perfect measurement (Simon 2010, "Kalman filtering
with state constraints"), so readings past the end give phase 1.

Subspace
--------
With fewer demonstrations than weights the prior's covariance is (to its jitter) of rank
``n - 1``, and most of the ``O(D^2)`` work per reading goes to directions no reading can
move. :class:`SubspaceEKF` runs the same filter over the coordinates of the
demonstrations' span (:class:`~mixip.plugins.weight_subspace.WeightSubspace`, chosen by
``BayesianIP(subspace=...)``), ``D = r + 3`` states, and maps its posterior back to the
weights.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

from mixip.gaussian import (
    LOG_2PI,
    BlockPosterior,
    DeferredPosterior,
    downdate,
    lapack_routines,
    logsumexp,
)
from mixip.interfaces import PhaseEstimate, as_fitted
from mixip.plugins.demonstrated_prior import (
    demo_masses,
    demo_responsibilities,
    demonstrated_prior,
)
from mixip.plugins.weight_subspace import WeightSubspace, component_ranges
from mixip.validation import (
    as_generator,
    check_given_phases,
    check_int,
    check_positive_float,
    check_range,
    check_reading,
    check_rows,
)

__all__ = ["JointEKF", "SubspaceEKF", "JointEnsemble", "JointPhaseTracker", "BayesianIP",
           "EnsembleBIP", "VelocityPrior", "demonstrated_velocity_prior", "fixed_velocity_prior",
           "velocity_hypotheses", "demo_responsibilities", "demo_masses", "merge_hypotheses",
           "hypotheses_to_keep", "retire_components", "within_components", "merge_cost",
           "DEFAULT_EXPECTED_LENGTH", "MERGE_EVERY", "MERGE_CHECKS"]

#: readings between two checks of :meth:`JointPhaseTracker._merge_converged`
MERGE_EVERY = 10
#: successive checks over which a component's hypotheses must keep their relative log
#: weights (within ``merge_drift`` nats at each) before they may be merged
MERGE_CHECKS = 2


#: up to this many stacked innovation covariances are factorised by LAPACK one at a time
#: (numpy.linalg's stacked ``cholesky`` and ``inv`` cost more for a few ``P x P`` systems)
_LAPACK_FACTORS = 5


def _factor_and_inverse(covs: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Cholesky factors ``L`` and their inverses ``L^-1`` of ``(H, P, P)`` covariances.

    Raises
    ------
    ValueError
        If a covariance is not positive definite.
    """
    if covs.shape[0] > _LAPACK_FACTORS:
        chol = _innovation_factor(covs, what)
        return chol, np.linalg.inv(chol)
    potrf, trtri, _ = lapack_routines()
    chol, inverse = np.empty_like(covs), np.empty_like(covs)
    for i, cov in enumerate(covs):
        factor, info = potrf(cov, lower=1, clean=1)
        if info:
            raise _indefinite(what)
        chol[i], inverse[i] = factor, trtri(factor, lower=1)[0]
    return chol, inverse


def _innovation_factor(cov: np.ndarray, what: str) -> np.ndarray:
    """Cholesky factor(s) of one or stacked ``P x P`` innovation covariances, else ValueError."""
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise _indefinite(what) from None


def _indefinite(what: str) -> ValueError:
    """The error for the ``what`` filter's innovation covariance not positive definite."""
    return ValueError(f"the {what} innovation covariance is not positive definite; "
                      f"increase observation_noise")


def _clamp(state: np.ndarray, bounds: np.ndarray, previous: np.ndarray | None = None) -> None:
    """Project the phase and velocity of ``state`` (``[..., 0]``, ``[..., 1]``) in place.

    ``bounds`` is ``[[0, v_min], [1, v_max]]``. The phase goes to [0, 1] and the velocity
    to ``[v_min, v_max]``; with ``previous`` (the phase before the forecast) the phase
    first goes to ``previous + [v_min, v_max]``: the phase is normalised time, so one
    reading advances it by a velocity within the bounds, never backwards.
    """
    head = state[..., :2]
    if previous is not None:
        np.maximum(head[..., 0], previous + bounds[0, 1], out=head[..., 0])
        np.minimum(head[..., 0], previous + bounds[1, 1], out=head[..., 0])
    np.maximum(head, bounds[0], out=head)
    np.minimum(head, bounds[1], out=head)


def _bounds(velocity_bounds: tuple[float, float]) -> np.ndarray:
    return np.array([[0.0, velocity_bounds[0]], [1.0, velocity_bounds[1]]])


def _fix_phase(mean: np.ndarray, cov: np.ndarray, phase: float) -> None:
    """Condition one state ``(D,)``, ``(D, D)`` in place on ``tau = phase`` exactly."""
    var = cov[0, 0]
    if var > 0.0:
        mean += cov[:, 0] * ((phase - mean[0]) / var)
    _fix_phase_covariance(cov)
    mean[0] = phase


def _fix_phase_covariance(cov: np.ndarray) -> None:
    """The covariance ``(D, D)`` of :func:`_fix_phase`, in place: the phase made exact."""
    var = cov[0, 0]
    if var > 0.0:
        col = cov[:, 0].copy()
        cov -= np.outer(col, col) / var
    cov[0, :] = 0.0
    cov[:, 0] = 0.0


class JointEKF:
    """Extended Kalman filter over phase, phase velocity and observed weights, per component.

    The state of component ``k`` is ``s_k = [tau, tau_dot, w_o]`` of size ``D = M + 2``
    (see the module docstring for the model). :meth:`predict` and :meth:`update` replace
    :attr:`means`, :attr:`covs` and :attr:`log_weights` by new arrays (never modified in
    place), so a reference taken before a step keeps the prior of that step.

    Parameters
    ----------
    prior : BlockPosterior
        Gaussians over the observed weights, means ``(K, M)``, one filter per component.
    basis : Basis
        ``basis(phases)`` and ``basis.derivative(phases)``, shape ``(n, N)``.
    alpha : float
        Observation noise variance (eq. 3.22), > 0.
    initial_phase : (float, float)
        Mean and std of the initial phase (independent of velocity and weights).
    initial_velocity : (float or ndarray, float or ndarray)
        Mean and std of the initial velocity, each a float or one per component ``(K,)``.
    process_noise : (float, float)
        Stds of ``eta_tau`` and ``eta_v`` per reading.
    velocity_bounds : (float, float)
        Interval of the velocity; it also bounds the phase step of one reading.
    velocity_cross : ndarray, shape (K, M), optional
        Initial covariance of the velocity with the weights (:class:`VelocityPrior`):
        as the readings pin the weights down, the velocity follows. ``None``: independent.

    Attributes
    ----------
    means : ndarray, shape (K, D)
    covs : ndarray, shape (K, D, D)
    log_weights : ndarray, shape (K,)
        ``log alpha_k`` plus the innovation log likelihoods of every reading so far.
    """

    def __init__(self, prior: BlockPosterior, basis: Any, alpha: float, *,
                 initial_phase: tuple[float, float], initial_velocity: tuple[Any, Any],
                 process_noise: tuple[float, float], velocity_bounds: tuple[float, float],
                 velocity_cross: np.ndarray | None = None) -> None:
        k, m = prior.means.shape
        self.basis = basis
        self.n_dofs = prior.n_dofs
        self.n_basis = m // prior.n_dofs
        self._alpha = float(alpha)
        self._q = (process_noise[0] ** 2, process_noise[1] ** 2)
        self._bounds = _bounds(velocity_bounds)
        means = np.empty((k, m + 2))
        means[:, 0], means[:, 1], means[:, 2:] = initial_phase[0], initial_velocity[0], \
            prior.means
        covs = np.zeros((k, m + 2, m + 2))
        covs[:, 0, 0], covs[:, 1, 1] = initial_phase[1] ** 2, initial_velocity[1] ** 2
        covs[:, 2:, 2:] = prior.covs
        if velocity_cross is not None:
            covs[:, 1, 2:] = covs[:, 2:, 1] = velocity_cross
        _clamp(means, self._bounds)
        self.means = means
        self._covs = covs
        self._ended: np.ndarray | None = None         # a forecast of _covs still to apply
        self.log_weights = np.array(prior.log_weights, dtype=float)
        self._previous: np.ndarray | None = None      # phase before the last forecast

    @property
    def covs(self) -> np.ndarray:
        """The state covariances, shape ``(K, D, D)`` (after :meth:`predict`: the forecast)."""
        if self._ended is not None:
            self._covs = self._forecast_covs()
        return self._covs

    @covs.setter
    def covs(self, value: np.ndarray) -> None:
        self._covs, self._ended = value, None

    def predict(self) -> None:
        """Forecast one reading ahead: ``s <- F s``, ``Sigma <- F Sigma F^T + Q``.

        ``F`` adds the velocity to the phase (the constant-velocity transition of thesis
        eq. 3.23); ``F Sigma F^T`` is two row/column additions, ``Q = diag(q_tau^2, q_v^2,
        0, ..., 0)``. A component whose forecast phase reaches 1 has ended its movement:
        the constraint ``tau = 1`` is then active and is imposed as a perfect measurement
        (Simon 2010, "Kalman filtering with state constraints"), so later readings of
        the final pose cannot pull the phase back.

        The covariances' forecast is formed when :attr:`covs` is read or by
        :meth:`update`, which conditions it in the same new array: one copy of the
        ``(K, D, D)`` covariances per reading instead of three.
        """
        covs = self.covs                                   # a pending forecast first
        self._previous = self.means[:, 0].copy()
        means = self.means.copy()
        means[:, 0] += means[:, 1]
        _clamp(means, self._bounds)
        # the clamped phase of an ended component is exactly 1, so its mean needs no
        # correction (_fix_phase moves it by Sigma[:, 0] (1 - tau) / Sigma_00 = 0)
        self.means, self._covs = means, covs
        self._ended = means[:, 0] >= 1.0

    def _forecast_covs(self) -> np.ndarray:
        """``F Sigma F^T + Q`` of :attr:`_covs` in a new array, the ended components fixed."""
        old = self._covs
        covs = old.copy()
        # F Sigma F^T: row 0 += row 1, then column 0 += column 1; Sigma is symmetric, so
        # the new column 0 is the new row 0 (one strided write instead of three)
        row = old[:, 0, :] + old[:, 1, :]
        row[:, 0] += row[:, 1]
        row[:, 0] += self._q[0]
        covs[:, 0, :] = row
        covs[:, :, 0] = row
        covs[:, 1, 1] += self._q[1]
        for c in np.flatnonzero(self._ended):
            _fix_phase_covariance(covs[c])
        self._ended = None
        return covs

    def _linearise(self, means: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``h(s)`` and ``dh/dtau``, both ``(K, P)``, and the basis rows ``phi`` ``(K, N)``."""
        phi, dphi = self._basis_and_derivative(means[:, 0])
        w = means[:, 2:].reshape(means.shape[0], self.n_dofs, self.n_basis)
        return np.einsum("kpn,kn->kp", w, phi), np.einsum("kpn,kn->kp", w, dphi), phi

    def _basis_and_derivative(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``phi(tau)`` and ``phi'(tau)``, each ``(K, N)``: in one evaluation when the basis can."""
        both = getattr(self.basis, "values_and_derivative", None)
        return both(tau) if both is not None else (self.basis(tau), self.basis.derivative(tau))

    def measure(self, means: np.ndarray) -> np.ndarray:
        """Noise-free readings ``h(s) = H_tau w_o`` (eq. 3.21) of states ``(K, D)``: ``(K, P)``."""
        return self._linearise(means)[0]

    def jacobian(self, means: np.ndarray) -> np.ndarray:
        """Dense Jacobian ``dh/ds`` at states ``(K, D)``, shape ``(K, P, D)``, for inspection.

        :meth:`update` uses its block form and never builds it.
        """
        _, slope, phi = self._linearise(means)
        k, p, n = means.shape[0], self.n_dofs, self.n_basis
        jac = np.zeros((k, p, 2 + p * n))
        jac[:, :, 0] = slope
        for d in range(p):
            jac[:, d, 2 + d * n:2 + (d + 1) * n] = phi
        return jac

    def _innovation(self, means: np.ndarray, covs: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``h(s)`` ``(H, P)``, ``J Sigma`` ``(H, P, D)`` and the innovation covariances.

        ``J Sigma J^T + alpha I_P``, shape ``(H, P, P)``.
        """
        h, d = means.shape
        p, n = self.n_dofs, self.n_basis
        phi, dphi = self._basis_and_derivative(means[:, 0])                  # (H, N)
        w = means[:, 2:].reshape(h, p, n)
        pred = (w @ phi[:, :, None])[..., 0]                                 # h(s), (H, P)
        slope = (w @ dphi[:, :, None])[..., 0]                               # dh/dtau
        # every hypothesis at once: a reading is small work, and one stacked call per
        # product costs less than one call per hypothesis
        # J Sigma = dh/dtau Sigma[0] + (I_P kron phi^T) Sigma[2:], shape (H, P, D)
        js = (phi[:, None, None, :] @ covs[:, 2:].reshape(h, p, n, d))[:, :, 0, :]
        js += slope[:, :, None] * covs[:, None, 0, :]
        # innovation covariance J Sigma J^T + alpha I_P (inverse of eq. 3.19), (H, P, P)
        innov = (js[:, :, 2:].reshape(h, p, p, n) @ phi[:, None, :, None])[..., 0]
        innov += js[:, :, :1] * slope[:, None, :]
        innov.reshape(h, p * p)[:, ::p + 1] += self._alpha                  # the diagonals
        return pred, js, innov

    def update(self, z: np.ndarray) -> np.ndarray:
        """Condition every component's state on one reading (eq. 3.17-3.19 with ``J``).

        Parameters
        ----------
        z : ndarray, shape (P,)
            The observed agent's reading.

        Returns
        -------
        ndarray, shape (K,)
            Each component's innovation log likelihood ``log N(z; h(s), J Sigma J^T +
            alpha I_P)``, already added to :attr:`log_weights`.

        Raises
        ------
        ValueError
            If an innovation covariance is not positive definite.
        """
        means = self.means
        # a new array, conditioned in place below: the forecast's, or a copy
        covs = self._forecast_covs() if self._ended is not None else self._covs.copy()
        pred, js, innov = self._innovation(means, covs)
        h, p = pred.shape
        chol, chol_inv = _factor_and_inverse(innov, "EKF")                   # L, L^-1
        v = chol_inv @ js                                                    # L^-1 J Sigma
        u = (chol_inv @ (z - pred)[:, :, None])[..., 0]                      # L^-1 (z - h(s))
        means = means + (u[:, None, :] @ v)[:, 0]                            # eq. 3.17
        for i in range(h):                            # eq. 3.18, Sigma - V^T V in place
            downdate(covs[i], v[i])
        log_det = np.log(chol.reshape(h, p * p)[:, ::p + 1]).sum(axis=1)   # log |L|
        loglik = -0.5 * ((u * u).sum(axis=1) + 2.0 * log_det + p * LOG_2PI)
        _clamp(means, self._bounds, self._previous)
        self.means, self.covs = means, covs
        self.log_weights = self.log_weights + loglik
        return loglik

    def keep(self, mask: np.ndarray) -> None:
        """Keep only the filter components where ``mask`` (bool, ``(K,)``) is True."""
        self.means, self.covs = self.means[mask], self.covs[mask]
        self.log_weights = self.log_weights[mask]
        if self._previous is not None:
            self._previous = self._previous[mask]

    def observe_phase(self, phase: float) -> None:
        """Condition on an exact observation of the phase (zero noise).

        The rank-one Kalman update ``s <- s + Sigma[:, 0] (phase - tau) / Sigma_00``,
        ``Sigma <- Sigma - Sigma[:, 0] Sigma[0, :] / Sigma_00``; it also informs the
        velocity and weights through their correlation with the phase. Used when the
        phases of a prefix are given.
        """
        means, covs = self.means.copy(), self.covs.copy()
        for c in range(means.shape[0]):
            _fix_phase(means[c], covs[c], phase)
        _clamp(means, self._bounds)
        self.means, self.covs = means, covs
        self._previous = None                          # the phase is known: no step bound

    def phase_moments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per component: phase mean, phase variance and velocity mean, each ``(K,)``."""
        return self.means[:, 0], np.maximum(self.covs[:, 0, 0], 0.0), self.means[:, 1]

    def weights(self, posterior: BlockPosterior) -> BlockPosterior:
        """The weights posterior of the states' weight block: ``posterior`` itself."""
        return posterior


class SubspaceEKF(JointEKF):
    """:class:`JointEKF` over the coordinates of a :class:`WeightSubspace`.

    The state of hypothesis ``h`` (of mixture component ``k``) is ``s = [tau, tau_dot, z,
    1]`` of size ``D = r + 3``, with the weights ``w_o = A_k s[2:]``, ``A_k = [U_k, mu_k]``
    (:attr:`WeightSubspace.affine`; the constant has variance 0, so no update moves it, and
    the directions left out stay at their prior, :mod:`mixip.plugins.weight_subspace`).
    The reading model and the update are those of :class:`JointEKF` with the Jacobian::

        J = [ (I_P kron phi'(tau)^T) w_o ,  0 ,  (I_P kron phi(tau)^T) A_k ]     (P x D)

    whose last column meets the constant's zero covariance. ``(I_P kron [phi, phi']^T)
    A_k`` is one product of the basis rows with ``A_k`` per component and reading, and
    ``h(s)`` and ``dh/dtau`` are its products with ``s[2:]``; the rest costs ``O(P D^2)``
    per hypothesis instead of ``O(P (M + 2)^2)``.

    Parameters
    ----------
    prior : BlockPosterior
        Gaussians over the observed weights (``H`` rows, in weight space).
    subspace : WeightSubspace
        The coordinates of each mixture component.
    component : ndarray of int, shape (H,)
        The mixture component of each row, non-decreasing.
    basis, alpha, initial_phase, initial_velocity, process_noise, velocity_bounds
        As for :class:`JointEKF`.
    velocity_cross : ndarray, shape (H, M), optional
        The velocity's covariance with the weights (projected onto the coordinates).
    """

    def __init__(self, prior: BlockPosterior, subspace: WeightSubspace, component: np.ndarray,
                 basis: Any, alpha: float, *, initial_phase: tuple[float, float],
                 initial_velocity: tuple[Any, Any], process_noise: tuple[float, float],
                 velocity_bounds: tuple[float, float],
                 velocity_cross: np.ndarray | None = None) -> None:
        z, s, c = subspace.project(prior.means, prior.covs, np.asarray(component, dtype=int),
                                   velocity_cross)
        super().__init__(BlockPosterior(z, s, prior.log_weights, 1), basis, alpha,
                         initial_phase=initial_phase, initial_velocity=initial_velocity,
                         process_noise=process_noise, velocity_bounds=velocity_bounds,
                         velocity_cross=c)
        self.subspace = subspace
        self.n_dofs = prior.n_dofs
        self.n_basis = prior.means.shape[1] // prior.n_dofs
        self._set_component(np.asarray(component, dtype=int))

    def _set_component(self, component: np.ndarray) -> None:
        """The rows' components and each one's row range ``(k, first, end)``."""
        self.component = component
        self._ranges = component_ranges(component, self.subspace.offsets.shape[0])

    def _linearised(self, means: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``h(s)`` ``(H, P)`` and the Jacobian ``J`` ``(H, P, D)`` at states ``(H, D)``."""
        h, d = means.shape
        phi, dphi = self._basis_and_derivative(means[:, 0])                  # (H, N)
        both = self.subspace.reading_rows(np.stack((phi, dphi)), self._ranges)  # (2, H, P, r+1)
        values = (both @ means[None, :, 2:, None])[..., 0]                   # (2, H, P)
        jac = np.zeros((h, self.n_dofs, d))
        jac[:, :, 0] = values[1]                                             # dh/dtau
        jac[:, :, 2:] = both[0]
        return values[0], jac

    def _innovation(self, means: np.ndarray, covs: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pred, jac = self._linearised(means)
        js = jac @ covs                                                      # (H, P, D)
        innov = js @ jac.transpose(0, 2, 1)
        p = pred.shape[1]
        innov.reshape(-1, p * p)[:, ::p + 1] += self._alpha
        return pred, js, innov

    def measure(self, means: np.ndarray) -> np.ndarray:
        """Noise-free readings ``h(s)`` of states ``(H, D)`` of this filter's rows: ``(H, P)``."""
        return self._linearised(means)[0]

    def jacobian(self, means: np.ndarray) -> np.ndarray:
        """The Jacobian ``dh/ds`` at states ``(H, D)`` of this filter's rows: ``(H, P, D)``."""
        return self._linearised(means)[1]

    def keep(self, mask: np.ndarray) -> None:
        """Keep only the rows where ``mask`` (bool, ``(H,)``) is True."""
        super().keep(mask)
        self._set_component(self.component[mask])

    def weights(self, posterior: BlockPosterior) -> BlockPosterior:
        """The weights posterior of one over the coordinates, per mixture component."""
        return self.subspace.weights(posterior)


class JointEnsemble:
    """Ensemble Kalman filter over phase, phase velocity and observed weights, per component.

    ``E`` members per component (see the module docstring); all operations are
    vectorised over components and members. :meth:`predict` and :meth:`update` replace
    :attr:`members` and :attr:`log_weights` by new arrays.

    Parameters
    ----------
    prior : BlockPosterior
        Gaussians over the observed weights, means ``(K, M)``.
    basis : Basis
        ``basis(phases)``, shape ``(n, N)``.
    alpha : float
        Observation noise variance, > 0.
    n_members : int
        ``E`` (>= 2).
    initial_phase, initial_velocity, process_noise, velocity_bounds, velocity_cross
        As for :class:`JointEKF`; initial phases and velocities are drawn and clamped.
        With ``velocity_cross`` ``c_k`` the members are drawn from the joint Gaussian: the
        weights from ``N(m_k, S_k)``, then the velocity from its conditional
        ``N(vbar_k + c_k^T S_k^-1 (w - m_k), var_k - c_k^T S_k^-1 c_k)``.
    rng : numpy.random.Generator
        Draws the members, the process noise and the observation perturbations.

    Attributes
    ----------
    members : ndarray, shape (K, E, D)
    log_weights : ndarray, shape (K,)
    """

    def __init__(self, prior: BlockPosterior, basis: Any, alpha: float, *, n_members: int,
                 initial_phase: tuple[float, float], initial_velocity: tuple[Any, Any],
                 process_noise: tuple[float, float], velocity_bounds: tuple[float, float],
                 rng: np.random.Generator, velocity_cross: np.ndarray | None = None) -> None:
        k, m = prior.means.shape
        self.basis = basis
        self.n_dofs = prior.n_dofs
        self.n_basis = m // prior.n_dofs
        self.alpha = alpha
        self._q = np.asarray(process_noise, dtype=float)
        self._bounds = _bounds(velocity_bounds)
        self._rng = rng
        try:
            chol = np.linalg.cholesky(prior.covs)
        except np.linalg.LinAlgError:
            raise ValueError("a prior weight covariance is not positive definite; cannot "
                             "draw the ensemble") from None
        members = np.empty((k, n_members, m + 2))
        members[..., 0] = initial_phase[0] + initial_phase[1] * rng.standard_normal(
            (k, n_members))
        v_mean = np.broadcast_to(np.asarray(initial_velocity[0], dtype=float), (k,))
        v_std = np.broadcast_to(np.asarray(initial_velocity[1], dtype=float), (k,))
        v_draws = rng.standard_normal((k, n_members))
        w_draws = rng.standard_normal((k, n_members, m))
        members[..., 2:] = prior.means[:, None, :] + w_draws @ chol.transpose(0, 2, 1)
        if velocity_cross is None:
            members[..., 1] = v_mean[:, None] + v_std[:, None] * v_draws
        else:
            # w = m + L u, so c^T S^-1 (w - m) = (L^-1 c)^T u, explaining |L^-1 c|^2
            gain = np.linalg.solve(chol, velocity_cross[..., None])[..., 0]   # (K, M)
            residual = np.sqrt(np.maximum(v_std ** 2 - np.sum(gain ** 2, axis=1), 0.0))
            members[..., 1] = (v_mean[:, None] + np.einsum("kem,km->ke", w_draws, gain)
                               + residual[:, None] * v_draws)
        _clamp(members, self._bounds)
        self.members = members
        self.log_weights = np.array(prior.log_weights, dtype=float)
        self._previous: np.ndarray | None = None      # phases before the last forecast

    def predict(self) -> None:
        """Forecast every member through the transition with sampled process noise."""
        self._previous = self.members[..., 0].copy()
        x = self.members.copy()
        noise = self._rng.standard_normal(x.shape[:2] + (2,)) * self._q
        x[..., 0] += x[..., 1] + noise[..., 0]
        x[..., 1] += noise[..., 1]
        _clamp(x, self._bounds)
        self.members = x

    def measure(self, members: np.ndarray) -> np.ndarray:
        """Noise-free readings ``H_tau w_o`` of members ``(K, E, D)``: shape ``(K, E, P)``."""
        k, e, _ = members.shape
        phi = self.basis(members[..., 0].ravel()).reshape(k, e, self.n_basis, 1)
        return (members[..., 2:].reshape(k, e, self.n_dofs, self.n_basis) @ phi)[..., 0]

    def update(self, z: np.ndarray) -> np.ndarray:
        """Stochastic ensemble Kalman analysis of one reading (perturbed observations).

        With anomalies ``X`` (states) and ``Y`` (predicted readings) about their ensemble
        means, ``C_sz = X^T Y / (E - 1)``, ``C_zz = Y^T Y / (E - 1) + alpha I_P`` and each
        member moves by ``C_sz C_zz^-1 (z + eps_e - h(s_e))`` (eq. 3.17 and 3.19 with
        ensemble covariances), ``eps_e ~ N(0, alpha I_P)`` centred over the members.

        Parameters
        ----------
        z : ndarray, shape (P,)

        Returns
        -------
        ndarray, shape (K,)
            ``log N(z; mean_e h(s_e), C_zz)`` per component, added to :attr:`log_weights`.

        Raises
        ------
        ValueError
            If an innovation covariance is not positive definite.
        """
        x = self.members
        k, e, _ = x.shape
        p = self.n_dofs
        y = self.measure(x)                                             # (K, E, P)
        y_mean = y.mean(axis=1)
        xa = x - x.mean(axis=1, keepdims=True)
        ya = y - y_mean[:, None, :]
        c_sz = xa.transpose(0, 2, 1) @ ya / (e - 1)                     # (K, D, P)
        c_zz = ya.transpose(0, 2, 1) @ ya / (e - 1)
        c_zz = 0.5 * (c_zz + c_zz.transpose(0, 2, 1)) + self.alpha * np.eye(p)
        chol = _innovation_factor(c_zz, "ensemble")
        eps = self._rng.standard_normal((k, e, p)) * np.sqrt(self.alpha)
        eps -= eps.mean(axis=1, keepdims=True)
        innov = z + eps - y                                             # (K, E, P)
        gain_in = np.linalg.solve(c_zz, innov.transpose(0, 2, 1))       # C_zz^-1 d, (K, P, E)
        members = x + (c_sz @ gain_in).transpose(0, 2, 1)
        _clamp(members, self._bounds, self._previous)
        u = np.linalg.solve(chol, (z - y_mean)[:, :, None])[..., 0]
        logdet = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        loglik = -0.5 * (np.sum(u * u, axis=1) + logdet + p * LOG_2PI)
        self.members = members
        self.log_weights = self.log_weights + loglik
        return loglik

    def observe_phase(self, phase: float) -> None:
        """Condition on an exact phase: the ensemble Kalman update with zero noise.

        Each member moves by ``C_s,tau (phase - tau_e) / var(tau)``, which sets every
        phase to ``phase`` and regresses velocity and weights on it; with no phase spread
        the phases are simply set.
        """
        x = self.members.copy()
        xa = x - x.mean(axis=1, keepdims=True)
        var = np.sum(xa[..., 0] ** 2, axis=1)                            # (K,), times E - 1
        cross = np.einsum("ked,ke->kd", xa, xa[..., 0])
        spread = var > 0.0
        gain = np.where(spread[:, None], cross / np.where(spread, var, 1.0)[:, None], 0.0)
        x += (phase - x[..., 0])[..., None] * gain[:, None, :]
        x[..., 0] = phase
        _clamp(x, self._bounds)
        self.members = x
        self._previous = None

    def phase_moments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per component: phase mean, phase variance and velocity mean, each ``(K,)``."""
        tau = self.members[..., 0]
        return tau.mean(axis=1), tau.var(axis=1, ddof=1), self.members[..., 1].mean(axis=1)


# ------------------------------------------------------------------ velocity prior
@dataclass(frozen=True)
class VelocityPrior:
    """Gaussian prior of the phase velocity, per mixture component.

    Attributes
    ----------
    means : ndarray, shape (K,)
        Mean velocity (phase per reading) of each component.
    variances : ndarray, shape (K,)
        Its variance.
    cross : ndarray, shape (K, M) or None
        Covariance of the velocity with the observed agent's weights (``None``: independent).
    reference : float
        ``v0``, the scale of the velocity bounds and of the process noise: the mean
        velocity over all components.
    spread : float
        The std of the velocity over all components.
    slowest, fastest : float
        The least and greatest demonstrated velocity (``reference`` for a fixed prior): the
        scales of the lower and upper velocity bounds (:meth:`bounds`).
    """

    means: np.ndarray
    variances: np.ndarray
    cross: np.ndarray | None
    reference: float
    spread: float
    slowest: float
    fastest: float

    def bounds(self, min_speed: float, max_speed: float) -> tuple[float, float]:
        """Velocity bounds ``(min_speed * slowest, max_speed * fastest)``."""
        return min_speed * self.slowest, max_speed * self.fastest


def fixed_velocity_prior(n_components: int, expected_length: float, spread: float
                         ) -> VelocityPrior:
    """The velocity prior ``N(v0, (spread v0)^2)``, ``v0 = 1 / (expected_length - 1)``."""
    v0 = 1.0 / (expected_length - 1.0)
    return VelocityPrior(np.full(n_components, v0), np.full(n_components, (spread * v0) ** 2),
                         None, v0, spread * v0, v0, v0)


def demonstrated_velocity_prior(model: Any, *, with_weights: bool = True
                                ) -> VelocityPrior | None:
    """The velocity prior learned from the training demonstrations (BIP, Campbell 2017).

    The phase of a demonstration of ``T_i`` readings is ``t / (T_i - 1)``, so its velocity
    is ``v_i = 1 / (T_i - 1)``. With the responsibilities ``r_ik`` of the demonstrations'
    observed weights ``w_i`` under the prior components ``N(m_k, S_k)`` (all 1 for ``K = 1``;
    eq. 3.33) and ``n_k = sum_i r_ik``, the moments are the weighted sample moments

    ``vbar_k = sum_i r_ik v_i / n_k``,
    ``var_k = sum_i r_ik (v_i - vbar_k)^2 / d_k``,
    ``c_k = sum_i r_ik (v_i - vbar_k) (w_i - m_k) / d_k``,

    with the unbiased denominator ``d_k = n_k - sum_i r_ik^2 / n_k`` (``n - 1`` for one
    component). The joint covariance ``[[var_k, c_k^T], [c_k, S_k]]`` is positive definite
    when the conditional variance ``var_k - c_k^T S_k^-1 c_k`` is positive, which holds when
    ``S_k`` is at least the sample covariance of the weights (the diagonal floor of the
    ``"gaussian"`` mixture). Otherwise the conditional variance is raised to ``var_k / n_k``
    (the variance of the estimated mean velocity), and ``var_k`` with it.

    Parameters
    ----------
    model : FittedModel
        Its ``lengths`` (``(n_demos,)``), ``observed_weights`` (``(n_demos, M)``) and
        ``observed_prior`` are read.
    with_weights : bool
        Also return the covariances ``c_k`` (else ``cross`` is ``None``).

    Returns
    -------
    VelocityPrior or None
        ``None`` when the model did not store the lengths (loaded from an older file).
        ``reference`` and ``spread`` are the sample mean and std of all ``v_i``.

    Raises
    ------
    ValueError
        If a component has fewer than two demonstrations' worth of responsibility.
    """
    model = as_fitted(model)
    lengths = model.lengths
    if lengths is None:
        return None
    v = 1.0 / (np.asarray(lengths, dtype=float) - 1.0)                   # (n,)
    prior = model.observed_prior
    w = model.observed_weights                                            # (n, M)
    resp, n_k, d_k = demo_masses(prior, w, "to learn its velocity prior; give "
                                 "expected_length instead")
    means = resp.T @ v / n_k
    dev = v[:, None] - means                                              # (n, K)
    variances = np.sum(resp * dev ** 2, axis=0) / d_k
    cross = None
    if with_weights:
        cross = np.einsum("ik,ikm->km", resp * dev, w[:, None, :] - prior.means) / d_k[:, None]
        explained = np.einsum("km,km->k", cross, np.linalg.solve(prior.covs,
                                                                 cross[..., None])[..., 0])
        variances = explained + np.maximum(variances - explained, variances / n_k)
    return VelocityPrior(means, variances, cross, float(v.mean()), float(v.std(ddof=1)),
                         float(v.min()), float(v.max()))


def velocity_hypotheses(prior: BlockPosterior, velocity: VelocityPrior, n_hypotheses: int
                        ) -> tuple[BlockPosterior, np.ndarray, np.ndarray, np.ndarray | None]:
    """Split every component's velocity Gaussian into a Gaussian sum (Alspach & Sorenson 1972).

    Hypothesis ``g`` of component ``k`` has the velocity ``N(v_g, tau^2)`` with ``v_g =
    vbar_k + sigma_k q_g`` at the standard normal quantiles ``q_g = Phi^-1((g + 1/2) /
    G)``, weight ``alpha_k / G``, and ``tau^2 = sigma_k^2 (1 - mean_g q_g^2)``, so that the
    sum has the component's mean and variance. Given the velocity the weights follow their
    conditional Gaussian ``N(m_k + c_k (v - vbar_k) / sigma_k^2, S_k - c_k c_k^T /
    sigma_k^2)``, so hypothesis ``g`` starts at the joint Gaussian

    ``w ~ N(m_k + c_k (v_g - vbar_k) / sigma_k^2, S_k - c_k c_k^T (1 - rho) / sigma_k^2)``,
    ``cov(v, w) = rho c_k``, ``rho = tau^2 / sigma_k^2``.

    A filter per hypothesis (the components of :class:`JointEKF`) then weighs them by
    their innovation likelihoods: a velocity far from the prior mean is reached by
    reweighting, not by a linearised step.

    Parameters
    ----------
    prior : BlockPosterior
        Gaussians over the observed weights, means ``(K, M)``.
    velocity : VelocityPrior
    n_hypotheses : int
        ``G`` (>= 1); 1 returns the prior unchanged.

    Returns
    -------
    prior : BlockPosterior
        ``K G`` components, hypothesis ``g`` of component ``k`` at ``k G + g``.
    means, stds : ndarray, shape (K G,)
        The initial velocity of each.
    cross : ndarray, shape (K G, M) or None
        Its covariance with the weights.
    """
    g = n_hypotheses
    q = np.array([NormalDist().inv_cdf((i + 0.5) / g) for i in range(g)]) if g > 1 \
        else np.zeros(1)
    rho = 1.0 - float(np.mean(q ** 2))
    sigma = np.sqrt(velocity.variances)                                  # (K,)
    means = (velocity.means[:, None] + sigma[:, None] * q).ravel()
    stds = np.repeat(sigma * np.sqrt(rho), g)
    k, m = prior.means.shape
    w_means = np.repeat(prior.means, g, axis=0)
    w_covs = np.repeat(prior.covs, g, axis=0)
    cross = None
    if velocity.cross is not None:
        scaled = np.divide(velocity.cross, sigma[:, None], out=np.zeros((k, m)),
                           where=sigma[:, None] > 0.0)                   # c_k / sigma_k
        w_means += (scaled[:, None, :] * q[None, :, None]).reshape(k * g, m)
        w_covs -= (1.0 - rho) * np.repeat(scaled[:, :, None] * scaled[:, None, :], g, axis=0)
        cross = np.repeat(velocity.cross * rho, g, axis=0)
    log_weights = np.repeat(prior.log_weights, g) - np.log(g)
    return BlockPosterior(w_means, w_covs, log_weights, prior.n_dofs), means, stds, cross


def merge_hypotheses(means: np.ndarray, covs: np.ndarray, log_weights: np.ndarray,
                     component: np.ndarray, n_components: int, n_dofs: int, *,
                     skip: int = 0, deferred: bool = False,
                     frozen: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None,
                     with_states: bool = False
                     ) -> BlockPosterior | tuple[BlockPosterior, np.ndarray]:
    """One Gaussian per component from weighted Gaussian hypotheses (moment matching).

    Component ``k``'s hypotheses ``h`` (``component[h] == k``) with weights ``w_h``
    proportional to ``exp(log_weights[h])`` give ``mu_k = sum_h w_h mu_h`` and ``Sigma_k =
    sum_h w_h (Sigma_h + d_h d_h^T)``, ``d_h = mu_h - mu_k``: the mixture's exact mean and
    covariance. Its log weight is the log-sum-exp of its hypotheses'.

    Parameters
    ----------
    means : ndarray, shape (H, S)
    covs : ndarray, shape (H, S, S)
    log_weights : ndarray, shape (H,)
    component : ndarray of int, shape (H,)
        The component of each hypothesis, non-decreasing (a component's hypotheses are
        adjacent); every one of ``0 .. n_components - 1`` has one, or is in ``frozen``.
    n_components : int
    n_dofs : int
        ``P``.
    skip : int
        The first ``skip`` entries of each state are not weights (``bip``'s phase and
        velocity) and are left out: the weights are ``M = S - skip``. Passing whole
        states keeps the sums over contiguous arrays (a slice of the weights would be
        copied).
    deferred : bool
        Merge the covariances only when they are first read (a
        :class:`~mixip.gaussian.DeferredPosterior`): the means are needed at every
        reading, the covariances rarely. The caller must then never modify ``means`` or
        ``covs`` in place afterwards.
    frozen : mapping of int to (ndarray, ndarray), optional
        Components without hypotheses (retired by :class:`JointPhaseTracker`): their
        state's mean ``(S,)`` and covariance ``(S, S)``, taken as they are, with log weight
        ``-inf``.

    with_states : bool
        Also return the merged whole states' means ``(K, S)``, the skipped entries too
        (``bip``'s per-component phase is their first column).

    Returns
    -------
    BlockPosterior
        Means ``(K, M)``, covariances ``(K, M, M)`` (views into ``(K, S, S)`` arrays when
        ``skip > 0``), exactly symmetric; with ``with_states``, ``(posterior, states)``.
    """
    s = means.shape[1]
    out_means = np.empty((n_components, s))
    out_log_w = np.empty(n_components)
    bounds = np.searchsorted(component, np.arange(n_components + 1))
    frozen = frozen or {}
    shares = []                 # per component: (first, end, weights or None, or frozen cov)
    for c in range(n_components):
        a, b = int(bounds[c]), int(bounds[c + 1])
        if a == b:                                                      # retired
            out_means[c], out_log_w[c] = frozen[c][0], -math.inf
            shares.append((a, b, frozen[c][1]))
            continue
        if b - a == 1:                                                  # one: itself
            out_means[c], out_log_w[c] = means[a], log_weights[a]
            shares.append((a, b, None))
            continue
        lw = log_weights[a:b]
        top = lw.max()
        w = np.exp(lw - top)                                            # (G,)
        total = w.sum()
        w /= total
        out_log_w[c] = top + math.log(total)
        out_means[c] = w @ means[a:b]
        shares.append((a, b, w))

    def merged_covs() -> np.ndarray:
        out = np.empty((n_components, s, s))
        for c, (a, b, w) in enumerate(shares):
            if a == b:
                out[c] = w                                              # a frozen covariance
                continue
            if w is None:
                out[c] = covs[a]
                continue
            dev = means[a:b] - out_means[c]                             # (G, S)
            # sum_g w_g (Sigma_g + d_g d_g^T) as matrix products (BLAS), then made symmetric
            cov = (w @ covs[a:b].reshape(b - a, s * s)).reshape(s, s)
            cov += (dev * w[:, None]).T @ dev
            np.add(cov, cov.T, out=out[c])
            out[c] *= 0.5
        return out[:, skip:, skip:]

    if deferred:
        merged = DeferredPosterior(out_means[:, skip:], merged_covs, out_log_w, n_dofs)
    else:
        merged = BlockPosterior(out_means[:, skip:], merged_covs(), out_log_w, n_dofs)
    return (merged, out_means) if with_states else merged


def hypotheses_to_keep(log_weights: np.ndarray, component: np.ndarray, prune: float
                       ) -> np.ndarray | None:
    """Which hypotheses survive pruning: within ``prune`` nats of the best, or a component's best.

    Parameters
    ----------
    log_weights : ndarray, shape (H,)
    component : ndarray of int, shape (H,)
        The mixture component of each hypothesis.
    prune : float
        Nats below the best log weight (> 0).

    Returns
    -------
    ndarray of bool, shape (H,), or None
        The mask of hypotheses to keep; ``None`` when every one is kept.
    """
    keep = log_weights >= log_weights.max() - prune
    if keep.all():
        return None
    low = component[~keep]
    if np.bincount(component)[low].max() == 1:         # each one its component's last: kept
        return None
    for c in np.unique(low):                             # each component keeps its best
        own = np.flatnonzero(component == c)
        keep[own[np.argmax(log_weights[own])]] = True
    return None if keep.all() else keep


def _component_best(log_weights: np.ndarray, component: np.ndarray, n_components: int
                    ) -> np.ndarray:
    """Each component's largest log weight, shape ``(n_components,)`` (``-inf`` if none)."""
    best = np.full(n_components, -np.inf)
    np.maximum.at(best, component, log_weights)
    return best


def retire_components(log_weights: np.ndarray, component: np.ndarray, n_components: int,
                      retire: float, means: np.ndarray, covs: np.ndarray
                      ) -> tuple[dict[int, tuple[np.ndarray, np.ndarray]], np.ndarray | None]:
    """The live components more than ``retire`` nats below the best, frozen at their best.

    Parameters
    ----------
    log_weights : ndarray, shape (H,)
    component : ndarray of int, shape (H,)
    n_components : int
    retire : float
    means : ndarray, shape (H, S)
    covs : ndarray, shape (H, S, S)
        The hypotheses' states.

    Returns
    -------
    frozen : dict of int to (ndarray, ndarray)
        Per component to retire (never the best one's), copies of the mean ``(S,)`` and
        covariance ``(S, S)`` of its most probable hypothesis.
    keep : ndarray of bool, shape (H,), or None
        The hypotheses of the components left; ``None`` when none is retired.
    """
    best = _component_best(log_weights, component, n_components)
    gone = np.flatnonzero(np.isfinite(best) & (best < log_weights.max() - retire))
    if gone.size == 0:
        return {}, None
    frozen = {}
    for c in gone:
        own = np.flatnonzero(component == c)
        top = own[np.argmax(log_weights[own])]
        frozen[int(c)] = (means[top].copy(), covs[top].copy())
    return frozen, ~np.isin(component, gone)


def merge_cost(means: np.ndarray, covs: np.ndarray, log_weights: np.ndarray
               ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Runnalls' bound for filtering hypotheses as their moment-matched Gaussian.

    With the hypotheses' weights ``w_h`` (normalised among them) the moment-matched
    Gaussian ``N(m, S)`` has the mixture's mean and covariance exactly; Runnalls (2007,
    "Kullback-Leibler approach to Gaussian mixture reduction") bounds the divergence of
    the mixture from it by ``B = 1/2 (log det S - sum_h w_h log det Sigma_h)`` nats.
    Coordinates of zero variance and the same value in every hypothesis (a subspace
    filter's constant, an ended phase) are left out and kept exactly; one of zero variance
    in some but not all, or of zero variance and different values, or a covariance that is
    not positive definite, makes ``B`` infinite.

    Parameters
    ----------
    means : ndarray, shape (G, S)
    covs : ndarray, shape (G, S, S)
    log_weights : ndarray, shape (G,)

    Returns
    -------
    cost : float
        ``B`` (>= 0 up to rounding), or ``inf``.
    mean, cov : ndarray, shapes (S,) and (S, S)
        ``m`` and ``S`` (exactly symmetric).
    weights : ndarray, shape (G,)
        The ``w_h``.
    """
    merged = merge_hypotheses(means, covs, log_weights, np.zeros(means.shape[0], dtype=int),
                              1, 1)
    mean, cov = merged.means[0], merged.covs[0]
    w = np.exp(log_weights - merged.log_weights[0])
    variances = np.diagonal(covs, axis1=1, axis2=2)
    zero = variances == 0.0
    fixed = zero.all(axis=0)
    if (zero & ~fixed).any() or (means[:, fixed] != means[0, fixed]).any():
        return math.inf, mean, cov, w
    mean[fixed] = means[0, fixed]                 # exactly, with no variance (not rounded)
    cov[fixed, :] = 0.0
    cov[:, fixed] = 0.0
    live = np.flatnonzero(~fixed)
    blocks = np.concatenate([covs, cov[None]])[:, live[:, None], live]
    try:
        chol = np.linalg.cholesky(blocks)
    except np.linalg.LinAlgError:
        return math.inf, mean, cov, w
    log_dets = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    return 0.5 * float(log_dets[-1] - w @ log_dets[:-1]), mean, cov, w


def within_components(values: np.ndarray, log_weights: np.ndarray, component: np.ndarray,
                      n_components: int) -> np.ndarray:
    """Each component's mean of ``values`` over its hypotheses, weighted within it.

    The weights are ``exp(log_weights - max over the component)``, so a component far
    below the best, whose responsibilities are all an exact 0, still has its own mean.

    Parameters
    ----------
    values, log_weights : ndarray, shape (H,)
    component : ndarray of int, shape (H,)
    n_components : int

    Returns
    -------
    ndarray, shape (n_components,)
        0 for a component without hypotheses.
    """
    top = _component_best(log_weights, component, n_components)
    within = np.exp(log_weights - top[component])
    mass = np.bincount(component, weights=within, minlength=n_components)
    return np.bincount(component, weights=within * values, minlength=n_components) \
        / np.maximum(mass, 1.0)


# ----------------------------------------------------------------------------- trackers
class JointPhaseTracker:
    """Per-session state of :class:`BayesianIP` and :class:`EnsembleBIP`.

    Parameters
    ----------
    model : FittedModel
        The fitted model's plugin view.
    make_filter : callable
        ``make_filter()`` returns a fresh :class:`JointEKF` or :class:`JointEnsemble`
        started from the model's prior; called on construction and by :meth:`reset`.
    n_hypotheses : int
        Filter components per mixture component (:func:`velocity_hypotheses`), adjacent:
        filter component ``k G + g`` is hypothesis ``g`` of mixture component ``k``.
    prune : float or None
        After each reading, hypotheses whose log weight is more than ``prune`` nats below
        the best are dropped (a :class:`JointEKF` only; each mixture component keeps its
        best one). ``None`` keeps all.
    retire : float or None
        After each reading (and pruning), a mixture component whose best hypothesis is
        more than ``retire`` nats below the best of all is retired (a :class:`JointEKF`
        only): its filters are dropped, so it costs nothing from then on. It is frozen at
        its most probable hypothesis: that state is its weights posterior from then on,
        and its ``per_component`` phase goes on at that hypothesis's velocity (the
        forecast without readings). Its log weight becomes ``-inf`` (its responsibility
        was already an exact 0 below 745 nats). A retired component does not come back;
        the best one is never retired. ``None`` retires none.
    merge : float or None
        Every :data:`MERGE_EVERY` readings, a mixture component whose hypotheses are within
        ``merge`` nats of their moment-matched Gaussian (:func:`merge_cost`) is filtered as
        that Gaussian from then on (a :class:`JointEKF` only). ``None`` merges none.
    merge_drift : float or None
        With it, a component is merged only once its hypotheses' log weights relative to
        its best have moved by at most ``merge_drift`` nats from each check to the next
        over the last :data:`MERGE_CHECKS` checks: the readings no longer tell them apart.
        ``None``: on ``merge`` alone.

    Attributes
    ----------
    filter : JointEKF or JointEnsemble
        The joint filter, inspectable between readings.
    component : ndarray of int, shape (H,)
        The mixture component of each of the filter's live components.
    retired : dict of int to int
        The retired components and the number of readings when each was retired.
    """

    def __init__(self, model: Any, make_filter: Callable[[], JointEKF | JointEnsemble],
                 n_hypotheses: int = 1, *, share_posterior: bool = True,
                 prune: float | None = None, retire: float | None = None,
                 merge: float | None = None, merge_drift: float | None = None) -> None:
        self.model = model
        self._make_filter = make_filter
        self._n_hypotheses = n_hypotheses
        self._share = share_posterior
        self._prune = prune
        self._retire = retire
        self._merge = merge
        self._merge_drift = merge_drift
        self.reset()

    def reset(self) -> None:
        """Back to the prior (an ensemble is drawn again; its generator continues)."""
        self.filter = self._make_filter()
        self._n_components = self.filter.log_weights.size // self._n_hypotheses
        self.component = np.repeat(np.arange(self._n_components), self._n_hypotheses)
        self.retired: dict[int, int] = {}
        self._frozen: dict[int, tuple[np.ndarray, np.ndarray]] = {}   # state mean, cov
        # per merge check: each component's log weights relative to its best hypothesis
        self._relative_history: list[dict[int, np.ndarray]] = []
        self._n_readings = 0
        self._started = False

    def _analyse(self, z: np.ndarray) -> None:
        self.filter.update(z)
        self._n_readings += 1
        if not isinstance(self.filter, JointEKF):
            return
        if self._prune is not None and self.component.size > self._live_components():
            keep = hypotheses_to_keep(self.filter.log_weights, self.component, self._prune)
            if keep is not None:
                self.filter.keep(keep)
                self.component = self.component[keep]
        lw = self.filter.log_weights
        # a component's best is at least the smallest log weight: none can be retired
        # while the log weights span less than ``retire``
        if (self._retire is not None and self._live_components() > 1
                and lw.max() - lw.min() > self._retire):
            self._retire_components(self._retire)
        if (self._merge is not None and self._n_readings % MERGE_EVERY == 0
                and self.component.size > self._live_components()):
            self._merge_converged(self._merge)

    def _live_components(self) -> int:
        """The mixture components not retired."""
        return self._n_components - len(self.retired)

    def _one_per_task(self) -> bool:
        """Whether every mixture component has one filter and none is retired.

        From the start with one velocity hypothesis, or once each task's are merged.
        """
        return self.component.size == self._n_components and not self.retired

    def _merge_converged(self, tolerance: float) -> None:
        """Filter each component whose hypotheses have converged as one Gaussian.

        A component's hypotheses are replaced by their moment-matched Gaussian (its mean,
        covariance and log-sum-exp log weight: every estimate and posterior of this reading
        stays the same) when :func:`merge_cost` is at most ``tolerance`` nats and, with a
        ``merge_drift``, their relative log weights have held still (:meth:`_settled`).
        """
        f = self.filter
        component = self.component
        groups = component_ranges(component, self._n_components)   # (k, first, end)
        if self._merge_drift is not None:
            lw = f.log_weights.tolist()
            relative = {}
            for k, first, end in groups:
                top = max(lw[first:end])
                relative[k] = [v - top for v in lw[first:end]]
            self._relative_history = [*self._relative_history, relative][-MERGE_CHECKS - 1:]
        keep = None
        means = covs = log_w = previous = None
        for k, first, end in groups:
            if end - first < 2 or (self._merge_drift is not None and not self._settled(k)):
                continue
            rows = slice(first, end)
            cost, mean, cov, w = merge_cost(f.means[rows], f.covs[rows], f.log_weights[rows])
            if not cost <= tolerance:
                continue
            if means is None:
                means, covs, log_w = f.means.copy(), f.covs.copy(), f.log_weights.copy()
                previous = None if f._previous is None else f._previous.copy()
                keep = np.ones(component.size, dtype=bool)
            means[first], covs[first] = mean, cov
            log_w[first] = logsumexp(f.log_weights[rows])
            if previous is not None:
                previous[first] = w @ previous[rows]
            keep[first + 1:end] = False
        if means is None:
            return
        f.means, f.covs, f.log_weights, f._previous = means, covs, log_w, previous
        f.keep(keep)
        self.component = component[keep]

    def _settled(self, k: int) -> bool:
        """Whether component ``k``'s hypotheses have held their relative log weights.

        At most ``merge_drift`` nats from each of the last :data:`MERGE_CHECKS` checks to
        the next, with the same hypotheses at each (a pruned one starts the count again).
        """
        history = self._relative_history
        if len(history) <= MERGE_CHECKS:
            return False
        size = len(history[-1][k])
        for before, after in zip(history[:-1], history[1:], strict=True):
            if len(before.get(k, ())) != size:
                return False
            if max(abs(x - y) for x, y in zip(after[k], before[k], strict=True)) > \
                    self._merge_drift:
                return False
        return True

    def _retire_components(self, retire: float) -> None:
        """Retire the components more than ``retire`` nats below the best (see the class)."""
        f = self.filter
        frozen, keep = retire_components(f.log_weights, self.component, self._n_components,
                                         retire, f.means, f.covs)
        if keep is None:
            return
        self._frozen.update(frozen)
        self.retired.update(dict.fromkeys(frozen, self._n_readings))
        f.keep(keep)
        self.component = self.component[keep]

    def update(self, reading: np.ndarray, *, phase: float | None = None,
               t: float | None = None, posterior: BlockPosterior | None = None
               ) -> PhaseEstimate:
        """One filter step: forecast (from the second reading on), then analysis.

        Parameters
        ----------
        reading : ndarray, shape (P,)
            The observed agent's reading.
        phase, t
            Ignored (the phase is estimated; the step is one reading).
        posterior : BlockPosterior, optional
            Ignored: the filter keeps its own joint state and responsibilities.

        Returns
        -------
        PhaseEstimate
            Responsibility-weighted phase in [0, 1], its std (within- and
            between-component), the weighted velocity per reading and each mixture
            component's phase (weighted over its velocity hypotheses).

        Raises
        ------
        ValueError
            A reading of the wrong shape or with NaN/inf, or an innovation covariance that
            is not positive definite.
        """
        z = check_reading(reading, self.filter.n_dofs)
        if self._started:
            self.filter.predict()
        self._started = True
        self._analyse(z)
        return self._estimate()

    def _estimate(self) -> PhaseEstimate:
        tau, var, vel = self.filter.phase_moments()
        lw = self.filter.log_weights
        resp = np.exp(lw - lw.max())                                    # log-space softmax
        resp /= resp.sum()
        phase = float(resp @ tau)
        spread = float(resp @ (var + (tau - phase) ** 2))
        posterior = None
        if self._one_per_task():
            per_component = tau.copy()
        elif self._n_components == 1:           # one task: its phase is the phase
            per_component = np.array([phase])
        else:                                   # weighted over each component's hypotheses
            states = None
            if self._share:
                posterior, states = self._posterior_and_states()
            if states is not None:              # the same within-component weights
                per_component = states[:, 0].copy()
            else:
                per_component = within_components(tau, lw, self.component, self._n_components)
            for c, at in self.retired.items():           # its forecast without readings
                mean = self._frozen[c][0]
                per_component[c] = min(mean[0] + (self._n_readings - at) * mean[1], 1.0)
        if posterior is None and self._share:
            posterior = self.weights_posterior()
        return PhaseEstimate(min(max(phase, 0.0), 1.0), math.sqrt(max(spread, 0.0)),
                             float(resp @ vel), per_component, posterior)

    def weights_posterior(self) -> BlockPosterior:
        """The filter's posterior over the observed weights, one Gaussian per component.

        The weight block of each filter's state (the ensemble's sample mean and covariance
        of its members); a component's velocity hypotheses are merged by
        :func:`merge_hypotheses`.
        """
        return self._posterior_and_states()[0]

    def _posterior_and_states(self) -> tuple[BlockPosterior, np.ndarray | None]:
        """:meth:`weights_posterior`, and an EKF's merged whole states ``(K, D)`` or ``None``.

        The states' phases are the per-component phases; ``None`` when nothing was merged
        (one hypothesis per component, none retired) or for an ensemble.
        """
        f = self.filter
        skip = 0
        # deferred merges below are safe: the EKF replaces, never edits, its arrays, and the
        # ensemble's moments are new arrays
        if isinstance(f, JointEKF):
            means, covs, skip = f.means, f.covs, 2                      # whole states
        else:
            members = f.members[..., 2:]                                # (K, E, M)
            means = members.mean(axis=1)
            dev = members - means[:, None, :]
            covs = dev.transpose(0, 2, 1) @ dev / (members.shape[1] - 1)
            covs = 0.5 * (covs + covs.transpose(0, 2, 1))
        log_w = np.asarray(f.log_weights, dtype=float)
        p = self.model.n_observed_dofs
        states = None
        if self._one_per_task():                          # each task's filter: itself
            merged = BlockPosterior(means[:, skip:], covs[:, skip:, skip:], log_w, p)
        else:
            merged, states = merge_hypotheses(means, covs, log_w, self.component,
                                              self._n_components, p, skip=skip, deferred=True,
                                              frozen=self._frozen, with_states=True)
        if isinstance(f, JointEKF):
            return f.weights(merged), states
        return merged, None

    def batch(self, observed_rows: np.ndarray, phases: np.ndarray | None) -> np.ndarray:
        """Phases of a whole prefix, shape ``(n_steps,)``, from a fresh filter.

        With ``phases`` given they are returned (clamped to [0, 1]) and the filter is fed
        each row with its phase observed exactly (:meth:`JointEKF.observe_phase`), so that
        later :meth:`update` calls continue from the prefix.
        """
        rows = check_rows(observed_rows, self.model.n_observed_dofs)
        self.reset()
        if phases is None:
            return np.array([self.update(row).phase for row in rows], dtype=float)
        given = check_given_phases(phases, rows.shape[0])
        for row, tau in zip(rows, given, strict=True):
            z = check_reading(row, self.filter.n_dofs)
            if self._started:
                self.filter.predict()
            self._started = True
            self.filter.observe_phase(float(tau))
            self._analyse(z)
        return given


# --------------------------------------------------------------------------- estimators
#: ``expected_length`` of the fixed velocity prior when the model has no ``lengths_``
DEFAULT_EXPECTED_LENGTH = 150.0


class _JointEstimator:
    """Parameters shared by ``bip`` and ``ensemble`` (validated on construction)."""

    def __init__(self, expected_length: float | None, velocity_spread: float,
                 velocity_weights: bool, min_speed: float, max_speed: float,
                 initial_phase_std: float, phase_noise: float, velocity_noise: float,
                 noise_scale: float, share_posterior: bool) -> None:
        self.expected_length = None if expected_length is None else check_range(
            expected_length, "expected_length", 1.0, open_low=True)
        self.velocity_spread = check_positive_float(velocity_spread, "velocity_spread",
                                                    allow_zero=True)
        if not isinstance(velocity_weights, bool):
            raise ValueError(f"velocity_weights must be True or False, got {velocity_weights!r}")
        self.velocity_weights = velocity_weights
        self.min_speed = check_range(min_speed, "min_speed", 0.0, 1.0)
        self.max_speed = check_range(max_speed, "max_speed", 1.0)
        self.initial_phase_std = check_positive_float(initial_phase_std, "initial_phase_std",
                                                      allow_zero=True)
        self.phase_noise = check_positive_float(phase_noise, "phase_noise", allow_zero=True)
        self.velocity_noise = check_positive_float(velocity_noise, "velocity_noise",
                                                   allow_zero=True)
        self.noise_scale = check_positive_float(noise_scale, "noise_scale")
        if not isinstance(share_posterior, bool):
            raise ValueError(f"share_posterior must be True or False, got {share_posterior!r}")
        self.share_posterior = share_posterior

    def velocity_prior(self, model: Any) -> VelocityPrior:
        """The initial velocity of every component for a fitted model (or its ``fitted_``).

        :func:`demonstrated_velocity_prior` (with the covariances with the weights when
        ``velocity_weights``) unless ``expected_length`` is given or the model has no
        ``lengths``; then :func:`fixed_velocity_prior` with ``expected_length`` (150 when
        ``None``) and ``velocity_spread``.
        """
        model = as_fitted(model)
        learned = None if self.expected_length is not None else demonstrated_velocity_prior(
            model, with_weights=self.velocity_weights)
        if learned is not None:
            return learned
        return fixed_velocity_prior(model.observed_prior.means.shape[0],
                                    self.expected_length or DEFAULT_EXPECTED_LENGTH,
                                    self.velocity_spread)

    def _filter_options(self, velocity: VelocityPrior) -> dict[str, Any]:
        v0 = velocity.reference
        return {"initial_phase": (0.0, self.initial_phase_std),
                "process_noise": (self.phase_noise * v0, self.velocity_noise * v0),
                "velocity_bounds": velocity.bounds(self.min_speed, self.max_speed)}

    def params(self) -> dict[str, Any]:
        """The constructor parameters (JSON-serialisable)."""
        return {"expected_length": self.expected_length,
                "velocity_spread": self.velocity_spread,
                "velocity_weights": self.velocity_weights, "min_speed": self.min_speed,
                "max_speed": self.max_speed, "initial_phase_std": self.initial_phase_std,
                "phase_noise": self.phase_noise, "velocity_noise": self.velocity_noise,
                "noise_scale": self.noise_scale, "share_posterior": self.share_posterior}




class BayesianIP(_JointEstimator):
    """Bayesian interaction primitives: an EKF over phase, velocity and weights.

    Campbell & Ben Amor (CoRL 2017); see the module docstring for the model and the
    handling of mixtures. Cost per reading ``O(K G P N D)`` with ``D = P N + 2``, or
    ``O(K G P D^2)`` with ``D = r + 3`` in a subspace of ``r`` directions (``subspace``).

    Parameters
    ----------
    expected_length : float, optional
        Typical number of readings of a whole movement (> 1): the prior velocity is then
        ``N(v0, (velocity_spread v0)^2)`` with ``v0 = 1 / (expected_length - 1)`` phase per
        reading, independent of the weights. ``None`` (default): the prior learned from the
        training demonstrations' lengths (:func:`demonstrated_velocity_prior`), ``v0`` their
        mean velocity; a model without ``lengths_`` (loaded from an older file) uses 150.
    velocity_spread : float
        Std of the initial velocity relative to ``v0`` when the prior is not learned (>= 0).
    velocity_weights : bool
        With the learned prior, start from the joint Gaussian of velocity and weights
        (their covariance ``c_k`` in the initial state), so that the velocity follows the
        weights as the readings determine them. False: independent, the learned mean and
        variance only.
    n_velocities : int
        ``G`` (>= 1): the velocity prior of each component is split into a Gaussian sum of
        ``G`` hypotheses, one EKF each (:func:`velocity_hypotheses`); ``G`` times the cost.
    min_speed, max_speed : float
        The velocity is clamped to ``[min_speed * slowest, max_speed * fastest]``
        (:meth:`VelocityPrior.bounds`: the slowest and fastest demonstrated velocities,
        ``v0`` for a fixed prior; ``0 <= min_speed <= 1 <= max_speed``): by default
        movements of half the shortest to twice the longest demonstration.
    initial_phase_std : float
        Std of the initial phase around 0 (>= 0).
    phase_noise, velocity_noise : float
        Process noise stds per reading of the phase and the velocity, relative to ``v0``
        (>= 0). The phase of a demonstration is its normalised time, so in the data the
        velocity is constant over each movement and the process noise only has to allow
        for a movement that changes speed. Measured on the benchmark family (10 held-out
        demonstrations per member, phase error at 30 / 50 / 80 % observed, averaged over
        the ten members): 0.078 / 0.125 / 0.116 with 0.2 and 0.05 (the defaults before)
        and one velocity hypothesis, 0.073 / 0.101 / 0.076 with 0 and 0 and one
        hypothesis, 0.055 / 0.068 / 0.044 with 0.01 and 0.005 and five (the defaults;
        velocity bounds as before).
    noise_scale : float
        The filter's observation noise variance is ``noise_scale * r`` (> 0), with ``r``
        the residual of the weight fit (the model's ``observation_noise_`` over its
        ``noise_scale_``: the filter does not follow the scale the model chose for
        conditioning at a known phase; with it, ``16 alpha``, the RMSE on the benchmark
        family was higher on six of the ten members, e.g. 2.5 / 2.0 / 1.3 times the
        true-phase oracle at 30 / 50 / 80 % on narrow-speed against 1.7 / 1.7 / 1.2, and
        equal on three). The residual of a reading under the *prior* is not white (it is
        correlated along the movement), so with ``alpha`` itself the filter grows
        over-confident in its weights within a few readings and then explains every new
        reading by the weights instead of the phase: the phase lags. On the synthetic
        handover (``mixip bench --only phase``: 40 training, 50 held-out) the mean phase
        error of ``bip`` at 80 % observed is 0.045 with ``noise_scale=1`` and 0.030 with
        16; on the recorded UR5 reaches 0.17 and 0.08 (RMSE 177 % and 66 % above the
        true-phase oracle, 20 and 5 runs of 50 lost).
    share_posterior : bool
        Hand the filter's posterior over the observed weights to the session with every
        estimate (``PhaseEstimate.posterior``; default True), which the session then uses
        for its predictions instead of conditioning at the point phase with ``alpha``. The
        filter's posterior carries the phase uncertainty of every past reading: on the
        handover, ``bip`` at 30 / 50 / 80 % observed goes from +0 / +13 / +14 % above the
        true-phase oracle to +8 / +9 / +7 %, and on the UR5 reaches from +54 / +71 / +66 %
        to +43 / +61 / +48 % (``n_velocities=5``: from +43 / +44 / +44 % to +30 / +24 /
        +26 %).
    prune : float or None
        Velocity hypotheses whose log posterior falls more than ``prune`` nats below the
        best are dropped (> 0; default 40, a weight below 4e-18 of the best, which changes
        no merged moment beyond rounding); every mixture component keeps its best one.
        Once a task is recognised its rivals then cost one filter each, and report that
        filter's phase and weights as their own (``per_component``: the rival's phase *if*
        it were the task, at a posterior weight below 4e-18). ``None`` keeps all ``K G``.
    retire : float or None
        A mixture component whose best hypothesis falls more than ``retire`` nats below the
        best of all is retired (> 0; default 1000): its filter is dropped and it is frozen
        as it was (:class:`JointPhaseTracker`). Beyond 745 nats a weight is an exact 0 in
        double precision, so with the default no merged moment, command or band changes
        beyond rounding while the component would have stayed that far below; once a task
        is recognised the rivals then cost nothing instead of one filter each (on
        ``handover-tools``, four tasks, they fall 25,000-30,000 nats below by 30 % of an
        episode). ``None`` keeps every component.
    subspace : float or None
        Filter each component's weights in the span of its prior that readings can move
        (:class:`SubspaceEKF`, :mod:`mixip.plugins.weight_subspace`): the eigen-directions
        whose prior variance times the largest squared basis row is at most ``subspace``
        times the filter's observation noise variance are left at their prior (in
        ``(0, 1e-3]``; default ``1e-6``: every innovation, gain and likelihood changes by a
        relative ``1e-6`` at most). It applies when at least half of the directions go,
        as at covariance floor 0 with fewer demonstrations than half the weights, whose
        directions outside the demonstrations hold ``1e-10`` of the mean variance;
        otherwise, and with ``None``, the filter is over every weight. On the recorded
        scenes' models (60 demonstrations, floor 0): 62 states instead of 122 and 182,
        phases within 1.3e-8 and 4.7e-10 of the full filter's and a step of 310-320 µs
        instead of 340-360 µs (``handover``, 30 bases) and 348 µs instead of 511 µs
        (``brigade``, 20 bases).
    covariance_floor : float or None
        The filters start from the demonstrations' own covariance of the observed weights
        with this relative floor (>= 0, default 0;
        :func:`~mixip.plugins.demonstrated_prior.demonstrated_prior`), as
        ``velocity-grid``'s do; ``None``: the model's, whose floor the cross-validation
        chose for the mean at the true phase. The predictions still go through the model's
        regression. On the benchmark family, the UR5 reaches and the strokes (100 held-out
        demonstrations per member, ``benchmarks/peers.py``) the RMSE over the true-phase
        oracle was 1.443 in geometric mean over the 36 points against 1.449 with the
        model's (only the five members whose cross-validation chose a floor change:
        amplitude 2.38 / 1.65 / 1.07 against 2.43 / 1.86 / 1.10 at 30 / 50 / 80 %
        observed, 10 demonstrations 1.97 / 2.53 / 1.61 against 1.78 / 2.45 / 1.79), 65
        runs losing the phase in both. At floor 0 the ``subspace`` applies to every model
        with fewer demonstrations than half its observed weights.
    merge : float or None
        Every :data:`MERGE_EVERY` readings, a component whose velocity hypotheses are
        within ``merge`` nats of their moment-matched Gaussian (:func:`merge_cost`,
        Runnalls' bound on the divergence) and whose weights have held still
        (``merge_drift``) is filtered as that one Gaussian from then on (> 0; default 0.1;
        ``None`` never merges). The merge keeps that reading's estimate and posterior (the
        component's mean, covariance and weight); afterwards the one filter only
        approximates the mixture. On the ``brigade`` scene's model (60 demonstrations, five
        hypotheses) the hypotheses agree on the phase to 1e-3 and on the velocity to 0.5 %
        from a fifth of an episode on, and their relative weights stop moving: replaying
        ten recordings, nine were merged at 27-48 % of the episode, and a step took
        375-385 instead of 452-496 µs (three rounds, alternating); closed loop (20
        episodes) 19.8x real time instead of 18.7x.
    merge_drift : float or None
        A component is merged only when its hypotheses' log weights relative to its best
        have moved by at most ``merge_drift`` nats from each check to the next over the
        last :data:`MERGE_CHECKS` checks (> 0; default 0.05; ``None``: on ``merge``
        alone): the readings no longer tell them apart. Runnalls' bound alone is near 0
        whenever one hypothesis holds nearly all the weight, even while the readings still
        move the others' by several nats, and a merge then drops hypotheses a later
        reading would have favoured. With ``merge=0.1`` alone, on the benchmark family,
        the UR5 reaches and the strokes (100 held-out demonstrations per member, phases of
        ``bip``), 10 demonstrations lost the phase in 6 runs instead of 2 (RMSE at 50 %
        observed 0.0957 against 0.0876) and the strokes' RMSE at 30 % rose from 0.0212 to
        0.0226; with the default ``merge_drift`` every held-out demonstration's RMSE at 30,
        50 and 80 % observed was within 5.3e-5 (a relative 3.1e-3, lengths 50-500) of
        never merging, every median the same to the four digits printed, and the same 65
        runs lost the phase.
    """

    def __init__(self, *, expected_length: float | None = None, velocity_spread: float = 0.3,
                 velocity_weights: bool = True, n_velocities: int = 5,
                 min_speed: float = 0.5, max_speed: float = 2.0,
                 initial_phase_std: float = 0.02, phase_noise: float = 0.01,
                 velocity_noise: float = 0.005, noise_scale: float = 16.0,
                 share_posterior: bool = True, prune: float | None = 40.0,
                 retire: float | None = 1000.0, subspace: float | None = 1e-6,
                 covariance_floor: float | None = 0.0, merge: float | None = 0.1,
                 merge_drift: float | None = 0.05) -> None:
        super().__init__(expected_length, velocity_spread, velocity_weights, min_speed,
                         max_speed, initial_phase_std, phase_noise, velocity_noise,
                         noise_scale, share_posterior)
        self.n_velocities = check_int(n_velocities, "n_velocities", minimum=1)
        self.prune = None if prune is None else check_positive_float(prune, "prune")
        self.retire = None if retire is None else check_positive_float(retire, "retire")
        self.subspace = None if subspace is None else check_range(subspace, "subspace", 0.0,
                                                                  1e-3, open_low=True)
        self.covariance_floor = None if covariance_floor is None else check_positive_float(
            covariance_floor, "covariance_floor", allow_zero=True)
        self.merge = None if merge is None else check_positive_float(merge, "merge")
        self.merge_drift = None if merge_drift is None else check_positive_float(
            merge_drift, "merge_drift")

    def start(self, model: Any) -> JointPhaseTracker:
        """Return a fresh tracker for a :class:`~mixip.interfaces.FittedModel` (or a model)."""
        model = as_fitted(model)
        if self.covariance_floor is not None:
            model = dataclasses.replace(model, observed_prior=demonstrated_prior(
                model, self.covariance_floor))
        velocity = self.velocity_prior(model)
        prior, v_means, v_stds, cross = velocity_hypotheses(model.observed_prior, velocity,
                                                            self.n_velocities)
        options = self._filter_options(velocity)
        # the weight fit's residual, whatever noise scale the model chose for conditioning
        residual = model.observation_noise / model.noise_scale
        alpha = residual * self.noise_scale
        subspace = None if self.subspace is None else WeightSubspace.of(
            model.observed_prior, alpha, model.basis, self.subspace)
        options.update(initial_velocity=(v_means, v_stds), velocity_cross=cross)
        if subspace is None:
            def make() -> JointEKF:
                return JointEKF(prior, model.basis, alpha, **options)
        else:
            component = np.repeat(np.arange(model.observed_prior.means.shape[0]),
                                  self.n_velocities)

            def make() -> JointEKF:
                return SubspaceEKF(prior, subspace, component, model.basis, alpha, **options)
        return JointPhaseTracker(model, make, self.n_velocities,
                                 share_posterior=self.share_posterior, prune=self.prune,
                                 retire=self.retire, merge=self.merge,
                                 merge_drift=self.merge_drift)

    def params(self) -> dict[str, Any]:
        """The constructor parameters (JSON-serialisable)."""
        return {**super().params(), "n_velocities": self.n_velocities, "prune": self.prune,
                "retire": self.retire, "subspace": self.subspace,
                "covariance_floor": self.covariance_floor, "merge": self.merge,
                "merge_drift": self.merge_drift}


class EnsembleBIP(_JointEstimator):
    """Ensemble Bayesian interaction primitives: an ensemble Kalman filter.

    Campbell, Stepputtis & Ben Amor (RSS 2019), with the stochastic (perturbed
    observations) analysis; see the module docstring. Cost per reading
    ``O(K E P (N + D))`` with ``D = P N + 2``.

    Parameters
    ----------
    n_members : int
        Ensemble size ``E`` per mixture component (>= 2).
    expected_length : float, optional
        Typical number of readings of a whole movement (> 1): the prior velocity is then
        ``N(v0, (velocity_spread v0)^2)`` with ``v0 = 1 / (expected_length - 1)`` phase per
        reading, independent of the weights. ``None`` (default): the prior learned from the
        training demonstrations' lengths (:func:`demonstrated_velocity_prior`), ``v0`` their
        mean velocity; a model without ``lengths_`` (loaded from an older file) uses 150.
    velocity_spread : float
        Std of the initial velocity relative to ``v0`` when the prior is not learned (>= 0).
    velocity_weights : bool
        With the learned prior, start from the joint Gaussian of velocity and weights
        (their covariance ``c_k`` in the initial state), so that the velocity follows the
        weights as the readings determine them. False: independent, the learned mean and
        variance only.
    min_speed, max_speed : float
        Every member's velocity is clamped to ``[min_speed * slowest, max_speed *
        fastest]`` (:meth:`VelocityPrior.bounds`; ``0 <= min_speed <= 1 <= max_speed``).
    initial_phase_std : float
        Std of the initial phase around 0 (>= 0).
    phase_noise, velocity_noise : float
        Process noise stds per reading of the phase and the velocity, relative to ``v0``
        (>= 0).
    noise_scale : float
        The filter's observation noise variance is ``noise_scale * alpha`` (> 0); see
        :class:`BayesianIP`.
    share_posterior : bool
        As for :class:`BayesianIP`, but off by default: the members' sample covariance over
        ``P N`` weights is a poor posterior early on (on the handover +31 % above the oracle
        at 30 % observed, against +10 % without sharing).
    seed : int or None
        Seed of each tracker's ``numpy.random.Generator`` (every session then starts from
        the same seed). ``None`` takes the model's ``random_state``: an int seeds every
        session alike, a Generator is drawn from by the sessions in turn, ``None`` gives
        fresh OS entropy. numpy's global random state is never used.
    """

    def __init__(self, n_members: int = 100, *, expected_length: float | None = None,
                 velocity_spread: float = 0.3, velocity_weights: bool = True,
                 min_speed: float = 0.5, max_speed: float = 2.0,
                 initial_phase_std: float = 0.02, phase_noise: float = 0.2,
                 velocity_noise: float = 0.05, noise_scale: float = 16.0,
                 share_posterior: bool = False, seed: int | None = None) -> None:
        super().__init__(expected_length, velocity_spread, velocity_weights, min_speed,
                         max_speed, initial_phase_std, phase_noise, velocity_noise,
                         noise_scale, share_posterior)
        self.n_members = check_int(n_members, "n_members", minimum=2)
        self.seed = None if seed is None else check_int(seed, "seed", minimum=0)

    def start(self, model: Any, *, rng: np.random.Generator | int | None = None
              ) -> JointPhaseTracker:
        """Return a fresh tracker for a fitted model.

        Parameters
        ----------
        model : FittedModel or InteractionPrimitives
            The fitted model (its :class:`~mixip.interfaces.FittedModel`).
        rng : numpy.random.Generator or int, optional
            The tracker's generator (or its seed); default from ``seed``, else from
            the model's ``random_state``.
        """
        model = as_fitted(model)
        if rng is None:
            rng = self.seed if self.seed is not None else model.random_state
        generator = as_generator(rng)
        velocity = self.velocity_prior(model)
        options = self._filter_options(velocity)
        return JointPhaseTracker(model, lambda: JointEnsemble(
            model.observed_prior, model.basis, model.observation_noise * self.noise_scale,
            n_members=self.n_members, rng=generator,
            initial_velocity=(velocity.means, np.sqrt(velocity.variances)),
            velocity_cross=velocity.cross, **options), share_posterior=self.share_posterior)

    def params(self) -> dict[str, Any]:
        """The constructor parameters (JSON-serialisable)."""
        return {"n_members": self.n_members, **super().params(), "seed": self.seed}
