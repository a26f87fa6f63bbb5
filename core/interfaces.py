"""Interfaces every backend implements (structural ``Protocol`` types).

A backend need not inherit from these classes; it only needs the attributes and methods
below. :mod:`mixip.testing` checks a backend against its interface.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from .gaussian import BlockPosterior, LowRank, Regression
    from .pipeline import StepContext

__all__ = [
    "Basis",
    "WeightMixture",
    "MixtureEstimator",
    "PhaseEstimate",
    "FittedModel",
    "as_fitted",
    "PhaseTracker",
    "PhaseEstimator",
    "Link",
    "Strategy",
    "SafetyMonitor",
    "Reading",
    "Sensor",
    "RobotState",
    "Robot",
    "Recorder",
]


@runtime_checkable
class Basis(Protocol):
    """A set of ``n_basis`` basis functions over the phase (thesis §3.1.1).

    ``basis(phases)`` returns the design matrix ``Phi`` of shape ``(n_phases, n_basis)``
    whose row ``t`` is ``phi_t`` of eq. 3.1; ``basis.derivative(phases)`` its derivative
    with respect to the phase, same shape. ``params()`` returns the JSON-serialisable
    keyword arguments that rebuild the basis through its registered factory. A basis may
    also offer ``basis.row(phase)``, the row at one phase (shape ``(n_basis,)``, equal to
    ``basis([phase])[0]``); sessions use it for each reading when it is there. And it may
    offer ``basis.values_and_derivative(phases)``, the pair ``(basis(phases),
    basis.derivative(phases))`` from one evaluation, which ``bip`` uses at every reading.
    """

    n_basis: int

    def __call__(self, phases: np.ndarray) -> np.ndarray: ...  # noqa: D102

    def derivative(self, phases: np.ndarray) -> np.ndarray: ...  # noqa: D102

    def params(self) -> dict[str, Any]: ...  # noqa: D102


@dataclass(frozen=True)
class WeightMixture:
    """A Gaussian mixture over the combined weight vector (eq. 3.5 for one component).

    Attributes
    ----------
    weights : ndarray, shape (n_components,)
        Mixing proportions ``alpha_k``; positive, summing to one.
    means : ndarray, shape (n_components, n_weights)
        Component means ``mu_k``.
    covariances : ndarray, shape (n_components, n_weights, n_weights)
        Component covariances ``Sigma_k``, symmetric positive definite.
    low_rank : mixip.gaussian.LowRank, optional
        The same covariances as ``diag(noise_k) + F_k F_k^T`` (a mixture of PPCA, eq. 3.50),
        used by the model to condition and regress in ``O(D^2 L)``.
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    low_rank: LowRank | None = None

    def __post_init__(self) -> None:
        k, m = np.shape(self.means)
        if np.shape(self.weights) != (k,) or np.shape(self.covariances) != (k, m, m):
            raise ValueError(
                f"inconsistent mixture: weights {np.shape(self.weights)}, means "
                f"{np.shape(self.means)}, covariances {np.shape(self.covariances)}; expected "
                f"({k},), ({k}, {m}), ({k}, {m}, {m})")
        w = np.asarray(self.weights)
        if not (np.all(w > 0) and abs(w.sum() - 1.0) < 1e-9):
            raise ValueError(f"mixture weights must be positive and sum to 1, got {w}")
        if self.low_rank is not None:
            if np.shape(self.low_rank.noise) != (k, m):
                raise ValueError(f"low-rank form of shape {np.shape(self.low_rank.noise)} "
                                 f"for a mixture of shape ({k}, {m})")
            diag = self.low_rank.noise + np.sum(self.low_rank.factors ** 2, axis=2)
            given = np.diagonal(self.covariances, axis1=1, axis2=2)
            if not np.allclose(diag, given, rtol=1e-8, atol=0.0):
                raise ValueError("the low-rank form disagrees with the covariances' "
                                 "diagonals; expected covariances = diag(noise) + F F^T")

    @property
    def n_components(self) -> int:
        """Number of components ``K``."""
        return int(self.weights.shape[0])


@runtime_checkable
class MixtureEstimator(Protocol):
    """Learns a :class:`WeightMixture` from the demonstrations' weight vectors.

    ``fit(weights, labels=None, rng=...)`` takes ``weights`` of shape
    ``(n_demos, n_weights)`` and optional integer task ``labels`` of shape ``(n_demos,)``
    (when given, one component per label: supervised) and returns a ``WeightMixture``.
    """

    def fit(self, weights: np.ndarray, *, labels: np.ndarray | None,  # noqa: D102
            rng: np.random.Generator) -> WeightMixture: ...

    def params(self) -> dict[str, Any]: ...  # noqa: D102


