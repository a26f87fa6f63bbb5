"""Mixture of probabilistic principal component analysers (MPPCA).

Each component ``k`` of the mixture is a probabilistic PCA model (thesis eq. 3.39-3.42),
``p(w | k) = N(w; mu_k, sigma_k^2 I + W_k W_k^T)``, fitted with the EM algorithm of Tipping &
Bishop (1999), "Mixtures of probabilistic principal component analysers", Neural Computation
11(2), Appendix C (thesis Algorithm 3, eq. 3.46-3.50).  The M-step never forms the ``D x D``
covariance ``S_k`` (thesis eq. 3.49): like T&B's efficient M-step it only needs the product
``S_k W_k``, computed from the responsibility-weighted centred data, so that one EM iteration
costs ``O(K n D L)``.  Within the span of ``S_k W_k`` (which contains T&B's factor update) the
factor and noise variance are then set to their exact maximum (a Rayleigh-Ritz step, see
:func:`_ppca_m_step`): EM stays monotone and converges in tens of iterations where T&B's update
needs thousands when ``sigma_k^2`` is small compared with the leading eigenvalues.  Densities are
evaluated with the Woodbury identity and the matrix determinant lemma in ``O(n D L + D L^2)``
per component.

This module imports only numpy and scipy at import time; scikit-learn is imported lazily by
:func:`fit_mppca` for the k-means initialisation.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.special import logsumexp

from mixip.validation import as_generator, check_int, check_positive_float

__all__ = [
    "MPPCAConvergenceWarning",
    "MPPCAResult",
    "choose_latent_dim",
    "fit_mppca",
    "lowrank_gaussian_logpdf",
    "mppca_log_prob",
    "ppca_closed_form",
]

#: A component whose responsibility mass ``N_k = sum_n r_nk`` is below this number of samples is
#: *degenerate*: its mean, factor and noise variance are kept from the previous iteration.
DEGENERATE_MASS = 1e-8

#: Floor of the mixing proportions, so that ``log alpha_k`` stays finite.
_WEIGHT_FLOOR = np.finfo(float).tiny

#: Latent variance, relative to ``sigma_k^2``, given to factor columns whose ML variance is zero:
#: a negligible change of the density that keeps their direction for the next iteration.
_KEEP_DIRECTION = 1e-12

_LOG_2PI = np.log(2.0 * np.pi)


class MPPCAConvergenceWarning(UserWarning):
    """EM stopped at ``max_iter`` before the log-likelihood change fell below ``tol``."""


@dataclass(frozen=True)
class MPPCAResult:
    """Parameters of a fitted mixture of PPCA and the EM trace.

    Attributes
    ----------
    weights : ndarray, shape (n_components,)
        Mixing proportions ``alpha_k`` (thesis eq. 3.47); they sum to one.
    means : ndarray, shape (n_components, n_features)
        Component means ``mu_k`` (thesis eq. 3.48).
    factors : ndarray, shape (n_components, n_features, latent_dim)
        Factor loadings ``W_k`` (thesis eq. 3.39), identifiable only up to a rotation.
    noise_variances : ndarray, shape (n_components,)
        Isotropic noise variances ``sigma_k^2`` (thesis eq. 3.40).
    log_likelihood : ndarray, shape (n_iter,)
        Total log-likelihood ``sum_n log p(x_n)`` after each EM iteration; non-decreasing up to
        rounding.
    converged : bool
        Whether the relative log-likelihood change fell below ``tol`` within ``max_iter``.
    n_iter : int
        Number of EM iterations run.
    """

    weights: np.ndarray
    means: np.ndarray
    factors: np.ndarray
    noise_variances: np.ndarray
    log_likelihood: np.ndarray
    converged: bool
    n_iter: int

    def covariances(self) -> np.ndarray:
        """Dense component covariances ``sigma_k^2 I + W_k W_k^T`` (thesis eq. 3.50).

        Costs ``O(K D^2 L)`` memory and time: meant for tests and small ``D`` only.

        Returns
        -------
        ndarray, shape (n_components, n_features, n_features)
            The covariance matrix of every component.
        """
        n_features = self.means.shape[1]
        low_rank = np.einsum("kdl,kel->kde", self.factors, self.factors)
        return low_rank + self.noise_variances[:, None, None] * np.eye(n_features)


class _Params(NamedTuple):
    """Mixture parameters carried through EM (same meaning as the :class:`MPPCAResult` fields)."""

    weights: np.ndarray
    means: np.ndarray
    factors: np.ndarray
    noise_variances: np.ndarray


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _check_X(X: np.ndarray) -> np.ndarray:
    """Return ``X`` as a float 2-D array with at least 2 rows, or raise a ``ValueError``."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 2:
        raise ValueError(
            f"X must be a finite 2-D array of shape (n_samples, n_features), got shape {X.shape}"
        )
    if X.shape[0] < 2:
        raise ValueError(f"X must have at least 2 samples, got {X.shape[0]}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X contains NaN or inf")
    return X


