"""G-means: choose the number of k-means clusters by testing each cluster for normality.

Hamerly & Elkan (2003), "Learning the k in k-means", NIPS 16 (cited as Hamerly & Elkan in the
thesis, section 3.2.3).  Starting from one cluster, every cluster is split in two by 2-means;
the cluster's points are projected onto the line joining the two children's centres and the
Anderson-Darling test decides whether that projection is Gaussian.  A cluster whose projection
is not Gaussian is replaced by its two children, and k-means is run again on all centres; the
algorithm stops when no cluster splits.

This module imports only numpy at import time; scikit-learn and statsmodels are imported lazily.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral

import numpy as np

__all__ = ["GMeansResult", "gmeans"]


@dataclass(frozen=True)
class GMeansResult:
    """Outcome of :func:`gmeans`.

    Attributes
    ----------
    n_components : int
        Number of clusters ``K`` found.
    labels : ndarray, shape (n_samples,)
        Cluster index in ``[0, K)`` of every sample.
    centers : ndarray, shape (n_components, n_features)
        Cluster centres after the final k-means refinement.
    """

    n_components: int
    labels: np.ndarray
    centers: np.ndarray


def _check_inputs(
    X: np.ndarray, significance: float, max_components: int | None, min_samples: int
) -> tuple[np.ndarray, int]:
    """Validate the arguments of :func:`gmeans`; return ``X`` as floats and the split budget."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] < 1:
        raise ValueError(
            f"X must be a finite 2-D array of shape (n_samples, n_features), got shape {X.shape}"
        )
    if not np.all(np.isfinite(X)):
        raise ValueError("X contains NaN or inf")
    significance = float(significance)
    if not 0.0 < significance < 1.0:
        raise ValueError(f"significance must satisfy 0 < significance < 1, got {significance}")
    if isinstance(min_samples, bool) or not isinstance(min_samples, Integral) or min_samples < 8:
        raise ValueError(f"min_samples must be an integer >= 8, got {min_samples!r}")
    if max_components is None:
        return X, X.shape[0]
    if (
        isinstance(max_components, bool)
        or not isinstance(max_components, Integral)
        or max_components < 1
    ):
        raise ValueError(f"max_components must be None or an integer >= 1, got {max_components!r}")
    return X, int(max_components)


def _check_rng(rng: np.random.Generator | int) -> np.random.Generator:
    """Return a ``Generator``; an integer seed is converted with ``np.random.default_rng``."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, Integral) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"rng must be a numpy.random.Generator or an int seed, got {rng!r}")


def _kmeans(X: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lloyd k-means started from ``centers`` (deterministic); return ``(centers, labels)``."""
    from sklearn.cluster import KMeans

    model = KMeans(n_clusters=centers.shape[0], init=centers, n_init=1).fit(X)
    return model.cluster_centers_, model.labels_


def _split(points: np.ndarray) -> np.ndarray | None:
    """Two child centres of a cluster by 2-means, or ``None`` if the cluster has no spread.

    The children start at ``c +- s sqrt(2 lambda / pi)``, with ``s`` the unit principal
    component and ``lambda`` its eigenvalue (Hamerly & Elkan 2003, section 2.1): the means of
    the two halves of a Gaussian cut through its centre across the principal axis.
    """
    center = points.mean(axis=0)
    _, singular_values, Vt = np.linalg.svd(points - center, full_matrices=False)
    eigenvalue = singular_values[0] ** 2 / points.shape[0]
    if eigenvalue <= 0.0:
        return None
    offset = Vt[0] * np.sqrt(2.0 * eigenvalue / np.pi)
    children, _ = _kmeans(points, np.vstack([center + offset, center - offset]))
    return children


