"""The online session: a chain-of-responsibility pipeline of handlers (thesis §4.2).

Every reading passes through the handlers of :attr:`Session.pipeline` in order::

    validate -> phase -> condition -> strategy -> safety -> command

A handler is any callable ``handler(context)`` with a ``name``; it reads and writes the
:class:`StepContext` and may stop the chain with ``context.halt(reason)``. Users insert
their own handlers (logging, timing, extra checks) with :meth:`Pipeline.insert`.

The thesis's online API maps onto the session: ``assign_cluster`` is
:meth:`Session.assign_cluster`, ``predict_till_phase`` is
:meth:`Session.predict_till_phase`, ``predict_at_phase`` is :meth:`Session.predict_at_phase`
(one :meth:`Session.step`).
"""

from __future__ import annotations

import math
import numbers
import operator
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .gaussian import BlockPosterior, lapack_routines
from .interfaces import PhaseEstimate
from .noise import WhiteningState, whiten_step, whitening_after
from .validation import check_int, check_positive_float

if TYPE_CHECKING:
    from .model import InteractionPrimitives
    from .prediction import Prediction

__all__ = ["StepContext", "StepResult", "CommandBand", "Pipeline", "Session", "Handler"]

#: readings beyond this magnitude are rejected (they would overflow the conditioning)
_MAX_READING = 1e100

Handler = Callable[["StepContext"], None]


@dataclass
class StepContext:
    """What the handlers of one step share.

    Attributes
    ----------
    session : Session
    reading : Any
        The raw reading as given.
    z : ndarray, shape (P,), or None
        The validated reading.
    given_phase : float or None
        The ``phase=`` argument of :meth:`Session.step`.
    t : float or None
        Timestamp in seconds.
    estimate : PhaseEstimate or None
    command : ndarray, shape (Q,), or None
        Command for the controlled DOFs (the predicted position at the current phase).
    command_cov : ndarray, shape (Q, Q), or None
        Its covariance, computed when first read (:class:`CommandBand`); a handler may
        also set it.
    band : CommandBand or None
        What ``command_cov`` reads.
    basis_row : ndarray, shape (N,), or None
        Basis at the reading's phase, set by the condition handler.
    halted : bool
    reason : str or None
    extras : dict
        Free space for user handlers.
    """

    session: Session
    reading: Any
    given_phase: float | None
    t: float | None
    z: np.ndarray | None = None
    estimate: PhaseEstimate | None = None
    command: np.ndarray | None = None
    band: CommandBand | None = None
    basis_row: np.ndarray | None = None
    halted: bool = False
    reason: str | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def command_cov(self) -> np.ndarray | None:
        """The command's covariance ``(Q, Q)`` (computed now if nothing read it before)."""
        return None if self.band is None else self.band.get()

    @command_cov.setter
    def command_cov(self, value: np.ndarray | None) -> None:
        self.band = None if value is None else CommandBand(np.asarray(value, dtype=float))

    def halt(self, reason: str) -> None:
        """Stop the chain here; the session holds its last safe command."""
        self.halted = True
        self.reason = reason


@dataclass(frozen=True)
class StepResult:
    """Outcome of :meth:`Session.step`.

    Attributes
    ----------
    phase : float
        Phase estimate of the reading (``nan`` if the step halted before it was estimated).
    phase_std : float
    command : ndarray, shape (Q,)
        Command for the controlled DOFs; the last safe command while halted (``nan`` before
        any command was issued).
    command_cov : ndarray, shape (Q, Q)
        The command's covariance, computed the first time it is read (a copy on each
        read).
    responsibilities : ndarray, shape (K,)
    halted : bool
    reason : str or None
        Why the session is halted.
    t : float or None
    """

    phase: float
    phase_std: float
    command: np.ndarray
    band: CommandBand = field(repr=False, compare=False)
    responsibilities: np.ndarray
    halted: bool
    reason: str | None
    t: float | None

    @property
    def command_cov(self) -> np.ndarray:
        """The command's covariance ``(Q, Q)``."""
        return self.band.get().copy()


