"""The phase estimators: every one mixip registers (the template of the kind).

``known`` takes the phase the caller gives with each reading; ``particle`` and ``dtw``
(below) infer it from the readings; ``bip`` and ``ensemble`` filter the phase jointly with
the weights (their maths is :mod:`mixip.plugins.bayesian_ip`). Each implements
:class:`~mixip.interfaces.PhaseEstimator`: ``start(fitted)`` returns a
per-session tracker whose ``update(reading, ...)`` returns a
:class:`~mixip.interfaces.PhaseEstimate` and whose ``batch(rows, None)`` returns the phase
of every row of a prefix (used by ``InteractionPrimitives.predict(rows, phases=None)``).

``particle`` (thesis §3.1.4, eq. 3.23-3.28)
    A :class:`~mixip.plugins.particle_filter.PhaseParticleFilter` over ``(phase,
    velocity)``. Per reading ``z`` the particles move through the constant-velocity
    transition (eq. 3.23) and are weighted by the observation likelihood (eq. 3.24-3.26),
    the exact marginal of the reading under the Gaussian(s) over the observed weights
    ``w_o ~ N(m_k, S_k)``::

        p(z | tau) = sum_k r_k N(z; H_tau m_k, H_tau S_k H_tau^T + alpha I_P),
        H_tau = I_P kron phi(tau)^T                                      (eq. 3.21)

    evaluated for all particles at once by a :class:`ReadingDensity` (one matrix product
    for every particle's predictive covariance, one Cholesky factorisation vectorised over
    the particles; built once per tracker for the prior) and mixed over components in log
    space with the current responsibilities ``r_k``. ``N(m_k, S_k)`` is the prior by
    default; with ``likelihood="posterior"`` it is
    the session's current posterior (or, outside a session, the tracker's own, conditioned
    on each reading at its estimated phase). The posterior is sharper but was conditioned
    at *estimated* phases: on slow segments it pins the phase where it already explained
    the readings and the estimate lags (see :class:`ParticlePhase`).

``dtw``
    Open-end dynamic time warping (:class:`~mixip.plugins.dtw.OpenEndDTW`) of the observed
    prefix against each component's mean observed trajectory ``H_tau m_k`` of the prior,
    at ``n_reference`` phases in [0, 1]. The local cost is by default the Mahalanobis
    distance of a reading under the prior predictive covariance at the reference phase,
    ``C_k(tau) = H_tau S_k H_tau^T + alpha I_P`` (:meth:`ReadingDensity.moments`): the
    demonstrations' spread, e.g. movements larger or smaller than the mean one, costs
    little, and deviations they never show cost much. The default asymmetric step pattern
    matches every reading to one reference sample, so the open end is not biased towards
    later phases where the observed agent holds still.

Mixtures
--------
With ``K > 1`` components the phase is a property of the (unknown) component: the same
reading sits at different phases of different movements, and a mean over components'
trajectories is not a movement any demonstration made. So ``dtw`` keeps one alignment per
component and reports the phase of the most probable component, each component conditioned
at its own alignment (``per_component`` holds all ``K``): ``update`` conditions the
tracker's own posterior on every reading, ``batch`` picks the component whose alignment
gives the prefix the highest exact marginal likelihood
(``log alpha_k + log p(rows | k, phases_k)``).
``particle`` keeps one set of particles and weights them with the mixture likelihood above
(the component is marginalised, weighted by the responsibilities); ``per_component`` is
the posterior mean phase under each component alone. The session conditions every
component at the single reported phase, so the responsibilities follow the component the
phase belongs to.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from mixip.gaussian import LOG_2PI, BlockPosterior, logsumexp
from mixip.hookspecs import hookimpl
from mixip.interfaces import PhaseEstimate, as_fitted
from mixip.validation import (
    check_given_phases,
    check_int,
    check_phase,
    check_range,
    check_rows,
)

from .bayesian_ip import (
    DEFAULT_EXPECTED_LENGTH,
    BayesianIP,
    EnsembleBIP,
    VelocityPrior,
    demonstrated_velocity_prior,
    fixed_velocity_prior,
)
from .dtw import STEP_PATTERNS, OpenEndDTW, open_end_dtw
from .particle_filter import PhaseParticleFilter
from .resampling import RESAMPLERS
from .velocity_grid import VelocityGrid

__all__ = ["KnownPhase", "KnownPhaseTracker", "ParticlePhase", "ParticlePhaseTracker",
           "DTWPhase", "DTWPhaseTracker",
           "ReadingDensity", "observation_log_likelihood"]


def observation_log_likelihood(posterior: BlockPosterior, basis: Any, alpha: float,
                               z: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """Log marginal density of a reading at many phases, per component.

    ``log N(z; H_tau m_k, H_tau S_k H_tau^T + alpha I_P)`` with ``H_tau = I_P kron
    phi(tau)^T`` (eq. 3.20-3.22), using the block structure (no ``H`` is formed). To
    evaluate many readings under the same Gaussians, build a :class:`ReadingDensity` once.

    Parameters
    ----------
    posterior : BlockPosterior
        Gaussians ``N(m_k, S_k)`` over the observed weights; means ``(K, M)``.
    basis : Basis
        ``basis(phases)`` gives the ``(n, N)`` basis rows.
    alpha : float
        Observation noise variance.
    z : ndarray, shape (P,)
        The reading.
    phases : ndarray, shape (n,)
        Phases in [0, 1].

    Returns
    -------
    ndarray, shape (K, n)
        Finite log densities.

    Raises
    ------
    ValueError
        If a predictive covariance is not positive definite.
    """
    return ReadingDensity(posterior, basis, alpha)(z, phases)


class ReadingDensity:
    """Marginal density of a reading as a function of its phase, for fixed Gaussians.

    The predictive covariance of a reading at phase ``tau`` under ``w_o ~ N(m_k, S_k)``
    (eq. 3.20-3.22) has the entries

    ``C_k(tau)[p, q] = phi^T S_k^(pq) phi + alpha [p = q]
    = sum_{n <= m} c_k^(pq)_{nm} phi_n phi_m + alpha [p = q]``,

    with ``S_k^(pq)`` the ``(N, N)`` block of DOFs ``p`` and ``q``, ``phi = phi(tau)`` and
    ``c_{nm} = s_{nm} + s_{mn}`` (``c_{nn} = s_{nn}``) for the symmetrised blocks ``s``. The
    coefficients are gathered once, here. A call then needs one matrix product of the
    ``(F, K E)`` coefficients with the ``(F, n)`` basis pair products ``phi_n phi_m``
    (``F = N (N + 1) / 2``, ``E = P (P + 1) / 2`` distinct entries per covariance) and one
    Cholesky factorisation of every particle's ``C_k(tau)``, vectorised over the particles
    (see :meth:`__call__`), instead of ``n K`` small LAPACK calls.

    Parameters
    ----------
    posterior : BlockPosterior
        Gaussians ``N(m_k, S_k)`` over the observed weights; means ``(K, M)``.
    basis : Basis
        ``basis(phases)`` gives the ``(n, N)`` basis rows.
    alpha : float
        Observation noise variance.
    """

    def __init__(self, posterior: BlockPosterior, basis: Any, alpha: float) -> None:
        k, m = posterior.means.shape
        p = posterior.n_dofs
        n_b = m // p
        self._basis, self._shape = basis, (k, p)
        self._mean_rows = posterior.means.reshape(k * p, n_b)           # (K P, N)
        self._row, self._col, forward, backward, square, diagonal = _entry_indices(p, n_b)
        twice = (posterior.covs + posterior.covs.transpose(0, 2, 1)).reshape(k, m * m)
        # s_{nm} + s_{mn} of the symmetrised blocks s, halved on n == m: (K, E, F)
        coef = 0.5 * (twice[:, forward] + twice[:, backward])
        coef[..., self._row == self._col] *= 0.5
        self._coef = coef.reshape(k * coef.shape[1], -1)               # (K E, F)
        self._square = square                                           # (P^2,) into E
        self._noise = np.zeros((coef.shape[1], 1))
        self._noise[diagonal] = alpha                                   # alpha on p == q

    def moments(self, phases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of a reading at every phase, per component (eq. 3.20-3.22).

        Parameters
        ----------
        phases : ndarray, shape (n,)
            Phases in [0, 1].

        Returns
        -------
        mean : ndarray, shape (K, n, P)
            ``H_tau m_k``.
        cov : ndarray, shape (K, n, P, P)
            ``C_k(tau) = H_tau S_k H_tau^T + alpha I_P``, exactly symmetric.
        """
        mean, cov = self._predictive(phases)
        return mean.transpose(0, 2, 1), cov.transpose(0, 3, 1, 2)

    def _predictive(self, phases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``H_tau m_k``, shape ``(K, P, n)``, and ``C_k(tau)``, shape ``(K, P, P, n)``."""
        k, p = self._shape
        phis = np.ascontiguousarray(self._basis(phases).T)             # (N, n)
        n = phis.shape[1]
        pairs = np.take(phis, self._row, axis=0) * np.take(phis, self._col, axis=0)
        entries = (self._coef @ pairs).reshape(k, -1, n) + self._noise  # (K, E, n)
        cov = np.take(entries, self._square, axis=1).reshape(k, p, p, n)
        return (self._mean_rows @ phis).reshape(k, p, n), cov

    def __call__(self, z: np.ndarray, phases: np.ndarray) -> np.ndarray:
        """Log density of the reading ``z`` at every phase, per component.

        The Cholesky factor ``L`` of ``C_k(tau)`` is computed column by column for all
        phases at once (the particles on the last axis), on ``C_k`` bordered by the
        residual ``r = z - H_tau m_k``: ``[[C, .], [r^T, .]]``. Its last row is then
        ``(L^-1 r)^T`` and ``log N = -(|L^-1 r|^2 + sum_j log d_j + P log 2 pi) / 2`` with
        ``d_j = L_jj^2`` (eq. 3.22).

        Parameters
        ----------
        z : ndarray, shape (P,)
            The reading.
        phases : ndarray, shape (n,)
            Phases in [0, 1].

        Returns
        -------
        ndarray, shape (K, n)
            Finite log densities.

        Raises
        ------
        ValueError
            If a predictive covariance is not positive definite.
        """
        k, p = self._shape
        mean, cov = self._predictive(phases)
        n = mean.shape[2]
        a = np.empty((p + 1, p + 1, k, n))
        a[:p, :p] = cov.transpose(1, 2, 0, 3)
        a[p, :p] = (z[:, None] - mean).transpose(1, 0, 2)              # z - H m
        d = np.empty((p, k, n))                                         # L_jj^2
        with np.errstate(invalid="ignore", divide="ignore"):            # checked below
            for j in range(p):                                          # column j of L:
                col = a[j:, j]                                          # a_jj - |L[j, :j]|^2
                if j:                                                   # over L_jj
                    col = col - np.einsum("rikn,ikn->rkn", a[j:, :j], a[j, :j])
                d[j] = col[0]
                a[j + 1:, j] = col[1:] / np.sqrt(col[0])
        if not np.all(d > 0.0):                                         # also catches NaN
            raise ValueError("the predictive covariance of a reading is not positive "
                             "definite; increase observation_noise")
        u = a[p, :p]                                                    # L^-1 r, (P, K, n)
        return -0.5 * (np.einsum("ikn,ikn->kn", u, u) + np.log(d).sum(axis=0)
                       + p * LOG_2PI)


@functools.lru_cache(maxsize=16)
def _entry_indices(p: int, n_b: int) -> tuple[np.ndarray, ...]:
    """Index arrays of :class:`ReadingDensity` for ``P`` DOFs and ``N`` basis functions.

    Returns ``row, col`` (``(F,)``, the basis pairs ``n <= m``), ``forward, backward``
    (``(E, F)`` flat indices of ``S[p N + n, q N + m]`` and ``S[p N + m, q N + n]`` into
    the ``(M, M)`` covariance, for the entries ``p <= q``), ``square`` (``(P^2,)``, the
    entry of every ``(p, q)``) and ``diagonal`` (``(P,)``, the entries ``p = q``).
    """
    m = p * n_b
    row, col = np.triu_indices(n_b)
    dof_p, dof_q = np.triu_indices(p)
    forward = (dof_p[:, None] * n_b + row) * m + dof_q[:, None] * n_b + col
    backward = (dof_p[:, None] * n_b + col) * m + dof_q[:, None] * n_b + row
    entry = np.empty((p, p), dtype=np.intp)
    entry[dof_p, dof_q] = entry[dof_q, dof_p] = np.arange(dof_p.size)
    return row, col, forward, backward, entry.ravel(), entry[range(p), range(p)]


def _check_choice(value: Any, name: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return value


# ------------------------------------------------------------------------------ known
class KnownPhaseTracker:
    """Per-session state of :class:`KnownPhase`: it passes the given phases through."""

    def __init__(self) -> None:
        self.last_phase: float | None = None

    def update(self, reading: np.ndarray, *, phase: float | None = None,
               t: float | None = None, posterior: Any = None) -> PhaseEstimate:
        """Return the given ``phase`` (one number in [0, 1]), with its velocity per reading."""
        if phase is None:
            raise ValueError("the 'known' phase estimator needs the phase of every reading: "
                             "call step(reading, phase=...) or choose phase='particle'")
        value = check_phase(phase, "phase")
        velocity = float("nan") if self.last_phase is None else value - self.last_phase
        self.last_phase = value
        return PhaseEstimate(value, 0.0, velocity)

    def batch(self, observed_rows: np.ndarray, phases: np.ndarray | None) -> np.ndarray:
        """Return ``phases`` (required) clamped to [0, 1], shape ``(n_steps,)``."""
        if phases is None:
            raise ValueError("phases=None needs a phase estimator; this model uses "
                             "phase='known', so pass phases= (one per observed row)")
        return np.clip(np.asarray(phases, dtype=float), 0.0, 1.0)


class KnownPhase:
    """The phase of every reading is given by the caller (e.g. from a clock or a marker)."""

    def start(self, model: Any) -> KnownPhaseTracker:
        """Return a fresh tracker."""
        return KnownPhaseTracker()

    def params(self) -> dict[str, Any]:
        """No parameters."""
        return {}


# --------------------------------------------------------------------------- particle
class ParticlePhaseTracker:
    """Per-session state of :class:`ParticlePhase` (see the module docstring)."""

    def __init__(self, model: Any, estimator: ParticlePhase) -> None:
        self.model = model
        self._est = estimator
        velocity = estimator.velocity_prior(model)
        v0 = velocity.reference
        self._initial_phase = (0.0, estimator.initial_phase_std)
        self._initial_velocity = (v0, velocity.spread)
        self._velocity_bounds = velocity.bounds(estimator.min_speed, estimator.max_speed)
        self.filter = PhaseParticleFilter(
            estimator.n_particles, rng=np.random.default_rng(estimator.seed),
            initial_phase=self._initial_phase, initial_velocity=self._initial_velocity,
            process_noise=(estimator.phase_noise * v0, estimator.velocity_noise * v0),
            resample=estimator.resample, ess_threshold=estimator.ess_threshold,
            roughening=estimator.roughening, velocity_bounds=self._velocity_bounds)
        self._posterior = model.observed_prior
        self._prior_density = ReadingDensity(model.observed_prior, model.basis,
                                             model.observation_noise)

    def reset(self) -> None:
        """Back to the prior and the initial particle cloud (the generator continues)."""
        self.filter.reset(initial_phase=self._initial_phase,
                          initial_velocity=self._initial_velocity)
        self._posterior = self.model.observed_prior

    def update(self, reading: np.ndarray, *, phase: float | None = None,
               t: float | None = None, posterior: BlockPosterior | None = None
               ) -> PhaseEstimate:
        """One filter step: transition (eq. 3.23), weighting (eq. 3.26), resampling.

        Parameters
        ----------
        reading : ndarray, shape (P,)
            The observed agent's reading.
        phase, t
            Ignored (the phase is estimated; the step is one reading).
        posterior : BlockPosterior, optional
            The session's posterior before this reading; ``None`` uses the tracker's own
            (the prior conditioned on the earlier readings at their estimated phases).
            With ``likelihood="prior"`` only its responsibilities are used.

        Returns
        -------
        PhaseEstimate
            Weighted mean phase in [0, 1], its std, the mean velocity per reading and the
            posterior mean phase under each component alone.
        """
        z = np.asarray(reading, dtype=float)
        own = posterior is None
        post = self._posterior if own else posterior
        alpha, basis = self.model.observation_noise, self.model.basis
        density = (self._prior_density if self._est.likelihood == "prior"
                   else ReadingDensity(post, basis, alpha))
        cache: dict[str, np.ndarray] = {}

        def loglik(phases: np.ndarray) -> np.ndarray:
            per_k = density(z, phases)                                  # (K, n)
            cache["per_k"], cache["phases"] = per_k, phases
            if per_k.shape[0] == 1:                                     # r_1 = 1
                return per_k[0]
            log_resp = post.log_weights - logsumexp(post.log_weights)  # log r_k
            return logsumexp(log_resp[:, None] + per_k, axis=0)

        self.filter.predict()
        with np.errstate(divide="ignore"):       # a particle whose weight underflowed: -inf
            prior_logw = np.log(self.filter.weights)
        self.filter.update(loglik)
        per_k = cache["per_k"] + prior_logw                            # (K, n)
        per_k -= per_k.max(axis=1, keepdims=True)
        w = np.exp(per_k)                                              # p(tau_i | k, z)
        per_component = (w @ cache["phases"]) / w.sum(axis=1)
        estimate = self.filter.phase
        if own:
            phi = basis(np.array([estimate]))[0]
            self._posterior = self._posterior.condition_reading(phi, z, alpha)
        return PhaseEstimate(estimate, self.filter.phase_std, self.filter.velocity,
                             per_component)

    def batch(self, observed_rows: np.ndarray, phases: np.ndarray | None) -> np.ndarray:
        """Phases of a whole prefix, shape ``(n_steps,)``, from a fresh filter.

        With ``phases`` given they are returned (clamped) and the filter restarts around
        the last of them, so that later :meth:`update` calls continue from there.
        """
        rows = check_rows(observed_rows, self.model.n_observed_dofs)
        self.reset()
        if phases is not None:
            given = check_given_phases(phases, rows.shape[0])
            if given.size:
                v = self._initial_velocity
                if given.size > 1:
                    low, high = self._velocity_bounds
                    v = (float(np.clip(np.mean(np.diff(given)), low, high)), v[1])
                self.filter.reset(initial_phase=(float(given[-1]), self._initial_phase[1]),
                                  initial_velocity=v)
            return given
        return np.array([self.update(row).phase for row in rows])


class ParticlePhase:
    """Particle filter over phase and phase velocity (thesis §3.1.4, eq. 3.23-3.28).

    Parameters
    ----------
    n_particles : int
        Number of particles (>= 1).
    expected_length : float, optional
        Typical number of readings of a whole movement (> 1): the initial velocity is then
        ``N(v0, (velocity_spread v0)^2)`` with ``v0 = 1 / (expected_length - 1)`` phase per
        reading. ``None`` (default): ``v0`` and the std are the sample mean and std of the
        training demonstrations' velocities ``1 / (T_i - 1)``
        (:func:`~mixip.plugins.bayesian_ip.demonstrated_velocity_prior`); a model without
        ``lengths_`` (loaded from an older file) uses 150 readings.
    velocity_spread : float
        Std of the initial velocity relative to ``v0`` when it is not learned (>= 0).
    min_speed, max_speed : float
        Velocities are clipped to ``[min_speed * slowest, max_speed * fastest]``, the
        slowest and fastest demonstrated velocities (the mean velocity with
        ``expected_length`` or without the demonstrations' lengths;
        ``0 <= min_speed <= 1 <= max_speed``). The phase is normalised *time*
        (``t / (T - 1)``), not progress along the path, so it advances at a rate set by the
        movement's duration even while the agent holds still; the defaults allow movements
        of half the shortest to twice the longest demonstration.
    initial_phase_std : float
        Std of the initial phase around 0 (>= 0).
    phase_noise, velocity_noise : float
        Transition noise stds per reading of the phase and the velocity, relative to the
        mean velocity (>= 0).
    resample : str
        Resampling scheme, one of :data:`~mixip.plugins.resampling.RESAMPLERS`.
    ess_threshold : float
        Resample when the effective sample size falls below this fraction of
        ``n_particles``, in [0, 1].
    roughening : float
        Roughening constant after a resampling (>= 0; 0 disables).
    likelihood : {"prior", "posterior"}
        Gaussians over the observed weights in the likelihood: the prior (default), its
        components weighted by the current responsibilities, or the current posterior.
        On 10 held-out synthetic handovers the prior gives a mean phase error of
        0.02 / 0.03 / 0.05 at 30 % / 80 % / 100 % of the movement, the posterior
        0.04 / 0.07 / 0.17: conditioned at *estimated* phases, the posterior explains slow
        readings at the phase already reached and so confirms any lag.
    seed : int or None
        Seed of each tracker's own ``numpy.random.Generator`` (every session starts from
        the same seed, so sessions are reproducible); ``None`` draws fresh OS entropy.
        numpy's global random state is never used.
    """

    def __init__(self, n_particles: int = 200, *, expected_length: float | None = None,
                 velocity_spread: float = 0.3, min_speed: float = 0.5, max_speed: float = 2.0,
                 initial_phase_std: float = 0.02, phase_noise: float = 0.2,
                 velocity_noise: float = 0.2, resample: str = "systematic",
                 ess_threshold: float = 0.5, roughening: float = 0.2,
                 likelihood: str = "prior", seed: int | None = 0) -> None:
        self.n_particles = check_int(n_particles, "n_particles", minimum=1)
        self.expected_length = None if expected_length is None else check_range(
            expected_length, "expected_length", 1.0, open_low=True)
        self.velocity_spread = check_range(velocity_spread, "velocity_spread", 0.0)
        self.min_speed = check_range(min_speed, "min_speed", 0.0, 1.0)
        self.max_speed = check_range(max_speed, "max_speed", 1.0)
        self.initial_phase_std = check_range(initial_phase_std, "initial_phase_std", 0.0)
        self.phase_noise = check_range(phase_noise, "phase_noise", 0.0)
        self.velocity_noise = check_range(velocity_noise, "velocity_noise", 0.0)
        self.resample = _check_choice(resample, "resample", tuple(sorted(RESAMPLERS)))
        self.ess_threshold = check_range(ess_threshold, "ess_threshold", 0.0, 1.0)
        self.roughening = check_range(roughening, "roughening", 0.0)
        self.likelihood = _check_choice(likelihood, "likelihood", ("prior", "posterior"))
        if seed is not None:
            seed = check_int(seed, "seed", minimum=0)
        self.seed = seed

    def velocity_prior(self, model: Any) -> VelocityPrior:
        """The initial velocity for the fitted ``model`` (``reference`` and ``spread``).

        Learned from the demonstrations unless ``expected_length`` is given or the model
        has no ``lengths`` (see ``expected_length``).
        """
        model = as_fitted(model)
        learned = None if self.expected_length is not None else demonstrated_velocity_prior(
            model, with_weights=False)
        if learned is not None:
            return learned
        return fixed_velocity_prior(1, self.expected_length or DEFAULT_EXPECTED_LENGTH,
                                    self.velocity_spread)

    def start(self, model: Any) -> ParticlePhaseTracker:
        """Return a fresh tracker for a :class:`~mixip.interfaces.FittedModel` (or a model)."""
        return ParticlePhaseTracker(as_fitted(model), self)

    def params(self) -> dict[str, Any]:
        """The constructor parameters (JSON-serialisable)."""
        return {"n_particles": self.n_particles, "expected_length": self.expected_length,
                "velocity_spread": self.velocity_spread, "min_speed": self.min_speed,
                "max_speed": self.max_speed,
                "initial_phase_std": self.initial_phase_std, "phase_noise": self.phase_noise,
                "velocity_noise": self.velocity_noise, "resample": self.resample,
                "ess_threshold": self.ess_threshold, "roughening": self.roughening,
                "likelihood": self.likelihood, "seed": self.seed}


# -------------------------------------------------------------------------------- dtw
class DTWPhaseTracker:
    """Per-session state of :class:`DTWPhase`: one open-end DTW per component."""

    def __init__(self, model: Any, estimator: DTWPhase) -> None:
        self.model = model
        prior = model.observed_prior
        self.reference_phases = np.linspace(0.0, 1.0, estimator.n_reference)
        density = ReadingDensity(prior, model.basis, model.observation_noise)
        # (K, n_ref, P) and (K, n_ref, P, P)
        self.references, self.covariances = density.moments(self.reference_phases)
        self._options = [{"window": estimator.window, "step_pattern": estimator.step_pattern,
                          "max_step": estimator.max_step,
                          **self._cost(ref, cov, estimator.scale)}
                         for ref, cov in zip(self.references, self.covariances, strict=True)]
        self.dtws = [OpenEndDTW(ref, self.reference_phases, **options)
                     for ref, options in zip(self.references, self._options, strict=True)]
        self._posterior = prior
        self._last: float | None = None

    def _cost(self, reference: np.ndarray, covariance: np.ndarray, how: str
              ) -> dict[str, np.ndarray]:
        """Local-cost arguments of one component's :class:`OpenEndDTW`.

        ``"mahalanobis"``: the predictive covariance ``C_k(tau_j)`` of a reading at each
        reference phase; ``"auto"``: per-DOF scale, the reference's spread over the
        movement plus the noise std; ``"none"``: Euclidean.
        """
        if how == "mahalanobis":
            return {"covariance": covariance}
        if how == "auto":
            return {"scale": np.sqrt(reference.var(axis=0) + self.model.observation_noise)}
        return {}

    def reset(self) -> None:
        """Forget the prefix."""
        for dtw in self.dtws:
            dtw.reset()
        self._posterior = self.model.observed_prior
        self._last = None

    def update(self, reading: np.ndarray, *, phase: float | None = None,
               t: float | None = None, posterior: BlockPosterior | None = None
               ) -> PhaseEstimate:
        """Extend every component's alignment by one reading.

        Parameters
        ----------
        reading : ndarray, shape (P,)
            The observed agent's reading.
        phase, t
            Ignored.
        posterior : BlockPosterior, optional
            Ignored. The component is the most probable one under the tracker's own
            posterior, in which every component is conditioned at its own alignment, as
            in :meth:`batch`. The session's posterior is conditioned at the single
            reported phase, so it favours the component reported so far: early in a
            movement, when the components are hard to tell apart, a wrong choice would
            confirm itself.

        Returns
        -------
        PhaseEstimate
            The open-end match of the most responsible component (``std`` is ``nan``: DTW
            gives a point estimate), the change since the previous reading, and every
            component's match in ``per_component``.
        """
        z = np.asarray(reading, dtype=float)
        per_component = np.array([dtw.update(z) for dtw in self.dtws])
        best = 0
        if per_component.size > 1:                 # one component needs no selection
            phis = self.model.basis(per_component)
            self._posterior = _condition_per_component(self._posterior, phis, z,
                                                       self.model.observation_noise)
            best = int(np.argmax(self._posterior.log_weights))
        estimate = float(per_component[best])
        velocity = float("nan") if self._last is None else estimate - self._last
        self._last = estimate
        return PhaseEstimate(estimate, float("nan"), velocity, per_component)

    def batch(self, observed_rows: np.ndarray, phases: np.ndarray | None) -> np.ndarray:
        """Phases of a whole prefix along the optimal open-end path, shape ``(n_steps,)``.

        Each component's prefix is aligned retrospectively (:func:`open_end_dtw`); the
        component with the highest ``log alpha_k + log p(rows | k, phases_k)`` (exact
        marginal likelihood) gives the phases. With ``phases`` given they are returned
        (clamped) and the alignments are fed the rows. Either way the tracker's own
        posterior is conditioned on the rows at those phases, so later updates continue.
        """
        rows = check_rows(observed_rows, self.model.n_observed_dofs)
        self.reset()
        prior = self.model.observed_prior
        alpha = self.model.observation_noise
        if phases is not None:
            given = check_given_phases(phases, rows.shape[0])
            for row in rows:
                for dtw in self.dtws:
                    dtw.update(row)
            self._posterior = prior.condition_batch(self.model.basis(given), rows, alpha)
            self._last = float(given[-1]) if given.size else None
            return given
        if rows.shape[0] == 0:
            return np.empty(0)
        aligned, parts = [], []
        for k, (ref, options) in enumerate(zip(self.references, self._options, strict=True)):
            aligned.append(open_end_dtw(rows, ref, self.reference_phases, **options)[0])
            single = BlockPosterior(prior.means[k:k + 1], prior.covs[k:k + 1],
                                    prior.log_weights[k:k + 1], prior.n_dofs)
            parts.append(single.condition_batch(self.model.basis(aligned[-1]), rows, alpha))
        self._posterior = BlockPosterior(np.concatenate([p.means for p in parts]),
                                         np.concatenate([p.covs for p in parts]),
                                         np.concatenate([p.log_weights for p in parts]),
                                         prior.n_dofs, rows.shape[0])
        best = aligned[int(np.argmax(self._posterior.log_weights))]
        for row in rows:                       # leave the incremental state at the prefix end
            for dtw in self.dtws:
                dtw.update(row)
        self._last = float(best[-1])
        return best


def _condition_per_component(post: BlockPosterior, phis: np.ndarray, z: np.ndarray,
                             alpha: float) -> BlockPosterior:
    """Condition component ``k`` on ``z`` at basis row ``phis[k]`` (eq. 3.17-3.19)."""
    parts = [BlockPosterior(post.means[k:k + 1], post.covs[k:k + 1], post.log_weights[k:k + 1],
                            post.n_dofs, post.n_steps).condition_reading(phis[k], z, alpha)
             for k in range(post.means.shape[0])]
    return BlockPosterior(np.concatenate([p.means for p in parts]),
                          np.concatenate([p.covs for p in parts]),
                          np.concatenate([p.log_weights for p in parts]), post.n_dofs,
                          post.n_steps + 1)


class DTWPhase:
    """Open-end dynamic time warping against each component's mean observed trajectory.

    Parameters
    ----------
    n_reference : int
        Number of reference samples per component, at evenly spaced phases in [0, 1]
        (>= 2); the phase resolution is ``1 / (n_reference - 1)``.
    step_pattern : {"asymmetric", "symmetric"}
        See :mod:`mixip.plugins.dtw`. ``"asymmetric"`` matches every reading to one
        reference sample and advances at most ``max_step`` samples per reading.
    max_step : int
        Largest advance of the asymmetric pattern per reading (>= 1): it follows movements
        of at least ``(n_reference - 1) / max_step`` readings (50 by default) at constant
        speed.
    window : float or None
        Band half-width in phase units around the previous match (``None``: no band).
    scale : {"mahalanobis", "auto", "none"}
        Local cost. ``"mahalanobis"``: the Mahalanobis distance of the reading under the
        component's predictive covariance at the reference phase,
        ``C_k(tau) = H_tau S_k H_tau^T + alpha I_P`` (eq. 3.20-3.22), so that a deviation
        the demonstrations show (e.g. a larger or smaller movement, whose spread grows with
        the phase) costs little and noise at the still start costs much. ``"auto"``: each
        DOF divided by ``sqrt(var_tau(mean reading) + alpha)``; ``"none"``: raw distances.
    """

    def __init__(self, n_reference: int = 200, *, step_pattern: str = "asymmetric",
                 max_step: int = 4, window: float | None = None,
                 scale: str = "mahalanobis") -> None:
        self.n_reference = check_int(n_reference, "n_reference", minimum=2)
        self.step_pattern = _check_choice(step_pattern, "step_pattern", STEP_PATTERNS)
        self.max_step = check_int(max_step, "max_step", minimum=1)
        if window is not None:
            window = check_range(window, "window", 0.0, 1.0, open_low=True)
        self.window = window
        self.scale = _check_choice(scale, "scale", ("mahalanobis", "auto", "none"))

    def start(self, model: Any) -> DTWPhaseTracker:
        """Return a fresh tracker for a :class:`~mixip.interfaces.FittedModel` (or a model)."""
        return DTWPhaseTracker(as_fitted(model), self)

    def params(self) -> dict[str, Any]:
        """The constructor parameters (JSON-serialisable)."""
        return {"n_reference": self.n_reference, "step_pattern": self.step_pattern,
                "max_step": self.max_step, "window": self.window, "scale": self.scale}


@hookimpl
def mixip_register_phase_estimators(registry) -> None:
    """Register the built-in phase estimators (this module is the template of the kind)."""
    registry.add("known", KnownPhase, description="phases given by the caller")
    registry.add("particle", ParticlePhase,
                 description="particle filter over phase and velocity (thesis §3.1.4)")
    registry.add("dtw", DTWPhase,
                 description="open-end DTW against each component's mean trajectory")
    registry.add("bip", BayesianIP,
                 description="EKF over phase, velocity and weights (Campbell & Ben Amor 2017)")
    registry.add("velocity-grid", VelocityGrid,
                 description="exact posterior over a static phase velocity: a grid of Kalman "
                             "filters")
    registry.add("ensemble", EnsembleBIP,
                 description="ensemble Kalman filter over phase, velocity and weights "
                             "(Campbell et al. 2019)")
