"""Unbiased particle resampling schemes driven by an explicit ``numpy.random.Generator``.

Every scheme maps ``n`` weights to ``n`` particle indices such that the expected number of
copies of particle ``i`` is exactly ``n * w_i`` (``w`` normalised), the property a particle
filter needs for its weighted sample to stay a valid approximation after resampling (step (iii)
of the Sequential Monte Carlo algorithm in the thesis, section 3.1.4).  They differ in the
variance of the copy counts: stratified and residual resampling provably never exceed
multinomial resampling (Douc, Cappe & Moulines 2005); systematic resampling is usually the
lowest, without a general guarantee.

No function touches numpy's global random state: all randomness comes from ``rng``.
Weights are validated (1-D, non-empty, finite, non-negative, positive sum) and normalised
internally, so unnormalised weights are accepted.  Particles with zero weight are never selected.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling: one uniform offset, ``n`` equally spaced pointers.

    Pointers ``(u + k) / n`` for ``k = 0 .. n-1`` with a single ``u ~ U[0, 1)``.  Each pointer is
    uniform on [0, 1), so the scheme is unbiased, and particle ``i`` receives either
    ``floor(n w_i)`` or ``ceil(n w_i)`` copies.

    Parameters
    ----------
    weights : ndarray, shape (n,)
        Non-negative particle weights (normalised internally).
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    ndarray of int, shape (n,)
        Sorted indices of the selected particles.
    """
    cumulative = _cumulative(_validate_weights(weights))
    n = cumulative.size
    pointers = (_check_rng(rng).random() + np.arange(n)) / n
    return _select(cumulative, pointers)


def stratified_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Stratified resampling: one uniform pointer in each stratum ``[k/n, (k+1)/n)``.

    Parameters
    ----------
    weights : ndarray, shape (n,)
        Non-negative particle weights (normalised internally).
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    ndarray of int, shape (n,)
        Sorted indices of the selected particles.
    """
    cumulative = _cumulative(_validate_weights(weights))
    n = cumulative.size
    pointers = (np.arange(n) + _check_rng(rng).random(n)) / n
    return _select(cumulative, pointers)


def multinomial_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Multinomial resampling: ``n`` independent draws with probabilities ``w``.

    Parameters
    ----------
    weights : ndarray, shape (n,)
        Non-negative particle weights (normalised internally).
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    ndarray of int, shape (n,)
        Indices of the selected particles, in draw order.
    """
    cumulative = _cumulative(_validate_weights(weights))
    return _select(cumulative, _check_rng(rng).random(cumulative.size))


