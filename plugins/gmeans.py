"""G-means: choose the number of k-means clusters by testing each cluster for normality.

Hamerly & Elkan (2003), "Learning the k in k-means", NIPS 16 (cited as Hamerly & Elkan in the
thesis, section 3.2.3).  Starting from one cluster, every cluster is split in two by 2-means;
the cluster's points are projected onto the line joining the two children's centres and the
Anderson-Darling test decides whether that projection is Gaussian.  A cluster whose projection
is not Gaussian is replaced by its two children, and k-means is run again on all centres; the
algorithm stops when no cluster splits.

One change to the paper makes the test valid in high dimension (``D`` comparable with or larger
than the cluster sizes, as for basis-weight vectors): each point is projected on the axis of the
children computed *without that point* (:func:`_leave_one_out_projection`).  With the paper's
in-sample projection, even one Gaussian blob in ``D = 200`` with 200 points is split into about
13 clusters.

This module imports only numpy (and mixip core) at import time; scikit-learn and
statsmodels are imported lazily.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral

import numpy as np

from mixip.validation import as_generator, check_n_jobs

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



def _kmeans(X: np.ndarray, centers: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Lloyd k-means started from ``centers``; return ``(centers, labels)``."""
    from sklearn.cluster import KMeans

    model = KMeans(n_clusters=centers.shape[0], init=centers, n_init=1, random_state=seed).fit(X)
    return model.cluster_centers_, model.labels_


