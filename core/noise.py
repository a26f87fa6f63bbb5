r"""The observation noise of consecutive readings: white or first-order autoregressive.

A reading is ``z_t = H_t w_o + e_t`` (eq. 3.20-3.22). The thesis takes ``e_t`` white,
``e_t ~ N(0, alpha I_P)``. What a prefix actually deviates from its demonstration's
Gaussian model by is mostly not sensor noise but runs: a time warp, a shape the basis
cannot follow, a posture offset, which persist over many readings. Counting such readings
as independent makes the posterior more certain with every reading than the data allow, and
the longer the prefix the worse: on seven of the ten members of the benchmark family
(:mod:`mixip.family`, phase known) the white ``alpha`` that predicts best after 80 % of a
demonstration is 4 to 128 times the one that predicts best after 30 %.

mixip models the noise of each DOF as a stationary first-order autoregression over the
readings,

.. math::  e_t = \rho\, e_{t-1} + \nu_t, \qquad \operatorname{Var} e_t = \alpha, \qquad
           \nu_t \sim N(0, \alpha (1 - \rho^2)),

whose likelihood is exactly that of the whitened readings

.. math::  \tilde z_0 = z_0, \quad \tilde z_t = \frac{z_t - \rho z_{t-1}}{\sqrt{1-\rho^2}},
           \qquad \tilde H_t = \frac{H_t - \rho H_{t-1}}{\sqrt{1-\rho^2}},

with white noise ``alpha`` and the Jacobian ``-(T-1) P log sqrt(1 - rho^2)`` added to the
log density. ``rho = 0`` is the thesis's white noise. So conditioning stays a sequence of
exact Kalman updates, one per reading, on the whitened reading: the correlation costs one
subtraction. ``rho`` is chosen with the covariance floor and ``alpha`` by the
cross-validation of :mod:`mixip.regularisation`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["CORRELATION_GRID", "check_correlation", "whiten", "whiten_step"]

#: Candidate correlations of consecutive readings' noise for the cross-validation. Not
#: 0.98: a correlation length of 50 readings leaves a prefix little more than its first
#: reading and its increments; where the cross-validation of 40 demonstrations chose it
#: (wide-speed, rest-start, pause, recognition training sets 3 and 4) the grid without it
#: predicted about as well (docs/theory.md) and recognised better.
CORRELATION_GRID = (0.0, 0.5, 0.8, 0.9, 0.95)


def check_correlation(value: object, name: str = "noise_correlation") -> float:
    """``value`` as a float in ``[0, 1)``, or a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number in [0, 1), got {value!r}")
    rho = float(value)
    if not 0.0 <= rho < 1.0:
        raise ValueError(f"{name} must be in [0, 1) (the correlation of consecutive "
                         f"readings' noise), got {rho!r}")
    return rho


def whiten(phis: np.ndarray, readings: np.ndarray, rho: float
           ) -> tuple[np.ndarray, np.ndarray, float]:
    """Whitened basis rows and readings of consecutive readings with AR(1) noise.

    Parameters
    ----------
    phis : ndarray, shape (T, N)
        Basis rows at the readings' phases.
    readings : ndarray, shape (T, P)
        The readings, in order.
    rho : float
        Correlation of consecutive readings' noise, in ``[0, 1)``.

    Returns
    -------
    phis, readings : ndarray, shapes (T, N) and (T, P)
        ``tilde H`` and ``tilde z`` of the module docstring (the inputs when ``rho = 0``).
    log_jacobian : float
        ``log p(z) - log p(tilde z)``: ``-(T - 1) P log sqrt(1 - rho^2)``.
    """
    t_steps = readings.shape[0]
    if rho == 0.0 or t_steps < 2:
        return phis, readings, 0.0
    s = math.sqrt(1.0 - rho * rho)
    w_phis = np.empty_like(phis, dtype=float)
    w_rows = np.empty_like(readings, dtype=float)
    w_phis[0], w_rows[0] = phis[0], readings[0]
    w_phis[1:] = (phis[1:] - rho * phis[:-1]) / s
    w_rows[1:] = (readings[1:] - rho * readings[:-1]) / s
    return w_phis, w_rows, -(t_steps - 1) * readings.shape[1] * math.log(s)


def whiten_step(phi: np.ndarray, z: np.ndarray, previous: tuple[np.ndarray, np.ndarray] | None,
                rho: float) -> tuple[np.ndarray, np.ndarray, float]:
    """One reading of :func:`whiten`, given the previous reading's ``(phi, z)`` or ``None``.

    Returns
    -------
    phi : ndarray, shape (N,)
    z : ndarray, shape (P,)
    log_jacobian : float
    """
    if rho == 0.0 or previous is None:
        return phi, z, 0.0
    s = math.sqrt(1.0 - rho * rho)
    prev_phi, prev_z = previous
    return (phi - rho * prev_phi) / s, (z - rho * prev_z) / s, -z.shape[0] * math.log(s)
