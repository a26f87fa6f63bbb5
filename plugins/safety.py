"""Safety monitors (thesis §3.3, §4.4.5): watchdog, joint limits and tool-anomaly detection.

A monitor has ``check(context) -> str | None`` (:class:`~mixip.interfaces.SafetyMonitor`)
and runs in the session's ``safety`` handler, after the prediction; a returned reason halts
the session, which then holds its last safe command until ``session.resume()``.

Every monitor here is also a pipeline handler (``monitor(context)`` halts with
``"<name>: <reason>"``), so a check that needs only the reading (the :class:`Watchdog`) can
run *before* the reading is conditioned on::

    session = model.session()
    session.pipeline.insert(Watchdog(timeout=0.1, low=-3.2, high=3.2), before="phase")

A check never raises on bad input; it returns a reason instead.

Registered names: ``"watchdog"`` (:class:`Watchdog`), ``"limits"`` (:class:`JointLimits`)
and ``"anomaly"`` (:func:`anomaly_monitor`, which needs the tool demonstrations).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from mixip.agents import Agent, DemonstrationSet
from mixip.fitting import fit_weights
from mixip.gaussian import cholesky
from mixip.hookspecs import hookimpl
from mixip.registry import default_registries
from mixip.validation import check_int, check_positive_float

if TYPE_CHECKING:
    from mixip.interfaces import Basis
    from mixip.pipeline import StepContext

__all__ = ["Watchdog", "JointLimits", "AnomalyMonitor", "anomaly_monitor"]


class _Monitor:
    """Shared part: using a monitor as a pipeline handler."""

    name = ""

    def __call__(self, context: StepContext) -> None:
        """Run :meth:`check` as a pipeline handler; halt with ``"<name>: <reason>"``."""
        reason = self.check(context)
        if reason:
            context.halt(f"{self.name}: {reason}")


def _bounds(value: Any, name: str) -> np.ndarray | None:
    """``None`` or a finite float array of shape ``()`` or ``(n,)``."""
    if value is None:
        return None
    arr = np.array(value, dtype=np.float64)
    if arr.ndim > 1 or arr.size == 0 or np.any(np.isnan(arr)):
        raise ValueError(f"{name} must be a number or a 1-D array of numbers, got {value!r}")
    return arr


def _broadcast(bound: np.ndarray, size: int, name: str) -> np.ndarray | str:
    """``bound`` as shape ``(size,)``, or a reason string when its size does not fit."""
    if bound.ndim == 0:
        return np.full(size, float(bound))
    if bound.shape != (size,):
        return f"{name} has {bound.size} values but there are {size} DOFs"
    return bound


def _finite_time(t: Any) -> float | None:
    """``t`` as a finite float, or ``None`` when it is missing or not a finite number."""
    if isinstance(t, bool) or not isinstance(t, numbers.Real):
        return None
    value = float(t)
    return value if math.isfinite(value) else None


class Watchdog(_Monitor):
    """Halt on stale or out-of-range readings of the observed agent.

    The session's ``validate`` handler already halts on NaN/inf, a wrong number of DOFs and
    time going backwards; the watchdog adds:

    - staleness: more than ``timeout`` seconds since the previous accepted reading
      (``context.t - context.session.last_t``); every reading must carry ``t=``;
    - range: a reading value below ``low`` or above ``high``.

    Parameters
    ----------
    timeout : float
        Largest time between two readings, in seconds (> 0).
    low, high : float or array_like, shape (P,), optional
        Bounds of the observed agent's DOFs (a scalar applies to every DOF).
    """

    name = "watchdog"

    def __init__(self, timeout: float = 0.5, low: Any = None, high: Any = None) -> None:
        self.timeout = check_positive_float(timeout, "timeout")
        self.low = _bounds(low, "low")
        self.high = _bounds(high, "high")
        if self.low is not None and self.high is not None and self.low.shape == self.high.shape \
                and np.any(self.low > self.high):
            raise ValueError(f"low must not exceed high, got low={low!r}, high={high!r}")

    def check(self, context: StepContext) -> str | None:
        """Return why the reading is stale or out of range, or ``None``."""
        z = context.z
        if z is None:
            return "no validated reading (run the watchdog after the 'validate' handler)"
        t = _finite_time(context.t)
        if t is None:
            return f"reading has no valid timestamp (got t={context.t!r}); the watchdog needs t="
        last = _finite_time(context.session.last_t)
        if last is not None and t - last > self.timeout:
            return (f"stale reading: {t - last:.3g} s since the last one "
                    f"(timeout {self.timeout:g} s)")
        for bound, side, bad in ((self.low, "below", np.less), (self.high, "above", np.greater)):
            if bound is None:
                continue
            limits = _broadcast(bound, z.size, "low" if side == "below" else "high")
            if isinstance(limits, str):
                return limits
            out = np.flatnonzero(bad(z, limits))
            if out.size:
                i = int(out[0])
                return f"reading {i} is {z[i]:.4g}, {side} the limit {limits[i]:.4g}"
        return None


class JointLimits(_Monitor):
    """Position and velocity limits of the controlled robot's joints.

    Checks ``context.command`` (shape ``(Q,)``). The velocity is
    ``(command - session.last_command) / dt`` with ``dt = context.t - session.last_t``
    (the previous issued command and the previous accepted reading's time).

    Parameters
    ----------
    lower, upper : float or array_like, shape (Q,)
        Joint position limits (a scalar applies to every controlled DOF).
    max_velocity : float or array_like, shape (Q,), optional
        Largest absolute joint speed, in units per second (needs ``t=`` on every step).
    mode : {"clamp", "halt"}
        ``"clamp"`` moves the command inside the limits in place (the step still issues a
        command); ``"halt"`` halts with a reason naming the DOF.
    """

    name = "limits"

    def __init__(self, lower: Any, upper: Any, max_velocity: Any = None,
                 mode: str = "clamp") -> None:
        self.lower = _bounds(lower, "lower")
        self.upper = _bounds(upper, "upper")
        self.max_velocity = _bounds(max_velocity, "max_velocity")
        if self.max_velocity is not None and np.any(self.max_velocity <= 0):
            raise ValueError(f"max_velocity must be > 0, got {max_velocity!r}")
        if self.lower.shape == self.upper.shape and np.any(self.lower > self.upper):
            raise ValueError(f"lower must not exceed upper, got lower={lower!r}, "
                             f"upper={upper!r}")
        if mode not in ("clamp", "halt"):
            raise ValueError(f"mode must be 'clamp' or 'halt', got {mode!r}")
        self.mode = mode

    def check(self, context: StepContext) -> str | None:
        """Clamp ``context.command`` in place, or return why it breaks a limit."""
        cmd = context.command
        if cmd is None:
            return "no command to check (run the limits after the 'strategy' handler)"
        if not np.all(np.isfinite(cmd)):
            return "the command is not finite"
        q = cmd.size
        lower = _broadcast(self.lower, q, "lower")
        upper = _broadcast(self.upper, q, "upper")
        for limits in (lower, upper):
            if isinstance(limits, str):
                return limits
        names = _controlled_names(context, q)
        if self.mode == "halt":
            for bound, side, bad in ((lower, "below", np.less), (upper, "above", np.greater)):
                out = np.flatnonzero(bad(cmd, bound))
                if out.size:
                    i = int(out[0])
                    return f"{names[i]} command {cmd[i]:.4g} is {side} its limit {bound[i]:.4g}"
        else:
            np.clip(cmd, lower, upper, out=cmd)
        if self.max_velocity is None:
            return None
        vmax = _broadcast(self.max_velocity, q, "max_velocity")
        if isinstance(vmax, str):
            return vmax
        prev = np.asarray(context.session.last_command, dtype=float)
        if prev.shape != (q,) or not np.all(np.isfinite(prev)):
            return None  # first command: no velocity yet
        t, last = _finite_time(context.t), _finite_time(context.session.last_t)
        if t is None or last is None:
            return f"max_velocity needs a timestamp t= on every step (got t={context.t!r})"
        step = vmax * (t - last)
        delta = cmd - prev
        if self.mode == "halt":
            out = np.flatnonzero(np.abs(delta) > step)
            if out.size:
                i = int(out[0])
                speed = abs(delta[i]) / (t - last) if t > last else math.inf
                return (f"{names[i]} would move at {speed:.4g}/s, above its limit "
                        f"{vmax[i]:.4g}/s")
            return None
        np.clip(delta, -step, step, out=delta)
        np.clip(prev + delta, lower, upper, out=cmd)
        return None


def _controlled_names(context: StepContext, q: int) -> list[str]:
    model = context.session.model
    try:
        return [model.dof_names_[d] for d in model.controlled_dofs_]
    except (AttributeError, IndexError, TypeError):
        return [f"DOF {i}" for i in range(q)]


class AnomalyMonitor(_Monitor):
    """Halt when the tool is where the demonstrations make it unlikely (thesis §3.3).

    The tool's trajectory is a ProMP over its ``d`` DOFs with weights
    ``w ~ N(mean, cov)`` (eq. 3.5-3.7 for one agent). At phase ``tau`` the tool position
    ``y`` (shape ``(d,)``) is predicted as ``N(Phi_tau mean, C_tau)`` with
    ``C_tau = Phi_tau cov Phi_tau^T + diag(noise)`` and ``Phi_tau`` the block-diagonal
    ``(d, d N)`` matrix of ``phi(tau)`` (eq. 3.15). The monitor halts when the squared
    Mahalanobis distance ``m^2 = (y - Phi_tau mean)^T C_tau^-1 (y - Phi_tau mean)`` exceeds
    the ``threshold`` quantile of the chi-square distribution with ``d`` degrees of freedom.

    Relation to the thesis's density threshold: the thesis halts when
    ``N(y | Phi_tau mean, C_tau) < gamma``. The density is a decreasing function of ``m^2``,
    ``log N = -m^2 / 2 - log det(2 pi C_tau) / 2``, so this is the thesis's rule with the
    phase-dependent ``gamma_tau = det(2 pi C_tau)^(-1/2) exp(-q / 2)``, ``q`` the chi-square
    quantile (see :meth:`density_threshold`). Unlike a fixed ``gamma``, it gives the same
    false-alarm probability ``1 - threshold`` per reading at every phase, however wide the
    tool's distribution is there.

    Parameters
    ----------
    mean : ndarray, shape (d * N,)
        Mean of the tool weights, DOF-major (``mean[j * N:(j + 1) * N]`` for DOF ``j``).
    cov : ndarray, shape (d * N, d * N)
        Covariance of the tool weights (positive definite).
    basis : Basis
        The basis the weights were fitted with.
    noise : float or array_like, shape (d,)
        Variance of the tool measurement noise per DOF.
    threshold : float
        Probability in (0, 1): the chi-square quantile level.
    """

    name = "anomaly"

    def __init__(self, mean: Any, cov: Any, basis: Basis, noise: Any,
                 threshold: float = 0.999) -> None:
        self.basis = basis
        n_b = basis.n_basis
        self.mean = np.array(mean, dtype=np.float64)
        if self.mean.ndim != 1 or self.mean.size % n_b or self.mean.size == 0:
            raise ValueError(f"expected a tool-weight mean of shape (d * {n_b},) for a basis "
                             f"of {n_b} functions, got shape {self.mean.shape}")
        self.n_dofs = self.mean.size // n_b
        self.cov = np.array(cov, dtype=np.float64)
        if self.cov.shape != (self.mean.size,) * 2:
            raise ValueError(f"expected a tool-weight covariance of shape "
                             f"{(self.mean.size,) * 2}, got {self.cov.shape}")
        noise_arr = np.broadcast_to(np.asarray(noise, dtype=np.float64), (self.n_dofs,))
        if not np.all(np.isfinite(noise_arr)) or np.any(noise_arr < 0):
            raise ValueError(f"noise must be finite variances >= 0, got {noise!r}")
        self.noise = noise_arr.copy()
        if not (isinstance(threshold, numbers.Real) and 0 < threshold < 1):
            raise ValueError(f"threshold must be a probability in (0, 1), got {threshold!r}")
        self.threshold = float(threshold)
        from scipy.stats import chi2

        self.quantile = float(chi2.ppf(self.threshold, self.n_dofs))

    @classmethod
    def fit(cls, tool_trajectories: Sequence[Any], *, basis: Any = "gaussian",
            n_basis: int = 10, threshold: float = 0.999, noise: Any = None,
            ridge: float = 1e-6, covariance_floor: float = 0.05) -> AnomalyMonitor:
        """Learn the tool's ProMP from demonstrations.

        Each trajectory gets the phases ``t / (T_i - 1)`` (thesis §3.1.2) and its weights by
        :func:`mixip.fitting.fit_weights` (ridge least squares, eq. 3.3), run on a
        :class:`~mixip.agents.DemonstrationSet` of the tool (``Agent("tool", d)``) and a
        zero column (``Agent("unused", 1)``) whose weights are dropped: the fit solves each
        DOF on its own, so the tool weights are exactly those of the tool alone. Then
        ``mean`` is the sample mean (eq. 3.6) and ``cov`` the sample covariance (eq. 3.7)
        plus ``covariance_floor`` times its diagonal plus ``1e-10`` times its mean
        diagonal (positive definite with fewer demonstrations than weights).

        Parameters
        ----------
        tool_trajectories : sequence of array_like, shape (T_i, d)
            At least two demonstrations of the tool position.
        basis : str or Basis
            A registered basis name (built with ``n_basis``) or a basis object (e.g. a
            fitted model's ``basis_``).
        n_basis : int
            Number of basis functions when ``basis`` is a name.
        threshold : float
            Chi-square quantile level in (0, 1).
        noise : float or array_like, shape (d,), optional
            Measurement noise variance; default: the mean squared residual of the fit per
            DOF.
        ridge : float
            Relative ridge of :func:`~mixip.fitting.fit_weights`.
        covariance_floor : float
            Relative diagonal floor of the weight covariance (>= 0).

        Returns
        -------
        AnomalyMonitor
        """
        if isinstance(basis, str):
            basis = default_registries().basis.create(
                basis, n_basis=check_int(n_basis, "n_basis", minimum=2))
        floor = check_positive_float(covariance_floor, "covariance_floor", allow_zero=True)
        trajs = [np.array(tr, dtype=np.float64) for tr in tool_trajectories]
        trajs = [tr[:, None] if tr.ndim == 1 else tr for tr in trajs]
        if len(trajs) < 2 or any(tr.ndim != 2 for tr in trajs):
            raise ValueError(f"expected at least 2 tool trajectories of shape (T_i, d), got "
                             f"{[tr.shape for tr in trajs]}")
        d = trajs[0].shape[1]
        padded = [np.hstack([tr, np.zeros((len(tr), 1))]) if tr.shape[1] == d else tr
                  for tr in trajs]
        demos = DemonstrationSet(padded, [Agent("tool", d), Agent("unused", 1)],
                                 sources=[f"tool trajectory {i}" for i in range(len(trajs))])
        wfit = fit_weights(demos, basis, ridge=ridge)
        n_b = basis.n_basis
        weights = wfit.weights[:, :d * n_b]
        mean = weights.mean(axis=0)                                               # eq. 3.6
        dev = weights - mean
        cov = dev.T @ dev / (len(weights) - 1)                                    # eq. 3.7
        diag = np.diag(cov).copy()
        cov[np.diag_indices_from(cov)] += floor * diag + 1e-10 * max(diag.mean(), 1e-300)
        if noise is None:
            noise = np.maximum(wfit.residual_var[:d], 1e-300)
        return cls(mean, cov, basis, noise, threshold)

    def predictive(self, phase: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted tool position at ``phase``: mean ``(d,)`` and covariance ``(d, d)``."""
        phi = self.basis(np.array([min(max(float(phase), 0.0), 1.0)]))[0]
        n_b, d = phi.size, self.n_dofs
        mean = self.mean.reshape(d, n_b) @ phi                                    # eq. 3.15
        blocks = self.cov.reshape(d, n_b, d, n_b)
        cov = np.einsum("i,aib->ab", phi, blocks @ phi)                          # eq. 3.15
        return mean, cov + np.diag(self.noise)

    def mahalanobis2(self, position: np.ndarray, phase: float) -> float:
        """Squared Mahalanobis distance of ``position`` (shape ``(d,)``) at ``phase``."""
        mean, cov = self.predictive(phase)
        u = np.linalg.solve(cholesky(cov, "tool covariance"), position - mean)
        return float(u @ u)

    def density_threshold(self, phase: float) -> float:
        """The thesis's density threshold ``gamma_tau`` equivalent to ``threshold``."""
        _, cov = self.predictive(phase)
        _, logdet = np.linalg.slogdet(2 * np.pi * cov)
        return float(np.exp(-0.5 * logdet - 0.5 * self.quantile))

    def is_anomaly(self, position: Any, phase: float) -> bool:
        """Whether ``position`` (shape ``(d,)``) is anomalous at ``phase`` (thesis §4.4.5)."""
        return self._reason(position, phase) is not None

    def check(self, context: StepContext) -> str | None:
        """Return why the tool position ``context.extras["tool"]`` is anomalous, or ``None``."""
        if context.estimate is None or not math.isfinite(context.estimate.phase):
            return "no phase estimate (run the anomaly monitor after the 'phase' handler)"
        if "tool" not in context.extras:
            return "no tool position: call step(reading, ..., tool=position)"
        return self._reason(context.extras["tool"], context.estimate.phase)

    def _reason(self, position: Any, phase: float) -> str | None:
        try:
            y = np.asarray(position, dtype=np.float64)
        except (TypeError, ValueError):
            return f"tool position is not numeric: {position!r:.60}"
        if y.shape != (self.n_dofs,):
            return f"expected a tool position with {self.n_dofs} values, got shape {y.shape}"
        if not np.all(np.isfinite(y)):
            return "tool position contains NaN or inf"
        with np.errstate(over="ignore", invalid="ignore"):
            m2 = self.mahalanobis2(y, phase)
        if not m2 <= self.quantile:
            return (f"tool position is unlikely at phase {phase:.3f}: squared Mahalanobis "
                    f"distance {m2:.4g} > {self.quantile:.4g} (chi-square {self.threshold:g} "
                    f"quantile, {self.n_dofs} DOFs)")
        return None


def anomaly_monitor(tool_trajectories: Sequence[Any] | None = None,
                    **params: Any) -> AnomalyMonitor:
    """Tool-anomaly monitor learned from demonstrations (thesis §3.3).

    ``tool_trajectories`` (a list of ``(T_i, d)`` arrays) is required; the other keyword
    parameters are those of :meth:`AnomalyMonitor.fit`.
    """
    if tool_trajectories is None:
        raise ValueError("the 'anomaly' monitor learns the tool's trajectory from "
                         "demonstrations: pass tool_trajectories=[(T_i, d) arrays], e.g. "
                         "registry.create('anomaly', tool_trajectories=...), or use "
                         "AnomalyMonitor.fit(...)")
    return AnomalyMonitor.fit(tool_trajectories, **params)


@hookimpl
def mixip_register_safety_monitors(registry) -> None:
    """Register the built-in safety monitors."""
    registry.add("watchdog", Watchdog, description="halts on stale or out-of-range readings")
    registry.add("limits", JointLimits,
                 description="clamps or halts commands outside the joint limits")
    registry.add("anomaly", anomaly_monitor,
                 description="halts when the tool position is unlikely (thesis §3.3)")