@dataclass(frozen=True)
class PhaseEstimate:
    """A phase estimate for the latest reading.

    Attributes
    ----------
    phase : float
        Estimated phase in [0, 1].
    std : float
        Its standard deviation (0 when the phase is known).
    velocity : float
        Phase change per reading (``nan`` when unknown).
    per_component : ndarray, shape (n_components,), optional
        Phase estimate of each mixture component, when the estimator keeps one each.
    posterior : BlockPosterior, optional
        The estimator's own posterior over the observed weights after this reading, with
        the model's components (a joint phase-weight filter). The session then adopts it
        instead of conditioning its posterior at the point estimate ``phase``.
    """

    phase: float
    std: float = 0.0
    velocity: float = float("nan")
    per_component: np.ndarray | None = None
    posterior: Any = None


class PhaseTracker(Protocol):
    """The per-session state of a phase estimator.

    ``update(reading, phase=None, t=None, posterior=None)`` consumes one reading of the
    observed agent, shape ``(P,)``, and returns a :class:`PhaseEstimate`; ``posterior`` is
    the session's current :class:`~mixip.gaussian.BlockPosterior` over the observed weights
    (before this reading), which an estimator may use for its likelihoods.
    ``batch(observed_rows, phases)`` returns the phases of a whole prefix, shape
    ``(n_steps,)``. An estimator that cannot proceed raises ``ValueError`` with a message;
    the session then halts with that message as the reason.
    """

    def update(self, reading: np.ndarray, *, phase: float | None,  # noqa: D102
               t: float | None, posterior: Any = None) -> PhaseEstimate: ...

    def batch(self, observed_rows: np.ndarray,  # noqa: D102
              phases: np.ndarray | None) -> np.ndarray: ...


@dataclass(frozen=True)
class FittedModel:
    """What the plugins may read of a fitted model: one frozen object, built at fit time.

    A phase estimator's ``start`` receives this (``InteractionPrimitives.fitted_``), never
    the model itself, so no plugin depends on the model's private state.

    Attributes
    ----------
    basis : Basis
        The basis ``Phi`` (``N`` functions per DOF).
    observed_prior : BlockPosterior
        The prior over the observed agent's weights (``K`` components, ``M = P N``).
    observation_noise : float
        The reading noise variance ``alpha`` in use (eq. 3.22).
    noise_scale : float
        ``alpha`` over the weight fit's mean squared residual of the observed DOFs.
    noise_correlation : float
        The AR(1) correlation ``rho`` of the reading noise (:mod:`mixip.noise`).
    lengths : ndarray of int, shape (n_demos,), or None
        Readings per training demonstration (``None`` for a model file without them).
    observed_weights : ndarray, shape (n_demos, M)
        The training demonstrations' observed weights, DOF-major (eq. 3.4).
    regression : Regression
        The controlled weights given the observed ones (:class:`mixip.gaussian.Regression`).
    observed_dofs, controlled_dofs : ndarray of int
        Columns of the observed (``P``) and controlled (``Q``) DOFs.
    dof_names : tuple of str
        ``"agent[i]"`` name of every DOF.
    random_state : Any
        The model's ``random_state`` (seed for estimators that draw).
    ridge : float
        The weight fit's relative ridge (:func:`mixip.fitting.fit_weights`).
    noise_white_fraction : float
        The white share ``kappa`` of the reading noise's variance (:mod:`mixip.noise`).
    """

    basis: Basis
    observed_prior: BlockPosterior
    observation_noise: float
    noise_scale: float
    noise_correlation: float
    lengths: np.ndarray | None
    observed_weights: np.ndarray
    regression: Regression
    observed_dofs: np.ndarray
    controlled_dofs: np.ndarray
    dof_names: tuple[str, ...]
    random_state: Any = None
    ridge: float = 1e-6
    noise_white_fraction: float = 0.0

    @property
    def n_observed_dofs(self) -> int:
        """``P``."""
        return int(self.observed_dofs.size)

    @property
    def n_controlled_dofs(self) -> int:
        """``Q``."""
        return int(self.controlled_dofs.size)


def as_fitted(model: Any) -> FittedModel:
    """``model`` if it is a :class:`FittedModel`, else a fitted model's ``fitted_``.

    Lets an estimator's ``start`` be called directly with an
    :class:`~mixip.InteractionPrimitives` as well.

    Raises
    ------
    ValueError
        For anything else (naming what was given).
    """
    if isinstance(model, FittedModel):
        return model
    fitted = getattr(model, "fitted_", None)
    if isinstance(fitted, FittedModel):
        return fitted
    raise ValueError(f"expected a fitted InteractionPrimitives or a mixip.interfaces."
                     f"FittedModel, got {type(model).__name__}")