class CommandBand:
    """The covariance ``(Q, Q)`` of one step's command, computed the first time it is read.

    A control loop sends the command's mean; its covariance costs more than the mean
    (``O(K Q M^2)`` against ``O(K Q M N)`` with ``M`` observed weights: with the 18
    controlled DOFs of the three-agent ``brigade`` scene, a true-phase step took 142-224 µs
    without it and 299-348 µs with it), so a step computes it only when
    ``StepResult.command_cov``, ``Session.last_command_cov`` or a handler's
    ``context.command_cov`` is read. It is computed from what the step had: the posterior,
    basis row and calibration of that step, whatever the session does afterwards.

    Parameters
    ----------
    value : ndarray, shape (Q, Q), optional
        The covariance, when it is known already.
    compute : callable, optional
        ``compute()`` returns it; called at most once.
    """

    __slots__ = ("_value", "_compute")

    def __init__(self, value: np.ndarray | None = None,
                 compute: Callable[[], np.ndarray] | None = None) -> None:
        if (value is None) == (compute is None):
            raise ValueError("a CommandBand needs either its value or a compute function")
        self._value, self._compute = value, compute

    def get(self) -> np.ndarray:
        """The covariance (computed on the first call, then kept)."""
        if self._value is None:
            self._value = self._compute()
            self._compute = None
        return self._value

    def __reduce__(self) -> tuple:
        # pickled (or deep-copied) as its value: a step's result can cross processes
        return (CommandBand, (self.get(),))


class Pipeline:
    """An ordered chain of named handlers."""

    def __init__(self, handlers: Iterable[Handler] = ()) -> None:
        self._handlers: list[Handler] = []
        for h in handlers:
            self.insert(h)

    @property
    def names(self) -> list[str]:
        """Handler names in order."""
        return [_name(h) for h in self._handlers]

    def __iter__(self):
        return iter(self._handlers)

    def __len__(self) -> int:
        return len(self._handlers)

    def insert(self, handler: Handler, *, before: str | None = None,
               after: str | None = None) -> None:
        """Add ``handler`` at the end, or before / after the handler of that name."""
        if not callable(handler):
            raise ValueError(f"a handler must be callable, got {handler!r}")
        if _name(handler) in self.names:
            raise ValueError(f"the pipeline already has a handler named {_name(handler)!r}")
        if before is not None and after is not None:
            raise ValueError("give before= or after=, not both")
        if before is None and after is None:
            self._handlers.append(handler)
            return
        index = self._index(before if before is not None else after)
        self._handlers.insert(index if before is not None else index + 1, handler)

    def remove(self, name: str) -> Handler:
        """Remove and return the handler called ``name``."""
        return self._handlers.pop(self._index(name))

    def _index(self, name: str) -> int:
        names = self.names
        if name not in names:
            raise ValueError(f"no handler named {name!r}; the pipeline has {names}")
        return names.index(name)

    def run(self, context: StepContext) -> StepContext:
        """Run the handlers in order until one halts.

        A handler that raises halts the chain with a reason naming it and the exception:
        a control loop gets a reason to act on, never a traceback.
        """
        for handler in self._handlers:
            try:
                handler(context)
            except Exception as exc:
                context.halt(f"the {_name(handler)!r} handler failed "
                             f"({type(exc).__name__}: {exc})")
            if context.halted:
                break
        return context


class _BlasLimit:
    """One process-wide BLAS thread limit, held while any session that asked for it is open.

    Switching the thread count on every step cost more than the step itself (OpenBLAS
    re-arms its threads on the next call: a 6-DOF step took 750 us with the switch and 360 us
    without on this project's 2-core machine), so the limit is set when the first limiting
    session opens (and again when each later one opens) and the original counts are
    restored when the last one closes.
    """

    holders = 0
    limiter: Any = None

    @classmethod
    def acquire(cls, threads: int) -> None:
        from threadpoolctl import threadpool_limits

        limiter = threadpool_limits(limits=threads, user_api="blas")
        if cls.holders == 0:           # remember the counts from before the first session
            cls.limiter = limiter
        # else: applied again, in case a threadpoolctl context of other code restored
        # its own entry counts since
        cls.holders += 1

    @classmethod
    def release(cls) -> None:
        cls.holders -= 1
        if cls.holders == 0 and cls.limiter is not None:
            cls.limiter.restore_original_limits()
            cls.limiter = None


def _name(handler: Any) -> str:
    return getattr(handler, "name", None) or getattr(handler, "__name__", type(handler).__name__)


