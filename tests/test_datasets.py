"""Tests of the synthetic benchmark generators in :mod:`mixip.datasets`."""

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mixip import datasets
from mixip.datasets import SyntheticInteraction, synthetic_bucket_brigade, synthetic_handover

FAST = settings(max_examples=25, deadline=None)
CENTRE = np.asarray(datasets._WORKSPACE_CENTRE)
LATERAL = np.array([0.0, datasets._BRIGADE_SPACING, 0.0])


def brigade_origin(agent: int) -> np.ndarray:
    return CENTRE + (agent - 0.5) * LATERAL


def agent_block(traj: np.ndarray, agent: int, dofs: int) -> np.ndarray:
    return traj[:, agent * dofs : (agent + 1) * dofs]


# ----------------------------------------------------------------------------- shapes


@FAST
@given(
    n_demos=st.integers(2, 12),
    n_tasks=st.integers(1, 4),
    dofs=st.integers(1, 8),
    min_length=st.integers(2, 60),
    extra=st.integers(0, 40),
    seed=st.integers(0, 2**32 - 1),
)
def test_handover_shapes(n_demos, n_tasks, dofs, min_length, extra, seed):
    n_tasks = min(n_tasks, n_demos)
    max_length = min_length + extra
    data = synthetic_handover(
        n_demos, n_tasks=n_tasks, dofs=dofs, min_length=min_length, max_length=max_length, rng=seed
    )
    assert isinstance(data, SyntheticInteraction)
    assert len(data) == n_demos
    assert data.agents == (("leader", dofs), ("follower", dofs))
    for traj in data.trajectories:
        assert traj.dtype == np.float64
        assert traj.ndim == 2 and traj.shape[1] == 2 * dofs
        assert min_length <= traj.shape[0] <= max_length
        assert np.all(np.isfinite(traj))
    assert data.labels.shape == (n_demos,)
    assert np.issubdtype(data.labels.dtype, np.integer)
    assert set(data.labels.tolist()) == set(range(n_tasks))
    assert data.interaction_points.shape == (n_demos, 3)
    assert data.handover_points.shape == (n_demos, 1, 3)
    np.testing.assert_array_equal(data.handover_points[:, 0], data.interaction_points)
    assert data.noise_std == 0.01


@FAST
@given(
    n_demos=st.integers(2, 8),
    n_agents=st.integers(2, 6),
    dofs=st.integers(1, 7),
    seed=st.integers(0, 2**32 - 1),
)
def test_bucket_brigade_shapes(n_demos, n_agents, dofs, seed):
    data = synthetic_bucket_brigade(
        n_demos, n_agents=n_agents, dofs=dofs, min_length=30, max_length=80, rng=seed
    )
    assert len(data) == n_demos
    assert data.agents == tuple((f"agent{a}", dofs) for a in range(n_agents))
    assert sum(d for _, d in data.agents) == n_agents * dofs
    for traj in data.trajectories:
        assert traj.shape[1] == n_agents * dofs
        assert 30 <= traj.shape[0] <= 80
    np.testing.assert_array_equal(data.labels, np.zeros(n_demos, dtype=int))
    assert data.interaction_points.shape == (n_demos, 3)
    assert data.handover_points.shape == (n_demos, n_agents - 1, 3)
    np.testing.assert_array_equal(data.handover_points[:, 0], data.interaction_points)


def test_lengths_cover_the_range():
    data = synthetic_handover(200, min_length=10, max_length=14, rng=5)
    lengths = {t.shape[0] for t in data.trajectories}
    assert lengths == {10, 11, 12, 13, 14}
    fixed = synthetic_handover(5, min_length=37, max_length=37)
    assert {t.shape[0] for t in fixed.trajectories} == {37}


@pytest.mark.parametrize(
    "make",
    [
        lambda: synthetic_handover(100),
        lambda: synthetic_handover(100, n_tasks=6, dofs=7, noise_std=0.02, time_warp=0.9),
        lambda: synthetic_bucket_brigade(100, n_agents=5),
    ],
)
def test_joint_ranges_are_realistic(make):
    data = make()
    stacked = np.vstack(data.trajectories)
    assert np.abs(stacked).max() < 2.5
    # The movements are not trivial either.
    assert np.ptp(stacked, axis=0).min() > 0.05


def test_fast():
    synthetic_handover(50)  # warm the cache of the fixed model
    synthetic_bucket_brigade(50)
    for make in (synthetic_handover, synthetic_bucket_brigade):
        best = min(_timed(make) for _ in range(3))
        assert best < 0.1


