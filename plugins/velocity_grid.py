r"""Exact phase estimation for a movement of one speed: a grid of Kalman filters.

The phase of a demonstration is its normalised time: reading ``t`` of a movement of
``T`` readings is at ``tau_t = t / (T - 1) = t v``. So for a movement that, like every
demonstration, is observed from its start, the phase of *every* reading follows from one
unknown number, the velocity ``v`` (phase per reading), and the estimation problem is the
posterior over ``v`` and the weights, not a filter over a drifting phase.

Given ``v`` the readings are linear-Gaussian in the observed weights (eq. 3.20-3.22, with
the model's correlated reading noise, :mod:`mixip.noise`), so ``p(w_o | z_1..t, v)`` is
an exact Kalman filter and ``p(z_1..t | v)`` its exact marginal likelihood (the product of
the innovation densities). :class:`VelocityGrid` runs one such filter per velocity of a
grid and per mixture component, updated together in one batched step, with the prior
masses of :class:`GridPrior`: a Gaussian kernel density of the demonstrated velocities
``v_i = 1 / (T_i - 1)`` (weighted by the demonstrations' responsibilities), times the
grid spacing, and the weights' Gaussian conditional on the velocity. That Gaussian has the
demonstrations' own covariance (:func:`demonstrated_prior`, by default without the
covariance floor the model chose for its mean at the true phase: a floor lets a misplaced
phase pass as a change of shape). The posterior over
the hypotheses is then exact on the grid,

``log P(k, v_g | z_1..t) = log P(k, v_g) + sum_s log N(z_s; H_s mu_s, H_s Sigma_s H_s^T
+ alpha I) + const``

(``H_s`` at ``tau_s = min(s v_g, 1)``: a movement past its end stays at phase 1; eq.
3.17-3.19 per filter), and nothing is linearised: the phase uncertainty is the spread of
the grid's posterior, however multimodal.

**Refinement.** A fixed grid resolves the velocity only to its spacing, and a likelihood
sharper than the spacing puts all the mass on one grid point: the phase is then off by up
to half a spacing times the readings so far. So when the hypotheses of a component that
hold any mass (within 20 nats of its best), widened by one spacing on each side, span at
most half of its grid, the component gets a new grid of as many velocities over that
span, each conditioned exactly on the whole prefix at once
(:meth:`~mixip.gaussian.BlockPosterior.condition_batch`), with the prior masses of the new
spacing. A refinement costs ``G`` batch conditionings; it stops once the spacing is below
``1e-3`` of the velocity.

Compared with ``bip`` (an EKF whose phase may drift), this model cannot follow a
movement that changes speed part-way relative to the demonstrations; it can follow one
that is uniformly faster or slower.

The estimate reports the posterior mean and std of the current reading's phase, the mean
velocity, each component's phase, and (``share_posterior``) the posterior over the
observed weights: per component, the moment-matched mixture of its filters
(:func:`~mixip.plugins.bayesian_ip.merge_hypotheses`: exact first and second moments, so
the session's predictions, linear in the weights, have the exact posterior mean).
:meth:`VelocityGridTracker.batch` returns the *smoothed* phases of a prefix,
``E[min(t v, 1) | all readings]``: the phases every past reading had under the final
posterior, not the filtered ones.

Cost per reading ``O(K G P N M)`` (``M = P N``), or ``O(K G P D^2)`` with ``D = r + 1``
in a subspace of ``r`` directions (``subspace``). Hypotheses whose posterior falls more
than ``prune`` nats below the best are no longer updated (a component keeps at least its
best one), and a component whose best falls more than ``retire`` nats below is retired
(its filters dropped, as in :class:`~mixip.plugins.bayesian_ip.JointPhaseTracker`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from mixip.gaussian import LOG_2PI, BlockPosterior, downdate, logsumexp
from mixip.interfaces import PhaseEstimate, as_fitted
from mixip.noise import WhiteningState, whiten, whiten_step, whiten_with_state
from mixip.plugins.demonstrated_prior import (
    demo_responsibilities,
    demonstrated_prior,
    fit_noise_covariance,
)
from mixip.plugins.weight_subspace import WeightSubspace, component_ranges
from mixip.validation import (
    check_given_phases,
    check_int,
    check_positive_float,
    check_range,
    check_reading,
    check_rows,
)

from .bayesian_ip import (
    DEFAULT_EXPECTED_LENGTH,
    VelocityPrior,
    demonstrated_velocity_prior,
    fixed_velocity_prior,
    hypotheses_to_keep,
    merge_hypotheses,
    retire_components,
    within_components,
)

__all__ = ["VelocityGrid", "VelocityGridTracker", "GridPrior", "LIVE_NATS",
           "FINEST_SPACING", "demonstrated_prior", "fit_noise_covariance", "whitened_row_gain"]

#: Silverman's rule of thumb, ``h = 1.06 sigma n^(-1/5)``
_SILVERMAN = 1.06
#: hypotheses within this many nats of their component's best count as holding mass
LIVE_NATS = 20.0
#: no refinement below this spacing relative to the velocity
FINEST_SPACING = 1e-3


def _spacing(velocities: np.ndarray) -> float:
    """Spacing of an evenly spaced grid (1 for a single velocity)."""
    if velocities.size < 2:
        return 1.0
    return float(velocities[-1] - velocities[0]) / (velocities.size - 1)


def whitened_row_gain(basis: Any, rho: float, max_step: float, white: float = 0.0) -> float:
    """How far a whitened reading's row can exceed a basis row in squared norm (>= 1).

    With AR(1) noise a reading's row is ``(phi(tau_t) - rho phi(tau_t - d)) / sqrt(1 -
    rho^2)`` (:func:`mixip.noise.whiten`) with the phase step ``0 <= d <= max_step`` (the
    grid's fastest velocity; the first row is ``phi`` itself). The worst case ``(1 + rho) /
    (1 - rho)`` needs rows of opposite signs; consecutive rows of a smooth basis are
    close, so this takes twice the largest ratio over 401 phases and 16 steps instead
    (:meth:`WeightSubspace.of <mixip.plugins.weight_subspace.WeightSubspace.of>`'s
    ``row_gain``). With a white share ``white = kappa > 0`` a whitened row depends on
    every row before it (``(phi_t - rho hat phi_{t-1}) / sqrt(s_t)``, whose worst case is
    ``(1 + rho)^2 / (1 - rho^2 (1 - kappa))``): the rows are whitened along the grid's own
    paths instead, phases ``min(t d, 1)`` at the 16 steps ``d``, and the ratio doubled as
    above. 1 for ``rho = 0`` or ``white = 1``.
    """
    if rho <= 0.0 or white >= 1.0:
        return 1.0
    tau = np.linspace(0.0, 1.0, 401)
    rows = np.asarray(basis(tau), dtype=float)
    reach = float(np.max(np.einsum("tn,tn->t", rows, rows)))
    steps = np.linspace(0.0, max_step, 17)[1:]
    if white > 0.0:
        n_readings = int(math.ceil(1.0 / steps[0])) + 1
        t = np.arange(n_readings, dtype=float)
        paths = np.concatenate([np.asarray(basis(np.minimum(t * d, 1.0)), dtype=float)
                                for d in steps], axis=1)               # (T, 16 N)
        white_rows, _, _ = whiten(paths, np.zeros((n_readings, 1)), rho, white)
        per_path = white_rows.reshape(n_readings, steps.size, -1)
        norms = np.einsum("tkn,tkn->tk", per_path, per_path)
        return max(1.0, 2.0 * float(np.max(norms)) / max(reach, 1e-300))
    worst = 0.0
    for step in steps:
        ar_rows = (rows - rho * np.asarray(basis(np.maximum(tau - step, 0.0)))) \
            / math.sqrt(1.0 - rho * rho)
        worst = max(worst, float(np.max(np.einsum("tn,tn->t", ar_rows, ar_rows))))
    return max(1.0, 2.0 * worst / max(reach, 1e-300))


class GridPrior:
    """The prior over ``(k, v)`` and the weights given ``v``: what starts every hypothesis.

    Component ``k``'s velocity density ``p_k`` is a Gaussian kernel density of the
    demonstrated velocities (``demo_velocities`` given; bandwidth Silverman's rule times
    ``bandwidth``, at least one grid spacing) or the Gaussian of ``velocity``. A hypothesis
    at ``v`` on a grid of spacing ``dv`` has the prior mass ``alpha_k p_k(v) dv / Z_k``
    (``Z_k`` the Riemann sum of ``p_k`` over the first grid, so that refined grids keep the
    components' masses comparable) and starts from the weights' Gaussian conditional on
    ``v``, ``N(m_k + c_k (v - vbar_k) / s_k^2, S_k - c_k c_k^T / s_k^2)`` (``N(m_k, S_k)``
    when ``velocity.cross`` is ``None``).

    Parameters
    ----------
    prior : BlockPosterior
        The model's Gaussians over the observed weights, means ``(K, M)``.
    velocity : VelocityPrior
        Its velocity moments (and covariances ``c_k`` with the weights).
    n_velocities : int
        ``G``: the first grid is ``G`` velocities evenly spaced over ``[min_speed *
        slowest, max_speed * fastest]`` (:meth:`VelocityPrior.bounds`); without
        ``demo_velocities`` (a fixed prior) it spans the mean +/- 3 std instead, at
        least a quarter of the mean.
    demo_velocities : ndarray, shape (n_demos,), optional
        The demonstrated velocities (``None``: the Gaussian of ``velocity``).
    responsibilities : ndarray, shape (n_demos, K), optional
        ``r_ik`` of the demonstrations (default all 1).
    min_speed, max_speed, bandwidth : float
        See :class:`VelocityGrid`.

    Attributes
    ----------
    low, high : float
        The first grid's ends; refined grids stay inside them.
    velocities : ndarray, shape (G,)
        The first grid.
    covs : ndarray, shape (K, M, M)
        The weights' covariance given the velocity, per component.
    """

    def __init__(self, prior: BlockPosterior, velocity: VelocityPrior, n_velocities: int, *,
                 demo_velocities: np.ndarray | None = None,
                 responsibilities: np.ndarray | None = None, min_speed: float = 0.9,
                 max_speed: float = 1.1, bandwidth: float = 1.0) -> None:
        k, m = prior.means.shape
        self.n_components, self.n_velocities = k, n_velocities
        if demo_velocities is not None:
            low, high = velocity.bounds(min_speed, max_speed)
        else:
            centre, spread = velocity.reference, 3.0 * velocity.spread
            low, high = max(centre - spread, 0.25 * centre), centre + spread
        self.low, self.high = float(low), float(high)
        self.velocities = (np.linspace(low, high, n_velocities) if n_velocities > 1
                           else np.array([velocity.reference]))
        spacing = _spacing(self.velocities)
        self._velocity = velocity
        self._demo_v = demo_velocities
        self._bandwidths = np.zeros(k)
        self._demo_log_r = np.zeros((k, 0))
        if demo_velocities is not None:
            r = (np.ones((demo_velocities.size, k)) if responsibilities is None
                 else np.asarray(responsibilities, dtype=float))
            self._demo_log_r = np.log(np.maximum(r.T, 1e-300))
            for c in range(k):
                n_k = float(r[:, c].sum())
                mean = float(r[:, c] @ demo_velocities) / n_k
                std = math.sqrt(float(r[:, c] @ (demo_velocities - mean) ** 2) / n_k)
                self._bandwidths[c] = max(bandwidth * _SILVERMAN * std * n_k ** -0.2,
                                          spacing if n_velocities > 1 else 0.0, 1e-12)
        self.log_alpha = np.asarray(prior.log_weights, dtype=float).copy()
        self._means = prior.means
        self.covs = prior.covs
        self._gains = np.zeros((k, m))
        if velocity.cross is not None:                                     # c_k / s_k^2
            var = velocity.variances[:, None]
            self._gains = np.divide(velocity.cross, var, out=np.zeros((k, m)), where=var > 0)
            self.covs = self.covs - velocity.cross[:, :, None] * self._gains[:, None, :]
        self._log_norm = np.array([logsumexp(self._log_density(c, self.velocities))
                                   + math.log(spacing) for c in range(k)])

    def _log_density(self, c: int, v: np.ndarray) -> np.ndarray:
        if self._demo_v is None:
            return -0.5 * (v - self._velocity.means[c]) ** 2 / self._velocity.variances[c]
        dev = (v[:, None] - self._demo_v[None, :]) / self._bandwidths[c]
        return logsumexp(-0.5 * dev * dev + self._demo_log_r[c], axis=1)

    def hypotheses(self, c: int, velocities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Component ``c``'s hypotheses at evenly spaced ``velocities`` (``(G,)``).

        Returns
        -------
        log_weights : ndarray, shape (G,)
            Prior log masses ``log(alpha_c p_c(v) dv / Z_c)``.
        means : ndarray, shape (G, M)
            The weights' means given each velocity (their covariance is ``covs[c]``).
        """
        log_w = (self.log_alpha[c] + self._log_density(c, velocities)
                 + math.log(_spacing(velocities)) - self._log_norm[c])
        means = self._means[c] + np.outer(velocities - self._velocity.means[c],
                                          self._gains[c])
        return log_w, means


class VelocityGridTracker:
    """Per-session state of :class:`VelocityGrid`: ``K G`` Kalman filters side by side.

    Parameters
    ----------
    model : FittedModel
    start : GridPrior
    prune : float or None
    refine : bool
    share_posterior : bool
        See :class:`VelocityGrid`.
    retire : float or None
        After each reading (and pruning), a component whose best hypothesis is more than
        ``retire`` nats below the best of all is retired: its filters are dropped, its
        most probable filter's posterior is its weights posterior from then on, and its
        ``per_component`` phase goes on at its velocity. Its log weight becomes ``-inf``
        (its responsibility was already an exact 0 below 745 nats); it does not come
        back, and the best component is never retired. ``None`` retires none.
    subspace : WeightSubspace or None
        Filter in these coordinates ``[z, 1]`` of each component's weights
        (:mod:`mixip.plugins.weight_subspace`; the reading's row is then ``(I_P kron
        phi^T) A_k``, ``A_k = [U_k, mu_k]``); ``None``: over the weights.

    Attributes
    ----------
    prior : GridPrior
        What every hypothesis starts from (the first grid, the masses).
    velocities : ndarray, shape (H,)
        Velocity of each live hypothesis, grouped by component in order.
    log_weights : ndarray, shape (H,)
        Their unnormalised log posterior.
    component : ndarray of int, shape (H,)
        The mixture component of each.
    means : ndarray, shape (H, M)
    covs : ndarray, shape (H, M, M)
        Each filter's posterior over the observed weights (with a ``subspace``, over its
        coordinates: ``(H, r + 1)`` and ``(H, r + 1, r + 1)``).
    n_readings : int
        Readings consumed since the last reset.
    n_refinements : int
        Grids refined since the last reset.
    retired : dict of int to float
        The retired components and the velocity each goes on at.
    """

    def __init__(self, model: Any, start: GridPrior, prune: float | None, refine: bool,
                 share_posterior: bool, retire: float | None = None,
                 subspace: WeightSubspace | None = None) -> None:
        self.model = model
        self.prior = start
        self.subspace = subspace
        self._prune = prune
        self._retire = retire
        self._refine = refine
        self._share = share_posterior
        self._p = model.n_observed_dofs
        self._alpha = float(model.observation_noise)
        self._rho = float(model.noise_correlation)
        self._white = float(getattr(model, "noise_white_fraction", 0.0))
        self._k = start.n_components
        self.reset()

    def reset(self) -> None:
        """Back to the prior."""
        s, g = self.prior, self.prior.n_velocities
        parts = [s.hypotheses(c, s.velocities) for c in range(self._k)]
        self.velocities = np.tile(s.velocities, self._k)
        self.log_weights = np.concatenate([lw for lw, _ in parts])
        self.component = np.repeat(np.arange(self._k), g)
        self.means, self.covs = self._coordinates(
            np.concatenate([mu for _, mu in parts]), np.repeat(s.covs, g, axis=0),
            self.component)
        self._spacings = np.full(self._k, _spacing(s.velocities))
        self._previous: WhiteningState | None = None
        self._rows: list[np.ndarray] = []
        self.n_readings = 0
        self.n_refinements = 0
        self.retired: dict[int, float] = {}
        self._frozen: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def update(self, reading: np.ndarray, *, phase: float | None = None,
               t: float | None = None, posterior: BlockPosterior | None = None
               ) -> PhaseEstimate:
        """Condition every hypothesis on one reading (eq. 3.17-3.19) and reweigh them.

        Parameters
        ----------
        reading : ndarray, shape (P,)
        phase, t, posterior
            Ignored (the phase of reading ``t`` is ``t v`` under each hypothesis).

        Returns
        -------
        PhaseEstimate
            The posterior mean and std of this reading's phase, the mean velocity, each
            component's mean phase and (``share_posterior``) the posterior over the
            observed weights.

        Raises
        ------
        ValueError
            A reading of the wrong shape or with NaN/inf, or an innovation covariance that
            is not positive definite.
        """
        z = check_reading(reading, self._p)
        tau = np.minimum(self.n_readings * self.velocities, 1.0)
        phi = self.model.basis(tau)                                     # (H, N)
        self.n_readings += 1
        self._rows.append(z)
        w_phi, w_z, log_jacobian, self._previous = whiten_step(    # correlated noise
            phi, z, self._previous, self._rho, self._white)
        self.log_weights += self._condition(w_phi, w_z) + log_jacobian
        if self._prune is not None:
            self._drop_unlikely()
        if self._retire is not None and len(self.retired) < self._k - 1:
            self._retire_components(self._retire)
        if self._refine:
            for c in range(self._k):
                if c not in self.retired:
                    self._refine_component(c)
        return self._estimate()

    def _coordinates(self, means: np.ndarray, covs: np.ndarray, component: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Filter states of weight Gaussians ``(H, M)``, ``(H, M, M)``.

        In the subspace's coordinates when there is one (:meth:`WeightSubspace.project`),
        else the Gaussians themselves.
        """
        if self.subspace is None:
            return means, covs
        z, s, _ = self.subspace.project(means, covs, component)
        return z, s

    def _condition(self, phi: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Kalman update of every hypothesis in place; return the innovation log densities."""
        h, m = self.means.shape
        p = self._p
        if self.subspace is None:
            n = m // p
            cross = (phi[:, None, None, :] @ self.covs.reshape(h, p, n, m))[:, :, 0, :]
            innov = (cross.reshape(h, p, p, n) @ phi[:, None, :, None])[..., 0]  # H S H^T
            resid = z - (self.means.reshape(h, p, n) @ phi[:, :, None])[..., 0]
        else:                                   # the row (I_P kron phi^T) A_k, (H, P, r + 1)
            rows = self.subspace.reading_rows(phi, component_ranges(self.component, self._k))
            cross = rows @ self.covs
            innov = cross @ rows.transpose(0, 2, 1)
            resid = z - (rows @ self.means[:, :, None])[..., 0]
        innov[:, range(p), range(p)] += self._alpha
        try:
            chol = np.linalg.cholesky(innov)
        except np.linalg.LinAlgError:
            raise ValueError("an innovation covariance of the velocity grid is not positive "
                             "definite; increase the observation noise") from None
        inv_chol = np.linalg.inv(chol)
        v = inv_chol @ cross                                              # L^-1 H S, (H, P, M)
        u = (inv_chol @ resid[:, :, None])[..., 0]                        # L^-1 r, (H, P)
        self.means += (u[:, None, :] @ v)[:, 0]                          # eq. 3.17
        if not self.covs.flags.c_contiguous:       # downdate writes in place only into these
            self.covs = np.ascontiguousarray(self.covs)
        for i in range(h):                         # eq. 3.18, Sigma - V^T V in place
            downdate(self.covs[i], v[i])
        log_det = np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        return -0.5 * (np.einsum("hp,hp->h", u, u) + 2.0 * log_det + p * LOG_2PI)

    def _keep(self, keep: np.ndarray) -> None:
        self.velocities, self.log_weights = self.velocities[keep], self.log_weights[keep]
        self.means, self.covs = self.means[keep], self.covs[keep]
        self.component = self.component[keep]
        if self._previous is not None:
            self._previous = self._previous._replace(phi=self._previous.phi[keep])

    def _drop_unlikely(self) -> None:
        keep = hypotheses_to_keep(self.log_weights, self.component, self._prune)
        if keep is not None:
            self._keep(keep)

    def _retire_components(self, retire: float) -> None:
        """Retire the components more than ``retire`` nats below the best (see the class)."""
        frozen, keep = retire_components(self.log_weights, self.component, self._k, retire,
                                         self.means, self.covs)
        if keep is None:
            return
        velocity = within_components(self.velocities, self.log_weights, self.component,
                                     self._k)
        self._frozen.update(frozen)
        self.retired.update({c: float(velocity[c]) for c in frozen})
        self._keep(keep)

    def _refine_component(self, c: int) -> None:
        """A finer grid for component ``c`` when its mass spans at most half of its grid."""
        g = self.prior.n_velocities
        own = np.flatnonzero(self.component == c)
        lw = self.log_weights[own]
        if lw.max() < self.log_weights.max() - LIVE_NATS:     # a component without mass
            return
        live = self.velocities[own][lw >= lw.max() - LIVE_NATS]
        spacing = self._spacings[c]
        low = max(float(live.min()) - spacing, self.prior.low)
        high = min(float(live.max()) + spacing, self.prior.high)
        if g < 2 or high - low > spacing * (g - 1) / 2.0 or \
                spacing < FINEST_SPACING * float(live.mean()):
            return
        velocities = np.linspace(low, high, g)
        log_w, means = self.prior.hypotheses(c, velocities)
        rows = np.asarray(self._rows)
        steps = np.arange(rows.shape[0], dtype=float)
        new_means = np.empty_like(means)
        new_covs = np.empty((g, *self.prior.covs.shape[1:]))
        basis = self.model.basis
        filtered = np.empty((g, basis.n_basis))          # each one's noise filter (rows)
        for j, v in enumerate(velocities):
            phis = basis(np.minimum(steps * v, 1.0))
            w_phis, w_rows, log_jacobian, state = whiten_with_state(phis, rows, self._rho,
                                                                    self._white)
            filtered[j] = state.phi
            post = BlockPosterior(means[j][None], self.prior.covs[c][None], np.zeros(1),
                                  self._p).condition_batch(w_phis, w_rows, self._alpha)
            new_means[j], new_covs[j] = post.means[0], post.covs[0]
            log_w[j] += post.log_weights[0] + log_jacobian
        new_means, new_covs = self._coordinates(new_means, new_covs, np.full(g, c))
        keep = self.component != c
        at = int(np.searchsorted(self.component[keep], c))        # components stay in order
        self.velocities = np.insert(self.velocities[keep], at, velocities)
        self.log_weights = np.insert(self.log_weights[keep], at, log_w)
        self.means = np.insert(self.means[keep], at, new_means, axis=0)
        self.covs = np.insert(self.covs[keep], at, new_covs, axis=0)
        self.component = np.insert(self.component[keep], at, np.full(g, c))
        if self._previous is not None:
            self._previous = self._previous._replace(
                phi=np.insert(self._previous.phi[keep], at, filtered, axis=0))
        self._spacings[c] = _spacing(velocities)
        self.n_refinements += 1

    def _responsibilities(self) -> np.ndarray:
        w = np.exp(self.log_weights - self.log_weights.max())
        return w / w.sum()

    def _estimate(self) -> PhaseEstimate:
        tau = np.minimum((self.n_readings - 1) * self.velocities, 1.0)
        w = self._responsibilities()
        phase = float(w @ tau)
        spread = float(w @ (tau - phase) ** 2)
        # weighted within each component: one far below the best has responsibilities that
        # are all an exact 0, but a phase of its own
        per_component = within_components(tau, self.log_weights, self.component, self._k)
        for c, velocity in self.retired.items():
            per_component[c] = min((self.n_readings - 1) * velocity, 1.0)
        return PhaseEstimate(min(max(phase, 0.0), 1.0), math.sqrt(max(spread, 0.0)),
                             float(w @ self.velocities), per_component,
                             self.weights_posterior() if self._share else None)

    def weights_posterior(self) -> BlockPosterior:
        """The posterior over the observed weights: per component, its filters moment-matched.

        With a subspace the filters are merged in its coordinates and mapped to the weights
        (:meth:`WeightSubspace.weights`; the covariances formed when first read).
        """
        if self.subspace is None:
            return merge_hypotheses(self.means, self.covs, self.log_weights, self.component,
                                    self._k, self._p, frozen=self._frozen)
        # merged now, not deferred: the next reading updates the filters' arrays in place
        return self.subspace.weights(merge_hypotheses(
            self.means, self.covs, self.log_weights, self.component, self._k, 1,
            frozen=self._frozen))

    def batch(self, observed_rows: np.ndarray, phases: np.ndarray | None) -> np.ndarray:
        """Phases of a whole prefix, shape ``(n_steps,)``, from a fresh grid.

        Every row is consumed by :meth:`update`, so later updates continue from the
        prefix. Without ``phases`` the result is the smoothed phase of each row,
        ``E[min(t v, 1) | all rows]``; with them, they are returned clamped to [0, 1].
        """
        rows = check_rows(observed_rows, self._p)
        given = None if phases is None else check_given_phases(phases, rows.shape[0])
        self.reset()
        for row in rows:
            self.update(row)
        if given is not None:
            return given
        steps = np.arange(rows.shape[0], dtype=float)
        return np.minimum(steps[:, None] * self.velocities[None, :], 1.0) @ \
            self._responsibilities()


class VelocityGrid:
    """Exact posterior over a static phase velocity and the weights (a grid of Kalman filters).

    See the module docstring for the model. Cost per reading ``O(K G P N M)``, or
    ``O(K G P D^2)`` with ``D = r + 1`` in a subspace of ``r`` directions (``subspace``).

    Parameters
    ----------
    n_velocities : int
        ``G`` (>= 1), velocities per mixture component.
    min_speed, max_speed : float
        The first grid spans ``[min_speed * slowest, max_speed * fastest]`` of the
        demonstrated velocities (``0 < min_speed <= 1 <= max_speed``): by default movements
        up to 10 % slower than the slowest and 10 % faster than the fastest demonstration.
    bandwidth : float
        The kernel density's bandwidth relative to Silverman's rule (> 0).
    velocity_weights : bool
        Start each filter from the weights' Gaussian conditional on its velocity (True) or
        from the component's Gaussian (False).
    expected_length : float, optional
        Typical readings per movement (> 1): the velocity prior is then the Gaussian
        ``N(v0, (velocity_spread v0)^2)``, ``v0 = 1 / (expected_length - 1)``, over a grid
        of +/- 3 std, instead of the demonstrations' density. Also used (150 when ``None``)
        for a model without ``lengths``.
    velocity_spread : float
        The fixed prior's relative std (> 0).
    refine : bool
        Refine a component's grid where its mass is (module docstring; default True).
    prune : float or None
        Hypotheses whose log posterior falls this many nats below the best are no longer
        updated (> 0; default 40, a weight below 4e-18); ``None`` updates all.
    retire : float or None
        A mixture component whose best hypothesis falls this many nats below the best is
        retired (> 0; default 1000, beyond the 745 nats at which a weight is an exact 0 in
        double precision, so no merged moment, command or band changes beyond rounding
        while it would have stayed that far below): its filters are dropped
        (:class:`VelocityGridTracker`). ``None`` keeps every component.
    subspace : float or None
        Filter each component's weights in the span of its prior that readings can move,
        as ``bip`` does (:mod:`mixip.plugins.weight_subspace`): eigen-directions whose
        variance times the largest squared (whitened, :func:`whitened_row_gain`) reading
        row is at most ``subspace`` times ``alpha`` stay at their prior (in ``(0, 1e-3]``;
        default ``1e-6``, so every innovation, gain and likelihood changes by a relative
        ``1e-6`` at most). It applies
        when at least half of the directions go: with the demonstrations' own covariance
        (``covariance_floor=0``, the default), whenever there are fewer demonstrations
        than half the observed weights. ``None``: over every weight.
    share_posterior : bool
        Hand the session the grid's posterior over the observed weights (default True);
        False: the session conditions at the reported phase.
    covariance_floor : float or None
        The filters start from the demonstrations' own covariance of the observed weights
        with this relative floor (>= 0; :func:`demonstrated_prior`), not from the model's.
        ``None``: the model's, whose floor the cross-validation chose for the mean at the
        true phase. That floor adds variance to every weight on its own, which lets the
        filters explain a misplaced phase as a change of shape: on the benchmark family's
        amplitude member (floor 0.01) the phase error at 30 / 50 / 80 % observed was 0.037
        / 0.028 / 0.021 with the model's covariance and 0.040 / 0.016 / 0.005 with the
        demonstrations' (the default, 0), the RMSE 2.35 / 2.38 / 1.18 and 2.24 / 1.20 /
        0.95 times the true-phase oracle's (10 held-out demonstrations; the other members
        in ``docs/theory.md``). The predictions still go through the model's regression.
    subtract_fit_noise : bool
        Take the weight fit's own noise out of the demonstrations' covariance
        (:func:`demonstrated_prior`): each reading's noise is then counted once, by the
        filter, instead of also in the spread of the fitted weights. Ignored with
        ``covariance_floor=None`` (the model's covariance) and for a model without
        ``lengths`` (saved by an older version). Not the default: on the benchmark family
        (100 held-out demonstrations per member) the RMSE over the true-phase oracle went
        from 1.40 / 1.39 / 1.10 to 1.37 / 1.36 / 1.10 at 30 / 50 / 80 % observed
        (geometric means over the ten members; on ``few`` from 1.57 / 1.84 / 1.03 to 1.33 /
        1.55 / 1.07) and the runs losing the phase from 28 to 24 of 1,000, but the band of
        ``calibration="cv"`` held 90-98 % of the truth at 27 of the 36 points instead of 33
        (up to 99.5 %; ``docs/theory.md``).
    """

    def __init__(self, n_velocities: int = 24, *, min_speed: float = 0.9,
                 max_speed: float = 1.1, bandwidth: float = 1.0, velocity_weights: bool = True,
                 expected_length: float | None = None, velocity_spread: float = 0.3,
                 refine: bool = True, prune: float | None = 40.0,
                 share_posterior: bool = True, covariance_floor: float | None = 0.0,
                 retire: float | None = 1000.0, subtract_fit_noise: bool = False,
                 subspace: float | None = 1e-6) -> None:
        self.n_velocities = check_int(n_velocities, "n_velocities", minimum=1)
        self.min_speed = check_range(min_speed, "min_speed", 0.0, 1.0, open_low=True)
        self.max_speed = check_range(max_speed, "max_speed", 1.0)
        self.bandwidth = check_positive_float(bandwidth, "bandwidth")
        for name, value in (("velocity_weights", velocity_weights), ("refine", refine),
                            ("share_posterior", share_posterior),
                            ("subtract_fit_noise", subtract_fit_noise)):
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be True or False, got {value!r}")
        self.velocity_weights = velocity_weights
        self.refine = refine
        self.share_posterior = share_posterior
        self.expected_length = None if expected_length is None else check_range(
            expected_length, "expected_length", 1.0, open_low=True)
        self.velocity_spread = check_positive_float(velocity_spread, "velocity_spread")
        self.prune = None if prune is None else check_positive_float(prune, "prune")
        self.retire = None if retire is None else check_positive_float(retire, "retire")
        self.covariance_floor = None if covariance_floor is None else check_positive_float(
            covariance_floor, "covariance_floor", allow_zero=True)
        self.subtract_fit_noise = subtract_fit_noise
        self.subspace = None if subspace is None else check_range(subspace, "subspace", 0.0,
                                                                  1e-3, open_low=True)

    def start(self, model: Any) -> VelocityGridTracker:
        """Return a fresh tracker for a :class:`~mixip.interfaces.FittedModel` (or a model)."""
        model = as_fitted(model)
        if self.covariance_floor is not None:
            model = dataclasses.replace(model, observed_prior=demonstrated_prior(
                model, self.covariance_floor,
                subtract_fit_noise=self.subtract_fit_noise and model.lengths is not None))
        prior = model.observed_prior
        learned = None
        if self.expected_length is None:
            learned = demonstrated_velocity_prior(model, with_weights=self.velocity_weights)
        if learned is not None:
            demo_v = 1.0 / (np.asarray(model.lengths, dtype=float) - 1.0)
            start = GridPrior(prior, learned, self.n_velocities, demo_velocities=demo_v,
                              responsibilities=demo_responsibilities(
                                  prior, model.observed_weights),
                              min_speed=self.min_speed, max_speed=self.max_speed,
                              bandwidth=self.bandwidth)
        else:
            fixed = fixed_velocity_prior(prior.means.shape[0],
                                         self.expected_length or DEFAULT_EXPECTED_LENGTH,
                                         self.velocity_spread)
            start = GridPrior(prior, fixed, self.n_velocities)
        # the hypotheses' Gaussians given the velocity lie in each component's span too
        subspace = None if self.subspace is None else WeightSubspace.of(
            prior, float(model.observation_noise), model.basis, self.subspace,
            row_gain=whitened_row_gain(model.basis, float(model.noise_correlation),
                                       start.high, float(model.noise_white_fraction)))
        return VelocityGridTracker(model, start, self.prune, self.refine,
                                   self.share_posterior, self.retire, subspace)

    def params(self) -> dict[str, Any]:
        """The constructor parameters (JSON-serialisable)."""
        return {"n_velocities": self.n_velocities, "min_speed": self.min_speed,
                "max_speed": self.max_speed, "bandwidth": self.bandwidth,
                "velocity_weights": self.velocity_weights,
                "expected_length": self.expected_length,
                "velocity_spread": self.velocity_spread, "refine": self.refine,
                "prune": self.prune, "share_posterior": self.share_posterior,
                "covariance_floor": self.covariance_floor, "retire": self.retire,
                "subtract_fit_noise": self.subtract_fit_noise, "subspace": self.subspace}