def residual_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Residual resampling: ``floor(n w_i)`` copies, then multinomial on the residuals.

    With ``k_i = floor(n w_i)`` deterministic copies, the remaining ``R = n - sum(k)`` indices
    are drawn independently with probabilities proportional to the residuals
    ``r_i = n w_i - k_i`` (which sum to ``R``), so ``E[count_i] = k_i + R r_i / R = n w_i``.

    filterpy's ``residual_resample`` computes the residuals as ``weights - num_copies``
    instead of ``N * weights - num_copies``: every particle with at least one deterministic copy
    gets a *negative* residual (``w_i - k_i < 0``), the "normalised" residual vector is then
    not a probability distribution and its cumulative sum is not monotone, so the multinomial
    stage is biased (away from heavy particles, arbitrarily so through ``searchsorted`` on a
    non-monotone array).  It also forces the last cumulative value to 1, which can select a
    zero-weight last particle, and it draws from numpy's global random state.

    Parameters
    ----------
    weights : ndarray, shape (n,)
        Non-negative particle weights (normalised internally).
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    ndarray of int, shape (n,)
        The deterministic copies (sorted), followed by the residual draws.
    """
    normalised = _validate_weights(weights)
    rng = _check_rng(rng)
    n = normalised.size
    expected = n * normalised
    copies = np.floor(expected).astype(np.intp)
    deterministic = np.repeat(np.arange(n), copies)
    n_residual = n - deterministic.size
    if n_residual == 0:
        return deterministic
    drawn = _select(_cumulative(expected - copies), rng.random(n_residual))
    return np.concatenate((deterministic, drawn))


def wheel_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Resampling wheel (Thrun), used by the thesis (section 3.1.4), fully vectorised.

    The weights are laid out as arcs of a wheel of circumference 1; a pointer advances by
    ``beta ~ U(0, 2 max(w))`` before each draw and selects the arc it lands on.  Thrun's loop
    ``while beta > w[index]: beta -= w[index]; index += 1`` is exactly a lookup of the pointer
    position ``(start + cumsum(beta)) mod 1`` in the cumulative weights, done here with one
    ``searchsorted``.

    Thrun's original starts at the beginning of the arc of an index drawn uniformly, which is
    biased unless the weights are equal (e.g. for ``w = [0.7, 0.1, 0.1, 0.1]`` the first draw
    selects particle 0 with probability about 0.68 instead of 0.7).  Here the start is uniform
    on the wheel, independent of the steps, so every pointer position is uniform on [0, 1) and
    each draw selects particle ``i`` with probability exactly ``w_i``.

    Parameters
    ----------
    weights : ndarray, shape (n,)
        Non-negative particle weights (normalised internally).
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    ndarray of int, shape (n,)
        Indices of the selected particles, in wheel order.
    """
    normalised = _validate_weights(weights)
    rng = _check_rng(rng)
    cumulative = _cumulative(normalised)
    start = rng.random()
    steps = rng.uniform(0.0, 2.0 * normalised.max(), size=normalised.size)
    return _select(cumulative, np.mod(start + np.cumsum(steps), 1.0))


def effective_sample_size(weights: np.ndarray) -> float:
    """Effective sample size ``1 / sum(w_i^2)`` of the normalised weights.

    Parameters
    ----------
    weights : ndarray, shape (n,)
        Non-negative particle weights (normalised internally).

    Returns
    -------
    float
        Between 1 (all weight on one particle) and ``n`` (uniform weights).
    """
    normalised = _validate_weights(weights)
    return float(1.0 / np.dot(normalised, normalised))


RESAMPLERS: dict[str, Callable[[np.ndarray, np.random.Generator], np.ndarray]] = {
    "systematic": systematic_resample,
    "stratified": stratified_resample,
    "multinomial": multinomial_resample,
    "residual": residual_resample,
    "wheel": wheel_resample,
}
"""Resampling schemes by name, each ``f(weights (n,), rng) -> indices (n,)``."""


def _validate_weights(weights: np.ndarray) -> np.ndarray:
    """Return the weights as a normalised float array, shape (n,), or raise ``ValueError``."""
    weights = np.asarray(weights, dtype=float)
    if weights.ndim != 1 or weights.size == 0:
        raise ValueError(f"weights must be a non-empty 1-D array, got shape {weights.shape}")
    if not np.isfinite(weights).all():
        raise ValueError("weights must contain only finite values")
    if weights.min() < 0.0:
        raise ValueError(f"weights must be non-negative, got minimum {float(weights.min())}")
    total = weights.sum()
    if total <= 0.0:
        raise ValueError("weights must have a positive sum, got all zeros")
    return weights / total


def _check_rng(rng: np.random.Generator) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            "rng must be a numpy.random.Generator (e.g. np.random.default_rng(seed)), "
            f"got {type(rng).__name__}"
        )
    return rng


def _cumulative(weights: np.ndarray) -> np.ndarray:
    """Cumulative sum of non-negative weights (n,) rescaled to end in exactly 1.0."""
    cumulative = np.cumsum(weights)
    return cumulative / cumulative[-1]


def _select(cumulative: np.ndarray, pointers: np.ndarray) -> np.ndarray:
    """Index of the arc containing every pointer in [0, 1), shape (n_pointers,).

    ``side="right"`` never selects a zero-weight particle (its arc is empty).  A pointer that
    rounds up to 1.0 is assigned to the last particle with positive weight.
    """
    last_positive = np.searchsorted(cumulative, 1.0, side="left")
    return np.minimum(np.searchsorted(cumulative, pointers, side="right"), last_positive)