# --------------------------------------------------------------------------------------------
# Densities
# --------------------------------------------------------------------------------------------


def lowrank_gaussian_logpdf(
    X: np.ndarray, mean: np.ndarray, W: np.ndarray, sigma2: float
) -> np.ndarray:
    """Log-density of ``N(mean, sigma2 I + W W^T)`` without forming the ``D x D`` covariance.

    With the thin SVD ``W = U diag(d) V^T`` (``U`` of shape ``(D, L)``), the Woodbury identity
    gives ``C^{-1} = (I - U U^T) / sigma2 + U diag(1 / (sigma2 + d^2)) U^T`` and the matrix
    determinant lemma ``log|C| = (D - L) log sigma2 + sum_j log(sigma2 + d_j^2)``.  The squared
    distance to the principal subspace is computed directly (not as a difference of norms), so
    the result stays accurate when ``sigma2`` is small.  Cost ``O(n D L + D L^2)``.

    Parameters
    ----------
    X : ndarray, shape (n_samples, n_features)
        Points at which to evaluate the density.
    mean : ndarray, shape (n_features,)
        Mean of the Gaussian.
    W : ndarray, shape (n_features, latent_dim)
        Factor loadings; may be rank deficient.
    sigma2 : float
        Isotropic noise variance, ``> 0``.

    Returns
    -------
    ndarray, shape (n_samples,)
        ``log N(x_n; mean, sigma2 I + W W^T)`` for every row of ``X``.
    """
    if not sigma2 > 0.0:
        raise ValueError(f"sigma2 must be > 0, got {sigma2}")
    X = np.atleast_2d(np.asarray(X, dtype=float))
    W = np.asarray(W, dtype=float)
    n_features, latent_dim = W.shape
    U, d, _ = np.linalg.svd(W, full_matrices=False)
    centred = X - mean
    proj = centred @ U  # (n, L) coordinates in the principal subspace
    residual = centred - proj @ U.T  # component orthogonal to the principal subspace
    latent_var = sigma2 + d**2
    mahalanobis = np.einsum("nd,nd->n", residual, residual) / sigma2 + (proj**2) @ (
        1.0 / latent_var
    )
    log_det = (n_features - latent_dim) * np.log(sigma2) + np.sum(np.log(latent_var))
    return -0.5 * (n_features * _LOG_2PI + log_det + mahalanobis)


def _log_prob(X: np.ndarray, params: _Params) -> np.ndarray:
    """``log alpha_k + log N(x_n; mu_k, sigma_k^2 I + W_k W_k^T)``, shape ``(n, K)``."""
    columns = [
        np.log(weight) + lowrank_gaussian_logpdf(X, mean, W, sigma2)
        for weight, mean, W, sigma2 in zip(
            params.weights, params.means, params.factors, params.noise_variances, strict=True
        )
    ]
    return np.stack(columns, axis=1)


def mppca_log_prob(X: np.ndarray, result: MPPCAResult) -> np.ndarray:
    """Joint log-probabilities of the points and the components (numerator of thesis eq. 3.46).

    Parameters
    ----------
    X : ndarray, shape (n_samples, n_features)
        Points to evaluate.
    result : MPPCAResult
        A fitted mixture.

    Returns
    -------
    ndarray, shape (n_samples, n_components)
        ``log alpha_k + log N(x_n; mu_k, sigma_k^2 I + W_k W_k^T)``.  ``logsumexp`` over the
        last axis gives ``log p(x_n)``; subtracting it gives the log-responsibilities.
    """
    X = np.asarray(X, dtype=float)
    n_features = result.means.shape[1]
    if X.ndim != 2 or X.shape[1] != n_features:
        raise ValueError(
            f"X must be a 2-D array of shape (n_samples, {n_features}), got shape {X.shape}"
        )
    if not np.all(np.isfinite(X)):
        raise ValueError("X contains NaN or inf")
    params = _Params(result.weights, result.means, result.factors, result.noise_variances)
    return _log_prob(X, params)