def _timed(make) -> float:
    start = time.perf_counter()
    make(50, rng=1)
    return time.perf_counter() - start


# ----------------------------------------------------------------------------- randomness


@pytest.mark.parametrize("make", [synthetic_handover, synthetic_bucket_brigade])
def test_deterministic_given_seed(make):
    a, b = make(10, rng=123), make(10, rng=123)
    for x, y in zip(a.trajectories, b.trajectories, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.interaction_points, b.interaction_points)
    np.testing.assert_array_equal(a.labels, b.labels)
    c = make(10, rng=np.random.default_rng(123))
    for x, y in zip(a.trajectories, c.trajectories, strict=True):
        np.testing.assert_array_equal(x, y)
    # Default seed is fixed too.
    np.testing.assert_array_equal(make(3).trajectories[0], make(3, rng=0).trajectories[0])


@pytest.mark.parametrize("make", [synthetic_handover, synthetic_bucket_brigade])
def test_different_seeds_differ(make):
    a, b = make(10, rng=1), make(10, rng=2)
    assert not np.allclose(a.interaction_points, b.interaction_points)
    gen = np.random.default_rng(7)
    first, second = make(5, rng=gen), make(5, rng=gen)  # a Generator is advanced
    assert not np.allclose(first.interaction_points, second.interaction_points)
    assert len(make(4, rng=None)) == 4


@pytest.mark.parametrize("make", [synthetic_handover, synthetic_bucket_brigade])
def test_global_random_state_untouched(make):
    np.random.seed(99)  # noqa: NPY002
    state = np.random.get_state()  # noqa: NPY002
    make(5, rng=None)
    after = np.random.get_state()  # noqa: NPY002
    assert state[0] == after[0]
    np.testing.assert_array_equal(state[1], after[1])
    assert state[2:] == after[2:]


def test_noise_is_added_on_top_of_the_same_clean_signal():
    clean = synthetic_handover(40, noise_std=0.0, rng=3)
    noisy = synthetic_handover(40, noise_std=0.05, rng=3)
    assert noisy.noise_std == 0.05 and clean.noise_std == 0.0
    residual = np.vstack(noisy.trajectories) - np.vstack(clean.trajectories)
    assert residual.std() == pytest.approx(0.05, rel=0.05)
    assert abs(residual.mean()) < 0.005
    # i.i.d.: successive samples are uncorrelated.
    r = residual[:, 0]
    assert abs(np.corrcoef(r[:-1], r[1:])[0, 1]) < 0.05


# ----------------------------------------------------------------------------- tasks


@pytest.mark.parametrize("n_tasks", [2, 3, 5, 8])
def test_tasks_are_balanced_and_well_separated(n_tasks):
    data = synthetic_handover(40 * n_tasks, n_tasks=n_tasks, rng=n_tasks)
    counts = np.bincount(data.labels, minlength=n_tasks)
    assert counts.size == n_tasks and counts.min() == counts.max() == 40
    points = data.interaction_points
    centres = np.array([points[data.labels == k].mean(axis=0) for k in range(n_tasks)])
    spread = max(
        np.linalg.norm(points[data.labels == k] - centres[k], axis=1).max() for k in range(n_tasks)
    )
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    min_gap = gaps[~np.eye(n_tasks, dtype=bool)].min()
    assert min_gap > 3 * spread
    # Tasks are also distinct in joint space.
    finals = np.array([t[-1, :6] for t in data.trajectories])
    joint_centres = np.array([finals[data.labels == k].mean(axis=0) for k in range(n_tasks)])
    joint_gaps = np.linalg.norm(joint_centres[:, None] - joint_centres[None], axis=-1)
    assert joint_gaps[~np.eye(n_tasks, dtype=bool)].min() > 0.1


def test_labels_are_shuffled():
    labels = synthetic_handover(60, n_tasks=3, rng=0).labels
    assert not np.array_equal(labels, np.sort(labels))


# ----------------------------------------------------------------------------- clean signal


