"""mixip's sequential update against filterpy's Kalman filter, the field's reference code.

filterpy's ``KalmanFilter.update`` works on the dense ``H`` over every weight and keeps the
covariance in Joseph form; mixip's block-sparse update (eq. 3.17-3.19) must give the same
posterior and the same log likelihood of the reading.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mixip.gaussian import BlockPosterior

kalman = pytest.importorskip("filterpy.kalman")


def _dense_h(phi: np.ndarray, p: int) -> np.ndarray:
    n = phi.size
    h = np.zeros((p, p * n))
    for d in range(p):
        h[d, d * n:(d + 1) * n] = phi
    return h


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), p=st.integers(1, 4), n=st.integers(2, 7),
       steps=st.integers(1, 6), alpha=st.floats(1e-4, 1.0))
def test_sequential_updates_equal_filterpy(seed, p, n, steps, alpha):
    rng = np.random.default_rng(seed)
    m = p * n
    a = rng.standard_normal((m, m))
    cov = a @ a.T / m + 0.1 * np.eye(m)
    mean = rng.standard_normal(m)
    post = BlockPosterior(mean[None].copy(), cov[None].copy(), np.zeros(1), p)
    kf = kalman.KalmanFilter(dim_x=m, dim_z=p)
    kf.x, kf.P, kf.R = mean.copy(), cov.copy(), alpha * np.eye(p)
    total = 0.0
    for _ in range(steps):
        phi = rng.random(n)
        z = rng.standard_normal(p)
        post = post.condition_reading(phi, z, alpha)
        kf.H = _dense_h(phi, p)
        kf.update(z)
        total += kf.log_likelihood
        np.testing.assert_allclose(post.means[0], kf.x, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(post.covs[0], kf.P, rtol=1e-8, atol=1e-10)
    assert post.log_weights[0] == pytest.approx(total, rel=1e-9, abs=1e-9)
