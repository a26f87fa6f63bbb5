r"""The observation noise of consecutive readings: white, autoregressive, or both.

A reading is ``z_t = H_t w_o + e_t`` (eq. 3.20-3.22). The thesis takes ``e_t`` white,
``e_t ~ N(0, alpha I_P)``. What a prefix actually deviates from its demonstration's
Gaussian model by is mostly not sensor noise but runs: a time warp, a shape the basis
cannot follow, a posture offset, which persist over many readings. Counting such readings
as independent makes the posterior more certain with every reading than the data allow, and
the longer the prefix the worse: on seven of the ten members of the benchmark family
(:mod:`mixip.family`, phase known) the white ``alpha`` that predicts best after 80 % of a
demonstration is 4 to 128 times the one that predicts best after 30 %.

mixip models the noise of each DOF as a stationary first-order autoregression over the
readings plus a white part (a fraction ``kappa`` of the variance ``alpha``),

.. math::  e_t = x_t + v_t, \qquad x_t = \rho\, x_{t-1} + \nu_t, \qquad
           \operatorname{Var} x_t = (1 - \kappa)\,\alpha, \qquad
           v_t \sim N(0, \kappa\,\alpha),

so ``Cov(e_s, e_t) = alpha (kappa [s = t] + (1 - kappa) rho^|s - t|)``. Its likelihood is
exactly that of the whitened readings, the innovations of the scalar Kalman filter of
``x_t`` (the same for every DOF, with gains that do not depend on the data): in units of
``alpha``, with ``p_0^- = 1 - kappa`` and ``p_t^- = rho^2 p_{t-1} + (1 - kappa)(1 - rho^2)``,

.. math::  s_t = p_t^- + \kappa, \quad k_t = p_t^- / s_t, \quad p_t = p_t^- (1 - k_t),
           \qquad \tilde z_t = \frac{z_t - \rho \hat z_{t-1}}{\sqrt{s_t}}, \quad
           \hat z_t = \rho \hat z_{t-1} + k_t (z_t - \rho \hat z_{t-1}),

``hat z_{-1} = 0``, and the same recursion on the basis rows gives ``tilde H_t``; the
whitened readings have white noise ``alpha`` and the Jacobian ``-P/2 sum_t log s_t`` is
added to the log density. With ``kappa = 0`` every gain after the first is 1: ``tilde z_0
= z_0``, ``tilde z_t = (z_t - rho z_{t-1}) / sqrt(1 - rho^2)``, the plain autoregression;
``rho = 0`` is the thesis's white noise. So conditioning stays a sequence of exact Kalman
updates, one per reading, on the whitened reading: the correlation costs a subtraction and
an update of the filtered reading. The white part keeps a short prefix's levels
informative where a strong correlation alone would leave it little more than its first
reading and its increments. ``rho`` and ``kappa`` are chosen with the covariance floor
and ``alpha`` by the cross-validation of :mod:`mixip.regularisation`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ["CORRELATION_GRID", "WHITE_FRACTION_GRID", "WhiteningState", "check_correlation",
           "check_white_fraction", "whiten", "whiten_step", "whiten_with_state",
           "whitening_after"]

#: Candidate correlations of consecutive readings' noise for the cross-validation. Not
#: 0.98: a correlation length of 50 readings leaves a prefix little more than its first
#: reading and its increments; where the cross-validation of 40 demonstrations chose it
#: (wide-speed, rest-start, pause, recognition training sets 3 and 4) the grid without it
#: predicted about as well (docs/theory.md) and recognised better.
CORRELATION_GRID = (0.0, 0.5, 0.8, 0.9, 0.95)
#: Candidate white fractions ``kappa`` of the noise for the cross-validation, with every
#: correlation above 0 (with ``rho = 0`` the noise is white whatever ``kappa``).
WHITE_FRACTION_GRID = (0.0, 0.3, 0.7)


class WhiteningState(NamedTuple):
    """The noise filter after some readings, to whiten the next one (:func:`whiten_step`).

    Attributes
    ----------
    count : int
        Readings whitened so far.
    phi : ndarray, shape (..., N)
        The filtered basis row ``hat H`` (with ``kappa = 0``: the last row itself).
    z : ndarray, shape (P,)
        The filtered reading ``hat z`` (with ``kappa = 0``: the last reading).
    variance : float
        ``p_t`` of the module docstring, in units of ``alpha`` (0 when ``kappa = 0``).
    """

    count: int
    phi: np.ndarray
    z: np.ndarray
    variance: float


def check_correlation(value: object, name: str = "noise_correlation") -> float:
    """``value`` as a float in ``[0, 1)``, or a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number in [0, 1), got {value!r}")
    rho = float(value)
    if not 0.0 <= rho < 1.0:
        raise ValueError(f"{name} must be in [0, 1) (the correlation of consecutive "
                         f"readings' noise), got {rho!r}")
    return rho