@FAST
@given(
    seed=st.integers(0, 2**32 - 1),
    dofs=st.integers(1, 7),
    n_tasks=st.integers(1, 3),
    time_warp=st.floats(0.0, 0.95),
    max_delay=st.floats(0.0, 0.5),
)
def test_noise_free_handover_starts_at_rest_ends_at_targets_and_is_smooth(
    seed, dofs, n_tasks, time_warp, max_delay
):
    data = synthetic_handover(
        6,
        n_tasks=n_tasks,
        dofs=dofs,
        noise_std=0.0,
        time_warp=time_warp,
        max_delay=max_delay,
        rng=seed,
    )
    for agent in (0, 1):
        rest = datasets._rest_pose(agent, dofs)
        targets = datasets._joint_targets(data.interaction_points, agent, dofs, CENTRE)
        for n, traj in enumerate(data.trajectories):
            q = agent_block(traj, agent, dofs)
            assert np.abs(q[0] - rest).max() < 5 * datasets._REST_JITTER_STD
            np.testing.assert_allclose(q[-1], targets[n], rtol=0, atol=1e-12)
            steps = traj.shape[0] - 1
            # Bounded second differences: |d2q/dt2| <= C on normalised time.
            assert np.abs(np.diff(q, 2, axis=0)).max() * steps**2 < 100
            # Zero velocity at both ends.
            assert np.abs(q[1] - q[0]).max() * steps < 0.05
            assert np.abs(q[-1] - q[-2]).max() * steps < 0.05


def test_noise_makes_trajectories_rough():
    noisy = synthetic_handover(5, noise_std=0.01, rng=0)
    traj = noisy.trajectories[0]
    assert np.abs(np.diff(traj, 2, axis=0)).max() * (traj.shape[0] - 1) ** 2 > 100


@FAST
@given(
    strength=st.floats(0.0, 0.999),
    u=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
    n=st.integers(2, 400),
)
def test_time_warp_is_strictly_monotone_and_fixes_the_ends(strength, u, n):
    c1, c2 = strength * u[0], strength * u[1]
    t = np.linspace(0.0, 1.0, n)
    z = datasets._time_warp(t, c1, c2)
    assert z[0] == 0.0 and z[-1] == 1.0
    assert np.all(np.diff(z) > 0)


def test_time_warp_varies_and_zero_strength_is_identity():
    t = np.linspace(0, 1, 101)
    np.testing.assert_array_equal(datasets._time_warp(t, 0.0, 0.0), t)
    # Without warp and delay, the leader follows the exact minimum-jerk profile.
    data = synthetic_handover(3, dofs=2, noise_std=0.0, time_warp=0.0, max_delay=0.0, rng=4)
    for traj in data.trajectories:
        q = traj[:, :2]
        u = np.linspace(0, 1, traj.shape[0])
        s = 10 * u**3 - 15 * u**4 + 6 * u**5
        np.testing.assert_allclose(q, q[0] + np.outer(s, q[-1] - q[0]), atol=1e-12)


@FAST
@given(seed=st.integers(0, 2**32 - 1), time_warp=st.floats(0.0, 0.99))
def test_noise_free_leader_joints_are_monotone(seed, time_warp):
    data = synthetic_handover(4, noise_std=0.0, time_warp=time_warp, rng=seed)
    for traj in data.trajectories:
        q = traj[:, :6]
        direction = np.sign(q[-1] - q[0])
        assert np.all(np.diff(q, axis=0) * direction >= -1e-12)


def test_warp_changes_timing():
    data = synthetic_handover(30, dofs=1, noise_std=0.0, time_warp=0.9, max_delay=0.0, rng=2)
    halfway = []
    for traj in data.trajectories:
        q = traj[:, 0]
        progress = (q - q[0]) / (q[-1] - q[0])
        halfway.append(np.argmax(progress >= 0.5) / (len(q) - 1))
    assert np.ptp(halfway) > 0.05


def test_follower_reacts_with_a_delay():
    data = synthetic_handover(40, noise_std=0.0, time_warp=0.0, max_delay=0.4, rng=8)
    onsets = []
    for traj in data.trajectories:
        moved = np.abs(traj - traj[0]) > 1e-9
        leader = np.argmax(moved[:, :6].any(axis=1))
        follower = np.argmax(moved[:, 6:].any(axis=1))
        assert leader == 1
        assert follower >= leader
        onsets.append(follower / (traj.shape[0] - 1))
    assert 0.0 <= min(onsets) and max(onsets) <= 0.41
    assert np.ptp(onsets) > 0.2
    none = synthetic_handover(5, noise_std=0.0, max_delay=0.0, rng=8)
    for traj in none.trajectories:
        assert np.abs(traj[1, 6:] - traj[0, 6:]).max() > 0