# --------------------------------------------------------------------------------------------
# Closed-form PPCA and latent dimension
# --------------------------------------------------------------------------------------------


def _spectrum(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, eigenvalues (descending) and eigenvectors of the ML sample covariance (eq. 3.43).

    Uses the thin SVD of the centred data, ``O(n D min(n, D))``; only the ``min(n, D)`` leading
    eigenpairs are returned (the others have eigenvalue zero).
    """
    mean = X.mean(axis=0)
    _, singular_values, Vt = np.linalg.svd(X - mean, full_matrices=False)
    return mean, singular_values**2 / X.shape[0], Vt.T


def _ppca_from_spectrum(
    eigvals: np.ndarray, eigvecs: np.ndarray, n_features: int, latent_dim: int
) -> tuple[np.ndarray, float]:
    """ML factor and noise variance from the leading eigenpairs of ``S`` (eq. 3.44-3.45, R = I).

    Eigenvalues missing from ``eigvals`` (rank-deficient ``S``) are zero; the matching columns
    of ``W`` are zero.
    """
    lam = np.zeros(latent_dim)
    n_known = min(latent_dim, eigvals.size)
    lam[:n_known] = eigvals[:n_known]
    sigma2 = float(np.sum(eigvals[n_known:]) / (n_features - latent_dim))  # eq. 3.45
    U = np.zeros((n_features, latent_dim))
    U[:, :n_known] = eigvecs[:, :n_known]
    W = U * np.sqrt(np.maximum(lam - sigma2, 0.0))  # eq. 3.44 with R = I
    return W, sigma2


def ppca_closed_form(X: np.ndarray, latent_dim: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Maximum-likelihood single PPCA by eigendecomposition (thesis eq. 3.43-3.45).

    Parameters
    ----------
    X : ndarray, shape (n_samples, n_features)
        Data.
    latent_dim : int
        Latent dimension ``L``, ``1 <= L < n_features``.

    Returns
    -------
    mean : ndarray, shape (n_features,)
        Sample mean.
    W : ndarray, shape (n_features, latent_dim)
        ``U_L (Lambda_L - sigma^2 I)^{1/2}`` (eq. 3.44 with ``R = I``).
    sigma2 : float
        Mean of the ``D - L`` discarded eigenvalues of the ML covariance (eq. 3.45); may be
        zero when the sample covariance has rank ``<= L``.
    """
    X = _check_X(X)
    latent_dim = check_int(latent_dim, "latent_dim", minimum=1, below=X.shape[1],
                           below_what="the dimension D")
    mean, eigvals, eigvecs = _spectrum(X)
    W, sigma2 = _ppca_from_spectrum(eigvals, eigvecs, X.shape[1], latent_dim)
    return mean, W, sigma2


def choose_latent_dim(X: np.ndarray, *, energy: float = 0.95, max_dim: int | None = None) -> int:
    """Smallest latent dimension whose leading eigenvalues explain ``energy`` of the variance.

    Parameters
    ----------
    X : ndarray, shape (n_samples, n_features)
        Data.
    energy : float, default 0.95
        Fraction of the total variance (trace of the sample covariance, eq. 3.43) to keep,
        ``0 < energy <= 1``.
    max_dim : int or None, default None
        Upper bound on the result, ``1 <= max_dim < n_features``; ``None`` means
        ``n_features - 1``.

    Returns
    -------
    int
        ``L`` in ``[1, max_dim]``: the smallest ``L`` with ``sum_{j<=L} lambda_j >= energy *
        sum_j lambda_j``, clipped to ``max_dim``.  Data with zero variance give ``1``.
    """
    X = _check_X(X)
    n_features = X.shape[1]
    energy = float(energy)
    if not 0.0 < energy <= 1.0:
        raise ValueError(f"energy must satisfy 0 < energy <= 1, got {energy}")
    max_dim = n_features - 1 if max_dim is None else max_dim
    max_dim = check_int(max_dim, "max_dim", minimum=1, below=n_features,
                        below_what="the dimension D")
    _, eigvals, _ = _spectrum(X)
    total = eigvals.sum()
    if total <= 0.0:
        return 1
    explained = np.cumsum(eigvals) / total
    # The tolerance absorbs rounding in the cumulative sum when energy == 1.
    latent_dim = int(np.searchsorted(explained, energy * (1.0 - 1e-12))) + 1
    return min(latent_dim, max_dim)


# --------------------------------------------------------------------------------------------
# EM
# --------------------------------------------------------------------------------------------


def _initial_labels(
    X: np.ndarray, n_components: int, init: str, rng: np.random.Generator
) -> np.ndarray:
    """Hard initial assignment: k-means (``"kmeans"``) or nearest of K random samples."""
    if init == "kmeans":
        from sklearn.cluster import KMeans

        seed = int(rng.integers(np.iinfo(np.int32).max))
        return KMeans(n_clusters=n_components, n_init=10, random_state=seed).fit_predict(X)
    chosen = rng.choice(X.shape[0], size=n_components, replace=False)
    centres = X[chosen]
    sq_dist = np.sum(X**2, axis=1)[:, None] - 2.0 * X @ centres.T + np.sum(centres**2, axis=1)
    labels = np.argmin(sq_dist, axis=1)
    labels[chosen] = np.arange(n_components)  # no empty cluster, even with duplicate rows
    return labels


def _initial_params(
    X: np.ndarray, labels: np.ndarray, n_components: int, latent_dim: int, floor: float
) -> _Params:
    """Weights, means and per-cluster closed-form PPCA (eq. 3.43-3.45) of a hard assignment."""
    n_samples, n_features = X.shape
    weights = np.empty(n_components)
    means = np.empty((n_components, n_features))
    factors = np.empty((n_components, n_features, latent_dim))
    noise_variances = np.empty(n_components)
    for k in range(n_components):
        members = X[labels == k]
        weights[k] = members.shape[0] / n_samples
        means[k], eigvals, eigvecs = _spectrum(members)
        factors[k], sigma2 = _ppca_from_spectrum(eigvals, eigvecs, n_features, latent_dim)
        noise_variances[k] = max(sigma2, floor)
    return _Params(weights, means, factors, noise_variances)


def _subspace_ppca(
    ritz_values: np.ndarray, residual: float, n_features: int, floor: float
) -> tuple[float, np.ndarray]:
    """ML noise variance and latent variances of a PPCA whose factor lies in a given subspace.

    Within an ``L``-dimensional subspace with Ritz values ``t_j`` (eigenvalues of ``Q^T S Q``,
    descending) and residual trace ``r = tr S - sum_j t_j``, the model keeps the first ``m``
    directions with variance ``t_j`` and explains everything else by ``sigma^2`` (thesis
    eq. 3.44-3.45 restricted to the subspace):
    ``sigma_m^2 = max((r + sum_{j >= m} t_j) / (D - m), floor)``.  Every admissible ``m``
    (``t_{m-1} >= sigma_m^2``) is scored by the negative log-likelihood
    ``sum_{j < m} (log t_j + 1) + (D - m) log sigma_m^2 + (r + sum_{j >= m} t_j) / sigma_m^2``
    and the best is returned, so this is the exact constrained maximum.

    Returns
    -------
    sigma2 : float
        Noise variance.
    latent_variances : ndarray, shape (latent_dim,)
        ``t_j - sigma^2`` for kept directions; dropped directions get ``_KEEP_DIRECTION *
        sigma^2`` so that the next subspace iteration can still rotate them.
    """
    latent_dim = ritz_values.size
    kept = np.arange(latent_dim + 1)
    unexplained = residual + np.append(np.cumsum(ritz_values[::-1])[::-1], 0.0)
    sigma2 = np.maximum(unexplained / (n_features - kept), floor)
    admissible = np.append(True, ritz_values >= sigma2[1:])
    log_kept = np.append(0.0, np.cumsum(np.log(np.maximum(ritz_values, floor)) + 1.0))
    neg_log_lik = log_kept + (n_features - kept) * np.log(sigma2) + unexplained / sigma2
    best = int(np.argmin(np.where(admissible, neg_log_lik, np.inf)))
    latent_variances = np.where(kept[:-1] < best, ritz_values - sigma2[best], 0.0)
    return float(sigma2[best]), np.maximum(latent_variances, _KEEP_DIRECTION * sigma2[best])


def _ppca_m_step(
    X: np.ndarray, resp: np.ndarray, mass: float, W: np.ndarray, floor: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """M-step of one component from the product ``S_k W_k``, never forming ``S_k``.

    With ``Y = diag(sqrt(r_k)) (X - mu_k)``, ``S_k = Y^T Y / N_k`` (thesis eq. 3.49), so
    ``S_k W_k = Y^T (Y W_k) / N_k`` costs ``O(n D L)`` (Tipping & Bishop 1999, App. C).  The
    factor update of T&B, ``S_k W_k (sigma_k^2 I + M_k^{-1} W_k^T S_k W_k)^{-1}``, lies in the
    span of ``S_k W_k``; instead of T&B's point in that span we take the best one (Rayleigh-Ritz,
    :func:`_subspace_ppca`).  The likelihood therefore increases at least as much as with T&B's
    step (EM stays monotone), and the factor scale no longer converges at T&B's slow rate of
    about ``1 - 2 sigma^2 / lambda`` per iteration.
    """
    mean = resp @ X / mass  # eq. 3.48
    Y = np.sqrt(resp)[:, None] * (X - mean)  # S_k = Y^T Y / N_k, eq. 3.49
    basis, _ = np.linalg.qr(Y.T @ (Y @ W))  # orthonormal basis of span(S_k W_k)
    Y_basis = Y @ basis
    ritz_values, ritz_vectors = np.linalg.eigh(Y_basis.T @ Y_basis / mass)
    ritz_values, ritz_vectors = ritz_values[::-1], ritz_vectors[:, ::-1]
    residual = np.einsum("nd,nd->", Y, Y) / mass - ritz_values.sum()  # tr S_k - tr(Q^T S_k Q)
    sigma2, latent_variances = _subspace_ppca(ritz_values, residual, X.shape[1], floor)
    W_new = (basis @ ritz_vectors) * np.sqrt(latent_variances)  # eq. 3.44 in the subspace
    return mean, W_new, sigma2


def _m_step(X: np.ndarray, resp: np.ndarray, params: _Params, floor: float) -> _Params:
    """M-step of all components (thesis eq. 3.47-3.50); degenerate components are kept as is.

    A component with responsibility mass below :data:`DEGENERATE_MASS` keeps its mean, factor
    and noise variance (a valid generalised-EM step, so the likelihood stays monotone) and its
    weight is floored so that ``log alpha_k`` stays finite.
    """
    masses = resp.sum(axis=0)
    means = params.means.copy()
    factors = params.factors.copy()
    noise_variances = params.noise_variances.copy()
    for k in np.flatnonzero(masses >= DEGENERATE_MASS):
        means[k], factors[k], noise_variances[k] = _ppca_m_step(
            X, resp[:, k], masses[k], params.factors[k], floor
        )
    weights = np.maximum(masses / X.shape[0], _WEIGHT_FLOOR)  # eq. 3.47
    return _Params(weights / weights.sum(), means, factors, noise_variances)


def _run_em(
    X: np.ndarray, params: _Params, max_iter: int, tol: float, floor: float
) -> tuple[_Params, np.ndarray, bool]:
    """Alternate E-steps (eq. 3.46, in log space) and M-steps from ``params``.

    Stops when ``|L_t - L_{t-1}| <= tol * |L_{t-1}|`` for the total log-likelihood ``L``.
    """
    log_prob = _log_prob(X, params)
    previous = float(np.sum(logsumexp(log_prob, axis=1)))
    trace: list[float] = []
    for _ in range(max_iter):
        log_norm = logsumexp(log_prob, axis=1, keepdims=True)
        resp = np.exp(log_prob - log_norm)  # eq. 3.46
        params = _m_step(X, resp, params, floor)
        log_prob = _log_prob(X, params)
        current = float(np.sum(logsumexp(log_prob, axis=1)))
        trace.append(current)
        change, threshold = abs(current - previous), tol * abs(previous)
        if change <= threshold:
            return params, np.asarray(trace), True
        previous = current
    warnings.warn(
        f"MPPCA EM did not converge in {max_iter} iterations: the last change of the total "
        f"log-likelihood was {change:.3g}, above tol * |log-likelihood| = {threshold:.3g} "
        f"(tol={tol:g}); increase max_iter or tol",
        MPPCAConvergenceWarning,
        stacklevel=3,
    )
    return params, np.asarray(trace), False


def fit_mppca(
    X: np.ndarray,
    n_components: int,
    latent_dim: int,
    *,
    rng: np.random.Generator | int,
    max_iter: int = 200,
    tol: float = 1e-6,
    init: str = "kmeans",
    min_noise_variance: float = 1e-10,
) -> MPPCAResult:
    """Fit a mixture of probabilistic PCA models by EM (thesis Algorithm 3; T&B 1999, App. C).

    Parameters
    ----------
    X : ndarray, shape (n_samples, n_features)
        Data, e.g. one basis-weight vector per demonstration.
    n_components : int
        Number of mixture components ``K``, ``1 <= K <= n_samples``.
    latent_dim : int
        Latent dimension ``L`` of every component, ``1 <= L < n_features``.
    rng : numpy.random.Generator or int
        Source of randomness for the initialisation (an int is passed to
        ``np.random.default_rng``); the global numpy state is never used.
    max_iter : int, default 200
        Maximum number of EM iterations, ``>= 1``.
    tol : float, default 1e-6
        EM stops when the relative change of the total log-likelihood,
        ``|L_t - L_{t-1}| / |L_{t-1}|``, is at most ``tol``.
    init : {"kmeans", "random"}, default "kmeans"
        Initial hard assignment: scikit-learn ``KMeans`` (10 restarts, seeded from ``rng``), or
        each sample to the nearest of ``K`` distinct random samples.  Each cluster then gets its
        weight, mean and closed-form PPCA factor and noise variance (eq. 3.43-3.45).
    min_noise_variance : float, default 1e-10
        Floor of every ``sigma_k^2``, ``> 0``.

    Returns
    -------
    MPPCAResult
        Fitted parameters and the log-likelihood after every iteration.

    Warns
    -----
    MPPCAConvergenceWarning
        If ``max_iter`` iterations run without reaching ``tol``.

    Notes
    -----
    Every iteration costs ``O(K n D L + K D L^2)`` time; no ``D x D`` matrix is formed.  The
    M-step of each component maximises the expected log-likelihood over factors in the span of
    ``S_k W_k`` (see :func:`_ppca_m_step`), which contains the update of Tipping & Bishop
    (1999, App. C); the likelihood therefore never decreases.

    Degenerate components: a component whose responsibility mass falls below
    :data:`DEGENERATE_MASS` samples is kept with its previous mean, factor and noise variance
    and a weight floored at the smallest positive float (it is not re-seeded, which would break
    the monotonicity of EM).  A component with fewer than about ``latent_dim + 2`` effective
    samples has a rank-deficient local covariance: its ``sigma_k^2`` then sits at
    ``min_noise_variance`` and its density is nearly singular, so choose ``latent_dim`` (see
    :func:`choose_latent_dim`) well below ``n_samples / n_components``.
    """
    X = _check_X(X)
    n_samples, n_features = X.shape
    n_components = check_int(n_components, "n_components", minimum=1)
    if n_components > n_samples:
        raise ValueError(
            f"n_components must be <= the number of samples ({n_samples}), got {n_components}"
        )
    n_distinct = np.unique(X, axis=0).shape[0]
    if n_components > n_distinct:
        raise ValueError(
            f"n_components must be <= the number of distinct samples ({n_distinct}), "
            f"got {n_components}"
        )
    latent_dim = check_int(latent_dim, "latent_dim", minimum=1, below=n_features,
                           below_what="the dimension D")
    rng = as_generator(rng, allow_none=False)
    max_iter = check_int(max_iter, "max_iter", minimum=1)
    tol = check_positive_float(tol, "tol", allow_zero=True)
    floor = check_positive_float(min_noise_variance, "min_noise_variance")
    if init not in ("kmeans", "random"):
        raise ValueError(f"init must be 'kmeans' or 'random', got {init!r}")

    labels = _initial_labels(X, n_components, init, rng)
    params = _initial_params(X, labels, n_components, latent_dim, floor)
    params, trace, converged = _run_em(X, params, max_iter, tol, floor)
    return MPPCAResult(
        weights=params.weights,
        means=params.means,
        factors=params.factors,
        noise_variances=params.noise_variances,
        log_likelihood=trace,
        converged=converged,
        n_iter=trace.size,
    )
