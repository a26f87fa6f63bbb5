"""A high five between a person and a UR5 (thesis chapter 5): the ``high-five`` scene.

The observed agent is a person's right arm, a kinematic body (upper arm, forearm and palm)
driven by a synthetic skeleton trajectory: the wrist moves with minimum-jerk timing from
rest to a point drawn uniformly in the upper half ball of radius ``radius`` in front of
the robot, holds it, and goes back; the elbow follows from the arm's two segment lengths.
Its six DOFs are the skeleton's right wrist and elbow positions (metres, world frame), as
a Kinect-like tracker reports them (:data:`mixip.sensors.skeleton.KINECT_V2_JOINTS`,
``HandRight`` and ``ElbowRight``), sampled at 30 Hz with the scene's sensor noise.

The controlled agent is a UR5 on a stand with a flat paddle on its flange. Its scripted
expert reacts to the raised hand after a random delay, meets the palm with the paddle
facing it (inverse kinematics on the DH chain, minimum-jerk timing) and goes home when the
hand drops. A high five is a *contact*: the paddle's centre within ``contact_tolerance``
of the palm's centre across the palm and within ``depth_tolerance`` of its face, while the
hand is up (from ``window`` seconds before it arrives to ``window`` seconds after it starts
to drop). The episode succeeds at the first contact and fails when the window has passed
without one. Nothing collides: contact is measured, so a paddle that pushes through the
palm still counts (a real one would be stopped by it).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from mixip.agents import Agent

from .kinematics import ArmKinematics, JointPath, pose
from .scene import Scene, _check_positive, _check_timing

__all__ = ["HighFive"]

ROBOT_BASE = (0.0, 0.0, 0.9)
"""World position of the UR5's base (the top of its stand), m."""
SHOULDER = np.array([0.85, -0.15, 1.45])
"""The person's right shoulder, m (the person faces the robot, along -x)."""
UPPER_ARM, FOREARM = 0.31, 0.32
"""Shoulder-elbow and elbow-wrist lengths, m."""
HAND = np.array([0.0, 0.0, 0.09])
"""The palm's centre from the wrist (the hand raised, fingers up), m."""
PALM_HALF_EXTENTS = (0.012, 0.045, 0.06)
"""Half sizes of the palm (thickness along x, width, height), m."""
PADDLE_OFFSET = 0.05
"""The paddle's centre along the flange's z axis, m."""
MEETING_POINT = (0.45, -0.1, 1.3)
"""Centre of the half ball the palm's centres are drawn from, m."""
_ELBOW_HINT = np.array([0.0, -0.4, -1.0])
"""Where the elbow points (down and out), projected across the shoulder-wrist line."""
_FACING = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
"""The paddle's orientation at the high five: its z axis along +x, towards the palm."""


def elbow_position(wrist: np.ndarray) -> np.ndarray:
    """The elbow of a right arm from :data:`SHOULDER` to ``wrist`` (shape ``(3,)``).

    The elbow is on the circle of points at :data:`UPPER_ARM` from the shoulder and
    :data:`FOREARM` from the wrist, on the side of ``_ELBOW_HINT``; a wrist out of reach
    straightens the arm towards it.
    """
    offset = np.asarray(wrist, dtype=float) - SHOULDER
    d = float(np.linalg.norm(offset))
    u = offset / d
    d = min(d, UPPER_ARM + FOREARM - 1e-6)
    along = (UPPER_ARM ** 2 - FOREARM ** 2 + d ** 2) / (2 * d)
    radius = math.sqrt(max(UPPER_ARM ** 2 - along ** 2, 0.0))
    hint = _ELBOW_HINT - (_ELBOW_HINT @ u) * u
    return SHOULDER + along * u + radius * hint / np.linalg.norm(hint)


@functools.lru_cache(maxsize=4)
def _layout(meeting_point: tuple[float, float, float]) -> dict[str, Any]:
    """The UR5's kinematics and its home and nominal meeting configurations (cached)."""
    robot = ArmKinematics("ur5", pose(list(ROBOT_BASE)), PADDLE_OFFSET)
    ready = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
    base = np.array(ROBOT_BASE)
    home = robot.inverse(pose(base + [0.25, 0.0, 0.2], _FACING), ready)
    centre = np.array(meeting_point, dtype=float)
    nominal = robot.inverse(pose(_paddle_at(centre), _FACING), home)
    return {"robot": robot, "home": home, "nominal": nominal, "centre": centre}


def _paddle_at(palm: np.ndarray) -> np.ndarray:
    """Where the paddle's centre meets a palm whose centre is at ``palm``."""
    return palm - np.array([PALM_HALF_EXTENTS[0], 0.0, 0.0])