# ----------------------------------------------------------------------------- fixed maps


def test_follower_final_pose_is_a_deterministic_function_of_the_point():
    dofs = 6
    a = synthetic_handover(30, dofs=dofs, noise_std=0.0, rng=10)
    b = synthetic_handover(30, n_tasks=3, dofs=dofs, noise_std=0.0, rng=11)
    for data in (a, b):  # the same fixed map in every call
        finals = np.array([t[-1] for t in data.trajectories])
        for agent in (0, 1):
            expected = datasets._joint_targets(data.interaction_points, agent, dofs, CENTRE)
            np.testing.assert_allclose(finals[:, agent * dofs : (agent + 1) * dofs], expected)
    point = a.interaction_points[:1]
    # Same point -> same targets, and the maps differ between agents.
    np.testing.assert_array_equal(
        datasets._joint_targets(point, 1, dofs, CENTRE),
        datasets._joint_targets(point.copy(), 1, dofs, CENTRE),
    )
    assert not np.allclose(
        datasets._joint_targets(point, 0, dofs, CENTRE),
        datasets._joint_targets(point, 1, dofs, CENTRE),
    )
    # Nested dofs: a 7-dof agent's first 6 joints are the 6-dof agent's joints.
    np.testing.assert_array_equal(
        datasets._joint_targets(point, 1, 7, CENTRE)[:, :6],
        datasets._joint_targets(point, 1, 6, CENTRE),
    )


def test_follower_is_predictable_from_leader_and_map_is_nonlinear():
    data = synthetic_handover(400, noise_std=0.0, rng=12)
    finals = np.array([t[-1] for t in data.trajectories])
    leader, follower = finals[:, :6], finals[:, 6:]
    # Nearest neighbour in leader space predicts the follower (deterministic, continuous).
    train, test = slice(0, 300), slice(300, 400)
    dist = np.linalg.norm(leader[test, None] - leader[None, train], axis=-1)
    nearest = follower[train][dist.argmin(axis=1)]
    nn_error = np.abs(nearest - follower[test]).mean()
    assert nn_error < 0.2 * follower.std(axis=0).mean()
    # ... but not exactly linearly: a linear fit leaves a clear residual.
    design = np.c_[leader, np.ones(len(leader))]
    coef = np.linalg.lstsq(design, follower, rcond=None)[0]
    residual = follower - design @ coef
    assert residual.std() > 1e-3
    points = np.c_[data.interaction_points, np.ones(400)]
    coef = np.linalg.lstsq(points, follower, rcond=None)[0]
    nonlinear_fraction = (follower - points @ coef).var(axis=0) / follower.var(axis=0)
    assert nonlinear_fraction.mean() > 0.01


# ----------------------------------------------------------------------------- bucket brigade


@pytest.mark.parametrize("n_agents", [2, 3, 4, 6])
def test_brigade_handovers_meet_at_the_same_point(n_agents):
    dofs = 5
    n_handovers = n_agents - 1
    length = 40 * n_handovers + 1  # slot boundaries fall exactly on samples
    data = synthetic_bucket_brigade(
        8,
        n_agents=n_agents,
        dofs=dofs,
        min_length=length,
        max_length=length,
        noise_std=0.0,
        time_warp=0.0,
        rng=n_agents,
    )
    for n, traj in enumerate(data.trajectories):
        for a in range(n_agents):
            q = agent_block(traj, a, dofs)
            rest = datasets._rest_pose(a, dofs)
            assert np.abs(q[0] - rest).max() < 5 * datasets._REST_JITTER_STD
            targets = datasets._joint_targets(data.handover_points[n], a, dofs, brigade_origin(a))
            if a > 0:  # receives at the end of slot a - 1
                np.testing.assert_allclose(q[40 * a], targets[a - 1], atol=1e-9)
            if a < n_handovers:  # gives at the end of slot a
                np.testing.assert_allclose(q[40 * (a + 1)], targets[a], atol=1e-9)
            final = targets[min(a, n_handovers - 1)]
            np.testing.assert_allclose(q[-1], final, atol=1e-12)
            # Smooth (C2 minimum-jerk segments).
            assert np.abs(np.diff(q, 2, axis=0)).max() * (length - 1) ** 2 < 100 * n_handovers**2