def _normality_p_value(points: np.ndarray, children: np.ndarray) -> float:
    """Anderson-Darling p-value of the points projected on the line joining ``children``.

    ``x'_i = <x_i, v> / ||v||^2`` with ``v = c_1 - c_2``, standardised to zero mean and unit
    variance (Hamerly & Elkan 2003, section 2, step 4), then tested with
    ``statsmodels.stats.diagnostic.normal_ad``.  A projection without spread gives 1.
    """
    from statsmodels.stats.diagnostic import normal_ad

    direction = children[0] - children[1]
    norm2 = float(direction @ direction)
    if norm2 == 0.0:
        return 1.0
    projected = points @ direction / norm2
    spread = projected.std(ddof=1)
    if spread == 0.0:
        return 1.0
    standardised = (projected - projected.mean()) / spread
    with np.errstate(divide="ignore"):  # log(0) for extreme outliers: statistic inf, p-value 0
        _, p_value = normal_ad(standardised)
    return float(p_value)


def _split_round(
    X: np.ndarray,
    centers: np.ndarray,
    labels: np.ndarray,
    significance: float,
    budget: int,
    min_samples: int,
) -> np.ndarray:
    """Replace the non-Gaussian clusters by their children, most significant first.

    At most ``budget`` clusters split.  Clusters with fewer than ``min_samples`` points are kept.
    """
    candidates = []
    for k in range(centers.shape[0]):
        points = X[labels == k]
        if points.shape[0] < min_samples:
            continue
        children = _split(points)
        if children is None:
            continue
        p_value = _normality_p_value(points, children)
        if p_value < significance:  # reject normality: the cluster is split
            candidates.append((p_value, k, children))
    candidates.sort(key=lambda candidate: (candidate[0], candidate[1]))
    splits = {k: children for _, k, children in candidates[:budget]}
    rows = [splits.get(k, centers[k : k + 1]) for k in range(centers.shape[0])]
    return np.vstack(rows)


def gmeans(
    X: np.ndarray,
    *,
    significance: float = 0.0001,
    max_components: int | None = None,
    min_samples: int = 8,
    rng: np.random.Generator | int,
) -> GMeansResult:
    """Choose the number of clusters with G-means (Hamerly & Elkan 2003).

    Parameters
    ----------
    X : ndarray, shape (n_samples, n_features)
        Data, e.g. one basis-weight vector per demonstration.
    significance : float, default 0.0001
        Significance level ``alpha`` of the Anderson-Darling normality test, ``0 < alpha < 1``:
        a cluster is split when the p-value of its projection is below ``alpha``.  Smaller
        values demand stronger evidence against normality, hence give fewer splits and fewer
        clusters (the paper uses 0.0001).  Note that the thesis's ``sig_level`` is a confidence
        level, ``1 - alpha``, for which higher means fewer clusters.
    max_components : int or None, default None
        Upper bound on the number of clusters, ``>= 1``; ``None`` means no bound other than
        ``min_samples``.  When the bound would be exceeded, the clusters with the smallest
        p-values split first.
    min_samples : int, default 8
        Clusters with fewer points are never split, ``>= 8`` (below that the Anderson-Darling
        p-value is unreliable).
    rng : numpy.random.Generator or int
        Seed source for the initial k-means (an int is passed to ``np.random.default_rng``);
        the global numpy state is never used.  A fixed seed gives a deterministic result.

    Returns
    -------
    GMeansResult
        The number of clusters, the labels and the centres.

    Notes
    -----
    The normality test is done on a one-dimensional projection, so it is as cheap in
    ``D = 300`` as in ``D = 2``.  With far fewer points per cluster than dimensions, 2-means
    over-fits the noise and the projection looks bimodal even for one Gaussian cluster; use
    G-means on the leading principal components of such data.
    """
    X, budget = _check_inputs(X, significance, max_components, min_samples)
    rng = _check_rng(rng)
    from sklearn.cluster import KMeans

    seed = int(rng.integers(np.iinfo(np.int32).max))
    model = KMeans(n_clusters=1, n_init=1, random_state=seed).fit(X)
    centers, labels = model.cluster_centers_, model.labels_
    while True:
        split = _split_round(
            X, centers, labels, significance, budget - centers.shape[0], min_samples
        )
        if split.shape[0] == centers.shape[0]:
            break
        centers, labels = _kmeans(X, split)  # refine all centres (H&E step 2)
    return GMeansResult(n_components=centers.shape[0], labels=labels, centers=centers)