class _Handler:
    name = ""

    def __init__(self, session: Session) -> None:
        self.session = session


class ValidateReading(_Handler):
    """Check the reading's shape and values and the timestamp's order; halt if bad."""

    name = "validate"

    def __call__(self, ctx: StepContext) -> None:
        s = self.session
        p = s.n_observed
        raw = np.asarray(ctx.reading) if not isinstance(ctx.reading, str) else None
        if raw is None or raw.dtype.kind not in "biuf":
            ctx.halt(f"reading is not a real numeric array: {ctx.reading!r:.60}")
            return
        z = raw.astype(np.float64)
        if z.shape != (p,):
            ctx.halt(f"expected a reading with {p} values (agent {s.model.observed!r}), "
                     f"got shape {z.shape}")
            return
        # on the usual path, comparisons of Python floats (NaN fails them too; a few values
        # compare faster so than through numpy's reductions); the reasons on the other
        if s.plausible_lists is not None:
            values = z.tolist()
            low, high = s.plausible_lists
            good = all(map(operator.le, low, values)) and all(map(operator.le, values, high))
        else:
            good = bool(np.isfinite(z).all()) and np.abs(z).max() <= _MAX_READING
        if not good:
            ctx.halt(self._reason(z))
            return
        if ctx.t is not None:
            if isinstance(ctx.t, bool) or not isinstance(ctx.t, numbers.Real):
                ctx.halt(f"timestamp t must be a number of seconds, got {ctx.t!r:.40}")
                return
            if not math.isfinite(ctx.t):
                ctx.halt(f"timestamp t must be finite, got {ctx.t!r}")
                return
            if s.last_t is not None and ctx.t < s.last_t:
                ctx.halt(f"timestamp went backwards: t={ctx.t} after t={s.last_t}")
                return
        ctx.z = z

    def _reason(self, z: np.ndarray) -> str:
        """Why a reading failed the check of :meth:`__call__`."""
        s = self.session
        finite = np.isfinite(z)
        if not finite.all():
            return f"reading contains NaN or inf at index {int(np.argmin(finite))}"
        if np.abs(z).max() > _MAX_READING:
            return (f"reading value {np.abs(z).max():.3g} is implausibly large "
                    f"(limit {_MAX_READING:.0e})")
        low, high = s.plausible
        i = int(np.flatnonzero((z < low) | (z > high))[0])
        name = s.model.dof_names_[s.model.observed_dofs_[i]]
        return (f"reading {i} ({name}) is {z[i]:.4g}, outside the plausible range "
                f"[{low[i]:.4g}, {high[i]:.4g}] (the demonstrations' range widened by "
                f"{s.plausibility:g} x their largest span; Session(plausibility=None) turns "
                f"this check off)")


class EstimatePhase(_Handler):
    """Ask the phase tracker for the reading's phase."""

    name = "phase"

    def __call__(self, ctx: StepContext) -> None:
        try:
            ctx.estimate = self.session.tracker.update(ctx.z, phase=ctx.given_phase, t=ctx.t,
                                                       posterior=self.session.posterior)
        except ValueError as exc:
            ctx.halt(str(exc))


class Condition(_Handler):
    """Condition the observed weights on the reading (eq. 3.17-3.19, block sparse).

    With correlated noise (``model.noise_correlation_ > 0``) the reading is whitened
    against the accepted ones before it first (:func:`mixip.noise.whiten_step`, the
    session's ``whitening`` state).

    A phase estimator that filters the weights jointly with the phase hands over its own
    posterior (``PhaseEstimate.posterior``); it is adopted as it is, since it accounts for
    the phase's uncertainty at every past reading, which conditioning at the point
    estimate cannot.
    """

    name = "condition"

    def __call__(self, ctx: StepContext) -> None:
        s = self.session
        ctx.basis_row = s.basis_row(ctx.estimate.phase)
        own = ctx.estimate.posterior
        rho, white = s.model.noise_correlation_, s.model.noise_white_fraction_
        if own is None:
            phi, z, log_jacobian, s.whitening = whiten_step(ctx.basis_row, ctx.z, s.whitening,
                                                            rho, white)
            s.posterior = s.posterior.condition_reading(
                phi, z, s.model.observation_noise_).shifted(log_jacobian)
            return
        # the estimator's own posterior: the reading is not conditioned on here, but the
        # noise filter follows it for any later reading that is
        s.whitening = whitening_after(ctx.basis_row, ctx.z, s.whitening, rho, white)
        want = s.prior.means.shape
        got = np.shape(getattr(own, "means", None))
        covs_shape = own.covariance_shape if isinstance(own, BlockPosterior) else \
            np.shape(getattr(own, "covs", None))          # deferred covariances stay so
        if got != want or covs_shape != (*want, want[1]):
            ctx.halt(f"the phase estimator's posterior has means of shape {got}; expected "
                     f"{want} (the model's components and observed weights)")
            return
        s.posterior = own


