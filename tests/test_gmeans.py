import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from mixip.plugins.gmeans import GMeansResult, gmeans


def separated_blobs(rng, K, D, n_per_blob, separation=10.0):
    """K unit-variance Gaussian blobs whose centres are at least `separation` apart."""
    scale = separation * max(1.0, np.sqrt(K / D))
    while True:
        centres = rng.normal(size=(K, D)) * scale / np.sqrt(D)
        distances = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
        if K == 1 or distances[np.triu_indices(K, 1)].min() >= separation:
            break
    X = np.vstack([c + rng.normal(size=(n_per_blob, D)) for c in centres])
    return X, np.repeat(np.arange(K), n_per_blob)


@pytest.mark.parametrize("D", [2, 30, 200])
@pytest.mark.parametrize("K", [1, 2, 3, 4, 5])
def test_finds_true_k(D, K):
    hits = 0
    for seed in range(10):
        rng = np.random.default_rng(1000 * D + seed)
        X, truth = separated_blobs(rng, K, D, 30)
        result = gmeans(X, rng=rng)
        if result.n_components == K:
            hits += 1
            assert adjusted_rand_score(truth, result.labels) == 1.0
    assert hits >= 9


@pytest.mark.parametrize(("n", "D"), [(500, 2), (40, 90), (200, 240)])
def test_one_anisotropic_gaussian_is_one_cluster(n, D):
    rng = np.random.default_rng(D)
    scales = np.geomspace(5.0, 0.1, D)  # elongated, like basis-weight vectors
    rotation = np.linalg.qr(rng.normal(size=(D, D)))[0]
    X = (rng.normal(size=(n, D)) * scales) @ rotation.T + 3.0
    result = gmeans(X, rng=0)
    assert result.n_components == 1
    np.testing.assert_array_equal(result.labels, 0)
    np.testing.assert_allclose(result.centers, X.mean(axis=0, keepdims=True))


def test_result_fields_and_determinism():
    rng = np.random.default_rng(3)
    X, _ = separated_blobs(rng, 3, 10, 40)
    first = gmeans(X, rng=7)
    second = gmeans(X, rng=np.random.default_rng(7))
    assert isinstance(first, GMeansResult)
    assert first.centers.shape == (3, 10)
    assert first.labels.shape == (120,)
    np.testing.assert_array_equal(first.labels, second.labels)
    np.testing.assert_array_equal(first.centers, second.centers)


def test_max_components_and_min_samples_limit_the_splits():
    rng = np.random.default_rng(4)
    X, _ = separated_blobs(rng, 4, 5, 30)
    assert gmeans(X, rng=0).n_components == 4
    assert gmeans(X, max_components=2, rng=0).n_components == 2
    assert gmeans(X, max_components=1, rng=0).n_components == 1
    assert gmeans(X, min_samples=121, rng=0).n_components == 1


def test_smaller_significance_gives_fewer_clusters():
    # Two overlapping blobs: a loose test splits them, a strict one does not.
    rng = np.random.default_rng(5)
    X = np.vstack([rng.normal(size=(200, 2)), rng.normal(size=(200, 2)) + [2.5, 0.0]])
    counts = [gmeans(X, significance=a, rng=0).n_components for a in (0.5, 1e-3, 1e-12)]
    assert counts == sorted(counts, reverse=True)
    assert counts[0] >= 2
    assert counts[-1] == 1


X10 = np.random.default_rng(0).normal(size=(10, 3))


@pytest.mark.parametrize(
    ("X", "kwargs", "message"),
    [
        (X10, {"significance": 0.0}, "significance must satisfy 0 < significance < 1, got 0.0"),
        (X10, {"significance": 1.0}, "significance must satisfy 0 < significance < 1, got 1.0"),
        (X10, {"significance": -0.1}, "significance must satisfy 0 < significance < 1, got -0.1"),
        (X10, {"max_components": 0}, "max_components must be None or an integer >= 1, got 0"),
        (X10, {"max_components": 2.5}, "max_components must be None or an integer >= 1, got 2.5"),
        (X10, {"min_samples": 3}, "min_samples must be an integer >= 8, got 3"),
        (X10, {"rng": None}, "rng must be a numpy.random.Generator or an int seed, got None"),
        (
            np.zeros(4),
            {},
            r"X must be a finite 2-D array of shape \(n_samples, n_features\), got shape \(4,\)",
        ),
        (np.full((10, 3), np.nan), {}, "X contains NaN or inf"),
    ],
)
def test_invalid_parameters(X, kwargs, message):
    with pytest.raises(ValueError, match=message):
        gmeans(X, **({"rng": 0} | kwargs))