def test_brigade_agents_move_in_turn():
    data = synthetic_bucket_brigade(
        10, n_agents=4, noise_std=0.0, time_warp=0.0, max_delay=0.3, rng=1
    )
    for traj in data.trajectories:
        steps = traj.shape[0] - 1
        moved = np.abs(traj - traj[0]) > 1e-9
        onsets = [np.argmax(moved[:, 6 * a : 6 * (a + 1)].any(axis=1)) / steps for a in range(4)]
        assert onsets == sorted(onsets)
        # Agent a starts during slot a - 1 (after the delay) and agent 0 stops after slot 0.
        for a in range(1, 4):
            # (up to 3 samples late: the first samples of a minimum-jerk move are tiny)
            assert (a - 1) / 3 <= onsets[a] <= (a - 1 + 0.3) / 3 + 3 / steps
        later = traj[int(np.ceil(steps / 3)) + 1 :, :6]
        np.testing.assert_allclose(later, later[-1:].repeat(len(later), axis=0), atol=1e-12)


def test_brigade_chain_is_correlated():
    n_agents = 4
    data = synthetic_bucket_brigade(400, n_agents=n_agents, noise_std=0.0, rng=3)
    offsets = data.handover_points - (CENTRE + np.arange(n_agents - 1)[:, None] * LATERAL)
    for k in range(n_agents - 2):
        for axis in range(3):
            r = np.corrcoef(offsets[:, k, axis], offsets[:, k + 1, axis])[0, 1]
            assert r > 0.6
    # Each agent's final pose is linearly predictable from its predecessor's to a good extent.
    finals = np.array([t[-1] for t in data.trajectories])
    for a in range(n_agents - 1):
        x = np.c_[finals[:, 6 * a : 6 * (a + 1)], np.ones(len(finals))]
        y = finals[:, 6 * (a + 1) : 6 * (a + 2)]
        coef = np.linalg.lstsq(x, y, rcond=None)[0]
        r2 = 1 - (y - x @ coef).var(axis=0).sum() / y.var(axis=0).sum()
        assert r2 > 0.4


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_demos": 1}, "n_demos must be an integer >= 2, got 1"),
        ({"n_demos": 2.5}, r"n_demos must be an integer >= 2, got 2\.5"),
        ({"n_demos": True}, "n_demos must be an integer >= 2, got True"),
        ({"dofs": 0}, "dofs must be an integer >= 1, got 0"),
        ({"min_length": 1}, "min_length must be an integer >= 2, got 1"),
        ({"max_length": "10"}, "max_length must be an integer >= 2, got '10'"),
        ({"min_length": 200, "max_length": 100}, "min_length must be <= max_length, got 200 > 100"),
        ({"noise_std": -0.1}, r"noise_std must be a finite float >= 0, got -0\.1"),
        ({"noise_std": float("nan")}, "noise_std must be a finite float >= 0, got nan"),
        ({"time_warp": 1.0}, r"time_warp must be a float in \[0, 1\), got 1\.0"),
        ({"time_warp": -0.2}, r"time_warp must be a float in \[0, 1\), got -0\.2"),
        ({"max_delay": 1.5}, r"max_delay must be a float in \[0, 1\), got 1\.5"),
        ({"rng": -1}, "rng must be None, a non-negative integer seed or a numpy.random.Generator"),
        ({"rng": "seed"}, "rng must be None, a non-negative integer seed"),
    ],
)
@pytest.mark.parametrize("make", [synthetic_handover, synthetic_bucket_brigade])
def test_invalid_common_arguments(make, kwargs, message):
    with pytest.raises(ValueError, match=message):
        make(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_tasks": 0}, "n_tasks must be an integer >= 1, got 0"),
        ({"n_demos": 5, "n_tasks": 10}, "n_tasks must be <= n_demos .*got n_tasks=10 > n_demos=5"),
    ],
)
def test_invalid_handover_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        synthetic_handover(**kwargs)


@pytest.mark.parametrize("n_agents", [1, 0, 2.0])
def test_invalid_n_agents(n_agents):
    with pytest.raises(ValueError, match=f"n_agents must be an integer >= 2, got {n_agents}"):
        synthetic_bucket_brigade(n_agents=n_agents)


def test_numpy_integers_are_accepted():
    data = synthetic_handover(np.int64(4), dofs=np.int32(3), rng=np.uint8(2))
    assert len(data) == 4 and data.agents[0] == ("leader", 3)
    data = synthetic_bucket_brigade(4, n_agents=np.int64(3), noise_std=np.float32(0.0))
    assert len(data.agents) == 3