class PhaseEstimator(Protocol):
    """Factory of :class:`PhaseTracker` objects for a fitted model.

    ``start(fitted)`` returns a new tracker for a :class:`FittedModel`; the session calls
    it with that only, and an estimator may accept further keyword options (e.g.
    ``rng=``) for direct use. Call :func:`as_fitted` first to accept a model as well.
    """

    def start(self, fitted: FittedModel) -> PhaseTracker: ...  # noqa: D102

    def params(self) -> dict[str, Any]: ...  # noqa: D102


@dataclass(frozen=True)
class Link:
    """One interaction primitive of a strategy: ``observed`` predicts ``controlled``."""

    observed: str
    controlled: tuple[str, ...] = field(default_factory=tuple)


class Strategy(Protocol):
    """Multi-agent strategy (thesis §3.4): which interaction primitives to learn.

    ``plan(agent_names, observed)`` returns the :class:`Link` objects, in prediction order.
    One-to-all is a single link from the observed agent to every other agent (eq. 3.51).
    """

    def plan(self, agent_names: tuple[str, ...],  # noqa: D102
             observed: str) -> list[Link]: ...

    def params(self) -> dict[str, Any]: ...  # noqa: D102


class SafetyMonitor(Protocol):
    """A check run in the session pipeline after prediction (thesis §3.3).

    ``check(context)`` returns ``None`` when all is well or a reason string to halt.
    """

    def check(self, context: StepContext) -> str | None: ...  # noqa: D102


# ----------------------------------------------------------------- the world outside


@dataclass(frozen=True)
class Reading:
    """One reading of a :class:`Sensor`.

    Attributes
    ----------
    t : float
        Timestamp in seconds: the sender's clock when the wire format carries one (a
        skeleton frame, a log), else the receiver's monotonic clock.
    seq : int
        Sequence number, increasing from one reading to the next of the same source.
    values : ndarray, shape (P,)
        The observed agent's DOFs, in the model's order (what ``session.step`` takes).
    data : dict
        The source's own fields (joint positions and tracking states, the raw message),
        for logging; never read by the loop.
    """

    t: float
    seq: int
    values: np.ndarray
    data: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Sensor(Protocol):
    """A source of readings of the observed agent: a skeleton stream, a log, a scene.

    ``read(timeout)`` waits at most ``timeout`` seconds (``None``: block, ``0``: poll) and
    returns the next :class:`Reading` in sequence order, or ``None`` when none arrived in
    time. A sensor never raises on bad input from the wire (it counts and drops it);
    ``close()`` releases its socket or file and may be called twice.
    """

    def read(self, timeout: float | None = None) -> Reading | None: ...  # noqa: D102

    def close(self) -> None: ...  # noqa: D102


@dataclass(frozen=True)
class RobotState:
    """What a :class:`Robot` reports about itself.

    Attributes
    ----------
    t : float
        Timestamp in seconds (the controller's clock when it sends one).
    q : ndarray, shape (n_joints,)
        Joint positions (rad).
    qd : ndarray, shape (n_joints,)
        Joint velocities (rad/s); zeros when the robot does not report them.
    fault : str or None
        Why the robot cannot follow commands now (a protective stop, a lost connection, a
        program that is not running), or ``None`` when it can. The loop halts on a fault.
    fields : dict
        The driver's own status fields (e.g. ``robot_mode``, ``safety_mode``).
    """

    t: float
    q: np.ndarray
    qd: np.ndarray
    fault: str | None = None
    fields: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Robot(Protocol):
    """A controlled agent that takes joint-position commands: a UR arm, a scene's robot.

    ``state()`` returns the latest :class:`RobotState` without blocking for long;
    ``command(q, dt)`` asks for joint positions ``q`` (shape ``(n_joints,)``) to be reached
    ``dt`` seconds from now (position control, one call per control tick); ``stop()``
    decelerates to a standstill and stops accepting commands until the next ``command``
    after a fault is cleared. ``stop`` may be called at any time, twice, and after a lost
    connection; ``close()`` releases the connection.
    """

    def state(self) -> RobotState: ...  # noqa: D102

    def command(self, q: np.ndarray, dt: float) -> None: ...  # noqa: D102

    def stop(self) -> None: ...  # noqa: D102

    def close(self) -> None: ...  # noqa: D102


@runtime_checkable
class Recorder(Protocol):
    """A log that every arrow of the loop writes to (an MCAP file).

    ``write(topic, t, message)`` appends the JSON-serialisable mapping ``message``
    (numbers, strings, lists, nested mappings; arrays as lists) on ``topic`` (e.g.
    ``"/skeleton"``, ``"/mixip/command"``) with timestamp ``t`` in seconds; ``close()``
    finishes the file and may be called twice.
    """

    def write(self, topic: str, t: float, message: dict[str, Any]) -> None: ...  # noqa: D102

    def close(self) -> None: ...  # noqa: D102
