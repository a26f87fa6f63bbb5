r"""The weight covariance's floor and the observation noise, chosen by held-out prediction error.

With fewer demonstrations than weights (40 demonstrations, 180 weights) the sample
covariance ``S`` (eq. 3.7) is singular. mixip regularises it with a relative diagonal floor,

.. math::  \Sigma(\lambda) = S + \lambda \operatorname{diag}(S) + \epsilon I,

(:func:`regularised_covariance`), and conditions with the observation noise
``alpha = c r`` (eq. 3.22), ``r`` the weight fit's mean squared residual, correlated from
one reading to the next by ``rho`` with a white share ``kappa`` (:mod:`mixip.noise`). By
default (``covariance_floor="cv"``, ``observation_noise=None``, ``noise_correlation=None``,
``noise_white_fraction=None``) ``lambda``, ``c``, ``rho`` and ``kappa`` are chosen from
:data:`FLOOR_GRID`, :data:`NOISE_SCALE_GRID`, :data:`~mixip.noise.CORRELATION_GRID` and
:data:`~mixip.noise.WHITE_FRACTION_GRID` by K-fold cross-validation of the job the model
is for, repeated over :data:`CV_REPEATS` assignments of the folds: every held-out
demonstration is observed up to 30, 50 and 80 % of its length at
its true phases, the controlled agents' remaining readings are predicted by exact
conditioning (eq. 3.23-3.26) on the other folds' Gaussian, and the candidate whose worst
error (geometric mean over the demonstrations) relative to the best at each fraction is
least wins. The band is a separate job
(``calibration="cv"``); choosing ``lambda`` by held-out *likelihood* instead picks larger
floors that cost accuracy of the mean (see ``docs/theory.md``).

Prefixes are summarised exactly. With the reduced QR factorisation ``Phi_p = Q R`` of
the prefix's basis rows, a prefix ``Y_p = Phi_p W_o + E`` (``n_p`` readings) is
equivalent, for every Gaussian prior over ``w_o``, to the ``P min(n_p, N)`` pseudo-readings
``z = (I_P kron R) w_o + e`` with ``z = Q^T Y_p`` and ``e ~ N(0, alpha I)`` (a
sufficient statistic), and the squared error of the remaining readings needs only their
Gram matrix and cross-products; so one held-out prediction costs a solve of size ``P N``
whatever the length of the demonstration.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .noise import CORRELATION_GRID, WHITE_FRACTION_GRID, whiten
from .validation import check_positive_float

__all__ = ["FLOOR_GRID", "NOISE_SCALE_GRID", "FRACTIONS", "FALLBACK_FLOOR", "TIE",
           "PrefixStats", "RegularisationChoice", "check_floor", "covariance_factor",
           "cross_validated_regularisation",
           "prefix_prediction_errors", "prefix_stats", "regularised_covariance",
           "resolved_floor"]

#: Candidate relative floors ``lambda`` of the cross-validation.
FLOOR_GRID = (0.0, 1e-4, 1e-3, 1e-2, 0.1)
#: Candidate multipliers of the weight fit's residual as the observation noise ``alpha``:
#: readings deviate from a demonstration's Gaussian model in runs (time warps, shapes the
#: basis cannot follow), so the residual of one fit understates the noise a prefix carries.
NOISE_SCALE_GRID = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
#: Observed fractions at which the held-out prediction is scored.
FRACTIONS = (0.3, 0.5, 0.8)
#: Relative margin within which a smaller floor is preferred to the best-scoring one.
TIE = 0.01
#: Floor used when no task has the 6 demonstrations a cross-validation needs.
FALLBACK_FLOOR = 1e-3
_MAX_FOLDS = 5
#: Fold assignments the cross-validation averages over (the first in the given order, the
#: others shuffled): with one, the choice follows the draw of the folds (on the benchmark
#: family five other draws changed it on pause and trapezoid, by up to 8 % of the RMSE).
CV_REPEATS = 3
#: Demonstrations a task needs to be cross-validated: with fewer, each fold's covariance
#: rests on 4 or fewer demonstrations and the held-out error cannot tell candidates apart.
_MIN_TASK = 6
#: Held-out demonstrations scored in all: as many as keep the solves of size ``P N`` within
#: the cost of 40 demonstrations of 6 DOFs x 15 bases (all 120 of 3 DOFs x 6 bases: with
#: 40 of them the choice there followed the draw, a floor of 1e-3 that cost 27 % at 80 %).
_SCORE_BUDGET = 40 * 90 ** 3
#: Floats of the largest intermediate when held-out prefixes are solved together.
_BATCH_FLOATS = 4_000_000
#: Pseudo-readings from which the direct solves are Cholesky factorisations, one LAPACK call
#: each, instead of numpy's stacked LU solve (faster only once the flops outweigh a call).
_CHOLESKY_SIZE = 32


def check_floor(value: Any, name: str = "covariance_floor") -> str | float:
    """Return ``"cv"`` or ``value`` as a finite float ``>= 0``; anything else raises."""
    if isinstance(value, str):
        if value != "cv":
            raise ValueError(f"{name} must be 'cv' or a finite number >= 0, got {value!r}")
        return value
    return check_positive_float(value, name, allow_zero=True)


def resolved_floor(value: str | float) -> float:
    """The floor an estimator fitted on its own uses: ``value``, or for ``"cv"`` the fallback.

    The cross-validation needs the demonstrations, which only :meth:`InteractionPrimitives.fit
    <mixip.InteractionPrimitives.fit>` has; an estimator fitted alone uses
    :data:`FALLBACK_FLOOR`.
    """
    return FALLBACK_FLOOR if value == "cv" else float(value)


def regularised_covariance(weights: np.ndarray, floor: float) -> np.ndarray:
    """Sample covariance of the rows of ``weights`` with a relative diagonal floor.

    ``Sigma = S + floor * diag(S) + eps I`` where ``S`` is the unbiased sample covariance
    (eq. 3.7) and ``eps = 1e-10 * mean(diag(S))``. With fewer demonstrations than weights
    ``S`` is singular (rank <= n_demos - 1); the floor, proportional to each weight's own
    variance, makes it positive definite without mixing the scales of different DOFs.

    Parameters
    ----------
    weights : ndarray, shape (n_demos, n_weights)
    floor : float
        Relative diagonal floor (>= 0).

    Returns
    -------
    ndarray, shape (n_weights, n_weights)
    """
    n = weights.shape[0]
    dev = weights - weights.mean(axis=0)
    cov = dev.T @ dev / max(n - 1, 1)
    diag = np.diag(cov).copy()
    eps = 1e-10 * max(float(diag.mean()), 1e-300)
    cov[np.diag_indices_from(cov)] += floor * diag + eps
    return cov


@dataclass(frozen=True)
class PrefixStats:
    """Sufficient statistics of one demonstration's prefix and remainder at one fraction.

    Attributes
    ----------
    lt : ndarray, shape (r, N)
        ``R`` of the reduced QR factorisation ``Phi_p = Q R`` (``r = min(n_p, N)``), so
        ``R^T R = Phi_p^T Phi_p``; never inverted.
    z : ndarray, shape (P r,)
        Pseudo-readings ``Q^T Y_p`` of the observed DOFs, DOF-major.
    g_r : ndarray, shape (N, N)
        ``Phi_r^T Phi_r`` of the remaining readings.
    b_r : ndarray, shape (Q, N)
        ``(Phi_r^T Y_r)^T`` of the controlled DOFs.
    yy : float
        ``||Y_r||^2`` of the controlled DOFs.
    count : int
        Number of remaining controlled samples ``n_r Q``.
    """

    lt: np.ndarray
    z: np.ndarray
    g_r: np.ndarray
    b_r: np.ndarray
    yy: float
    count: int


@dataclass(frozen=True)
class RegularisationChoice:
    """What :func:`cross_validated_regularisation` chose, with every candidate's error.

    Attributes
    ----------
    floor : float
        The relative covariance floor.
    noise_scale : float
        The multiplier of the fit residual used as the observation noise ``alpha``.
    correlation : float
        The correlation ``rho`` of consecutive readings' noise (:mod:`mixip.noise`).
    white_fraction : float
        The white share ``kappa`` of the noise variance (:mod:`mixip.noise`).
    floors, noise_scales, correlations, white_fractions : ndarray, shape (n_candidates,)
        The candidates scored.
    errors : ndarray, shape (n_candidates, len(FRACTIONS))
        Geometric mean over the held-out demonstrations of each one's mean squared error of
        its remaining controlled readings, per candidate and fraction (``nan`` when
        nothing was cross-validated).
    """

    floor: float
    noise_scale: float
    correlation: float
    white_fraction: float
    floors: np.ndarray
    noise_scales: np.ndarray
    correlations: np.ndarray
    white_fractions: np.ndarray
    errors: np.ndarray


def prefix_stats(traj: np.ndarray, basis: Any, obs_dofs: np.ndarray, ctl_dofs: np.ndarray,
                 fractions: Sequence[float] = FRACTIONS, correlation: float = 0.0,
                 white_fraction: float = 0.0) -> list[PrefixStats]:
    """:class:`PrefixStats` of a demonstration (shape (n_steps, D)) at each fraction.

    ``correlation`` and ``white_fraction`` are the ``rho`` and ``kappa`` of the readings'
    noise: the prefix is whitened first (:func:`mixip.noise.whiten`; the whitening is
    causal, so the longest prefix is whitened once and the others are its first rows), and
    the statistics are those of the whitened pseudo-readings.
    """
    length = traj.shape[0]
    phi = basis(np.linspace(0.0, 1.0, length))
    stops = [min(max(1, int(round(frac * length))), length - 1) for frac in fractions]
    longest = max(stops)
    w_phi, w_obs, _ = whiten(phi[:longest], traj[:longest][:, obs_dofs], correlation,
                             white_fraction)
    out = []
    for n_obs in stops:
        p_r = phi[n_obs:]
        p_p, y_p = w_phi[:n_obs], w_obs[:n_obs]
        q_p, r_p = np.linalg.qr(p_p)                 # Phi_p = Q R, so Phi_p^T Phi_p = R^T R
        z = (q_p.T @ y_p).T.ravel()
        y_r = traj[n_obs:][:, ctl_dofs]
        out.append(PrefixStats(r_p, z, p_r.T @ p_r, (p_r.T @ y_r).T,
                               float(np.sum(y_r * y_r)), y_r.size))
    return out


def covariance_factor(weights: np.ndarray) -> np.ndarray:
    """The factor ``X`` of the sample covariance: ``S = X X^T`` (eq. 3.7).

    ``regularised_covariance(weights, 0) = X X^T + eps I`` (to rounding), ``eps`` its
    jitter; the cross-validation scores ``X X^T`` itself (its systems carry the noise
    ``alpha I``, so they need no jitter).

    Parameters
    ----------
    weights : ndarray, shape (n_demos, n_weights)

    Returns
    -------
    ndarray, shape (n_weights, n_demos)
        ``X = (W - mean)^T / sqrt(n - 1)``.
    """
    n = weights.shape[0]
    return (weights - weights.mean(axis=0)).T / np.sqrt(max(n - 1, 1))


def prefix_prediction_errors(mean: np.ndarray, cov: np.ndarray,
                             stats: list[list[PrefixStats]], obs_idx: np.ndarray,
                             ctl_idx: np.ndarray, alphas: np.ndarray, floors: np.ndarray,
                             factor: np.ndarray | None = None) -> np.ndarray:
    """Squared error of the predicted remaining controlled readings, per candidate.

    The prefix ``Y_p = Phi_p W_o + E`` is equivalent, for every Gaussian prior over
    ``w_o``, to the pseudo-readings ``z = M w_o + e``, ``M = I_P kron R``,
    ``e ~ N(0, alpha I)`` (a sufficient statistic), so the posterior mean of eq. 3.25 is
    ``mu_c + Sigma_co M^T (M Sigma_oo M^T + floor M diag(Sigma_oo) M^T + alpha I)^{-1}
    (z - M mu_o)``. The floor leaves ``Sigma_co`` unchanged, so ``Sigma_co M^T``,
    ``M Sigma_oo M^T`` and ``M diag(Sigma_oo) M^T`` are formed once per prefix, and the
    systems of every candidate are solved directly (a solve per candidate costs less than
    an eigendecomposition per floor shared by its six ``alpha``): small ones in one
    stacked LU call over the prefixes of a rank, from :data:`_CHOLESKY_SIZE`
    pseudo-readings by one Cholesky factorisation each.

    With ``factor = X`` (:func:`covariance_factor` of the ``n_f`` training
    demonstrations: ``cov = X X^T``) and at most half as many demonstrations as
    pseudo-readings (``2 n_f <= P r``) the systems are solved in the demonstrations'
    coordinates instead: with
    ``A = M X_o`` and the block-diagonal ``B = floor M diag(Sigma_oo) M^T + alpha I``,
    the push-through identity ``A^T (A A^T + B)^{-1} = (I + A^T B^{-1} A)^{-1} A^T
    B^{-1}`` gives the mean ``mu_c + X_c y``, ``y = (I + A^T B^{-1} A)^{-1} A^T B^{-1}
    (z - M mu_o)``: ``P`` solves of size ``r`` and one of size ``n_f`` per candidate
    instead of one of size ``P r``, the same numbers to rounding. Each block
    ``R diag(Sigma_oo)_p R^T`` is diagonalised once for every candidate, and with every
    floor 0 (``B = alpha I``) the Gram matrix ``A^T A`` is formed once for them all.

    Parameters
    ----------
    mean : ndarray, shape (D N,)
    cov : ndarray, shape (D N, D N)
        The prior over all weights, before the floor.
    stats : list (n) of list (n_fractions) of PrefixStats
        Of each held-out demonstration (:func:`prefix_stats`).
    obs_idx, ctl_idx : ndarray of int
        Weight indices of the observed and controlled DOFs.
    alphas, floors : ndarray, shape (n_candidates,)
        Observation noise variance (eq. 3.22) and relative floor of each candidate.
    factor : ndarray, shape (D N, n_f), optional
        ``cov``'s factor, when ``cov`` is a sample covariance ``X X^T``.

    Returns
    -------
    ndarray, shape (n, n_candidates, n_fractions)
        Each held-out demonstration's mean squared error of its remaining controlled
        readings.
    """
    n_basis = stats[0][0].lt.shape[1] if stats else 1
    p = obs_idx.size // n_basis
    q = ctl_idx.size // n_basis
    s_oo = cov[np.ix_(obs_idx, obs_idx)]
    # M = I_P kron R is block diagonal: its products are taken block by block
    s_blocks = s_oo.reshape(p, n_basis, p, n_basis).transpose(0, 2, 1, 3)   # (P, P, N, N)
    s_co = cov[np.ix_(ctl_idx, obs_idx)].reshape(q * n_basis, p, n_basis)
    floor_diag = np.diag(s_oo).reshape(p, 1, n_basis)
    mu_o, mu_c = mean[obs_idx].reshape(p, n_basis), mean[ctl_idx]
    out = np.zeros((len(stats), alphas.size, len(stats[0]) if stats else 0))
    groups: dict[tuple[bool, int], list[tuple[int, int, PrefixStats]]] = {}
    for d, demo in enumerate(stats):       # prefixes of one rank are solved together
        for f, st in enumerate(demo):
            rank = st.lt.shape[0]
            low = factor is not None and 2 * factor.shape[1] <= p * rank
            groups.setdefault((low, rank), []).append((d, f, st))
    if factor is not None:
        x_o = factor[obs_idx].reshape(p, n_basis, -1)                 # (P, N, n_f)
        x_c_t = np.ascontiguousarray(factor[ctl_idx].T)                # (n_f, Q N)
    for (low, rank), group in groups.items():
        k = p * rank
        size = max(1, _BATCH_FLOATS // (alphas.size * k * (x_o.shape[2] if low else k)))
        for start in range(0, len(group), size):
            chunk = group[start:start + size]
            part = [st for *_, st in chunk]
            r = np.array([st.lt for st in part])       # pseudo-readings z = M w_o (eq. 3.21)
            innov = np.array([st.z for st in part]) - (mu_o @ np.swapaxes(r, 1, 2)).reshape(
                len(part), k)
            if low:
                w_c = _low_rank_means(r, x_o, x_c_t, floor_diag, innov, mu_c, alphas, floors)
            else:
                w_c = _dense_means(r, s_blocks, s_co, floor_diag, innov, mu_c, alphas, floors)
            errors = _remaining_errors(w_c.reshape(len(part), alphas.size, q, n_basis), part)
            for (d, f, _), e in zip(chunk, errors, strict=True):
                out[d, :, f] = e
    return out


def _floor_blocks(r: np.ndarray, floor_diag: np.ndarray) -> np.ndarray:
    """The blocks ``R diag(Sigma_oo)_p R^T`` of ``M diag(Sigma_oo) M^T``, ``(B, P, r, r)``.

    ``r`` is ``(B, r, N)``, ``floor_diag`` ``(P, 1, N)``.
    """
    return (r[:, None] * floor_diag) @ np.swapaxes(r, 1, 2)[:, None]


def _dense_means(r: np.ndarray, s_blocks: np.ndarray, s_co: np.ndarray,
                 floor_diag: np.ndarray, innov: np.ndarray, mu_c: np.ndarray,
                 alphas: np.ndarray, floors: np.ndarray) -> np.ndarray:
    """Posterior means of the controlled weights, ``(B, C, Q N)``, by solves of size ``P r``.

    ``mu_c + Sigma_co M^T (M Sigma_oo M^T + floor M diag(Sigma_oo) M^T + alpha I)^{-1}
    innov`` (see :func:`prefix_prediction_errors`) for ``B`` prefixes of one rank ``r``:
    ``r`` is ``(B, r, N)``, ``s_blocks`` ``Sigma_oo``'s ``(P, P, N, N)`` blocks, ``s_co``
    ``(Q N, P, N)``, ``floor_diag`` ``(P, 1, N)``, ``innov`` ``(B, P r)``, ``alphas`` and
    ``floors`` ``(C,)``. ``M = I_P kron R`` is block diagonal: its products are taken
    block by block.
    """
    n_b, rank = r.shape[:2]
    p = s_blocks.shape[0]
    k = p * rank
    r_t = np.swapaxes(r, 1, 2)                                        # (B, N, r)
    m_s_m = (r[:, None, None] @ s_blocks[None] @ r_t[:, None, None]   # (B, P, P, r, r)
             ).transpose(0, 1, 3, 2, 4).reshape(n_b, 1, k, k)
    m_d_m = np.zeros((n_b, p, rank, p, rank))   # M diag(Sigma_oo) M^T: block diagonal
    m_d_m[:, range(p), :, range(p), :] = np.swapaxes(_floor_blocks(r, floor_diag), 0, 1)
    gain_t = (s_co[None] @ r_t[:, None]).reshape(n_b, -1, k)          # Sigma_co M^T
    systems = m_s_m + floors[:, None, None] * m_d_m.reshape(n_b, 1, k, k)   # (B, C, K, K)
    systems.reshape(n_b, alphas.size, k * k)[..., ::k + 1] += alphas[:, None]
    if k < _CHOLESKY_SIZE:
        sol = np.linalg.solve(systems, np.broadcast_to(innov[:, None, :, None],
                                                       systems.shape[:3] + (1,)))[..., 0]
    else:
        sol = _positive_definite_solves(systems, innov)
    return mu_c + sol @ np.swapaxes(gain_t, 1, 2)


def _positive_definite_solves(systems: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``x`` of ``systems[b, c] x = rhs[b]``, ``(B, C, K)``, by LAPACK's Cholesky ``dposv``.

    Each system is positive definite (``alpha > 0``); one ``dposv`` a system costs about
    60 % of the LU solve of :func:`numpy.linalg.solve` at ``K >= 32`` (half the flops).
    The systems are overwritten.
    """
    from scipy.linalg import lapack

    n_b, n_c, k = systems.shape[:3]
    flat = systems.reshape(n_b * n_c, k, k)
    out = np.empty((n_b * n_c, k))
    for i in range(flat.shape[0]):
        # a symmetric C-ordered matrix is its own Fortran-ordered transpose: no copy
        _, x, info = lapack.dposv(flat[i].T, rhs[i // n_c][:, None], overwrite_a=True)
        if info != 0:
            raise np.linalg.LinAlgError("a held-out prefix's system is not positive definite")
        out[i] = x[:, 0]
    return out.reshape(n_b, n_c, k)


def _remaining_errors(w_c: np.ndarray, stats: list[PrefixStats]) -> np.ndarray:
    """Mean squared error of the remaining readings, ``(B, C)``, for weights ``(B, C, Q, N)``.

    ``(sum_q w_q^T G_r w_q - 2 sum_q w_q^T b_q + ||Y_r||^2) / (n_r Q)`` per prefix ``b``
    and candidate (``G_r``, ``b_q``, ``||Y_r||^2`` of :class:`PrefixStats`).
    """
    b, c = w_c.shape[:2]
    g_r = np.array([st.g_r for st in stats])[:, None]                 # (B, 1, N, N)
    b_r = np.array([st.b_r.ravel() for st in stats])                   # (B, Q N)
    flat = w_c.reshape(b, c, -1)
    sq = (np.einsum("bja,bja->bj", (w_c @ g_r).reshape(b, c, -1), flat)
          - 2.0 * np.einsum("bja,ba->bj", flat, b_r)
          + np.array([st.yy for st in stats])[:, None])
    return sq / np.array([st.count for st in stats], dtype=float)[:, None]


def _low_rank_means(r: np.ndarray, x_o: np.ndarray, x_c_t: np.ndarray,
                    floor_diag: np.ndarray, innov: np.ndarray, mu_c: np.ndarray,
                    alphas: np.ndarray, floors: np.ndarray) -> np.ndarray:
    """Posterior means of the controlled weights, ``(B, C, Q N)``, in the demonstrations' basis.

    ``mu_c + X_c y`` with ``y = (I + A^T B^{-1} A)^{-1} A^T B^{-1} innov`` (see
    :func:`prefix_prediction_errors`) for ``B`` prefixes of one rank ``r`` at once: ``r``
    is ``(B, r, N)``, ``x_o`` ``(P, N, n_f)``, ``x_c_t`` ``(n_f, Q N)``, ``floor_diag``
    ``(P, 1, N)``, ``innov`` ``(B, P r)``, ``alphas`` and ``floors`` ``(C,)``. Each block
    ``R diag(Sigma_oo)_p R^T`` of the floor is diagonalised once, ``V Lambda V^T``, for
    every candidate: its ``B = V (floor Lambda + alpha I) V^T`` only rescales ``V^T A``
    and ``V^T innov``; with every floor 0, ``A^T B^{-1} A = A^T A / alpha``.
    """
    n_b, rank = r.shape[:2]
    p, n_f = x_o.shape[0], x_o.shape[2]
    k = p * rank
    a = r[:, None] @ x_o[None]                                        # (B, P, r, n_f)
    z = innov.reshape(n_b, p, rank, 1)
    if np.any(floors > 0.0):
        lam, vec = np.linalg.eigh(_floor_blocks(r, floor_diag))
        v_t = np.swapaxes(vec, -1, -2)                                # (B, P, r, r)
        a, z = (v_t @ a).reshape(n_b, k, n_f), (v_t @ z).reshape(n_b, 1, k)
        inv = 1.0 / (floors[:, None] * lam.reshape(n_b, 1, k) + alphas[:, None])   # (B, C, P r)
        gram = np.swapaxes(a, 1, 2)[:, None] @ (a[:, None] * inv[..., None])   # A^T B^-1 A
        rhs = (inv * z) @ a                                           # A^T B^-1 innov
    else:                                                             # B = alpha I
        a, z = a.reshape(n_b, k, n_f), z.reshape(n_b, 1, k)
        scale = 1.0 / alphas[:, None, None]
        gram = (np.swapaxes(a, 1, 2) @ a)[:, None] * scale            # (B, C, n_f, n_f)
        rhs = (z @ a) * scale[..., 0]
    gram[..., range(n_f), range(n_f)] += 1.0
    return mu_c + np.linalg.solve(gram, rhs[..., None])[..., 0] @ x_c_t


def cross_validated_regularisation(trajectories: Sequence[np.ndarray], weights: np.ndarray,
                                   basis: Any, obs_dofs: np.ndarray, ctl_dofs: np.ndarray,
                                   residual_noise: float, *,
                                   floors: Sequence[float] = FLOOR_GRID,
                                   noise_scales: Sequence[float] = NOISE_SCALE_GRID,
                                   correlations: Sequence[float] = CORRELATION_GRID,
                                   white_fractions: Sequence[float] = WHITE_FRACTION_GRID,
                                   groups: np.ndarray | None = None,
                                   rng: np.random.Generator | None = None
                                   ) -> RegularisationChoice:
    """Choose the covariance floor and the observation noise by held-out prediction error.

    K-fold (at most 5, stratified by task) cross-validation, repeated over
    :data:`CV_REPEATS` fold assignments: each held-out demonstration
    is observed up to 30, 50 and 80 % at its true phases and its remaining controlled
    readings are predicted by exact conditioning on the other folds' Gaussian with
    ``alpha = scale * residual_noise`` and noise of correlation ``rho`` and white share
    ``kappa`` (:func:`prefix_prediction_errors` on the whitened prefix). The search is by
    coordinates: every pair of ``floors`` and ``noise_scales`` at ``correlations[0]`` (and
    ``white_fractions[0]``), then every ``noise_scales`` with every pair of the other
    ``correlations`` and the ``white_fractions`` at the floor that won (with ``rho = 0``
    only ``kappa = 0``: the noise is white either way). Each candidate is scored by its
    worst log error relative to the best candidate at each fraction (so no fraction is
    given up for another, and the large errors of short prefixes do not decide alone),
    among the candidates at that floor; among those within :data:`TIE` (1 %) of the best
    score the simplest (smallest correlation, then white fraction, then floor, then scale)
    wins, so regularisation the held-out error cannot tell from less is not paid for in
    bias.

    Parameters
    ----------
    trajectories : sequence of ndarray, shape (n_steps, D)
        The training demonstrations.
    weights : ndarray, shape (n_demos, D N)
        Their weights (eq. 3.4).
    basis : Basis
    obs_dofs, ctl_dofs : ndarray of int
        Observed and controlled DOF columns.
    residual_noise : float
        The weight fit's mean squared residual over the observed DOFs.
    floors : sequence of float
        Candidate relative floors (one value: kept fixed).
    noise_scales : sequence of float
        Candidate multipliers of ``residual_noise`` (one value: kept fixed).
    correlations : sequence of float
        Candidate noise correlations in ``[0, 1)`` (one value: kept fixed).
    white_fractions : sequence of float
        Candidate white shares of the noise in ``[0, 1]`` (one value: kept fixed).
    groups : ndarray of int, shape (n_demos,), optional
        Task labels: each task is centred on its own mean and gets its own covariance, so
        the choice is made for the within-task covariances of a mixture. Tasks of fewer
        than 6 demonstrations are not scored; with none left the choice is
        :data:`FALLBACK_FLOOR`, a scale of 1 and white noise (or the single candidates
        given).
    rng : Generator, optional
        Shuffles every fold assignment (default: the first in the demonstrations' order,
        the others by the fixed seeds 1, 2, ...).

    Returns
    -------
    RegularisationChoice
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):          # small matrices: BLAS threads only contend
        return _cross_validate(trajectories, weights, basis, obs_dofs, ctl_dofs,
                               residual_noise, floors, noise_scales, correlations,
                               white_fractions, groups, rng)


def _cross_validate(trajectories: Sequence[np.ndarray], weights: np.ndarray, basis: Any,
                    obs_dofs: np.ndarray, ctl_dofs: np.ndarray, residual_noise: float,
                    floors: Sequence[float], noise_scales: Sequence[float],
                    correlations: Sequence[float], white_fractions: Sequence[float],
                    groups: np.ndarray | None, rng: np.random.Generator | None
                    ) -> RegularisationChoice:
    n_basis = basis.n_basis
    floors = np.asarray(floors, dtype=float)
    scales = np.asarray(noise_scales, dtype=float)
    rhos = np.asarray(correlations, dtype=float)
    kappas = np.asarray(white_fractions, dtype=float)
    shapes = [(float(rhos[0]), float(kappas[0]))] + [
        (float(r), float(k)) for r in rhos[1:] for k in (kappas if r > 0.0 else kappas[:1])]
    n = weights.shape[0]
    groups = np.zeros(n, dtype=int) if groups is None else np.asarray(groups)
    labels = [lab for lab in np.unique(groups) if np.sum(groups == lab) >= _MIN_TASK]
    if not labels or floors.size * scales.size * len(shapes) == 1:
        floor = float(floors[0]) if floors.size == 1 else FALLBACK_FLOOR
        scale = float(scales[0]) if scales.size == 1 else 1.0
        rho, kappa = shapes[0] if len(shapes) == 1 else (0.0, 0.0)
        nan = np.full((1, len(FRACTIONS)), np.nan)
        return RegularisationChoice(floor, scale, rho, kappa, np.array([floor]),
                                    np.array([scale]), np.array([rho]), np.array([kappa]), nan)
    n_folds = min(_MAX_FOLDS, min(int(np.sum(groups == lab)) for lab in labels))
    obs_idx = (np.asarray(obs_dofs)[:, None] * n_basis + np.arange(n_basis)).ravel()
    ctl_idx = (np.asarray(ctl_dofs)[:, None] * n_basis + np.arange(n_basis)).ravel()
    max_scored = max(40, _SCORE_BUDGET // obs_idx.size ** 3)
    per_fold = max(1, max_scored // (n_folds * len(labels)))
    splits = []            # (mean, covariance) of the training part, held-out indices
    for repeat in range(CV_REPEATS):
        if rng is not None:
            order = rng.permutation(n)
        else:
            order = np.arange(n) if repeat == 0 else np.random.default_rng(repeat).permutation(n)
        folds = np.full(n, -1)
        for lab in labels:                     # stratified: every task in every fold
            members = order[groups[order] == lab]
            folds[members] = np.arange(members.size) % n_folds
        for k in range(n_folds):
            for lab in labels:
                train = weights[(folds != k) & (groups == lab)]
                factor = covariance_factor(train)
                splits.append((train.mean(axis=0), factor @ factor.T, factor,
                               np.flatnonzero((folds == k) & (groups == lab))[:per_fold]))
    stats_of: dict[tuple[int, float, float], list] = {}   # a demonstration's prefixes

    def prefixes(i: int, rho: float, kappa: float) -> list:
        if (i, rho, kappa) not in stats_of:
            stats_of[(i, rho, kappa)] = prefix_stats(trajectories[i], basis, obs_dofs,
                                                     ctl_dofs, correlation=rho,
                                                     white_fraction=kappa)
        return stats_of[(i, rho, kappa)]

    def held_out_errors(shape: tuple[float, float], grid_f: np.ndarray, grid_s: np.ndarray
                        ) -> np.ndarray:
        per_demo = []
        for mean, cov, factor, test in splits:
            stats = [prefixes(int(i), *shape) for i in test]
            per_demo.append(prefix_prediction_errors(
                mean, cov, stats, obs_idx, ctl_idx, grid_s * residual_noise, grid_f,
                factor))
        # the geometric mean over demonstrations: one bad demonstration does not decide
        per_demo = np.concatenate(per_demo)
        tiny = 1e-300 + 1e-12 * float(np.max(per_demo, initial=0.0))
        return np.exp(np.mean(np.log(per_demo + tiny), axis=0))

    grid_f, grid_s = (a.ravel() for a in np.meshgrid(floors, scales, indexing="ij"))
    grid_r, grid_k = np.full(grid_f.size, shapes[0][0]), np.full(grid_f.size, shapes[0][1])
    errors = held_out_errors(shapes[0], grid_f, grid_s)
    pool = np.arange(grid_f.size)          # the candidates of the final choice
    if len(shapes) > 1:
        floor = grid_f[_best(errors, grid_r, grid_k, grid_f, grid_s)]
        more_f, more_s = np.full(scales.size, floor), scales
        for shape in shapes[1:]:
            grid_f, grid_s = np.r_[grid_f, more_f], np.r_[grid_s, more_s]
            grid_r = np.r_[grid_r, np.full(scales.size, shape[0])]
            grid_k = np.r_[grid_k, np.full(scales.size, shape[1])]
            errors = np.vstack([errors, held_out_errors(shape, more_f, more_s)])
        # those at the floor that won with the first shape: the search is by coordinates,
        # and comparing the other floors again against the new shapes' errors would let
        # shapes that are not chosen move the floor
        pool = np.flatnonzero(grid_f == floor)
    best = int(pool[_best(errors[pool], grid_r[pool], grid_k[pool], grid_f[pool],
                          grid_s[pool])])
    return RegularisationChoice(float(grid_f[best]), float(grid_s[best]), float(grid_r[best]),
                                float(grid_k[best]), grid_f, grid_s, grid_r, grid_k, errors)


def _best(errors: np.ndarray, *simplest_first: np.ndarray) -> int:
    """Index of the least worst relative log error; ties (:data:`TIE`) to the simplest."""
    tiny = 1e-300 + 1e-12 * float(np.max(errors, initial=0.0))
    score = np.max(np.log((errors + tiny) / (errors.min(axis=0) + tiny)), axis=1)
    tied = np.flatnonzero(score <= score.min() + np.log1p(TIE))
    keys = tuple(key[tied] for key in reversed(simplest_first))
    return int(tied[np.lexsort(keys)[0]])
