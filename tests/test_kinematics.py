"""Arm kinematics of the scenes: forward, closed-form and damped least-squares inverse,
minimum-jerk paths, and the TCP position and yaw as an arm's DOFs (task space)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mixip.simulators.kinematics import ArmKinematics, JointPath, minimum_jerk, pose
from mixip.simulators.task_space import TopDownTCP, top_down

ARM = ArmKinematics("ur10", pose([0.8, 0.0, 0.75]), 0.06)
#: the handover taker's configuration at its nominal handover pose (TCP down, yaw pi)
NOMINAL = ARM.inverse(top_down(np.array([0.32, 0.0, 0.98]), math.pi),
                      np.array([math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2,
                                -math.pi / 2, -math.pi / 2]))


def test_top_down_is_a_rotation_pointing_down_with_its_x_axis_at_the_yaw():
    frame = top_down(np.array([0.1, 0.2, 0.3]), 0.7)
    rotation = frame[:3, :3]
    assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-15)
    assert np.array_equal(rotation[:, 2], [0.0, 0.0, -1.0])
    assert np.allclose(rotation[:, 0], [math.cos(0.7), math.sin(0.7), 0.0], atol=1e-16)
    assert np.array_equal(frame[:3, 3], [0.1, 0.2, 0.3])


@settings(max_examples=25, deadline=None)
@given(st.floats(-0.06, 0.06), st.floats(-0.06, 0.06), st.floats(-0.06, 0.06),
       st.floats(-0.3, 0.3))
def test_commanded_values_are_reached_and_read_back(dx, dy, dz, dyaw):
    # a command a few centimetres from the current pose: the joints put the TCP there
    tcp = TopDownTCP(ARM, math.pi)
    here = tcp.values(NOMINAL)
    target = here + [dx, dy, dz, dyaw]
    q = tcp.joints(target, NOMINAL)
    assert np.allclose(tcp.values(q), target, atol=1e-9)
    frame = ARM.tcp(q)
    assert np.allclose(frame[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)


def test_yaw_is_unwrapped_along_a_movement():
    # the TCP turns about the vertical through more than pi: the yaw read with keep=True
    # follows it continuously, past the atan2 cut at +-pi
    tcp = TopDownTCP(ARM, math.pi)
    q = NOMINAL.copy()
    yaws = []
    for _ in range(40):
        q = q.copy()
        q[5] += 0.1                       # the last wrist joint turns the TCP about z
        yaws.append(tcp.values(q, keep=True)[3])
    assert np.allclose(np.diff(yaws), -0.1, atol=1e-9)    # z points down: yaw turns back
    assert yaws[-1] < 0.0 < math.pi < yaws[0] + 0.2
    # without keep, the state stays; reset goes back to the home yaw
    before = tcp.last_yaw
    tcp.values(NOMINAL)
    assert tcp.last_yaw == before
    tcp.reset()
    assert tcp.last_yaw == math.pi


def test_state_is_the_values_and_their_rates():
    tcp = TopDownTCP(ARM, math.pi)
    qd = np.array([0.3, -0.2, 0.1, 0.4, -0.5, 0.2])
    h = 1e-6
    numeric = (tcp.values(NOMINAL + h * qd) - tcp.values(NOMINAL - h * qd)) / (2 * h)
    values, rates = tcp.state(NOMINAL, qd)
    assert np.array_equal(values, tcp.values(NOMINAL))
    assert np.allclose(rates, numeric, atol=1e-6)
    twist = ARM.jacobian(NOMINAL) @ qd                  # the geometric Jacobian's rows
    np.testing.assert_allclose(rates, twist[[0, 1, 2, 5]], rtol=0, atol=1e-15)


def test_an_out_of_reach_command_moves_the_arm_within_its_limits_and_raises_nothing():
    tcp = TopDownTCP(ARM, math.pi)
    q = tcp.joints(np.array([5.0, 5.0, 5.0, 0.0]), NOMINAL)
    assert np.all(np.isfinite(q)) and not np.array_equal(q, NOMINAL)
    assert np.all(q >= ARM.lower) and np.all(q <= ARM.upper)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["ur5", "ur10"]),
       st.lists(st.floats(-math.pi, math.pi), min_size=6, max_size=6),
       st.floats(-math.pi, math.pi))
def test_closed_form_inverts_the_forward_kinematics(model, angles, heading):
    arm = ArmKinematics(model, pose([0.3, -0.2, 0.7], np.array(
        [[math.cos(heading), -math.sin(heading), 0.0], [math.sin(heading),
         math.cos(heading), 0.0], [0.0, 0.0, 1.0]])), 0.06)
    q = np.array(angles)
    target = arm.tcp(q)
    solution = arm.closed_form(target, q)
    if abs(math.sin(q[4])) < 1e-3:
        # at the wrist singularity the closed form declines; near it q6 = atan2(. / sin q5)
        # loses digits as 1 / sin q5
        return
    assert solution is not None
    assert np.allclose(arm.tcp(solution), target, atol=1e-10)
    # seeded at the configuration itself, its own branch is the nearest: q comes back
    # (to rounding, amplified near the shoulder and elbow singularities)
    if abs(math.sin(q[2])) > 0.05:
        assert np.allclose(solution, q, atol=1e-7)


def test_closed_form_declines_a_pose_out_of_reach():
    far = pose([5.0, 0.0, 0.75])
    assert ARM.closed_form(far, NOMINAL) is None


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-2 * math.pi, 2 * math.pi), min_size=6, max_size=6))
def test_tcp_and_jacobian_are_the_dh_frames_and_their_derivative(angles):
    q = np.array(angles)
    tcp, jac = ARM.tcp_jacobian(q)
    assert np.allclose(tcp, ARM.frames(q)[-1], atol=1e-14)
    assert np.array_equal(tcp, ARM.tcp(q)) and np.array_equal(jac, ARM.jacobian(q))
    h = 1e-6
    for i in range(6):
        step = np.zeros(6)
        step[i] = h
        numeric = (ARM.tcp(q + step)[:3, 3] - ARM.tcp(q - step)[:3, 3]) / (2 * h)
        assert np.allclose(jac[:3, i], numeric, atol=1e-8)


def test_joint_path_is_minimum_jerk_between_waypoints_and_holds_at_its_ends():
    positions = np.random.default_rng(0).normal(size=(4, 6))
    path = JointPath(np.array([0.0, 1.0, 2.0, 3.5]), positions)
    for t in np.linspace(0.01, 3.49, 97):
        i = int(np.searchsorted(path.times, t, side="right")) - 1
        s = minimum_jerk((t - path.times[i]) / (path.times[i + 1] - path.times[i]))
        assert np.allclose(path(t), positions[i] + s * (positions[i + 1] - positions[i]),
                           atol=1e-15)
    assert np.array_equal(path(-1.0), positions[0]) and np.array_equal(path(9.0), positions[-1])
    assert np.array_equal(path(1.0), positions[1])