class Command(_Handler):
    """Predict the controlled DOFs at the current phase (plus ``lookahead``)."""

    name = "strategy"

    def __call__(self, ctx: StepContext) -> None:
        s = self.session
        target = min(ctx.estimate.phase + s.lookahead, 1.0)
        same = target == ctx.estimate.phase and ctx.basis_row is not None
        phi = ctx.basis_row if same else s.basis_row(target)
        ctx.command = s.command_mean_at(target, basis_row=phi)
        ctx.band = s.command_band(target, basis_row=phi)


class Safety(_Handler):
    """Run the session's safety monitors; the first to object halts."""

    name = "safety"

    def __call__(self, ctx: StepContext) -> None:
        for monitor in self.session.monitors:
            try:
                reason = monitor.check(ctx)
            except Exception as exc:  # a failing monitor must halt, not crash the loop
                reason = f"the monitor failed ({type(exc).__name__}: {exc})"
            if reason:
                ctx.halt(f"{_name(monitor)}: {reason}")
                return


class Issue(_Handler):
    """Record the command as the last safe command."""

    name = "command"

    def __call__(self, ctx: StepContext) -> None:
        if ctx.command is not None and not self.session.halted:
            self.session.last_command = ctx.command
            self.session.last_band = ctx.band if ctx.band is not None else \
                CommandBand(np.full((ctx.command.size,) * 2, np.nan))