class HighFive(Scene):
    """A person raises a hand; a UR5 meets it with its paddle (``high-five``).

    Parameters
    ----------
    render_mode : {None, "rgb_array", "human"}
        See :class:`~mixip.simulators.scene.Scene`.
    meeting_point : sequence of float, shape (3,)
        Centre of the half ball the palm's positions are drawn from, m.
    radius : float
        Radius of that half ball, m.
    speed : (float, float)
        Range of the duration factors of the person's and the robot's movements (drawn
        per agent and episode).
    delay : (float, float)
        Range of the robot's reaction delay after the hand starts to rise, s.
    contact_tolerance : float
        Largest distance of the paddle's centre from the palm's centre across the palm, m.
    depth_tolerance : float
        Largest distance of the paddle's centre from the palm's face along its normal, m.
    window : float
        The contact counts from this long before the hand arrives to this long after it
        starts to drop, s.
    sensor_noise : float
        Standard deviation of every sample's noise (the robot's joints in rad, the skeleton
        in m).
    time_step : float
        Physics step, s.
    position_gain : float
        Position-control gain of the UR5's motors.
    """

    agents = (Agent("person", 6), Agent("robot", 6))
    observed = "person"

    def __init__(self, render_mode: str | None = None, *,
                 meeting_point: Any = MEETING_POINT, radius: float = 0.12,
                 speed: tuple[float, float] = (0.8, 1.25),
                 delay: tuple[float, float] = (0.15, 0.35), contact_tolerance: float = 0.05,
                 depth_tolerance: float = 0.03, window: float = 0.3,
                 sensor_noise: float = 2e-3, time_step: float = 1.0 / 120.0,
                 position_gain: float = 0.8) -> None:
        self.speed, self.delay = _check_timing(speed, delay)
        _check_positive(radius=radius, contact_tolerance=contact_tolerance,
                        depth_tolerance=depth_tolerance, window=window)
        self.meeting_point = tuple(float(v) for v in meeting_point)
        self.radius = float(radius)
        self.contact_tolerance = float(contact_tolerance)
        self.depth_tolerance = float(depth_tolerance)
        self.window = float(window)
        self.layout = _layout(self.meeting_point)
        self._person = np.concatenate([SHOULDER + [0.0, 0.0, -0.6],
                                       elbow_position(SHOULDER + [0.0, 0.0, -0.6])])
        super().__init__(render_mode, sensor_noise=sensor_noise, time_step=time_step,
                         sample_rate_hz=30.0, position_gain=position_gain)

    # ------------------------------------------------------------------ layout
    def _arm_model(self, name: str) -> str:
        return "ur5"

    def _joint_bounds(self, agent: Agent) -> tuple[np.ndarray, np.ndarray]:
        if agent.name == self.observed:
            return np.full(6, -3.0), np.full(6, 3.0)
        return super()._joint_bounds(agent)

    def joints(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The robot's joints, or the person's wrist and elbow positions (velocities 0)."""
        if name == self.observed:
            return self._person.copy(), np.zeros(6)
        return super().joints(name)

    def _positions(self, name: str) -> list[float]:
        return self._person.tolist() if name == self.observed else super()._positions(name)

    # ------------------------------------------------------------------ episode
    def _draw(self, rng: np.random.Generator) -> None:
        layout = self.layout
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        direction[2] = abs(direction[2])
        palm = layout["centre"] + self.radius * rng.random() ** (1 / 3) * direction
        f_person, f_robot = rng.uniform(*self.speed, size=2)
        delay = float(rng.uniform(*self.delay))
        start = float(rng.uniform(0.3, 0.6))
        rest = SHOULDER + np.array([0.0, 0.0, -0.6])
        wrist = palm - HAND
        t_up = start + 1.0 * f_person
        t_down = t_up + 0.5
        t_rest = t_down + 1.0 * f_person
        person = JointPath(np.array([0.0, start, t_up, t_down, t_rest]),
                           np.array([rest, rest, wrist, wrist, rest]))
        meet = layout["robot"].inverse(pose(_paddle_at(palm), _FACING), layout["nominal"])
        t_go = start + delay
        t_meet = max(t_go + 0.9 * f_robot, t_up)
        t_back = t_down + 0.1 + 1.0 * f_robot
        robot = JointPath(np.array([0.0, t_go, t_meet, t_down + 0.1, t_back]),
                          np.array([layout["home"], layout["home"], meet, meet,
                                    layout["home"]]))
        self.episode = {"task": 0, "palm": palm, "person_factor": float(f_person),
                        "robot_factor": float(f_robot), "delay": delay, "up_at": t_up,
                        "down_at": t_down, "duration": t_back + 0.3,
                        "person_path": person, "robot_path": robot}

    def expert_action(self) -> np.ndarray:
        """The UR5's scripted joint targets one sample period ahead, shape ``(6,)``."""
        return self.episode["robot_path"](self.clock() + 1.0 / self.sample_rate_hz)

    # ------------------------------------------------------------------ world
    def _build(self) -> None:
        p, client = self._p, self.client
        floor = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
        bodies = [p.createMultiBody(0.0, floor, physicsClientId=client)]
        stand = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.08, 0.08, ROBOT_BASE[2] / 2],
                                    rgbaColor=[0.5, 0.5, 0.52, 1.0], physicsClientId=client)
        bodies.append(p.createMultiBody(0.0, -1, stand, [ROBOT_BASE[0], ROBOT_BASE[1],
                                                         ROBOT_BASE[2] / 2],
                                        physicsClientId=client))
        arm = self.load_arm("robot", pose(list(ROBOT_BASE)), self.layout["home"])
        skin = [0.87, 0.68, 0.55, 1.0]
        palm = p.createVisualShape(p.GEOM_BOX, halfExtents=list(PALM_HALF_EXTENTS),
                                   rgbaColor=skin, physicsClientId=client)
        self._palm = p.createMultiBody(0.0, -1, palm, [0.0, 0.0, 0.0], physicsClientId=client)
        self._segments = []
        for length in (UPPER_ARM, FOREARM):
            shape = p.createVisualShape(p.GEOM_CAPSULE, radius=0.035, length=length,
                                        rgbaColor=skin, physicsClientId=client)
            self._segments.append(p.createMultiBody(0.0, -1, shape, [0.0, 0.0, 0.0],
                                                    physicsClientId=client))
        for body in bodies:
            p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=client)
        for link in range(-1, p.getNumJoints(arm.body, physicsClientId=client)):
            p.setCollisionFilterGroupMask(arm.body, link, 0, 0, physicsClientId=client)
        self._contact_at = math.nan
        self._closest = math.inf
        self._move_person(0.0)

    def _move_person(self, t: float) -> None:
        """Put the person's arm where its script has it at time ``t``.

        Its bodies are only seen, never touched: they are moved only when the scene renders.
        """
        wrist = self.episode["person_path"](t)
        elbow = elbow_position(wrist)
        self._person = np.concatenate([wrist, elbow])
        if self.render_mode is None:
            return
        p, client = self._p, self.client
        p.resetBasePositionAndOrientation(self._palm, (wrist + HAND).tolist(),
                                          [0.0, 0.0, 0.0, 1.0], physicsClientId=client)
        for body, (a, b) in zip(self._segments, ((SHOULDER, elbow), (elbow, wrist)),
                                strict=True):
            p.resetBasePositionAndOrientation(body, ((a + b) / 2).tolist(),
                                              _z_to(b - a), physicsClientId=client)

    def paddle(self) -> np.ndarray:
        """World position of the paddle's centre, shape ``(3,)``."""
        frame = self.tool_pose("robot")
        return frame[:3, 3] + PADDLE_OFFSET * frame[:3, 2]

    def palm(self) -> np.ndarray:
        """World position of the palm's centre, shape ``(3,)``."""
        return self._person[:3] + HAND

    # ------------------------------------------------------------------ events
    def _before_step(self, t: float) -> None:
        self._move_person(t + self.time_step)

    def _after_step(self, t: float) -> None:
        if self.outcome.done:
            return
        episode = self.episode
        if t < episode["up_at"] - self.window:
            return
        offset = self.paddle() - self.palm()
        across = float(np.linalg.norm(offset[1:]))
        depth = abs(offset[0] + PALM_HALF_EXTENTS[0])     # from the palm's face
        self._closest = min(self._closest, math.hypot(across, depth))
        if across <= self.contact_tolerance and depth <= self.depth_tolerance:
            self._contact_at = t
            self._finish(True, "high five", t)
        elif t > episode["down_at"] + self.window:
            self._finish(False, "the hands did not meet")

    def _fields(self) -> dict[str, Any]:
        return {"task": 0, "contact_at": None if math.isnan(self._contact_at)
                else float(self._contact_at),
                "closest": None if math.isinf(self._closest) else float(self._closest)}


def _z_to(direction: np.ndarray) -> list[float]:
    """The quaternion ``(x, y, z, w)`` turning the z axis onto ``direction`` (shortest arc)."""
    a = direction / np.linalg.norm(direction)
    w = 1.0 + a[2]
    if w < 1e-9:                                   # pointing down: half a turn about x
        return [1.0, 0.0, 0.0, 0.0]
    q = np.array([-a[1], a[0], 0.0, w])            # (z x a, 1 + z . a)
    return (q / np.linalg.norm(q)).tolist()
