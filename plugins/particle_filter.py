"""Sequential Monte Carlo (particle filter) over phase and phase velocity.

Implements the phase estimation of the thesis, section 3.1.4: the latent state is a Markov chain
(eq. 3.23), each observation depends only on the current phase (eq. 3.24), and the filtering
distribution (eqs. 3.25-3.28) is approximated by weighted particles through (i) sampling from the
transition, (ii) importance weighting by the observation likelihood and (iii) resampling.

The state of a particle is ``(phase, velocity)``.  The velocity is in phase units per unit of
``dt``; with the default ``dt = 1`` it is phase units per reading, e.g. about ``1 / 100`` for a
movement observed over 100 readings.  Everything is vectorised over particles and all randomness
comes from the ``numpy.random.Generator`` passed as ``rng``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from mixip.gaussian import logsumexp
from mixip.validation import check_int

from .resampling import RESAMPLERS

Resampler = Callable[[np.ndarray, np.random.Generator], np.ndarray]
LogLikelihood = Callable[[np.ndarray], np.ndarray]


class PhaseParticleFilter:
    """Particle filter estimating the phase in [0, 1] and phase velocity of an observed agent.

    Parameters
    ----------
    n_particles : int
        Number of particles.
    rng : numpy.random.Generator
        Source of all randomness (initialisation, process noise, resampling, roughening).
    initial_phase : tuple of float
        ``(mean, std)`` of the Gaussian initial phase, clipped to [0, 1].
    initial_velocity : tuple of float
        ``(mean, std)`` of the Gaussian initial velocity (phase units per ``dt``), clipped to
        ``velocity_bounds``.
    process_noise : tuple of float
        ``(phase_std, velocity_std)`` of the transition noise per unit ``dt``, see :meth:`predict`.
    resample : str or callable
        A name in :data:`~mixip.plugins.resampling.RESAMPLERS` (``"systematic"``,
        ``"stratified"``, ``"multinomial"``, ``"residual"``, or ``"wheel"`` as in the thesis), or
        a function ``f(weights (n,), rng) -> indices (n,)``.
    ess_threshold : float
        Resample when the effective sample size falls below ``ess_threshold * n_particles``;
        in [0, 1], 0 never resamples.
    roughening : float
        Tuning constant ``K`` of Gordon et al.'s (1993) roughening: after a resampling, each state
        dimension ``d`` gets Gaussian jitter with std ``K * E_d * n_particles ** (-1 / 2)``, where
        ``E_d`` is the range (max - min) of the resampled particles in that dimension and 2 is the
        state dimension.  0 disables roughening.
    velocity_bounds : tuple of float
        ``(low, high)`` bounds the velocity is clipped to, ``low <= high``.

    Notes
    -----
    Weights are kept in log space and normalised with a log-sum-exp.  If an update gives every
    particle a log weight of ``-inf`` (no particle explains the reading), the filter cannot
    normalise; it then falls back to uniform weights, keeps the particles, and counts the event
    in :attr:`n_uniform_fallbacks`.
    """

    def __init__(
        self,
        n_particles: int = 200,
        *,
        rng: np.random.Generator,
        initial_phase: tuple[float, float] = (0.0, 0.02),
        initial_velocity: tuple[float, float] = (0.01, 0.005),
        process_noise: tuple[float, float] = (0.002, 0.001),
        resample: str | Resampler = "systematic",
        ess_threshold: float = 0.5,
        roughening: float = 0.2,
        velocity_bounds: tuple[float, float] = (0.0, 0.1),
    ) -> None:
        self._n = check_int(n_particles, "n_particles", minimum=1)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(
                "rng must be a numpy.random.Generator (e.g. np.random.default_rng(seed)), "
                f"got {type(rng).__name__}"
            )
        self._rng = rng
        self._velocity_bounds = _bounds(velocity_bounds, "velocity_bounds")
        self._lower = np.array([0.0, self._velocity_bounds[0]])  # bounds of (phase, velocity)
        self._upper = np.array([1.0, self._velocity_bounds[1]])
        self._initial_phase = _gaussian(initial_phase, "initial_phase", (0.0, 1.0))
        self._initial_velocity = _gaussian(
            initial_velocity, "initial_velocity", self._velocity_bounds
        )
        self._noise_std = np.array(_non_negative_pair(process_noise, "process_noise"))
        self._resampler = _resampler(resample)
        self._ess_threshold = _in_unit_interval(ess_threshold, "ess_threshold")
        self._roughening = _non_negative(roughening, "roughening")
        self.reset()

    def reset(
        self,
        *,
        initial_phase: tuple[float, float] | None = None,
        initial_velocity: tuple[float, float] | None = None,
    ) -> None:
        """Redraw the particles from the initial distribution and zero the counters.

        The generator is not reseeded: a reset continues its stream.

        Parameters
        ----------
        initial_phase : tuple of float, optional
            New ``(mean, std)`` of the initial phase, kept for later resets.
        initial_velocity : tuple of float, optional
            New ``(mean, std)`` of the initial velocity, kept for later resets.
        """
        if initial_phase is not None:
            self._initial_phase = _gaussian(initial_phase, "initial_phase", (0.0, 1.0))
        if initial_velocity is not None:
            self._initial_velocity = _gaussian(
                initial_velocity, "initial_velocity", self._velocity_bounds
            )
        (phase_mean, phase_std), (velocity_mean, velocity_std) = (
            self._initial_phase,
            self._initial_velocity,
        )
        draws = self._rng.standard_normal((self._n, 2))
        self._particles = np.column_stack(
            (phase_mean + phase_std * draws[:, 0], velocity_mean + velocity_std * draws[:, 1])
        )
        self._clip(self._particles)
        self._set_log_weights(np.full(self._n, -np.log(self._n)))
        self._n_updates = 0
        self._n_resamples = 0
        self._n_uniform_fallbacks = 0

    def predict(self, dt: float = 1.0) -> None:
        """Propagate the particles through the transition ``p(tau_t | tau_{t-1})`` (eq. 3.23).

        ``phase += velocity * dt + N(0, (phase_std * sqrt(dt))^2)``, clipped to [0, 1], and
        ``velocity += N(0, (velocity_std * sqrt(dt))^2)``, clipped to ``velocity_bounds`` (a
        constant-velocity model with random-walk velocity; the noise variances scale with
        ``dt``).  Weights are unchanged.

        Parameters
        ----------
        dt : float
            Time step in the unit of the velocity (1 = one reading).
        """
        if not math.isfinite(dt) or dt <= 0.0:
            raise ValueError(f"dt must be a finite positive number, got {dt}")
        noise = self._rng.standard_normal((self._n, 2))
        noise *= math.sqrt(dt) * self._noise_std
        self._particles[:, 0] += self._particles[:, 1] * dt
        self._particles += noise
        self._clip(self._particles)

    def update(self, log_likelihood: LogLikelihood) -> None:
        """Weight the particles by the likelihood of a reading, resampling if degenerate.

        Importance weighting ``w_i <- w_i p(q_t | tau_i)`` (eq. 3.26, step (ii) of the thesis's
        algorithm) in log space, normalised with a log-sum-exp; then, only if the effective sample
        size is below ``ess_threshold * n_particles``, resampling (step (iii)) followed by
        roughening.

        Parameters
        ----------
        log_likelihood : callable
            ``log_likelihood(phases (n_particles,)) -> (n_particles,)``, the log density of the
            current reading given each particle's phase (it receives a copy).  ``-inf`` is
            allowed; NaN and ``+inf`` raise ``ValueError``.
        """
        values = np.asarray(log_likelihood(self._particles[:, 0].copy()), dtype=float)
        if values.shape != (self._n,):
            raise ValueError(
                f"log_likelihood must return an array of shape ({self._n},), got {values.shape}"
            )
        if not np.all(values < np.inf):  # False for NaN and +inf
            raise ValueError("log_likelihood returned NaN or +inf; expected finite values or -inf")
        log_weights = self._log_weights + values
        if not np.any(log_weights > -np.inf):
            log_weights = np.full(self._n, -np.log(self._n))
            self._n_uniform_fallbacks += 1
        else:
            log_weights -= logsumexp(log_weights)
        self._set_log_weights(log_weights)
        self._n_updates += 1
        if self.ess < self._ess_threshold * self._n:
            self._resample()

    @property
    def phase(self) -> float:
        """Weighted mean phase of the particles (clipped to [0, 1] against rounding)."""
        return min(max(float(self._weights @ self._particles[:, 0]), 0.0), 1.0)

    @property
    def phase_std(self) -> float:
        """Weighted standard deviation of the particles' phase."""
        deviation = self._particles[:, 0] - self.phase
        return math.sqrt(max(float(self._weights @ deviation**2), 0.0))

    @property
    def map_phase(self) -> float:
        """Phase of the highest-weight particle, the estimate used in the thesis (section 3.1.4)."""
        return float(self._particles[np.argmax(self._log_weights), 0])

    @property
    def velocity(self) -> float:
        """Weighted mean velocity of the particles (phase units per ``dt``)."""
        return float(self._weights @ self._particles[:, 1])

    @property
    def particles(self) -> np.ndarray:
        """Particle states, shape (n_particles, 2): columns phase and velocity (a copy)."""
        return self._particles.copy()

    @property
    def weights(self) -> np.ndarray:
        """Normalised particle weights, shape (n_particles,) (a copy)."""
        return self._weights.copy()

    @property
    def ess(self) -> float:
        """Effective sample size ``1 / sum(w_i^2)``, between 1 and ``n_particles``."""
        return float(1.0 / np.dot(self._weights, self._weights))

    @property
    def n_particles(self) -> int:
        """Number of particles."""
        return self._n

    @property
    def n_updates(self) -> int:
        """Number of :meth:`update` calls since the last reset."""
        return self._n_updates

    @property
    def n_resamples(self) -> int:
        """Number of resamplings since the last reset."""
        return self._n_resamples

    @property
    def n_uniform_fallbacks(self) -> int:
        """Number of updates since the last reset whose weights were all zero (see Notes)."""
        return self._n_uniform_fallbacks

    def state(self) -> dict[str, float | int | np.ndarray]:
        """Snapshot of the estimate, diagnostics and particles.

        Returns
        -------
        dict
            ``phase``, ``phase_std``, ``map_phase``, ``velocity``, ``ess`` (float);
            ``n_updates``, ``n_resamples``, ``n_uniform_fallbacks`` (int);
            ``particles`` (n_particles, 2) and ``weights`` (n_particles,) (copies).
        """
        return {
            "phase": self.phase,
            "phase_std": self.phase_std,
            "map_phase": self.map_phase,
            "velocity": self.velocity,
            "ess": self.ess,
            "n_updates": self._n_updates,
            "n_resamples": self._n_resamples,
            "n_uniform_fallbacks": self._n_uniform_fallbacks,
            "particles": self.particles,
            "weights": self.weights,
        }

    def _resample(self) -> None:
        """Draw particles with replacement by weight, reset the weights, roughen."""
        indices = np.asarray(self._resampler(self._weights.copy(), self._rng))
        if (
            indices.shape != (self._n,)
            or not np.issubdtype(indices.dtype, np.integer)
            or indices.min() < 0
            or indices.max() >= self._n
        ):
            raise ValueError(
                f"resample must return {self._n} integer indices in [0, {self._n}), "
                f"got shape {indices.shape} and dtype {indices.dtype}"
            )
        self._particles = self._particles[indices]
        self._set_log_weights(np.full(self._n, -np.log(self._n)))
        self._n_resamples += 1
        if self._roughening > 0.0:
            spread = np.ptp(self._particles, axis=0)
            scale = self._roughening * spread * self._n ** (-1.0 / self._particles.shape[1])
            self._particles += scale * self._rng.standard_normal(self._particles.shape)
            self._clip(self._particles)

    def _set_log_weights(self, log_weights: np.ndarray) -> None:
        """Set the normalised log weights (n_particles,) and their exponentials."""
        self._log_weights = log_weights
        self._weights = np.exp(log_weights)

    def _clip(self, particles: np.ndarray) -> None:
        """Clip phases to [0, 1] and velocities to ``velocity_bounds``, in place."""
        np.clip(particles, self._lower, self._upper, out=particles)


