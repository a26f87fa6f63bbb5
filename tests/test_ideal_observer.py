"""benchmarks/ideal_observer.py: the generator's own posterior, checked against the generator."""

import math

import numpy as np
import pytest
from conftest import benchmark_script

from mixip.family import FAMILY, _movement_clock, reaching_pair


@pytest.fixture(scope="module")
def ideal():
    with benchmark_script("ideal_observer") as module:
        yield module


def test_clock_enumeration_is_the_generators(ideal):
    """Every clock the generator can draw is enumerated, with probabilities summing to one."""
    settings = FAMILY["rest-start"][2]
    theta = ideal.clocks(settings)
    assert math.isclose(float(np.exp(theta["log_prior"]).sum()), 1.0, rel_tol=1e-12)
    gen = np.random.default_rng(0)
    seen = {(int(t), int(r0), int(r1)) for t, r0, r1 in
            zip(theta["T"], theta["rest0"], theta["rest1"], strict=True)}
    for _ in range(200):                       # the generator's own draws (family.py)
        n = int(gen.integers(100, 200, endpoint=True))
        r0 = int(gen.uniform(0.0, 0.3) * n)
        r1 = int(gen.uniform(0.0, 0.15) * n)
        assert (n, r0, r1) in seen


def test_movement_time_equals_the_generators_clock(ideal):
    gen = np.random.default_rng(1)
    rows = []
    for _ in range(50):
        n = int(gen.integers(60, 200))
        rows.append((n, int(gen.integers(0, 20)), int(gen.integers(0, 20)),
                     int(gen.integers(0, 30))))
    theta = {k: np.array([r[i] for r in rows]) for i, k in
             enumerate(("T", "rest0", "rest1", "pause"))}
    t = np.arange(250)
    u = ideal.movement_time(theta, t)
    for j, (n, r0, r1, pl) in enumerate(rows):
        np.testing.assert_allclose(u[j, :n], _movement_clock(n, r0, r1, pl), atol=1e-15)


def test_known_length_prediction_is_near_the_noise_floor(ideal):
    """With the length given and little noise, the posterior mean follows the follower."""
    settings = dict(FAMILY["narrow-speed"][2])
    traj = reaching_pair(1, rng=7, **settings)[0]
    obs = ideal.IdealObserver(settings, n_samples=128)
    n = int(0.5 * len(traj))
    rows = np.arange(n, len(traj))
    known = obs.predict(traj[:n, :6], rows, known_length=len(traj))
    unknown = obs.predict(traj[:n, :6], rows)
    err = lambda p: float(np.sqrt(np.mean((p - traj[n:, 6:]) ** 2)))   # noqa: E731
    # the follower's own sensor noise (0.01) and its unknown reaction delay remain
    assert err(known) < 0.03
    assert err(unknown) < 0.05
    assert abs(obs.phase - (n - 1) / (len(traj) - 1)) < 0.03
    assert obs.phase_std > 0.0


def test_run_scores_against_the_oracle(ideal):
    result = ideal.run(["few"], n_test=2, n_samples=64, say=lambda _msg: None)
    row = result["few"]
    for key in ("mixip known", "ideal known T", "ideal unknown"):
        assert len(row[key]) == 3 and all(v > 0 for v in row[key])
    assert len(row["phase_error_mean"]) == 3
