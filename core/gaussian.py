"""Gaussian maths of interaction primitives: conditioning, marginal likelihoods, moments.

Notation: ``K`` mixture components, ``N`` basis functions per DOF, ``P`` observed DOFs,
``Q`` controlled DOFs. The observed agent's weights ``w_o`` (length ``M = P N``) are
stored DOF-major: ``w_o = [w_1 (N), ..., w_P (N)]`` (eq. 3.4). A reading at phase ``tau``
is ``z = H_tau w_o + eps``, ``eps ~ N(0, alpha I_P)`` (eq. 3.20-3.22), where
``H_tau = I_P kron phi_tau^T`` is block sparse (eq. 3.21): each DOF touches only its own
``N`` weights. Every routine below exploits that block structure instead of forming ``H``.

The readings depend on the weights only through ``w_o``, so a filter runs on the observed
block alone; the controlled weights follow exactly by Gaussian regression
(:class:`Regression`) whenever a prediction is asked for.

All covariance updates are written as ``Sigma - V^T V`` (a symmetric downdate with ``V``
from a Cholesky factor) or ``B^T B`` (information form), so covariances stay symmetric
positive semi-definite. The one inverse formed is that of the ``P x P`` triangular factor
of a single reading's innovation covariance (LAPACK ``trtri``), which at that size is as
accurate as the triangular solves it replaces and costs one call instead of two.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = [
    "LOG_2PI",
    "cholesky",
    "mvn_logpdf",
    "component_log_densities",
    "logsumexp",
    "lapack_routines",
    "downdate",
    "LowRank",
    "BlockPosterior",
    "DeferredPosterior",
    "CoordinatePosterior",
    "Regression",
    "trajectory_moments",
    "mixture_moments",
]

LOG_2PI = float(np.log(2.0 * np.pi))


def cholesky(cov: np.ndarray, what: str = "covariance") -> np.ndarray:
    """Lower Cholesky factor of a symmetric positive definite matrix (stacked allowed).

    Raises
    ------
    numpy.linalg.LinAlgError
        With a message naming ``what`` when the matrix is not positive definite.
    """
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise np.linalg.LinAlgError(
            f"the {what} is not positive definite; increase the regularisation "
            f"(covariance_floor / observation_noise)") from None


_LAPACK: tuple = ()


def lapack_routines() -> tuple:
    """``(dpotrf, dtrtri, dgemm)`` from scipy's LAPACK and BLAS, on first use.

    The one-reading update (:meth:`BlockPosterior.condition_reading`) calls them
    directly: numpy.linalg's overhead is several times the ``P x P`` work. Imported late
    for ``import mixip``'s time.
    """
    global _LAPACK
    if not _LAPACK:
        from scipy.linalg import blas, lapack

        _LAPACK = (lapack.dpotrf, lapack.dtrtri, blas.dgemm)
    return _LAPACK


def downdate(cov: np.ndarray, v: np.ndarray) -> None:
    """``Sigma <- Sigma - V^T V`` in place (eq. 3.18), by one BLAS ``dgemm``.

    ``Sigma`` is symmetric, so its transpose, a Fortran-ordered view of a C-ordered
    array, is what BLAS updates in place; ``Sigma - V^T V`` is exactly symmetric when
    ``Sigma`` is (each entry's products are the same, summed in the same order).

    Parameters
    ----------
    cov : ndarray, shape (D, D)
        A symmetric, C-contiguous covariance, overwritten.
    v : ndarray, shape (P, D)
        C-contiguous (``V = L^-1 H Sigma`` of a Kalman update).

    Raises
    ------
    ValueError
        If ``cov`` is not C-contiguous (BLAS would update a copy and leave it unchanged).
    """
    if not cov.flags.c_contiguous:
        raise ValueError("downdate needs a C-contiguous covariance (BLAS would update a "
                         "copy of any other)")
    lapack_routines()[2](-1.0, v.T, v.T, beta=1.0, c=cov.T, trans_b=1, overwrite_c=1)


def logsumexp(a: np.ndarray, axis: int = -1) -> np.ndarray:
    """``log(sum(exp(a)))`` along ``axis`` without overflow; ``-inf`` rows give ``-inf``."""
    if a.ndim == 1:                          # the online case: a few components, no errstate
        top = a.max()
        if not math.isfinite(top):
            return top
        return top + math.log(np.exp(a - top).sum())
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return np.squeeze(out, axis=axis)


def mvn_logpdf(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> float:
    """Log density of ``N(mean, cov)`` at ``x`` (all shape ``(d,)`` / ``(d, d)``).

    Uses the Cholesky factor: ``log det cov = 2 sum log diag L``.
    """
    chol = cholesky(cov)
    u = np.linalg.solve(chol, x - mean)
    return float(-0.5 * (u @ u) - np.log(np.diag(chol)).sum() - 0.5 * x.shape[0] * LOG_2PI)


def component_log_densities(x: np.ndarray, means: np.ndarray, covs: np.ndarray,
                            what: str = "component covariance") -> np.ndarray:
    """``log N(x_i; mu_k, Sigma_k)`` of every point under every component, one Cholesky each.

    Parameters
    ----------
    x : ndarray, shape (n, D)
    means : ndarray, shape (K, D)
    covs : ndarray, shape (K, D, D)
    what : str
        Name of the covariances in the error raised when one is not positive definite.

    Returns
    -------
    ndarray, shape (n, K)
    """
    chol = cholesky(covs, what)                                          # (K, D, D)
    u = np.linalg.solve(chol, (x[None] - means[:, None]).transpose(0, 2, 1))  # (K, D, n)
    logdet = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    return -0.5 * (np.sum(u * u, axis=1) + logdet[:, None] + x.shape[1] * LOG_2PI).T


@dataclass(frozen=True)
class LowRank:
    """Covariances in low-rank form ``Sigma_k = diag(noise_k) + F_k F_k^T``.

    The form of a mixture of probabilistic PCA (eq. 3.50, in weight units the noise is
    diagonal rather than isotropic). Where it is known, conditioning and regression use it
    (:meth:`BlockPosterior.condition_batch`, :meth:`Regression.from_joint`) at a cost that
    grows with ``D^2 L`` instead of ``D^3``.

    Attributes
    ----------
    noise : ndarray, shape (K, D)
        Positive diagonals ``noise_k``.
    factors : ndarray, shape (K, D, L)
        Factor loadings ``F_k``.
    """

    noise: np.ndarray
    factors: np.ndarray

    def __post_init__(self) -> None:
        k, d = np.shape(self.noise)
        if np.ndim(self.factors) != 3 or np.shape(self.factors)[:2] != (k, d):
            raise ValueError(f"low-rank factors must have shape ({k}, {d}, L) for noise of "
                             f"shape ({k}, {d}), got {np.shape(self.factors)}")
        if not np.all(np.asarray(self.noise) > 0):
            raise ValueError("low-rank noise variances must be positive")

    def take(self, index: np.ndarray) -> LowRank:
        """The form of the sub-vector ``w[index]`` (rows of the noise and the factors)."""
        return LowRank(self.noise[:, index], self.factors[:, index, :])

    def dense(self) -> np.ndarray:
        """The covariances ``(K, D, D)`` (for checks; ``O(K D^2 L)``)."""
        out = self.factors @ self.factors.transpose(0, 2, 1)
        k, d = self.noise.shape
        out[:, range(d), range(d)] += self.noise
        return out


@dataclass(frozen=True)
class BlockPosterior:
    """Gaussian mixture over the observed agent's weights ``w_o``, one Gaussian per component.

    Conditioning returns a new object (the prior stays inspectable).

    Attributes
    ----------
    means : ndarray, shape (K, M)
        Component means of ``w_o``.
    covs : ndarray, shape (K, M, M)
        Component covariances of ``w_o``.
    log_weights : ndarray, shape (K,)
        ``log alpha_k + log p(readings so far | k)``: the unnormalised log posterior of the
        components (eq. 3.33 with the exact marginal likelihood).
    n_dofs : int
        ``P``.
    n_steps : int
        Number of readings conditioned on so far.
    low_rank : LowRank, optional
        The same covariances in low-rank form, when they have one (a prior from a mixture
        of PPCA); conditioning then uses it, and its result is dense.
    """

    means: np.ndarray
    covs: np.ndarray
    log_weights: np.ndarray
    n_dofs: int
    n_steps: int = 0
    low_rank: LowRank | None = None

    @property
    def n_basis(self) -> int:
        """``N``."""
        return self.means.shape[1] // self.n_dofs

    @property
    def covariance_shape(self) -> tuple[int, ...]:
        """The shape of :attr:`covs`, ``(K, M, M)``, without computing deferred ones."""
        return np.shape(self.covs)

    @property
    def responsibilities(self) -> np.ndarray:
        """Posterior over components ``p(k | readings)``, shape ``(K,)`` (log-space softmax).

        Computed once per posterior (a session reads it for every command and result);
        each read returns a copy.
        """
        cached = self.__dict__.get("_responsibilities")
        if cached is None:
            if self.log_weights.shape[0] == 1 and math.isfinite(self.log_weights[0]):
                cached = np.array([1.0])
            else:
                cached = np.exp(self.log_weights - logsumexp(self.log_weights))
            object.__setattr__(self, "_responsibilities", cached)     # the class is frozen
        return cached.copy()

    def shifted(self, log_factor: float) -> BlockPosterior:
        """The same posterior with ``log_factor`` added to every ``log_weights`` entry.

        (The log Jacobian of whitened readings, :func:`mixip.noise.whiten`.)
        """
        if log_factor == 0.0:
            return self
        return BlockPosterior(self.means, self.covs, self.log_weights + log_factor,
                              self.n_dofs, self.n_steps, self.low_rank)

    def expected_readings(self, phi: np.ndarray) -> np.ndarray:
        """Mean reading of each component at a phase with basis row ``phi``, shape ``(K, P)``."""
        k, m = self.means.shape
        return self.means.reshape(k, self.n_dofs, m // self.n_dofs) @ phi

    def condition_reading(self, phi: np.ndarray, z: np.ndarray, alpha: float) -> BlockPosterior:
        """Condition on one reading (the sequential update of eq. 3.17-3.19).

        Parameters
        ----------
        phi : ndarray, shape (N,)
            Basis row at the reading's phase.
        z : ndarray, shape (P,)
            The observed agent's reading.
        alpha : float
            Observation noise variance (eq. 3.22).

        Returns
        -------
        BlockPosterior
            The posterior, with ``log_weights`` increased by each component's exact
            predictive log density of the reading.
        """
        potrf, trtri, _ = lapack_routines()
        k, m = self.means.shape
        p = self.n_dofs
        n = m // p
        means, covs, loglik = self.means.copy(), self.covs.copy(), np.empty(k)
        # One reading is small work: LAPACK/BLAS are called directly (numpy.linalg's
        # overhead is 10x the P x P work) and ``.dot`` is used where it costs less than ``@``.
        for c in range(k):
            cross = phi @ self.covs[c].reshape(p, n, m)            # H Sigma, (P, M)
            innov_cov = cross.reshape(p, p, n).dot(phi)            # H Sigma H^T, (P, P)
            innov_cov.ravel()[::p + 1] += alpha                    # + alpha I (eq. 3.19)
            resid = z - self.means[c].reshape(p, n).dot(phi)       # z - H mu, (P,)
            chol, info = potrf(innov_cov, lower=1, clean=1, overwrite_a=1)
            if info:
                raise np.linalg.LinAlgError(
                    "the innovation covariance of a reading is not positive definite; "
                    "increase the observation noise")
            inv_chol = trtri(chol, lower=1)[0]                     # L^-1, (P, P)
            v = inv_chol.dot(cross)                                # V = L^-1 H Sigma, (P, M)
            u = inv_chol.dot(resid)                                # L^-1 r, (P,)
            means[c] += u.dot(v)                                   # eq. 3.17
            downdate(covs[c], v)                                   # eq. 3.18, in place
            log_det = sum(map(math.log, chol.diagonal().tolist()))
            loglik[c] = -0.5 * (u.dot(u) + 2.0 * log_det + p * LOG_2PI)
        return BlockPosterior(means, covs, self.log_weights + loglik, p, self.n_steps + 1)

    def condition_batch(self, phis: np.ndarray, readings: np.ndarray,
                        alpha: float) -> BlockPosterior:
        """Condition on many readings at once, in information form.

        With ``G = I_P kron (Phi^T Phi) / alpha`` and ``Sigma = L L^T``, the posterior is
        ``Sigma+ = L (I + L^T G L)^-1 L^T`` and ``mu+ = mu + Sigma+ H^T (z - H mu) / alpha``,
        equal to eq. 3.17-3.19 applied to the stacked readings. The exact log marginal
        likelihood of the stacked readings (matrix determinant lemma and Woodbury) is added
        to ``log_weights``. Cost ``O(T P N + P^3 N^3)`` instead of ``O((T P)^3)``.

        Parameters
        ----------
        phis : ndarray, shape (T, N)
            Basis rows at the readings' phases.
        readings : ndarray, shape (T, P)
            The observed agent's readings.
        alpha : float
            Observation noise variance.
        """
        t_steps = readings.shape[0]
        if t_steps == 0:
            return self
        k, m = self.means.shape
        p = self.n_dofs
        n = m // p
        gram = phis.T @ phis / alpha                               # (N, N)
        means, covs, loglik = np.empty_like(self.means), np.empty_like(self.covs), np.empty(k)
        eye = np.eye(m)
        for c in range(k):
            mu = self.means[c]
            resid = readings - phis @ mu.reshape(p, n).T           # (T, P)
            g = (phis.T @ resid).T.reshape(m) / alpha              # H^T r / alpha
            if self.low_rank is not None:
                cov_post, logdet = _low_rank_posterior(
                    self.low_rank.noise[c], self.low_rank.factors[c], gram, p)
                fit = g @ cov_post @ g
            else:
                chol = cholesky(self.covs[c], "weight covariance")
                gl = (gram @ chol.reshape(p, n, m)).reshape(m, m)  # G L (block diagonal G)
                inner = eye + chol.T @ gl
                r_chol = cholesky(0.5 * (inner + inner.T), "information matrix")
                b = np.linalg.solve(r_chol, chol.T)                 # R^-1 L^T
                cov_post = b.T @ b
                bg = b @ g
                fit = bg @ bg
                logdet = 2.0 * np.log(np.diag(r_chol)).sum()
            means[c] = mu + cov_post @ g
            covs[c] = 0.5 * (cov_post + cov_post.T)
            quad = np.sum(resid * resid) / alpha - fit                 # r^T (H S H^T + aI)^-1 r
            logdet += t_steps * p * np.log(alpha)
            loglik[c] = -0.5 * (quad + logdet + t_steps * p * LOG_2PI)
        return BlockPosterior(means, covs, self.log_weights + loglik, p,
                              self.n_steps + t_steps)

    def thesis_log_likelihood(self, phis: np.ndarray, readings: np.ndarray,
                              alpha: float) -> np.ndarray:
        """The thesis's approximate cluster likelihood (eq. 3.37-3.38), in log space.

        ``log sum_tau N(q_tau; phi_tau^T mu_k, H_tau Sigma_k H_tau^T + alpha I)``: a *sum*
        of per-step densities under the prior, kept for comparison with the exact marginal
        likelihood of :meth:`condition_batch`. Shape ``(K,)``.
        """
        k, m = self.means.shape
        p = self.n_dofs
        n = m // p
        out = np.empty(k)
        for c in range(k):
            mean = phis @ self.means[c].reshape(p, n).T            # (T, P)
            blocks = self.covs[c].reshape(p, n, p, n)
            cov = np.einsum("tn,pnqm,tm->tpq", phis, blocks, phis)
            cov[:, range(p), range(p)] += alpha
            chol = np.linalg.cholesky(cov)
            u = np.linalg.solve(chol, (readings - mean)[:, :, None])[:, :, 0]
            logdet = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
            per_step = -0.5 * (np.sum(u * u, axis=1) + logdet + p * LOG_2PI)
            out[c] = logsumexp(per_step)
        return out


class DeferredPosterior(BlockPosterior):
    """A :class:`BlockPosterior` whose covariances are computed when first read.

    For a posterior whose means are needed at every reading and its covariances only
    sometimes: a joint phase filter's moment-matched weights feed the command's mean at
    every reading, the covariances only a band or a prediction that is read.

    Parameters
    ----------
    means : ndarray, shape (K, M)
    covs : callable or ndarray
        ``covs()`` returns the ``(K, M, M)`` covariances; it is called once, on the first
        read of :attr:`covs`, and must depend only on arrays that nobody modifies in
        place. An array is taken as it is (so ``dataclasses.replace`` works).
    log_weights : ndarray, shape (K,)
    n_dofs : int
    n_steps : int
    low_rank : None
        Must be ``None`` (the covariances are dense); accepted for
        ``dataclasses.replace``.

    Raises
    ------
    ValueError
        If ``low_rank`` is given.
    """

    def __init__(self, means: np.ndarray, covs: Callable[[], np.ndarray] | np.ndarray,
                 log_weights: np.ndarray, n_dofs: int, n_steps: int = 0,
                 low_rank: LowRank | None = None) -> None:
        if low_rank is not None:
            raise ValueError("a deferred posterior has dense covariances; low_rank must be "
                             "None")
        for name, value in (("means", means), ("log_weights", log_weights),
                            ("n_dofs", n_dofs), ("n_steps", n_steps), ("low_rank", None),
                            ("_compute", None if isinstance(covs, np.ndarray) else covs),
                            ("_covs", covs if isinstance(covs, np.ndarray) else None)):
            object.__setattr__(self, name, value)          # the class is frozen

    @property
    def covs(self) -> np.ndarray:  # type: ignore[override]
        """The covariances ``(K, M, M)``, computed on the first read."""
        if self._covs is None:
            object.__setattr__(self, "_covs", self._compute())
            object.__setattr__(self, "_compute", None)     # release the inputs
        return self._covs

    @property
    def covariance_shape(self) -> tuple[int, ...]:
        """``(K, M, M)`` from the means: deferred covariances stay deferred."""
        k, m = self.means.shape
        return (k, m, m)


class CoordinatePosterior(DeferredPosterior):
    """A :class:`DeferredPosterior` whose means are an affine map of coordinates.

    ``means[k] = affine[k] @ coordinates[k]``: a filter in a subspace of the weights
    (:class:`~mixip.plugins.weight_subspace.WeightSubspace`) hands its posterior over so,
    and a session's command then maps the coordinates, not the weights
    (:meth:`Regression.controlled_means`).

    Parameters
    ----------
    means, covs, log_weights, n_dofs, n_steps, low_rank
        As for :class:`DeferredPosterior`.
    coordinates : ndarray, shape (K, D), optional
    affine : ndarray, shape (K, M, D), optional
        Both or neither (then it is a :class:`DeferredPosterior`, as after
        ``dataclasses.replace``).

    Raises
    ------
    ValueError
        If only one of ``coordinates`` and ``affine`` is given.
    """

    def __init__(self, means: np.ndarray, covs: Callable[[], np.ndarray] | np.ndarray,
                 log_weights: np.ndarray, n_dofs: int, n_steps: int = 0,
                 low_rank: LowRank | None = None, *, coordinates: np.ndarray | None = None,
                 affine: np.ndarray | None = None) -> None:
        if (coordinates is None) != (affine is None):
            raise ValueError("give both coordinates and affine, or neither")
        super().__init__(means, covs, log_weights, n_dofs, n_steps, low_rank)
        object.__setattr__(self, "coordinates", coordinates)
        object.__setattr__(self, "affine", affine)


def _low_rank_posterior(noise: np.ndarray, factors: np.ndarray, gram: np.ndarray,
                        p: int) -> tuple[np.ndarray, float]:
    """Posterior covariance and ``log det(I + Sigma G)`` for ``Sigma = Psi + F F^T``.

    The latent form ``w = mu + F x + e``, ``x ~ N(0, I_L)``, ``e ~ N(0, Psi)``, gives the
    posterior by total variance: given ``x`` the weights have the block-diagonal
    covariance ``B^-1 = (Psi^-1 + G)^-1``, and ``x`` has ``Sigma_x^-1 = I + F^T K F`` with
    ``K = H^T (H Psi H^T + alpha I)^-1 H``, so ``Sigma+ = B^-1 + Y Sigma_x Y^T`` with
    ``Y = B^-1 Psi^-1 F``. Per DOF, ``J = Psi^1/2 G Psi^1/2 = Q diag(lam) Q^T`` gives
    ``B^-1 = Psi^1/2 Q diag(1 / (1 + lam)) Q^T Psi^1/2`` and
    ``K = Psi^-1/2 Q diag(lam / (1 + lam)) Q^T Psi^-1/2``, both sums of positive terms, and
    ``log det(H Sigma H^T + alpha I) - T P log alpha = sum log(1 + lam) + log det
    Sigma_x^-1`` (matrix determinant lemma twice). Cost ``O(P N^3 + M^2 L)``.

    Parameters
    ----------
    noise : ndarray, shape (M,)
        Diagonal ``Psi``.
    factors : ndarray, shape (M, L)
        ``F``.
    gram : ndarray, shape (N, N)
        ``Phi^T Phi / alpha`` of the readings.
    p : int
        Number of DOFs ``P`` (``M = P N``).

    Returns
    -------
    cov : ndarray, shape (M, M)
    logdet : float
    """
    m, n_latent = factors.shape
    n = m // p
    blocks = np.zeros((p, n, n))                                   # B^-1 per DOF
    ky = np.empty((m, n_latent))                                   # K F
    y = np.empty((m, n_latent))                                    # B^-1 Psi^-1 F
    logdet = 0.0
    for d in range(p):
        rows = slice(d * n, (d + 1) * n)
        root = np.sqrt(noise[rows])
        lam, q = np.linalg.eigh(root[:, None] * gram * root[None, :])
        lam = np.maximum(lam, 0.0)
        up = root[:, None] * q                                     # Psi^1/2 Q
        down = q / root[:, None]                                   # Psi^-1/2 Q
        blocks[d] = (up / (1.0 + lam)) @ up.T
        f = factors[rows]
        ky[rows] = (down * (lam / (1.0 + lam))) @ (down.T @ f)
        y[rows] = (up / (1.0 + lam)) @ (down.T @ f)
        logdet += float(np.log1p(lam).sum())
    latent = np.eye(n_latent) + factors.T @ ky
    chol = cholesky(0.5 * (latent + latent.T), "latent information matrix")
    logdet += 2.0 * float(np.log(np.diag(chol)).sum())
    v = np.linalg.solve(chol, y.T)                                 # L_x^-1 Y^T
    cov = v.T @ v
    for d in range(p):
        rows = slice(d * n, (d + 1) * n)
        cov[rows, rows] += blocks[d]
    return cov, logdet


@dataclass(frozen=True)
class Regression:
    """Exact Gaussian regression of other weights ``w_c`` on the observed weights ``w_o``.

    For each component, ``w_c | w_o ~ N(mu_c + A (w_o - mu_o), S)`` with
    ``A = Sigma_co Sigma_oo^-1`` and ``S = Sigma_cc - A Sigma_oc``. When ``w_o`` has the
    posterior ``N(m, V)``, ``w_c`` has mean ``mu_c + A (m - mu_o)`` and covariance
    ``S + A V A^T``: exactly the marginal of conditioning the full weight vector.

    Attributes
    ----------
    mean_o : ndarray, shape (K, M)
    mean_c : ndarray, shape (K, Mc)
    gain : ndarray, shape (K, Mc, M)
        ``A``.
    residual_cov : ndarray, shape (K, Mc, Mc)
        ``S``.
    """

    mean_o: np.ndarray
    mean_c: np.ndarray
    gain: np.ndarray
    residual_cov: np.ndarray

    @classmethod
    def from_joint(cls, means: np.ndarray, covs: np.ndarray, obs_idx: np.ndarray,
                   ctl_idx: np.ndarray, low_rank: LowRank | None = None) -> Regression:
        """Build from joint means ``(K, M_all)`` and covariances ``(K, M_all, M_all)``.

        With ``low_rank`` (the covariances as ``Psi + F F^T``) the push-through identity
        gives ``A = F_c C^-1 F_o^T Psi_o^-1`` and ``S = Psi_c + F_c C^-1 F_c^T`` with
        ``C = I + F_o^T Psi_o^-1 F_o`` (``L x L``): cost ``O(M_all L^2 + Mc M L + Mc^2 L)``
        instead of ``O(M^3 + M^2 Mc)``, and ``S`` a sum of positive terms.
        """
        if low_rank is not None:
            return cls._from_low_rank(means, low_rank, obs_idx, ctl_idx)
        k = means.shape[0]
        gains, resid = [], []
        for c in range(k):
            s_oo = covs[c][np.ix_(obs_idx, obs_idx)]
            s_co = covs[c][np.ix_(ctl_idx, obs_idx)]
            s_cc = covs[c][np.ix_(ctl_idx, ctl_idx)]
            chol = cholesky(s_oo, "observed weight covariance")
            a = np.linalg.solve(chol.T, np.linalg.solve(chol, s_co.T)).T  # Sigma_co Sigma_oo^-1
            s = s_cc - a @ s_co.T
            gains.append(a)
            resid.append(0.5 * (s + s.T))
        return cls(means[:, obs_idx].copy(), means[:, ctl_idx].copy(), np.array(gains),
                   np.array(resid))

    @classmethod
    def _from_low_rank(cls, means: np.ndarray, low_rank: LowRank, obs_idx: np.ndarray,
                       ctl_idx: np.ndarray) -> Regression:
        gains, resid = [], []
        for c in range(means.shape[0]):
            f_o = low_rank.factors[c][obs_idx]
            f_c = low_rank.factors[c][ctl_idx]
            scaled = f_o / low_rank.noise[c][obs_idx, None]             # Psi_o^-1 F_o
            inner = np.eye(f_o.shape[1]) + f_o.T @ scaled               # C
            chol = cholesky(0.5 * (inner + inner.T), "latent covariance")
            half = np.linalg.solve(chol, f_c.T)                         # L_C^-1 F_c^T
            gains.append(half.T @ np.linalg.solve(chol, scaled.T))      # F_c C^-1 F_o^T Psi^-1
            s = half.T @ half
            s[np.diag_indices_from(s)] += low_rank.noise[c][ctl_idx]
            resid.append(s)
        return cls(means[:, obs_idx].copy(), means[:, ctl_idx].copy(), np.array(gains),
                   np.array(resid))

    def predict_at(self, phi: np.ndarray, posterior: BlockPosterior
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The controlled DOFs at one phase: means ``(K, Q)``, covariances ``(K, Q, Q)``.

        With ``Phi_c = I_Q kron phi^T`` (``phi`` the basis row, shape ``(N,)``): mean
        ``Phi_c (mu_c - A mu_o) + (Phi_c A) m`` and covariance
        ``Phi_c S Phi_c^T + (Phi_c A) V (Phi_c A)^T`` (noise-free), equal to
        :func:`trajectory_moments` of :meth:`predict` at that phase. Through ``Phi_c A``
        (``(Q, M)``) a point costs ``O(K Q M^2)`` instead of ``O(K Mc^3)``: the online
        command's path.
        """
        gain, offset, residual = self._point_form(phi.size)
        k = gain.shape[0]
        q = offset.shape[1]
        means, covs = np.empty((k, q)), np.empty((k, q, q))
        for c in range(k):            # 2-D products with .dot: the per-call cost dominates
            proj = phi @ gain[c]                                       # Phi_c A, (Q, M)
            means[c] = offset[c].dot(phi) + proj.dot(posterior.means[c])
            cov = proj.dot(posterior.covs[c]).dot(proj.T)              # (Phi_c A) V (.)^T
            cov += (phi @ residual[c]).reshape(q, q, -1).dot(phi)      # Phi_c S Phi_c^T
            np.multiply(cov + cov.T, 0.5, out=covs[c])
        return means, covs

    def controlled_means(self, posterior: BlockPosterior, n_basis: int, *,
                         through: np.ndarray | None = None) -> np.ndarray:
        """The means of ``w_c`` by DOF, shape ``(K, Q, N)``: :meth:`predict_at`'s without ``phi``.

        ``mu_c + A (m - mu_o)``, computed as ``(mu_c - A mu_o) + A m``, one matrix-vector
        product per component (``O(K Mc M)``); the mean at a basis row ``phi`` is then this
        times ``phi``, ``O(K Q N)``. A session computes it once per posterior, however many
        phases it commands at (the step's and the control loop's extrapolated one).

        Parameters
        ----------
        posterior : BlockPosterior
        n_basis : int
            ``N``.
        through : ndarray, shape (K, Mc, D), optional
            ``A [U_k, mu_k]`` (:meth:`through`) for a posterior whose means are
            ``[U_k, mu_k] z_k`` (``posterior.coordinates``, shape ``(K, D)``, of a
            :class:`~mixip.plugins.weight_subspace.WeightSubspace`): then ``A m`` is
            ``(A [U_k, mu_k]) z_k``, ``O(K Mc D)``.
        """
        k, mc, _ = self.gain.shape
        offset = self._offset
        means = np.empty((k, mc))
        if through is not None:
            coordinates = posterior.coordinates
            for c in range(k):
                means[c] = offset[c] + through[c].dot(coordinates[c])
        else:
            for c in range(k):        # 2-D products with .dot: the per-call cost dominates
                means[c] = offset[c] + self.gain[c].dot(posterior.means[c])
        return means.reshape(k, mc // n_basis, n_basis)

    def through(self, affine: np.ndarray) -> np.ndarray:
        """``A_k M_k`` for weights ``w_o = M_k z`` of coordinates ``z``: ``(K, Mc, D)``.

        ``affine`` has shape ``(K, M, D)``; :meth:`controlled_means` then costs ``O(K Mc
        D)`` instead of ``O(K Mc M)``.
        """
        return self.gain @ affine

    def _point_form(self, n_b: int) -> tuple:
        """``A``, ``mu_c - A mu_o`` and ``S`` arranged for :meth:`predict_at` by DOF.

        Shapes ``(K, Q, N, M)``, ``(K, Q, N)`` and ``(K, Q, N, Mc)``; computed once per
        basis size.
        """
        cache = self.__dict__.setdefault("_point_cache", {})
        if n_b not in cache:
            k, mc, m = self.gain.shape
            q = mc // n_b
            cache[n_b] = (self.gain.reshape(k, q, n_b, m), self._offset.reshape(k, q, n_b),
                          self.residual_cov.reshape(k, q, n_b, mc))
        return cache[n_b]

    @cached_property
    def _offset(self) -> np.ndarray:
        """``mu_c - A mu_o``, shape ``(K, Mc)``: the controlled means at ``m = 0``."""
        return self.mean_c - np.einsum("kcm,km->kc", self.gain, self.mean_o)

    def predict(self, posterior: BlockPosterior) -> tuple[np.ndarray, np.ndarray]:
        """Means ``(K, Mc)`` and covariances ``(K, Mc, Mc)`` of ``w_c`` given the posterior."""
        delta = posterior.means - self.mean_o
        means = self.mean_c + np.einsum("kcm,km->kc", self.gain, delta)
        covs = self.residual_cov + self.gain @ posterior.covs @ self.gain.transpose(0, 2, 1)
        return means, 0.5 * (covs + covs.transpose(0, 2, 1))


def trajectory_moments(phis: np.ndarray, means: np.ndarray, covs: np.ndarray, n_dofs: int, *,
                       joint: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory mean and covariance implied by weight Gaussians (eq. 3.15, noise-free).

    Parameters
    ----------
    phis : ndarray, shape (n, N)
        Basis rows at the phases.
    means : ndarray, shape (K, n_dofs * N)
        Weight means, DOF-major.
    covs : ndarray, shape (K, n_dofs * N, n_dofs * N)
        Weight covariances.
    n_dofs : int
        Number of DOFs the weights describe.
    joint : bool
        Return the full covariance over all phases, shape ``(K, n * n_dofs, n * n_dofs)``
        (phase-major), instead of the per-phase blocks ``(K, n, n_dofs, n_dofs)``.

    Returns
    -------
    mean : ndarray, shape (K, n, n_dofs)
    cov : ndarray, shape (K, n, n_dofs, n_dofs) or (K, n * n_dofs, n * n_dofs)
    """
    k = means.shape[0]
    n_b = phis.shape[1]
    mean = np.einsum("tn,kdn->ktd", phis, means.reshape(k, n_dofs, n_b))
    n_t = phis.shape[0]
    # right factor: (K, D N D, N) @ (N, T) -> Sigma[p, n, q, :] phi_t, shape (K, D, N, D, T)
    right = (covs.reshape(k, n_dofs * n_b * n_dofs, n_b) @ phis.T).reshape(
        k, n_dofs, n_b, n_dofs, n_t)
    if joint:
        cov = np.einsum("tn,kpnqs->ktpsq", phis, right, optimize=True)
        size = n_t * n_dofs
        cov = cov.reshape(k, size, size)
    else:
        cov = np.einsum("tn,kpnqt->ktpq", phis, right, optimize=True)
    return mean, cov


def mixture_moments(weights: np.ndarray, means: np.ndarray,
                    covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of a mixture (moment matching over the first axis).

    ``weights`` ``(K,)``, ``means`` ``(K, ...)`` with trailing shape ``S``, ``covs``
    ``(K, ..., d, d)`` where ``means[..., d]`` pairs with the last two axes of ``covs``.
    Returns ``mean`` of shape ``S`` and ``cov`` of the covariance's trailing shape:
    ``sum_k w_k (Sigma_k + mu_k mu_k^T) - mu mu^T``.
    """
    mean = np.tensordot(weights, means, axes=1)
    if weights.shape[0] == 1:
        return mean, covs[0]
    dev = means - mean
    spread = dev[..., :, None] * dev[..., None, :]
    cov = np.tensordot(weights, covs + spread, axes=1)
    return mean, cov