def _split(points: np.ndarray, seed: int) -> np.ndarray | None:
    """Labels in ``{0, 1}`` of a 2-means split of a cluster, or ``None`` if it has no spread.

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
    _, labels = _kmeans(points, np.vstack([center + offset, center - offset]), seed)
    return labels


def _leave_one_out_projection(
    points: np.ndarray, labels: np.ndarray, children: np.ndarray
) -> np.ndarray | None:
    """Position of every point along the axis of the two children, the point left out.

    Hamerly & Elkan project ``x_i`` on ``v = c_1 - c_2`` (section 2, step 4).  Here ``v`` and
    the midpoint ``m`` of the children are recomputed without ``x_i`` (an exact rank-one
    downdate of its child's mean, ``O(n D)`` in all) and ``x'_i = <x_i - m, v> / ||v||^2``.  In
    low dimension this changes ``x'_i`` by ``O(1 / n)``; in high dimension it removes the pull
    ``||x_i - c||^2 / n_child ~ D sigma^2 / n_child`` of each point on its own child's centre,
    which otherwise dominates the projection and makes even one Gaussian look bimodal.
    Returns ``None`` when a child has fewer than 2 points.
    """
    sizes = np.bincount(labels, minlength=2)
    if sizes.min() < 2:
        return None
    downdate = (points - children[labels]) / (sizes[labels] - 1)[:, None]
    sign = np.where(labels == 0, 1.0, -1.0)[:, None]
    axes = (children[0] - children[1]) - sign * downdate  # c_1 - c_2 without x_i
    midpoints = children.mean(axis=0) - 0.5 * downdate
    return np.einsum("nd,nd->n", points - midpoints, axes) / np.einsum("nd,nd->n", axes, axes)


def _test_cluster(points: np.ndarray, seed: int) -> tuple[float, np.ndarray]:
    """Anderson-Darling p-value of a cluster's 2-means projection, and the two children.

    The projection (:func:`_leave_one_out_projection`) is standardised to zero mean and unit
    variance (Hamerly & Elkan 2003, section 2, step 4) and tested with
    ``statsmodels.stats.diagnostic.normal_ad``.  A cluster that cannot be split into two
    children of at least 2 points, or whose projection has no spread, gives a p-value of 1.

    Returns
    -------
    p_value : float
        Probability of an Anderson-Darling statistic at least as large under normality.
    children : ndarray, shape (2, n_features)
        Means of the two 2-means children (meaningful only when ``p_value < 1``).
    """
    from statsmodels.stats.diagnostic import normal_ad

    labels = _split(points, seed)
    if labels is None:
        return 1.0, np.vstack([points[0], points[0]])
    children = np.vstack([points[labels == child].mean(axis=0) for child in (0, 1)])
    projected = _leave_one_out_projection(points, labels, children)
    if projected is None or projected.std() == 0.0:
        return 1.0, children
    standardised = (projected - projected.mean()) / projected.std(ddof=1)
    with np.errstate(divide="ignore"):  # log(0) for extreme outliers: statistic inf, p-value 0
        _, p_value = normal_ad(standardised)
    return float(p_value), children


def _split_round(
    X: np.ndarray,
    centers: np.ndarray,
    labels: np.ndarray,
    significance: float,
    budget: int,
    min_samples: int,
    seed: int,
    n_jobs: int | None,
) -> np.ndarray:
    """Replace the non-Gaussian clusters by their two children, most significant first.

    At most ``budget`` clusters split.  Clusters with fewer than ``min_samples`` points are kept.
    The clusters are tested independently, through joblib when there are several and
    ``n_jobs`` asks for it (each test is deterministic, so the result is the same).
    """
    rows = [centers[k : k + 1] for k in range(centers.shape[0])]
    tested = [k for k in range(centers.shape[0]) if np.count_nonzero(labels == k) >= min_samples]
    if len(tested) > 1 and n_jobs != 1:
        from joblib import Parallel, delayed

        outcomes = Parallel(n_jobs=n_jobs)(
            delayed(_test_cluster)(X[labels == k], seed) for k in tested)
    else:
        outcomes = [_test_cluster(X[labels == k], seed) for k in tested]
    candidates = []
    for k, (p_value, children) in zip(tested, outcomes, strict=True):
        if p_value < significance:  # normality rejected: split the cluster
            candidates.append((p_value, k, children))
    candidates.sort(key=lambda candidate: candidate[:2])
    for _, k, children in candidates[:budget]:
        rows[k] = children
    return np.vstack(rows)


def gmeans(
    X: np.ndarray,
    *,
    significance: float = 0.0001,
    max_components: int | None = None,
    min_samples: int = 8,
    rng: np.random.Generator | int,
    n_jobs: int | None = 1,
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
        Source of the ``random_state`` passed to scikit-learn's ``KMeans`` (an int is passed to
        ``np.random.default_rng``); the global numpy state is never used.  Every k-means run is
        started from given centres (the principal-axis split), so the result is deterministic.
    n_jobs : int or None, default 1
        Parallel jobs (joblib) of the clusters' normality tests within a round: ``None``
        defers to ``joblib.parallel_config`` (a Dask cluster under
        ``parallel_config(backend="dask")``), ``-1`` uses every core. The result does not
        depend on it.

    Returns
    -------
    GMeansResult
        The number of clusters, the labels and the centres.

    Notes
    -----
    Each round costs one SVD and one 2-means per cluster plus one k-means on all centres; the
    normality test itself is one-dimensional.  G-means never merges clusters: when an early
    2-means cut runs through a blob, its two halves can survive as two clusters (seen with 5
    blobs crowded in ``D = 2``).
    """
    X, budget = _check_inputs(X, significance, max_components, min_samples)
    n_jobs = check_n_jobs(n_jobs)
    seed = int(as_generator(rng, allow_none=False).integers(np.iinfo(np.int32).max))
    centers = X.mean(axis=0, keepdims=True)  # k-means with k = 1 (H&E step 1)
    labels = np.zeros(X.shape[0], dtype=int)
    while True:
        split = _split_round(
            X, centers, labels, significance, budget - centers.shape[0], min_samples, seed,
            n_jobs,
        )
        if split.shape[0] == centers.shape[0]:
            break
        centers, labels = _kmeans(X, split, seed)  # refine all centres (H&E step 2)
    return GMeansResult(n_components=centers.shape[0], labels=labels, centers=centers)
