r"""The demonstrations' own Gaussians over the observed weights, for the phase filters.

The model's prior over the observed weights carries the covariance floor its
cross-validation chose for the *mean* at the true phase. A floor adds variance to every
weight on its own, which lets a phase filter explain a misplaced phase as a change of
shape, so ``velocity-grid`` and ``bip`` start their filters from the demonstrations' own
covariance instead (:func:`demonstrated_prior`, ``covariance_floor=0`` by default). The
demonstrations' responsibilities and masses under the model's components
(:func:`demo_responsibilities`, :func:`demo_masses`) weight their sample covariances and
the learned velocity priors; :func:`fit_noise_covariance` is the covariance the weight
fit's own noise adds to the fitted weights.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mixip.gaussian import BlockPosterior, component_log_densities, logsumexp

__all__ = ["demo_responsibilities", "demo_masses", "demonstrated_prior",
           "fit_noise_covariance"]


def demo_responsibilities(prior: BlockPosterior, weights: np.ndarray) -> np.ndarray:
    """``r_ik`` of each demonstration's weights under the prior components, ``(n, K)`` (eq. 3.33).

    Parameters
    ----------
    prior : BlockPosterior
        ``K`` Gaussians over the observed weights.
    weights : ndarray, shape (n, M)
        The demonstrations' observed weights.
    """
    k = prior.means.shape[0]
    if k == 1:
        return np.ones((weights.shape[0], 1))
    log_r = prior.log_weights + component_log_densities(weights, prior.means, prior.covs,
                                                         "prior weight covariance")
    return np.exp(log_r - logsumexp(log_r, axis=1)[:, None])


def demo_masses(prior: BlockPosterior, weights: np.ndarray, need: str
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Responsibilities, masses and unbiased denominators of the demonstrations per component.

    ``r_ik`` (:func:`demo_responsibilities`), ``n_k = sum_i r_ik`` and ``d_k = n_k - sum_i
    r_ik^2 / n_k`` (``n - 1`` for one component), the denominator of weighted sample
    (co)variances.

    Parameters
    ----------
    prior : BlockPosterior
    weights : ndarray, shape (n, M)
    need : str
        What the caller needs them for, ending the error message.

    Returns
    -------
    resp : ndarray, shape (n, K)
    n_k, d_k : ndarray, shape (K,)

    Raises
    ------
    ValueError
        If a component has less than two demonstrations' worth of responsibility.
    """
    resp = demo_responsibilities(prior, weights)
    n_k = resp.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):                  # checked below
        d_k = n_k - np.sum(resp ** 2, axis=0) / n_k
    if not np.all(d_k > 0.0):                                             # also catches NaN
        raise ValueError(f"every mixture component needs at least two demonstrations {need}")
    return resp, n_k, d_k


def demonstrated_prior(model: Any, floor: float, *, subtract_fit_noise: bool = False
                       ) -> BlockPosterior:
    """The model's Gaussians over the observed weights with the demonstrations' own covariance.

    Component ``k`` keeps its mean ``m_k`` and weight; its covariance becomes the
    responsibility-weighted sample covariance of the demonstrations' observed weights,
    ``S_k = sum_i r_ik (w_i - m_k)(w_i - m_k)^T / d_k`` (``r_ik`` under the model's prior,
    :func:`demo_masses`; ``d_k = n_k - sum_i r_ik^2 /
    n_k``, ``n - 1`` for one component), plus ``floor * diag(S_k) + eps I`` with ``eps =
    1e-10 * mean(diag(S_k))``: for one component exactly
    :func:`mixip.regularisation.regularised_covariance` at ``floor``.

    With ``subtract_fit_noise`` the covariance the weight fit's own noise adds is taken out
    first (:func:`fit_noise_covariance`, weighted by ``r_ik``): ``S_k - F_k``, its
    eigenvalues raised to at least ``1e-6`` times the largest, is the method-of-moments
    covariance of the weights the demonstrations would have without their readings' noise,
    which the filters add again as the observation noise of each reading.

    Parameters
    ----------
    model : FittedModel
    floor : float
        Relative diagonal floor (>= 0).
    subtract_fit_noise : bool
        Take the weight fit's noise out of the sample covariance (needs the model's
        ``lengths``).

    Returns
    -------
    BlockPosterior
        Dense covariances, ``(K, M, M)``.

    Raises
    ------
    ValueError
        If a component has less than two demonstrations' worth of responsibility.
    """
    prior = model.observed_prior
    w = np.asarray(model.observed_weights, dtype=float)                  # (n, M)
    resp, _, d_k = demo_masses(prior, w, "for the filters' covariance; give "
                               "covariance_floor=None to use the model's")
    if subtract_fit_noise and model.lengths is None:
        raise ValueError("subtract_fit_noise needs the demonstrations' lengths, which this "
                         "model (saved by an older version) does not have; fit it again or "
                         "give subtract_fit_noise=False")
    covs = np.empty_like(prior.covs)
    for c in range(d_k.size):
        dev = w - prior.means[c]
        cov = (resp[:, c, None] * dev).T @ dev / d_k[c]
        if subtract_fit_noise:
            cov -= fit_noise_covariance(model.basis, model.lengths, resp[:, c],
                                        model.observation_noise / model.noise_scale,
                                        prior.n_dofs, ridge=model.ridge)
            lam, vec = np.linalg.eigh(0.5 * (cov + cov.T))
            cov = (vec * np.maximum(lam, 1e-6 * lam.max())) @ vec.T
        diag = np.diag(cov).copy()
        cov[np.diag_indices_from(cov)] += floor * diag + 1e-10 * max(float(diag.mean()),
                                                                      1e-300)
        covs[c] = cov
    return BlockPosterior(prior.means, covs, prior.log_weights, prior.n_dofs)


def fit_noise_covariance(basis: Any, lengths: np.ndarray, masses: np.ndarray,
                         residual: float, n_dofs: int, *, ridge: float = 1e-6) -> np.ndarray:
    """The covariance the readings' noise gives the fitted weights, averaged over demonstrations.

    The ridge fit ``w = G^-1 Phi^T y`` (``G = Phi^T Phi + lambda I``,
    :func:`mixip.fitting.fit_weights`) of readings with white noise of variance ``r`` has
    the error covariance ``r G^-1 Phi^T Phi G^-1`` per DOF; this is its mean over the
    demonstrations, weighted by ``masses``, for each of ``n_dofs`` DOFs (block diagonal).

    Parameters
    ----------
    basis : Basis
    lengths : ndarray of int, shape (n,)
        Readings of each demonstration (its phases ``linspace(0, 1, T)``).
    masses : ndarray, shape (n,)
        Non-negative weight of each demonstration.
    residual : float
        ``r``, the fit's mean squared residual.
    n_dofs : int
    ridge : float
        The fit's relative ridge: ``lambda = ridge trace(Phi^T Phi) / N``.

    Returns
    -------
    ndarray, shape (n_dofs N, n_dofs N)
    """
    masses = np.asarray(masses, dtype=float)
    lengths = np.asarray(lengths, dtype=int)
    n_b = basis.n_basis
    total = np.zeros((n_b, n_b))
    for length in np.unique(lengths):                 # one solve per distinct length
        mass = float(masses[lengths == length].sum())
        if mass <= 0.0:
            continue
        phi = basis(np.linspace(0.0, 1.0, int(length)))
        gram = phi.T @ phi
        g_inv = np.linalg.inv(gram + ridge * np.trace(gram) / n_b * np.eye(n_b))
        total += mass * (g_inv @ gram @ g_inv)
    return np.kron(np.eye(n_dofs), residual * total / masses.sum())
