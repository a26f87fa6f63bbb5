"""Mixtures over the weights: GMM (thesis Algorithm 1) and mixture of PPCA (Algorithm 3).

Both estimators cluster the demonstrations' weight vectors and return dense component
covariances in the original weight units, regularised the same way as the single Gaussian
(:func:`mixip.regularisation.regularised_covariance`), so the exact conditioning and
log-space responsibilities of the core apply unchanged.

The number of components ``n_components`` is an int or chosen from the data:

- ``"gmeans"`` — G-means (Hamerly & Elkan) with the Anderson–Darling test
  (:func:`mixip.plugins.gmeans.gmeans`; ``significance`` is its level, smaller = fewer),
  the clusters of a round tested in parallel with joblib (``n_jobs``);
- ``"bic"`` — the smallest Bayesian information criterion of GMMs with 1..max_components,
  fitted in parallel with joblib (``n_jobs``);
- ``"cv"`` — K-fold cross-validation of the held-out log-likelihood of diagonal GMMs on the
  standardised weights, folds in parallel with joblib (``n_jobs``). Full covariances are
  not used for the choice: with a dozen demonstrations per component in hundreds of
  dimensions their held-out likelihood always favours ``K = 1``.

The GMM clusters the demonstrations, by default (``clustering="pca"``), on the scores of
the centred weights' ``K`` leading principal components, in the data's own units
(:func:`principal_scores`); there a full-covariance EM has several demonstrations per
parameter direction. Standardising every weight to unit variance first
(``clustering="standardised"``, the choice of ``K`` and the mixture of PPCA) gives a weight
that hardly varies over the demonstrations - a DOF that barely moves, the first weights of
movements that all start at rest, a per-demonstration posture offset - as much say as the
movement that tells the tasks apart: with hundreds of weights and a dozen demonstrations
per task the clusters then follow that noise. Measured on the overlapping reaches of
``tests/test_recognition.py`` (two agents of 24 DOFs, 4 tasks, 10 demonstrations each,
eight training sets): mean adjusted Rand index of the partition 0.60 standardised and 0.83
on the principal scores with 6 bases, 0.50 and 0.79 with 8, 0.16 and 0.80 when 16 of the 24
joints barely move. Rescale the recordings first if their DOFs have very different units.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mixip.gaussian import LowRank
from mixip.interfaces import WeightMixture
from mixip.regularisation import check_floor, resolved_floor
from mixip.validation import check_int, check_n_jobs

from .mixtures import GaussianWeights

__all__ = ["GaussianMixtureWeights", "MPPCAWeights", "principal_scores",
           "select_n_components"]

_SELECTORS = ("gmeans", "bic", "cv")
_CLUSTERINGS = ("pca", "standardised")


def _standardise(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mean = weights.mean(axis=0)
    std = weights.std(axis=0)
    std = np.where(std > 1e-12 * max(float(std.max()), 1e-300), std, 1.0)
    return (weights - mean) / std, mean, std


def principal_scores(weights: np.ndarray, n_dims: int) -> np.ndarray:
    """Scores of the centred weights on their ``n_dims`` leading principal components.

    In the weights' own units (no per-weight standardisation), divided by one common scale
    so that the scores' mean variance is 1 (``reg_covar`` of the clustering is relative).

    Parameters
    ----------
    weights : ndarray, shape (n_demos, n_weights)
    n_dims : int
        Components kept (at most ``min(n_demos - 1, n_weights)``, at least 1).

    Returns
    -------
    ndarray, shape (n_demos, r)
    """
    dev = weights - weights.mean(axis=0)
    u, s, _ = np.linalg.svd(dev, full_matrices=False)
    r = max(1, min(int(n_dims), weights.shape[0] - 1, weights.shape[1]))
    scores = u[:, :r] * s[:r]
    scale = np.sqrt(np.mean(np.var(scores, axis=0)))
    return scores / scale if scale > 0 else scores


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**31 - 1))


def weighted_components(weights: np.ndarray, resp: np.ndarray,
                        floor: float) -> WeightMixture:
    """Mixture from soft assignments: eq. 3.30-3.32 plus the relative diagonal floor.

    Parameters
    ----------
    weights : ndarray, shape (n_demos, n_weights)
    resp : ndarray, shape (n_demos, K)
        Responsibilities, rows summing to one.
    floor : float
        Relative diagonal floor added to each covariance.

    Notes
    -----
    Besides ``floor * diag(Sigma_k)``, each covariance gets ``floor * diag(S) / N_k``, ``S``
    the covariance of all the weights and ``N_k`` the component's mass (eq. 3.30): nothing
    for a well-populated component, but a component that explains a single demonstration
    (whose own covariance is zero) keeps a variance of ``floor`` times the data's instead of
    collapsing to a singular matrix.
    """
    nk = resp.sum(axis=0)                                              # eq. 3.30
    keep = nk > 1e-8
    resp, nk = resp[:, keep], nk[keep]
    means = (resp.T @ weights) / nk[:, None]                           # eq. 3.31
    overall = np.var(weights, axis=0)
    overall = np.maximum(overall, 1e-10 * max(float(overall.mean()), 1e-300))
    covs = []
    for k in range(nk.size):
        dev = weights - means[k]
        cov = (resp[:, k, None] * dev).T @ dev / nk[k]                 # eq. 3.32
        diag = np.diag(cov).copy()
        cov[np.diag_indices_from(cov)] += (floor * (diag + overall / max(nk[k], 1.0))
                                           + 1e-10 * overall)
        covs.append(cov)
    alphas = nk / nk.sum()
    return WeightMixture(alphas, means, np.array(covs))


def select_n_components(weights: np.ndarray, method: str, *, rng: np.random.Generator,
                        max_components: int, significance: float, folds: int,
                        n_jobs: int | None) -> int:
    """Choose ``K`` by ``"gmeans"``, ``"bic"`` or ``"cv"`` (see the module docstring)."""
    n = weights.shape[0]
    max_k = min(max_components, n // 2)
    if method == "gmeans":
        from .gmeans import gmeans

        std, _, _ = _standardise(weights)
        return gmeans(std, significance=significance, max_components=max_k,
                      rng=rng, n_jobs=n_jobs).n_components
    if method == "bic":
        from joblib import Parallel, delayed
        from sklearn.mixture import GaussianMixture

        std, _, _ = _standardise(weights)
        seed = _seed(rng)

        def bic(k: int) -> float:
            return float(GaussianMixture(k, covariance_type="diag", reg_covar=1e-3,
                                         random_state=seed).fit(std).bic(std))

        bics = Parallel(n_jobs=n_jobs)(delayed(bic)(k) for k in range(1, max_k + 1))
        return int(np.argmin(bics)) + 1
    from joblib import Parallel, delayed
    from sklearn.mixture import GaussianMixture

    std, _, _ = _standardise(weights)
    folds = min(folds, n)
    order = rng.permutation(n)
    parts = np.array_split(order, folds)
    seed = _seed(rng)

    def score(k: int, part: np.ndarray) -> float:
        train = np.setdiff1d(order, part)
        gm = GaussianMixture(k, covariance_type="diag", reg_covar=1e-3, random_state=seed)
        return float(gm.fit(std[train]).score(std[part]) * part.size)

    jobs = [(k, p) for k in range(1, max_k + 1) for p in parts]
    scores = Parallel(n_jobs=n_jobs)(delayed(score)(k, p) for k, p in jobs)
    totals = np.array(scores).reshape(max_k, folds).sum(axis=1)
    return int(np.argmax(totals)) + 1


class _Selecting:
    """Shared parameter handling and the choice of ``K``."""

    def __init__(self, n_components: int | str, covariance_floor: str | float,
                 max_components: int,
                 significance: float, cv_folds: int, n_jobs: int | None) -> None:
        if isinstance(n_components, str):
            if n_components not in _SELECTORS:
                raise ValueError(f"n_components must be an int >= 1 or one of "
                                 f"{list(_SELECTORS)}, got {n_components!r}")
        else:
            check_int(n_components, "n_components", minimum=1)
        self.n_components = n_components
        self.covariance_floor = check_floor(covariance_floor)
        self.max_components = check_int(max_components, "max_components", minimum=1)
        if not 0 < significance < 1:
            raise ValueError(f"significance must be in (0, 1), got {significance!r}")
        self.significance = float(significance)
        self.cv_folds = check_int(cv_folds, "cv_folds", minimum=2)
        self.n_jobs = check_n_jobs(n_jobs)

    def _common_params(self) -> dict[str, Any]:
        return {"n_components": self.n_components, "covariance_floor": self.covariance_floor,
                "max_components": self.max_components, "significance": self.significance,
                "cv_folds": self.cv_folds, "n_jobs": self.n_jobs}

    def _k(self, weights: np.ndarray, rng: np.random.Generator) -> int:
        n = weights.shape[0]
        if isinstance(self.n_components, str):
            return select_n_components(weights, self.n_components, rng=rng,
                                       max_components=self.max_components,
                                       significance=self.significance, folds=self.cv_folds,
                                       n_jobs=self.n_jobs)
        if self.n_components > n:
            raise ValueError(f"n_components must be <= the number of demonstrations ({n}), "
                             f"got {self.n_components}")
        return int(self.n_components)

    def fit(self, weights: np.ndarray, *, labels: np.ndarray | None = None,
            rng: np.random.Generator | None = None) -> WeightMixture:
        """Fit on ``weights`` ``(n_demos, n_weights)``; one component per label if given."""
        rng = np.random.default_rng() if rng is None else rng
        if labels is not None:
            return self._fit_supervised(weights, labels)
        return self._fit_fixed(weights, self._k(weights, rng), rng)

    def _fit_supervised(self, weights: np.ndarray, labels: np.ndarray) -> WeightMixture:
        return GaussianWeights(self.covariance_floor).fit(weights, labels=labels)

    def _fit_fixed(self, weights: np.ndarray, k: int,
                   rng: np.random.Generator) -> WeightMixture:
        raise NotImplementedError


class GaussianMixtureWeights(_Selecting):
    """Gaussian mixture over the weights by EM with k-means initialisation (Algorithm 1).

    scikit-learn's ``GaussianMixture`` (full covariances, ``reg_covar`` relative to the
    features' mean variance) clusters the demonstrations on the features of ``clustering``;
    the components are then re-estimated in weight units from its responsibilities
    (eq. 3.30-3.32) with the relative diagonal floor.

    Parameters
    ----------
    n_components : int or {"gmeans", "bic", "cv"}
        Number of components, or how to choose it.
    covariance_floor : "cv" or float
        Relative diagonal floor of each covariance; ``"cv"`` (default): chosen by
        :meth:`InteractionPrimitives.fit <mixip.InteractionPrimitives.fit>` by
        cross-validated prediction error within the components
        (:func:`mixip.regularisation.cross_validated_regularisation`).
    max_components : int
        Largest ``K`` considered when choosing.
    significance : float
        G-means significance level.
    cv_folds : int
        Folds of ``"cv"``.
    n_jobs : int, optional
        Parallel jobs of ``"cv"`` (its folds), ``"bic"`` (its fits) and ``"gmeans"`` (the
        normality tests of a round's clusters; the rounds themselves are sequential, each
        splits what the round before left), through joblib: ``None`` defers to
        ``joblib.parallel_config`` (serial by default), and under
        ``joblib.parallel_config(backend="dask")`` the jobs run on a Dask cluster. The
        choice does not depend on it.
    n_init : int
        EM restarts (best log-likelihood kept).
    max_iter : int
        EM iterations per restart.
    clustering : {"pca", "standardised"}
        Features the EM clusters: ``"pca"`` (default), the scores of the centred weights on
        their ``K`` leading principal components, in the data's units
        (:func:`principal_scores`); ``"standardised"``, every weight divided by its
        standard deviation over the demonstrations (for DOFs of very different units; a
        weight that barely varies then weighs as much as the movement, see the module
        docstring).
    """

    def __init__(self, n_components: int | str = "gmeans", covariance_floor: str | float = "cv",
                 max_components: int = 8, significance: float = 1e-4, cv_folds: int = 5,
                 n_jobs: int | None = None, n_init: int = 3, max_iter: int = 200,
                 clustering: str = "pca") -> None:
        super().__init__(n_components, covariance_floor, max_components, significance,
                         cv_folds, n_jobs)
        self.n_init = check_int(n_init, "n_init", minimum=1)
        self.max_iter = check_int(max_iter, "max_iter", minimum=1)
        if clustering not in _CLUSTERINGS:
            raise ValueError(f"clustering must be one of {list(_CLUSTERINGS)}, "
                             f"got {clustering!r}")
        self.clustering = clustering

    def params(self) -> dict[str, Any]:
        """Keyword arguments that rebuild this estimator."""
        return {**self._common_params(), "n_init": self.n_init, "max_iter": self.max_iter,
                "clustering": self.clustering}

    def _fit_fixed(self, weights: np.ndarray, k: int,
                   rng: np.random.Generator) -> WeightMixture:
        if k == 1:
            return GaussianWeights(self.covariance_floor).fit(weights)
        from sklearn.mixture import GaussianMixture

        if self.clustering == "pca":
            features = principal_scores(weights, k)
        else:
            features = _standardise(weights)[0]
        gm = GaussianMixture(k, covariance_type="full", reg_covar=1e-2, n_init=self.n_init,
                             max_iter=self.max_iter, init_params="kmeans",
                             random_state=_seed(rng)).fit(features)
        return weighted_components(weights, gm.predict_proba(features),
                                   resolved_floor(self.covariance_floor))


class MPPCAWeights(_Selecting):
    """Mixture of probabilistic PCA over the weights (Algorithm 3, Tipping & Bishop 1999).

    EM of :func:`mixip.plugins.mppca.fit_mppca` on the standardised weights; component
    ``k`` has covariance ``D (sigma_k^2 I + W_k W_k^T) D`` in weight units (``D`` the
    standard deviations), eq. 3.50, returned densely and in its low-rank form
    (:class:`mixip.gaussian.LowRank`, noise ``sigma_k^2 D^2`` and factors ``D W_k``), which
    the model uses for batch conditioning and regression. With labels, one closed-form PPCA
    per task (eq. 3.44-3.45).

    Parameters
    ----------
    n_components : int or {"gmeans", "bic", "cv"}
        Number of components, or how to choose it.
    latent_dim : int or "auto"
        Latent dimension ``L`` of every component; ``"auto"`` keeps 95 % of the spectrum's
        energy (:func:`mixip.plugins.mppca.choose_latent_dim`).

    max_components, significance, cv_folds, n_jobs
        As for :class:`GaussianMixtureWeights`.
    max_iter : int
        EM iterations.
    """

    def __init__(self, n_components: int | str = "gmeans", latent_dim: int | str = "auto",
                 max_components: int = 8, significance: float = 1e-4, cv_folds: int = 5,
                 n_jobs: int | None = None, max_iter: int = 200) -> None:
        # the sigma^2 I term of eq. 3.50 regularises every component: no diagonal floor
        super().__init__(n_components, 0.0, max_components, significance, cv_folds, n_jobs)
        if latent_dim != "auto":
            check_int(latent_dim, "latent_dim", minimum=1)
        self.latent_dim = latent_dim
        self.max_iter = check_int(max_iter, "max_iter", minimum=1)

    def params(self) -> dict[str, Any]:
        """Keyword arguments that rebuild this estimator."""
        common = self._common_params()
        del common["covariance_floor"]
        return {**common, "latent_dim": self.latent_dim, "max_iter": self.max_iter}

    def _latent(self, std: np.ndarray, k: int) -> int:
        from .mppca import choose_latent_dim

        d = std.shape[1]
        if self.latent_dim == "auto":
            return max(1, min(choose_latent_dim(std), std.shape[0] // max(k, 1) - 1, d - 1))
        if self.latent_dim >= d:
            raise ValueError(f"latent_dim must be < the weight dimension ({d}), "
                             f"got {self.latent_dim}")
        return int(self.latent_dim)

    def _fit_fixed(self, weights: np.ndarray, k: int,
                   rng: np.random.Generator) -> WeightMixture:
        from .mppca import fit_mppca

        std, mean, scale = _standardise(weights)
        result = fit_mppca(std, k, self._latent(std, k), rng=rng, max_iter=self.max_iter)
        covs = result.covariances() * scale[None, :, None] * scale[None, None, :]
        low_rank = LowRank(result.noise_variances[:, None] * scale[None, :] ** 2,
                           result.factors * scale[None, :, None])
        return WeightMixture(result.weights / result.weights.sum(),
                             result.means * scale + mean, covs, low_rank)

    def _fit_supervised(self, weights: np.ndarray, labels: np.ndarray) -> WeightMixture:
        from .mppca import ppca_closed_form

        std, mean, scale = _standardise(weights)
        means, covs, alphas, noise, factors = [], [], [], [], []
        for lab in np.unique(labels):
            rows = std[labels == lab]
            if rows.shape[0] < 2:
                raise ValueError(f"task label {lab} has {rows.shape[0]} demonstration; each "
                                 f"task needs at least 2")
            mu, w, sigma2 = ppca_closed_form(rows, max(1, min(self._latent(std, 1),
                                                              rows.shape[0] - 1)))
            cov = sigma2 * np.eye(std.shape[1]) + w @ w.T                 # eq. 3.50
            means.append(mu * scale + mean)
            covs.append(cov * scale[:, None] * scale[None, :])
            alphas.append(rows.shape[0])
            noise.append(sigma2 * scale ** 2)
            factors.append(w * scale[:, None])
        alphas = np.array(alphas, dtype=float)
        width = max(f.shape[1] for f in factors)        # zero columns leave F F^T unchanged
        padded = np.array([np.pad(f, ((0, 0), (0, width - f.shape[1]))) for f in factors])
        return WeightMixture(alphas / alphas.sum(), np.array(means), np.array(covs),
                             LowRank(np.array(noise), padded))
