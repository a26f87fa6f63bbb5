import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mixip.plugins.resampling import (
    RESAMPLERS,
    effective_sample_size,
    multinomial_resample,
    residual_resample,
    stratified_resample,
    systematic_resample,
    wheel_resample,
)

SCHEMES = sorted(RESAMPLERS)
# n * w = [3, 2, 1.5, 1, 0.8, 0.7, 0.5, 0.3, 0.2, 0]: integer and fractional expected counts,
# a zero weight, and weights both above and below 1 / n.
WEIGHTS = np.array([0.3, 0.2, 0.15, 0.1, 0.08, 0.07, 0.05, 0.03, 0.02, 0.0])
# Rounding slack when comparing counts with floor/ceil of n * w computed here.
EPS = 1e-9

weight_vectors = arrays(
    float, st.integers(1, 40), elements=st.floats(0.0, 10.0, allow_subnormal=False)
).filter(lambda w: w.sum() > 0)


def counts(indices, n):
    return np.bincount(indices, minlength=n)


def test_registry_names():
    assert RESAMPLERS == {
        "systematic": systematic_resample,
        "stratified": stratified_resample,
        "multinomial": multinomial_resample,
        "residual": residual_resample,
        "wheel": wheel_resample,
    }


@pytest.mark.parametrize("scheme", SCHEMES)
def test_unbiased(scheme):
    # z-test on the mean count of every index over R independent resamplings.  With R = 4000 the
    # mean count is normal to a good approximation (CLT); |z| <= 5 has a false-alarm probability
    # of 6e-7 per index, < 1e-5 over the 10 indices x 5 schemes, and the seed is fixed anyway.
    # A deterministic count (zero sample variance, e.g. systematic with integer n * w_i or a
    # zero weight) must then match n * w_i up to rounding.
    resample = RESAMPLERS[scheme]
    rng = np.random.default_rng(2024)
    n, repeats = WEIGHTS.size, 4000
    draws = np.array([counts(resample(WEIGHTS, rng), n) for _ in range(repeats)])
    assert np.all(draws.sum(axis=1) == n)
    mean, sd = draws.mean(axis=0), draws.std(axis=0, ddof=1)
    assert np.all(np.abs(mean - n * WEIGHTS) <= 5 * sd / np.sqrt(repeats) + EPS)
    assert np.all(draws[:, -1] == 0)


@settings(max_examples=100, deadline=None)
@given(weights=weight_vectors, seed=st.integers(0, 2**32 - 1))
def test_copy_count_bounds(weights, seed):
    n = weights.size
    expected = n * weights / weights.sum()
    low, high = np.floor(expected - EPS), np.ceil(expected + EPS)
    rng = np.random.default_rng(seed)
    systematic = counts(systematic_resample(weights, rng), n)
    assert np.all((low <= systematic) & (systematic <= high))
    # One pointer per stratum: an arc of length w_i meets at most ceil(n w_i) + 1 strata and
    # contains at least floor(n w_i) - 1 whole ones.
    stratified = counts(stratified_resample(weights, rng), n)
    assert np.all((low - 1 <= stratified) & (stratified <= high + 1))
    residual = counts(residual_resample(weights, rng), n)
    assert np.all(residual >= low)
    for scheme in SCHEMES:
        indices = RESAMPLERS[scheme](weights, rng)
        assert indices.shape == (n,)
        assert np.issubdtype(indices.dtype, np.integer)
        assert np.all(weights[indices] > 0)


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize(
    "weights", [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.5, 0.5, 0.0], [0.0, 1e-300, 0.0]]
)
def test_zero_weights_are_never_selected(scheme, weights):
    rng = np.random.default_rng(0)
    weights = np.array(weights)
    for _ in range(200):
        assert np.all(weights[RESAMPLERS[scheme](weights, rng)] > 0)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_deterministic_with_seeded_generator(scheme):
    weights = np.random.default_rng(5).uniform(size=50)
    first = RESAMPLERS[scheme](weights, np.random.default_rng(11))
    second = RESAMPLERS[scheme](weights, np.random.default_rng(11))
    np.testing.assert_array_equal(first, second)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_unnormalised_weights_are_normalised(scheme):
    weights = np.random.default_rng(5).uniform(size=20)
    a = RESAMPLERS[scheme](weights, np.random.default_rng(3))
    b = RESAMPLERS[scheme](weights * 1e6, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)


def test_global_numpy_state_untouched():
    np.random.seed(1234)  # noqa: NPY002 - the legacy global state is what is checked
    before = np.random.get_state(legacy=False)  # noqa: NPY002
    rng = np.random.default_rng(0)
    for scheme in SCHEMES:
        RESAMPLERS[scheme](WEIGHTS, rng)
    effective_sample_size(WEIGHTS)
    after = np.random.get_state(legacy=False)  # noqa: NPY002
    np.testing.assert_array_equal(before["state"]["key"], after["state"]["key"])
    assert before["state"]["pos"] == after["state"]["pos"]
    assert before["has_gauss"] == after["has_gauss"]


def test_residual_with_integer_expected_counts_is_deterministic():
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    np.testing.assert_array_equal(residual_resample([0.5, 0.25, 0.25, 0.0], rng), [0, 0, 1, 2])
    assert rng.bit_generator.state == state


def test_effective_sample_size_bounds():
    assert effective_sample_size(np.ones(7)) == pytest.approx(7)
    assert effective_sample_size([0.0, 3.0, 0.0]) == pytest.approx(1)
    assert effective_sample_size([1.0, 1.0, 0.0, 0.0]) == pytest.approx(2)


@settings(max_examples=100, deadline=None)
@given(weights=weight_vectors)
def test_effective_sample_size_range(weights):
    ess = effective_sample_size(weights)
    assert 1 - 1e-9 <= ess <= weights.size + 1e-9


@pytest.mark.parametrize(
    ("weights", "message"),
    [
        (np.ones((2, 2)), r"weights must be a non-empty 1-D array, got shape \(2, 2\)"),
        (np.array([]), r"weights must be a non-empty 1-D array, got shape \(0,\)"),
        ([1.0, np.nan], "weights must contain only finite values"),
        ([1.0, np.inf], "weights must contain only finite values"),
        ([1.0, -0.5], "weights must be non-negative, got minimum -0.5"),
        ([0.0, 0.0], "weights must have a positive sum"),
    ],
)
@pytest.mark.parametrize("scheme", SCHEMES)
def test_weight_errors(scheme, weights, message):
    with pytest.raises(ValueError, match=message):
        RESAMPLERS[scheme](weights, np.random.default_rng(0))
    with pytest.raises(ValueError, match=message):
        effective_sample_size(weights)


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("rng", [None, 0, np.random.RandomState(0)])
def test_rng_must_be_a_generator(scheme, rng):
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator"):
        RESAMPLERS[scheme](WEIGHTS, rng)