class Session:
    """Online use of a fitted model, one reading at a time.

    Parameters
    ----------
    model : InteractionPrimitives
        A fitted model.
    monitors : iterable of SafetyMonitor, str or (str, dict)
        Checks run after prediction; any of them can halt the session. A string names a
        registered safety monitor built with its default parameters; a ``(name, params)``
        pair builds it with ``params``.
    lookahead : float
        Phase offset of the command ahead of the current phase (>= 0).
    plausibility : float or None
        Readings outside the observed demonstrations' range
        (:meth:`InteractionPrimitives.observed_range`) widened on each side by
        ``plausibility`` times the largest span of the observed DOFs halt the session
        (default 1: a reading twice as far out as anything demonstrated is a sensor fault or
        a unit error, not a new movement). ``None`` turns the check off.
    blas_threads : int or None
        Threads the BLAS library may use while the session is open (default 1; ``None``
        leaves them alone). One reading's products are small: beside other busy
        processes, a multi-threaded BLAS waits for a second core more than it computes
        (measured: 8 ms instead of 1.2 ms for one update with 24 observed DOFs on a loaded
        2-core machine). The limit is process-wide: it is set when the first such session
        is created and the original thread counts come back when the last one is closed
        (:meth:`close`, the end of a ``with`` block, or the session being garbage
        collected). It applies to the BLAS libraries loaded when it is set.
    keep : bool
        Keep every accepted reading (since the last :meth:`reset`) in ``readings``, so
        that :meth:`learn` can add the interaction just run to the model.

    Attributes
    ----------
    pipeline : Pipeline
        The handlers run by :meth:`step`; add your own with ``pipeline.insert``.
    prior : BlockPosterior
        The model's prior over the observed weights.
    posterior : BlockPosterior
        The current posterior (prior conditioned on every accepted reading).
    whitening : WhiteningState or None
        The noise filter after the accepted readings, to whiten correlated noise
        (:mod:`mixip.noise`); ``None`` before the first.
    halted : bool
    reason : str or None
    readings : list of ndarray, shape (P,)
        The accepted readings, when ``keep`` is true (else empty).
    """

    def __init__(self, model: InteractionPrimitives, *, monitors: Iterable[Any] = (),
                 lookahead: float = 0.0, plausibility: float | None = 1.0,
                 blas_threads: int | None = 1, keep: bool = False) -> None:
        if not (isinstance(lookahead, (int, float)) and 0 <= lookahead <= 1):
            raise ValueError(f"lookahead must be a phase offset in [0, 1], got {lookahead!r}")
        self.plausibility = (None if plausibility is None
                             else check_positive_float(plausibility, "plausibility",
                                                       allow_zero=True))
        self._set_plausible(model)
        if blas_threads is not None:
            check_int(blas_threads, "blas_threads", minimum=1)
        self.blas_threads = blas_threads
        self._release: Callable[[], Any] | None = None
        self.model = model
        self.n_observed = model.n_observed_dofs
        registry = None
        self.monitors = []
        for monitor in monitors:
            if isinstance(monitor, (str, tuple)):
                if registry is None:
                    from .registry import default_registries

                    registry = default_registries().safety
                name, params = (monitor, {}) if isinstance(monitor, str) else monitor
                monitor = registry.create(name, **params)
            if not callable(getattr(monitor, "check", None)):
                raise ValueError(f"a safety monitor needs a check(context) method, got "
                                 f"{monitor!r}")
            self.monitors.append(monitor)
        self.lookahead = float(lookahead)
        self.keep = bool(keep)
        self.prior = model.observed_prior_
        lapack_routines()    # import LAPACK now: the first step of a control loop is no slower
        self.pipeline = Pipeline([ValidateReading(self), EstimatePhase(self), Condition(self),
                                  Command(self), Safety(self), Issue(self)])
        self.reset()
        if blas_threads is not None:
            _BlasLimit.acquire(blas_threads)
            self._release = weakref.finalize(self, _BlasLimit.release)

    def _set_plausible(self, model: InteractionPrimitives) -> None:
        """``plausible``: the range a reading must lie in (``None``: no check), and as lists."""
        self.plausible: tuple[np.ndarray, np.ndarray] | None = None
        self.plausible_lists: tuple[list[float], list[float]] | None = None
        if self.plausibility is None:
            return
        low, high = model.observed_range()
        margin = self.plausibility * float(np.max(high - low, initial=0.0))
        self.plausible = (low - margin, high + margin)
        self.plausible_lists = (self.plausible[0].tolist(), self.plausible[1].tolist())

    def close(self) -> None:
        """Give back the BLAS thread limit (if this was the last limiting session open).

        The session still works afterwards, with the threads the process has.
        """
        if self._release is not None:
            self._release()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset(self) -> None:
        """Forget every reading: back to the prior, not halted, no command."""
        self.tracker = self.model.backends_["phase"][1].start(self.model.fitted_)
        self.posterior = self.prior
        self._means_cache: tuple[Any, np.ndarray] | None = None
        self._through: tuple[np.ndarray, np.ndarray] | None = None  # affine, A affine
        self.whitening: WhiteningState | None = None
        self.halted = False
        self.reason: str | None = None
        self.last_t: float | None = None
        self.last_command = np.full(self.model.n_controlled_dofs, np.nan)
        self.last_band = CommandBand(np.full((self.model.n_controlled_dofs,) * 2, np.nan))
        self.last_estimate = PhaseEstimate(float("nan"), float("nan"))
        self.readings: list[np.ndarray] = []

    def resume(self) -> None:
        """Clear a halt; the next accepted reading issues commands again."""
        self.halted = False
        self.reason = None

    @property
    def responsibilities(self) -> np.ndarray:
        """Current posterior over the mixture components, shape ``(K,)``."""
        return self.posterior.responsibilities

    def step(self, reading: Any, phase: float | None = None, t: float | None = None,
             **extras: Any) -> StepResult:
        """Process one reading of the observed agent; never raises on a bad reading.

        Parameters
        ----------
        reading : array_like, shape (P,)
            The observed agent's DOFs.
        phase : float, optional
            The reading's phase (required by the ``"known"`` estimator).
        t : float, optional
            Timestamp in seconds (for watchdogs; must not go backwards).
        **extras
            Further inputs for user handlers and monitors (e.g. ``tool=`` for an anomaly
            monitor), available as ``context.extras``.

        Returns
        -------
        StepResult
        """
        ctx = self.pipeline.run(StepContext(self, reading, phase, t, extras=dict(extras)))
        if ctx.halted and not self.halted:
            self.halted, self.reason = True, ctx.reason
        if ctx.z is not None and t is not None:
            self.last_t = t
        if ctx.estimate is not None:
            self.last_estimate = ctx.estimate
        if self.keep and ctx.z is not None and not ctx.halted:
            self.readings.append(ctx.z)
        est = ctx.estimate or PhaseEstimate(float("nan"), float("nan"))
        return StepResult(est.phase, est.std, self.last_command.copy(), self.last_band,
                          self.responsibilities, self.halted, self.reason, t)

    @property
    def last_command_cov(self) -> np.ndarray:
        """The covariance ``(Q, Q)`` of :attr:`last_command` (computed when first read)."""
        return self.last_band.get()

    def learn(self, controlled: Any) -> InteractionPrimitives:
        """Add the interaction just run to the model as a demonstration, then start over.

        The kept readings of the observed agent and ``controlled``, what the controlled
        agents really did at those readings (e.g. the robot's joint states, or a person's
        recorded motion), form one demonstration that
        :meth:`InteractionPrimitives.partial_fit` adds to the model; the session is then
        reset onto the updated model's prior.

        Parameters
        ----------
        controlled : array_like, shape (len(readings), Q)
            The controlled DOFs at each kept reading, in the model's controlled order.

        Returns
        -------
        InteractionPrimitives
            The model, updated.

        Raises
        ------
        ValueError
            When the session does not keep readings (``keep=False``), kept fewer than 2,
            ``controlled`` has the wrong shape or non-finite values, or the model cannot
            learn incrementally (see :meth:`InteractionPrimitives.partial_fit`).
        """
        from .agents import DemonstrationSet

        m = self.model
        if not self.keep:
            raise ValueError("learn needs the session's readings: start it with "
                             "model.session(keep=True)")
        if len(self.readings) < 2:
            raise ValueError(f"learn needs at least 2 accepted readings, the session kept "
                             f"{len(self.readings)}")
        rows = np.asarray(controlled, dtype=float)
        want = (len(self.readings), m.n_controlled_dofs)
        if rows.shape != want or not np.all(np.isfinite(rows)):
            raise ValueError(f"controlled must be the controlled DOFs at each kept reading, "
                             f"finite, shape {want}, got shape {rows.shape}")
        demo = np.empty((want[0], m.n_observed_dofs + m.n_controlled_dofs))
        demo[:, m.observed_dofs_] = np.asarray(self.readings)
        demo[:, m.controlled_dofs_] = rows
        m.partial_fit(DemonstrationSet([demo], m.agents_))
        self.prior = m.observed_prior_
        self._set_plausible(m)
        self.reset()
        return m

    # ----------------------------------------------------------- command maths
    def command_at(self, phase: float, *, basis_row: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Predicted mean ``(Q,)`` and covariance ``(Q, Q)`` of the controlled DOFs at ``phase``.

        The maths of :meth:`mixip.gaussian.Regression.predict_at` (through ``Phi_c A``, so
        a command costs ``O(K Q M^2)`` rather than ``O(K Mc^3)``), then the calibration and
        the mixing of :meth:`InteractionPrimitives.predict_from`; the calibration is taken
        at the observed phase ``phase - lookahead``. ``basis_row`` (shape ``(N,)``), when
        given, is the basis at ``phase`` already evaluated by the caller.
        """
        phi = self.basis_row(phase) if basis_row is None else basis_row
        return _command_moments(self.model, self.model._regression, self.model.calibration_,
                                self.posterior, phi, max(phase - self.lookahead, 0.0))

    def command_band(self, phase: float, *, basis_row: np.ndarray | None = None
                     ) -> CommandBand:
        """The covariance of :meth:`command_at` as a :class:`CommandBand`: computed when read.

        It keeps the session's current posterior, the model's regression and calibration
        and the basis row, so it is the covariance of this moment whenever it is read.
        """
        m = self.model
        phi = self.basis_row(phase) if basis_row is None else basis_row
        args = (m, m._regression, m.calibration_, self.posterior, phi,
                max(phase - self.lookahead, 0.0))
        return CommandBand(compute=lambda: _command_moments(*args)[1])

    def command_mean_at(self, phase: float, *, basis_row: np.ndarray | None = None
                        ) -> np.ndarray:
        """The mean ``(Q,)`` of :meth:`command_at` alone, without its covariance's cost.

        (The mean of a moment-matched mixture, or the most probable component's under
        ``prediction="hard"``; the calibration scales only the covariance.) ``basis_row``
        as for :meth:`command_at`.
        """
        m = self.model
        phi = self.basis_row(phase) if basis_row is None else basis_row
        return m._combined_mean(self.posterior.responsibilities,
                               self._controlled_means(phi.size) @ phi)

    def _controlled_means(self, n_basis: int) -> np.ndarray:
        """The controlled weights' means of :attr:`posterior`, ``(K, Q, N)``, once per posterior.

        Posteriors are replaced, never modified, by the handlers, so the one this was
        computed for (kept with it) is the current one exactly when it is the same object.
        """
        cached = self._means_cache
        if cached is None or cached[0] is not self.posterior:
            regression = self.model._regression
            affine = getattr(self.posterior, "affine", None)    # means in coordinates
            through = None
            if affine is not None:
                if self._through is None or self._through[0] is not affine:
                    self._through = (affine, regression.through(affine))   # once a filter
                through = self._through[1]
            cached = self._means_cache = (self.posterior, regression.controlled_means(
                self.posterior, n_basis, through=through))
        return cached[1]

    def basis_row(self, phase: float) -> np.ndarray:
        """The model's basis at one phase, shape ``(N,)``.

        Through the basis's optional ``row(phase)`` (the built-in bases have it: the same
        numbers without the checks of an array of phases), else ``basis([phase])[0]``.
        """
        basis = self.model.basis_
        row = getattr(basis, "row", None)
        return row(phase) if row is not None else basis(np.array([phase]))[0]

    def predict(self, at: Any = None) -> Prediction:
        """Prediction of the controlled agents from everything observed so far."""
        return self.model.predict_from(self.posterior, at, phase=self.last_estimate.phase)

    # -------------------------------------------------------- thesis names (§4.4.4)
    def assign_cluster(self, observed_rows: Any, phases: Any = None) -> int:
        """Condition on a prefix and return the most probable component (Algorithm 2)."""
        self._start_from(observed_rows, phases)
        return int(np.argmax(self.responsibilities))

    def predict_till_phase(self, observed_rows: Any, phases: Any = None,
                           n_samples: int = 100) -> tuple[np.ndarray, float]:
        """Condition on a prefix; return the controlled trajectory up to its phase.

        Returns
        -------
        trajectory : ndarray, shape (n_samples, Q)
            Predicted mean of the controlled DOFs at ``n_samples`` phases in
            ``[0, current phase]``, to bring the robot in step with the observed agent.
        phase : float
            The current phase.
        """
        self._start_from(observed_rows, phases)
        phase = self.last_estimate.phase
        pred = self.predict(np.linspace(0.0, phase, n_samples))
        return pred.mean, phase

    def predict_at_phase(self, phase: float | None, reading: Any) -> np.ndarray:
        """One online step; return the command (the thesis's ``predict_at_phase``)."""
        return self.step(reading, phase=phase).command

    def _start_from(self, observed_rows: Any, phases: Any) -> None:
        self.reset()
        posterior, ph, self.whitening = self.model._condition(observed_rows, phases)
        self.posterior = posterior
        if ph.size:
            rows = np.atleast_2d(observed_rows)
            self.tracker.batch(rows, ph)
            self.last_estimate = PhaseEstimate(float(ph[-1]), 0.0)


def _command_moments(model: InteractionPrimitives, regression: Any, calibration: Any,
                     posterior: Any, phi: np.ndarray, observed_phase: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``(Q,)`` and covariance ``(Q, Q)`` of the command at the basis row ``phi``.

    :meth:`mixip.gaussian.Regression.predict_at`, the covariance scaled by ``calibration``
    (or not, when ``None``) at ``observed_phase``, and the model's mixing of the components.
    """
    means, covs = regression.predict_at(phi, posterior)
    if calibration is not None:
        covs = calibration.scaled(covs, observed_phase)
    return model._combined(posterior.responsibilities, means, covs)