def _pair(value: Sequence[float], name: str) -> tuple[float, float]:
    pair = np.asarray(value, dtype=float)
    if pair.shape != (2,) or not np.isfinite(pair).all():
        raise ValueError(f"{name} must be a pair of finite numbers, got {value}")
    return float(pair[0]), float(pair[1])


def _non_negative_pair(value: Sequence[float], name: str) -> tuple[float, float]:
    pair = _pair(value, name)
    if min(pair) < 0.0:
        raise ValueError(f"{name} must be non-negative standard deviations, got {value}")
    return pair


def _gaussian(
    value: Sequence[float], name: str, bounds: tuple[float, float]
) -> tuple[float, float]:
    mean, std = _pair(value, name)
    if not bounds[0] <= mean <= bounds[1] or std < 0.0:
        raise ValueError(
            f"{name} must be (mean, std) with mean in [{bounds[0]}, {bounds[1]}] and std >= 0, "
            f"got {value}"
        )
    return mean, std


def _bounds(value: Sequence[float], name: str) -> tuple[float, float]:
    low, high = _pair(value, name)
    if low > high:
        raise ValueError(f"{name} must be (low, high) with low <= high, got {value}")
    return low, high


def _non_negative(value: float, name: str) -> float:
    if not np.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be a finite non-negative number, got {value}")
    return float(value)


def _in_unit_interval(value: float, name: str) -> float:
    if not np.isfinite(value) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value}")
    return float(value)


def _resampler(resample: str | Resampler) -> Resampler:
    if callable(resample):
        return resample
    if resample not in RESAMPLERS:
        raise ValueError(
            f"resample must be one of {sorted(RESAMPLERS)} or a callable, got {resample}"
        )
    return RESAMPLERS[resample]