def check_white_fraction(value: object, name: str = "noise_white_fraction") -> float:
    """``value`` as a float in ``[0, 1]``, or a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    kappa = float(value)
    if not 0.0 <= kappa <= 1.0:
        raise ValueError(f"{name} must be in [0, 1] (the white share of the readings' "
                         f"noise variance), got {kappa!r}")
    return kappa


#: Relative change of the filter's gain below which :func:`whiten` takes it as settled.
_SETTLED = 1e-15
#: Readings filtered by one matrix product once the gain has settled.
_BLOCK = 64


def _gain(previous: float | None, rho: float, kappa: float) -> tuple[float, float, float]:
    """``(s_t, k_t, p_t)`` from ``p_{t-1}`` (``None`` for the first reading), units of alpha."""
    ar = 1.0 - kappa
    p_minus = ar if previous is None else rho * rho * previous + ar * (1.0 - rho * rho)
    s = p_minus + kappa
    return s, p_minus / s, p_minus * kappa / s


def whiten(phis: np.ndarray, readings: np.ndarray, rho: float, white: float = 0.0
           ) -> tuple[np.ndarray, np.ndarray, float]:
    """Whitened basis rows and readings of consecutive readings (module docstring).

    Parameters
    ----------
    phis : ndarray, shape (T, N)
        Basis rows at the readings' phases.
    readings : ndarray, shape (T, P)
        The readings, in order.
    rho : float
        Correlation of the autoregressive part, in ``[0, 1)``.
    white : float
        The white fraction ``kappa`` of the noise variance, in ``[0, 1]``.

    Returns
    -------
    phis, readings : ndarray, shapes (T, N) and (T, P)
        ``tilde H`` and ``tilde z`` (the inputs themselves when ``rho = 0`` or ``kappa = 1``).
    log_jacobian : float
        ``log p(z) - log p(tilde z)``: ``-P/2 sum_t log s_t``.
    """
    return whiten_with_state(phis, readings, rho, white)[:3]


def whiten_with_state(phis: np.ndarray, readings: np.ndarray, rho: float, white: float = 0.0
                      ) -> tuple[np.ndarray, np.ndarray, float, WhiteningState | None]:
    """:func:`whiten`, and the :class:`WhiteningState` after the readings (``None`` if none).

    The whitening is causal: the first ``t`` whitened rows are those of the first ``t``
    readings alone.
    """
    t_steps = readings.shape[0]
    if t_steps == 0:
        return phis, readings, 0.0, None
    if rho == 0.0 or white >= 1.0:
        return phis, readings, 0.0, WhiteningState(t_steps, phis[-1], readings[-1], 0.0)
    if white == 0.0:
        state = WhiteningState(t_steps, phis[-1], readings[-1], 0.0)
        if t_steps < 2:
            return phis, readings, 0.0, state
        s = math.sqrt(1.0 - rho * rho)
        w_phis = np.empty_like(phis, dtype=float)
        w_rows = np.empty_like(readings, dtype=float)
        w_phis[0], w_rows[0] = phis[0], readings[0]
        w_phis[1:] = (phis[1:] - rho * phis[:-1]) / s
        w_rows[1:] = (readings[1:] - rho * readings[:-1]) / s
        return w_phis, w_rows, -(t_steps - 1) * readings.shape[1] * math.log(s), state
    n = phis.shape[1]
    both = np.concatenate([np.asarray(phis, dtype=float), np.asarray(readings, dtype=float)],
                          axis=1)
    out = np.empty_like(both)
    filtered = np.zeros(both.shape[1])
    variance: float | None = None
    log_s, gain, t = 0.0, -1.0, 0
    while t < t_steps:                       # until the gain settles (tens of readings)
        s, k, variance = _gain(variance, rho, white)
        if abs(k - gain) <= _SETTLED * k:
            break
        innovation = both[t] - rho * filtered
        out[t] = innovation / math.sqrt(s)
        filtered = rho * filtered + k * innovation
        log_s += math.log(s)
        gain, t = k, t + 1
    if t < t_steps:                          # then a constant filter, a block at a time
        decay = rho * (1.0 - k)              # hat z_t = decay hat z_{t-1} + k z_t
        powers = decay ** np.arange(_BLOCK + 1)
        lag = np.subtract.outer(np.arange(_BLOCK), np.arange(_BLOCK))
        spread = np.where(lag >= 0, k * powers[np.maximum(lag, 0)], 0.0)   # k decay^(i-j)
        root = math.sqrt(s)
        for first in range(t, t_steps, _BLOCK):
            block = both[first:first + _BLOCK]
            b = block.shape[0]
            later = spread[:b, :b] @ block + np.outer(powers[1:b + 1], filtered)
            out[first] = (block[0] - rho * filtered) / root
            out[first + 1:first + b] = (block[1:] - rho * later[:-1]) / root
            filtered = later[-1]
        log_s += (t_steps - t) * math.log(s)
    state = WhiteningState(t_steps, filtered[:n], filtered[n:], float(variance))
    return out[:, :n], out[:, n:], -0.5 * readings.shape[1] * log_s, state


def whiten_step(phi: np.ndarray, z: np.ndarray, state: WhiteningState | None, rho: float,
                white: float = 0.0) -> tuple[np.ndarray, np.ndarray, float, WhiteningState]:
    """One reading of :func:`whiten`, given the state after the readings before it.

    Parameters
    ----------
    phi : ndarray, shape (..., N)
        The reading's basis row (or one per hypothesis of the phase).
    z : ndarray, shape (P,)
    state : WhiteningState or None
        After the previous readings; ``None`` for the first.
    rho, white : float
        As for :func:`whiten`.

    Returns
    -------
    phi : ndarray, shape (..., N)
    z : ndarray, shape (P,)
    log_jacobian : float
    state : WhiteningState
        To whiten the next reading.
    """
    count = 1 if state is None else state.count + 1
    if rho == 0.0 or white >= 1.0:
        return phi, z, 0.0, WhiteningState(count, phi, z, 0.0)
    if white == 0.0:
        new = WhiteningState(count, phi, z, 0.0)
        if state is None:
            return phi, z, 0.0, new
        s = math.sqrt(1.0 - rho * rho)
        return ((phi - rho * state.phi) / s, (z - rho * state.z) / s,
                -z.shape[0] * math.log(s), new)
    if state is None:
        s, k, variance = _gain(None, rho, white)
        d_phi, d_z = phi, z
        f_phi, f_z = k * phi, k * z
    else:
        s, k, variance = _gain(state.variance, rho, white)
        d_phi, d_z = phi - rho * state.phi, z - rho * state.z
        f_phi, f_z = rho * state.phi + k * d_phi, rho * state.z + k * d_z
    root = math.sqrt(s)
    return (d_phi / root, d_z / root, -0.5 * z.shape[0] * math.log(s),
            WhiteningState(count, f_phi, f_z, variance))


def whitening_after(phi: np.ndarray, z: np.ndarray, state: WhiteningState | None, rho: float,
                    white: float = 0.0) -> WhiteningState:
    """:func:`whiten_step`'s state alone: for a reading whose whitened form is not needed.

    Without a white share the state is the reading itself, so nothing is computed; with
    one the noise filter still advances.
    """
    if rho == 0.0 or white == 0.0 or white >= 1.0:
        return WhiteningState(1 if state is None else state.count + 1, phi, z, 0.0)
    return whiten_step(phi, z, state, rho, white)[3]
