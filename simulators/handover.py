"""Tool handover between two UR10 arms (thesis chapter 5): ``handover`` and ``handover-tools``.

Two UR10 arms stand on pedestals facing each other along the world x axis. The observed arm
(``giver``, at ``-x``) picks a tool (a bar) from its rack, carries it to a handover point
drawn uniformly in the upper half ball of radius ``radius`` around ``meeting_point``, holds
it until the controlled arm (``taker``, at ``+x``) has it, lets go and goes home; the taker
takes the tool by its other end and puts it on its own rack. ``handover-tools`` has three
tools on three racks around the giver (left, right and behind it) and three matching places
around the taker: three tasks, told apart only by the movements.

Grasps are fixed constraints between a ``tool0`` link and the tool. The giver's gripper
closes on its scripted command and holds the tool when its tool centre point (TCP) is
within ``grasp_tolerance`` of the tool's grasp point. The taker's gripper is
proximity-triggered: it closes when its TCP, within ``grasp_tolerance`` of the tool's
other end while the giver holds the tool, stops closing in on it, and opens when the tool
is at its place (within ``place_tolerance``) and nearly still. The giver lets go at its
scripted release time when the taker holds the tool; until then it waits, holding still
with the tool, for at most ``hold_s`` seconds, and then lets go whatever happens (its own
clock, and so its true phase, stands still while it waits). An episode succeeds when
the tool rests on the taker's place, having never been dropped; it fails when the tool is
released with no arm holding it and falls below the racks, or at the time limit.

The experts: inverse kinematics (damped least squares on the DH chain, continued from a
nominal configuration, checked to 1e-6) at every waypoint, minimum-jerk timing between
waypoints with a random duration factor per arm, and a random reaction delay of the taker.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from mixip.agents import Agent

from .kinematics import ArmKinematics, JointPath, pose
from .scene import (
    Scene,
    _check_positive,
    _check_seconds,
    _check_timing,
    _matrix_quaternion,
    transform_point,
)
from .task_space import TopDownTCP
from .ur_models import get_model

__all__ = ["Handover", "HandoverTools"]

STAND_HEIGHT = 0.75
"""Height of the arms' bases (the top of their pedestals), m."""
RACK_TOP = 0.70
"""Height of the racks' tops, m."""
RACK_RADIUS = 0.55
"""Horizontal distance of a rack place from its arm's base, m."""
RACK_ANGLES = (90.0, -90.0, 180.0)
"""Azimuths (deg) of the giver's rack places from its forward direction, one per tool."""
TCP_OFFSET = 0.06
"""Tool centre point along the flange's z axis (the fingers' length), m."""
TOOL_HALF_EXTENTS = (0.15, 0.02, 0.02)
"""Half sizes of the tool bar, m."""
TOOL_MASS = 0.3
GRIP = np.array([0.12, 0.0, 0.02])
"""The tool's centre in the frame of the TCP holding it."""
TOOL_COLOURS = ((0.85, 0.2, 0.15, 1.0), (0.2, 0.65, 0.25, 1.0), (0.2, 0.35, 0.85, 1.0))
DROP_HEIGHT = 0.5
"""A free tool below this height has been dropped, m."""
DROPPED = "the tool was dropped"
"""The reason of an episode whose tool fell (also the controlled arms' fault)."""
_DOWN = np.array([0.0, 0.0, -1.0])
SPACES = {"task": "the TCP's position and yaw, x y z yaw (m, rad)",
          "joint": "the six joint angles (rad)"}
"""What an arm's DOFs are, by the scenes' ``space``."""
TCP_BOUND = np.array([3.0, 3.0, 3.0, 2.0 * math.pi])
"""Bounds of a task-space action, ``-TCP_BOUND`` to ``TCP_BOUND`` (m and rad)."""


def _down(u: np.ndarray) -> np.ndarray:
    """TCP orientation pointing down with its x axis along the horizontal ``u``."""
    u = np.asarray(u, dtype=float)
    return np.column_stack([u, np.cross(_DOWN, u), _DOWN])


def _yaw(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@functools.lru_cache(maxsize=8)
def _layout(distance: float, meeting_point: tuple[float, float, float],
            n_tools: int) -> dict[str, Any]:
    """Arm kinematics and every fixed waypoint configuration of a layout (cached)."""
    half = distance / 2
    giver = ArmKinematics("ur10", pose([-half, 0.0, STAND_HEIGHT]), TCP_OFFSET)
    taker = ArmKinematics("ur10", pose([half, 0.0, STAND_HEIGHT], _yaw(math.pi)), TCP_OFFSET)
    ready = np.array([math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2,
                      -math.pi / 2])
    centre = np.array(meeting_point, dtype=float)
    out: dict[str, Any] = {"giver": giver, "taker": taker, "centre": centre, "tools": []}
    for name, arm, forward in (("giver", giver, 1.0), ("taker", taker, -1.0)):
        base = arm.base[:3, 3]
        home_tcp = base + [forward * 0.45, 0.0, 0.35]
        home = arm.inverse(pose(home_tcp, _down([forward, 0.0, 0.0])), ready)
        out[f"{name}_home"] = home
        out[f"{name}_nominal"] = arm.inverse(
            pose(_handover_tcp(name, centre), _down([forward, 0.0, 0.0])), home)
    for k in range(n_tools):
        angle = math.radians(RACK_ANGLES[k])
        tool = {}
        for name, arm, forward in (("giver", giver, 1.0), ("taker", taker, -1.0)):
            u = np.array([forward * math.cos(angle), math.sin(angle), 0.0])
            slot = arm.base[:3, 3] + RACK_RADIUS * u
            slot[2] = RACK_TOP + TOOL_HALF_EXTENTS[2]
            tcp = slot - GRIP[0] * u - GRIP[2] * _DOWN
            seed = out[f"{name}_home"].copy()
            seed[0] += forward * angle
            above = arm.inverse(pose(tcp + [0.0, 0.0, 0.12], _down(u)), seed)
            tool[f"{name}_slot"] = slot
            tool[f"{name}_slot_rotation"] = _down(u)
            tool[f"{name}_above"] = above
            tool[f"{name}_at"] = arm.inverse(pose(tcp, _down(u)), above)
        out["tools"].append(tool)
    return out


def _handover_tcp(name: str, tool_centre: np.ndarray) -> np.ndarray:
    """Where the arm ``name``'s TCP holds a tool whose centre is at ``tool_centre``."""
    forward = 1.0 if name == "giver" else -1.0
    return tool_centre - forward * GRIP[0] * np.array([1.0, 0.0, 0.0]) - GRIP[2] * _DOWN


class Handover(Scene):
    """Two UR10 arms hand a tool over (``handover``; ``tools=3`` for ``handover-tools``).

    Parameters
    ----------
    render_mode : {None, "rgb_array", "human"}
        See :class:`~mixip.simulators.scene.Scene`.
    space : {"task", "joint"}
        What each arm's DOFs are, in the recordings, the readings and the taker's commands:
        ``"task"`` (default), its TCP's position and yaw ``(x, y, z, yaw)`` in the world
        frame (:class:`~mixip.simulators.task_space.TopDownTCP`; a command is turned into
        joint targets by inverse kinematics, pointing the TCP down); ``"joint"``, its six
        joint angles.
    tools : int
        Number of tools and tasks (1 to 3); each episode hands one of them over, drawn
        uniformly.
    distance : float
        Distance between the arms' bases, m.
    meeting_point : sequence of float, shape (3,)
        Centre of the half ball the handover points are drawn from (the tool's centre), m.
    radius : float
        Radius of that half ball, m.
    speed : (float, float)
        Range of the experts' duration factors (drawn per arm and episode).
    delay : (float, float)
        Range of the taker's reaction delay, s.
    grasp_tolerance : float
        Largest TCP distance to a grasp point at which a gripper takes the tool, m.
    hold_s : float
        Longest the giver waits at its release time for the taker to hold the tool, s
        (``0``: it lets go on its script, held or not).
    place_tolerance : float
        Largest distance of the tool's resting centre from its place for success, m.
    sensor_noise : float
        Standard deviation of the joint samples' noise, rad.
    time_step : float
        Physics step, s.
    position_gain : float
        Position-control gain of the motors.
    """

    agents = (Agent("giver", 6), Agent("taker", 6))
    observed = "giver"
    faults = (DROPPED,)

    def __init__(self, render_mode: str | None = None, *, space: str = "task", tools: int = 1,
                 distance: float = 1.6, meeting_point: Any = (0.0, 0.0, 1.0),
                 radius: float = 0.25, speed: tuple[float, float] = (0.9, 1.1),
                 delay: tuple[float, float] = (0.1, 0.3), grasp_tolerance: float = 0.03,
                 hold_s: float = 2.0, place_tolerance: float = 0.05, sensor_noise: float = 1e-3,
                 time_step: float = 1.0 / 120.0, position_gain: float = 0.8) -> None:
        if isinstance(tools, bool) or tools not in (1, 2, 3):
            raise ValueError(f"tools must be 1, 2 or 3, got {tools!r}")
        if not isinstance(space, str) or space not in SPACES:
            raise ValueError("space must be " + " or ".join(
                f"{name!r} ({what})" for name, what in SPACES.items()) + f", got {space!r}")
        self.speed, self.delay = _check_timing(speed, delay)
        _check_positive(distance=distance, radius=radius, grasp_tolerance=grasp_tolerance,
                        place_tolerance=place_tolerance)
        self.tools = int(tools)
        self.distance = float(distance)
        self.meeting_point = tuple(float(v) for v in meeting_point)
        self.radius = float(radius)
        self.grasp_tolerance = float(grasp_tolerance)
        self.hold_s = _check_seconds("hold_s", hold_s)
        self.place_tolerance = float(place_tolerance)
        self.layout = _layout(self.distance, self.meeting_point, self.tools)
        self._velocity = np.array(get_model("ur10").velocity)
        self.space = space
        self._task: dict[str, TopDownTCP] = {}
        if space == "task":
            self.agents = (Agent("giver", TopDownTCP.dofs), Agent("taker", TopDownTCP.dofs))
            # the home poses' yaws: the giver's TCP x axis along +x, the taker's along -x
            self._task = {"giver": TopDownTCP(self.layout["giver"], 0.0),
                         "taker": TopDownTCP(self.layout["taker"], math.pi)}
        super().__init__(render_mode, sensor_noise=sensor_noise, time_step=time_step,
                         position_gain=position_gain)

    # ------------------------------------------------------------------ layout
    def _arm_model(self, name: str) -> str:
        return "ur10"

    def _n_joints(self, agent: Agent) -> int:
        return 6

    def _dof_bounds(self, agent: Agent) -> tuple[np.ndarray, np.ndarray]:
        if self._task:
            return -TCP_BOUND, TCP_BOUND.copy()
        return super()._dof_bounds(agent)

    def _dof_values(self, name: str, q: np.ndarray, *, keep: bool = False) -> np.ndarray:
        return self._task[name].values(q, keep=keep) if self._task else q

    def command(self, name: str, values: np.ndarray) -> None:
        """Set the arm ``name``'s targets from its DOFs' values (shape ``(4,)`` or ``(6,)``).

        In task space the joint targets put the TCP at ``(x, y, z, yaw)``, pointing down
        (:meth:`TopDownTCP.joints <mixip.simulators.task_space.TopDownTCP.joints>`,
        continued from the arm's current targets).
        """
        if self._task:
            values = self._task[name].joints(values, self.arms[name].target)
        self.set_target(name, values)

    def dof_state(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The arm's joints and their rates, or in task space its TCP's values and rates."""
        q, qd = self.joints(name)
        if not self._task:
            return q, qd
        return self._task[name].state(q, qd)

    def _extra_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-3.0, -3.0, -1.0, 0.0, 0.0]), np.array([3.0, 3.0, 3.0, 1.0, 1.0])

    def _extra_observation(self) -> np.ndarray:
        position = self._tool_position()
        return np.array([*position, float("giver" in self._holds), float("taker" in self._holds)])

    # ------------------------------------------------------------------ episode
    def _segment(self, start: np.ndarray, end: np.ndarray, nominal: float,
                 factor: float) -> float:
        """Duration of a minimum-jerk segment: ``factor`` times the nominal one.

        Or times the one that keeps every joint within 80 % of its speed limit at ``factor``
        0.9, if that is longer.
        """
        fastest = 1.875 * float(np.max(np.abs(end - start) / (0.8 * self._velocity))) / 0.9
        return max(nominal, fastest) * factor

    def _draw(self, rng: np.random.Generator) -> None:
        layout = self.layout
        task = int(rng.integers(self.tools)) if self.tools > 1 else 0
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        direction[2] = abs(direction[2])
        point = layout["centre"] + self.radius * rng.random() ** (1 / 3) * direction
        f_giver, f_taker = rng.uniform(*self.speed, size=2)
        delay = float(rng.uniform(*self.delay))
        tool = layout["tools"][task]
        giver, taker = layout["giver"], layout["taker"]
        x = np.array([1.0, 0.0, 0.0])
        g_handover = giver.inverse(pose(_handover_tcp("giver", point), _down(x)),
                                   layout["giver_nominal"])
        g_retreat = giver.inverse(pose(_handover_tcp("giver", point) - 0.1 * x + [0, 0, 0.05],
                                       _down(x)), g_handover)
        t_tcp = _handover_tcp("taker", point)
        t_handover = taker.inverse(pose(t_tcp, _down(-x)), layout["taker_nominal"])
        t_before = taker.inverse(pose(t_tcp + 0.12 * x, _down(-x)), t_handover)
        t_back = taker.inverse(pose(t_tcp + 0.12 * x + [0, 0, 0.08], _down(-x)), t_handover)

        # the giver: home, above the tool, grasp, lift, handover, wait, retreat, home
        waypoints = [layout["giver_home"], layout["giver_home"], tool["giver_above"],
                     tool["giver_at"], tool["giver_at"], tool["giver_above"], g_handover]
        nominal = [0.3, 1.2, 0.5, 0.15, 0.5, 1.5]
        times = [0.0]
        for i, duration in enumerate(nominal):
            factor = f_giver if i > 0 and i != 3 else 1.0
            times.append(times[-1] + self._segment(waypoints[i], waypoints[i + 1], duration,
                                                   factor))
        t_close, t_arrive = times[3], times[-1]
        # the taker: waits, reacts, comes in, takes, backs off, places, lifts
        t_ready = t_arrive + delay
        approach = self._segment(layout["taker_home"], t_before, 1.2, f_taker)
        t_waypoints = [layout["taker_home"], layout["taker_home"], t_before, t_handover,
                       t_handover, t_back, tool["taker_above"], tool["taker_at"],
                       tool["taker_at"], tool["taker_above"]]
        t_times = [0.0, t_ready - approach, t_ready]
        for i, (duration, factor) in enumerate(
                [(0.5, f_taker), (0.6, 1.0), (0.5, f_taker), (1.5, f_taker), (0.5, f_taker),
                 (0.25, 1.0), (0.5, f_taker)]):
            t_times.append(t_times[-1] + self._segment(t_waypoints[i + 2], t_waypoints[i + 3],
                                                       duration, factor))
        t_release = t_times[3] + 0.4
        times += [t_release, t_release + self._segment(g_handover, g_retreat, 0.5, f_giver)]
        waypoints += [g_handover, g_retreat]
        times.append(times[-1] + self._segment(g_retreat, layout["giver_home"], 1.2, f_giver))
        waypoints.append(layout["giver_home"])
        self.episode = {
            "task": task, "point": point, "giver_factor": float(f_giver),
            "taker_factor": float(f_taker), "delay": delay, "close_at": t_close,
            "release_at": t_release, "duration": t_times[-1] + 0.3,
            "giver_path": JointPath(np.array(times), np.array(waypoints)),
            "taker_path": JointPath(np.array(t_times), np.array(t_waypoints)),
        }

    def expert_action(self) -> np.ndarray:
        """The taker's scripted targets one sample period ahead, shape ``(4,)`` or ``(6,)``.

        Its joint path's, or in task space that path's TCP position and yaw.
        """
        q = self.episode["taker_path"](self.clock() + 1.0 / self.sample_rate_hz)
        return self._dof_values("taker", q)

    # ------------------------------------------------------------------ world
    def _box(self, half_extents: Any, position: Any, colour: Any, mass: float = 0.0,
             rotation: np.ndarray | None = None) -> int:
        p, client = self._p, self.client
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half_extents),
                                       physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half_extents),
                                     rgbaColor=list(colour), physicsClientId=client)
        orientation = [0.0, 0.0, 0.0, 1.0] if rotation is None else _matrix_quaternion(rotation)
        return p.createMultiBody(mass, shape, visual, list(position), orientation,
                                 physicsClientId=client)

    def _build(self) -> None:
        p, client, layout = self._p, self.client, self.layout
        for tcp in self._task.values():
            tcp.reset()
        floor = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
        world = [p.createMultiBody(0.0, floor, physicsClientId=client)]
        grey, wood = (0.5, 0.5, 0.52, 1.0), (0.62, 0.48, 0.33, 1.0)
        for name in ("giver", "taker"):
            base = layout[name].base
            world.append(self._box((0.1, 0.1, STAND_HEIGHT / 2),
                                   [base[0, 3], base[1, 3], STAND_HEIGHT / 2], grey))
            self.load_arm(name, base, layout[f"{name}_home"])
        self._tools = []
        for k, tool in enumerate(layout["tools"]):
            for name in ("giver", "taker"):
                slot = tool[f"{name}_slot"]
                world.append(self._box((0.2, 0.2, RACK_TOP / 2), [slot[0], slot[1],
                                                                  RACK_TOP / 2], wood))
            # only the episode's tool is ever touched (the arms collide with nothing, and
            # the tools are far apart): the others stay static on their racks, with no
            # dynamics or contacts to solve at every physics step
            mass = TOOL_MASS if k == self.episode["task"] else 0.0
            self._tools.append(self._box(TOOL_HALF_EXTENTS, tool["giver_slot"], TOOL_COLOURS[k],
                                         mass, tool["giver_slot_rotation"]))
        # the episode's tool collides with the world (floor, stands, racks) only; the
        # world's static bodies not with one another (their contacts would be found at
        # every step and change nothing), the static tools and the arms (position
        # controlled) with nothing
        for body in world:
            for link in range(-1, p.getNumJoints(body, physicsClientId=client)):
                p.setCollisionFilterGroupMask(body, link, 0b01, 0b10, physicsClientId=client)
        for arm in self.arms.values():
            for link in range(-1, p.getNumJoints(arm.body, physicsClientId=client)):
                p.setCollisionFilterGroupMask(arm.body, link, 0, 0, physicsClientId=client)
        for k, body in enumerate(self._tools):
            group = 0b10 if k == self.episode["task"] else 0
            p.setCollisionFilterGroupMask(body, -1, group, group >> 1, physicsClientId=client)
        self.tool = self._tools[self.episode["task"]]
        self._holds: dict[str, int] = {}
        self._closed = False
        self._released_at = math.nan
        self._handover_distance = math.nan
        self._taker_grasped_at = math.nan
        self._approach = math.inf     # the taker's last distance to its grasp point

    # ------------------------------------------------------------------ events
    def _tool_position(self) -> np.ndarray:
        position, _ = self._p.getBasePositionAndOrientation(self.tool,
                                                            physicsClientId=self.client)
        return np.array(position)

    def _tool_frame(self) -> np.ndarray:
        position, quaternion = self._p.getBasePositionAndOrientation(
            self.tool, physicsClientId=self.client)
        return self.frame(position, quaternion)

    def tcp(self, name: str) -> np.ndarray:
        """World position of the agent ``name``'s TCP, shape ``(3,)``."""
        return np.array(self._tcp_point(name))

    def grasp_point(self, name: str) -> np.ndarray:
        """World position of the tool's grasp point of the agent ``name``, shape ``(3,)``."""
        return np.array(self._grasp_point(name))

    def _tcp_point(self, name: str) -> tuple[float, float, float]:
        arm = self.arms[name]
        state = self._p.getLinkState(arm.body, arm.tool, computeForwardKinematics=True,
                                     physicsClientId=self.client)
        return transform_point(state[4], state[5], (0.0, 0.0, TCP_OFFSET))

    def _grasp_point(self, name: str) -> tuple[float, float, float]:
        side = -1.0 if name == "giver" else 1.0
        position, quaternion = self._p.getBasePositionAndOrientation(
            self.tool, physicsClientId=self.client)
        return transform_point(position, quaternion, (side * GRIP[0], 0.0, -GRIP[2]))

    def _distance(self, name: str) -> float:
        return math.dist(self._tcp_point(name), self._grasp_point(name))

    def _attach(self, name: str) -> None:
        p, arm = self._p, self.arms[name]
        relative = np.linalg.inv(self.tool_pose(name)) @ self._tool_frame()
        constraint = p.createConstraint(
            arm.body, arm.tool, self.tool, -1, p.JOINT_FIXED, [0.0, 0.0, 0.0],
            relative[:3, 3].tolist(), [0.0, 0.0, 0.0],
            parentFrameOrientation=_matrix_quaternion(relative[:3, :3]),
            physicsClientId=self.client)
        p.changeConstraint(constraint, maxForce=2000.0, physicsClientId=self.client)
        self._holds[name] = constraint

    def _detach(self, name: str) -> None:
        self._p.removeConstraint(self._holds.pop(name), physicsClientId=self.client)

    def _before_step(self, t: float) -> None:
        episode, dt = self.episode, self.time_step
        own = t - self._waited                       # the giver's clock
        if "giver" in self._holds and own >= episode["release_at"]:
            if "taker" not in self._holds and self._waited + dt <= self.hold_s + 1e-9:
                self._waited += dt                   # hold still, waiting for the grasp
                own -= dt
            else:
                self._handover_distance = self._distance("taker")
                self._detach("giver")
        self.set_target("giver", episode["giver_path"](own + dt))
        if not self._closed and own >= episode["close_at"]:
            self._closed = True
            if self._distance("giver") <= self.grasp_tolerance:
                self._attach("giver")

    def _after_step(self, t: float) -> None:
        outcome = self.outcome
        if outcome.done:
            return
        holds = self._holds
        if "giver" in holds and "taker" not in holds and math.isnan(self._taker_grasped_at):
            distance = self._distance("taker")
            if distance <= self.grasp_tolerance and distance > self._approach - 1e-5:
                self._attach("taker")
                self._taker_grasped_at = t
            self._approach = distance
        position = self._tool_position()
        tool = self.layout["tools"][self.episode["task"]]
        slot = tool["taker_slot"]
        if "taker" in holds and "giver" not in holds:
            speed = np.linalg.norm(self._p.getBaseVelocity(self.tool,
                                                           physicsClientId=self.client)[0])
            if np.linalg.norm(position - slot) <= self.place_tolerance and speed < 0.05:
                self._detach("taker")
                self._released_at = t
        if not holds and position[2] < DROP_HEIGHT:
            self._finish(False, DROPPED)
        elif not holds and t >= self._released_at + 0.5:
            error = position - slot
            if np.linalg.norm(error[:2]) <= self.place_tolerance and abs(error[2]) < 0.02:
                self._finish(True, "the tool is on the rack", self._released_at)
            else:
                self._finish(False, "the tool is not on its place")

    def _fields(self) -> dict[str, Any]:
        """The episode's measurements; ``None`` for what has not happened (yet)."""
        def known(value: float) -> float | None:
            return None if math.isnan(value) else float(value)

        return {"task": self.episode["task"],
                "handover_distance": known(self._handover_distance),
                "taker_grasped_at": known(self._taker_grasped_at),
                "released_at": known(self._released_at),
                "giver_waited": float(self._waited),
                "dropped": self.outcome.reason == DROPPED}

class HandoverTools(Handover):
    """``handover-tools``: :class:`Handover` with three tools on three racks (three tasks)."""

    def __init__(self, render_mode: str | None = None, *, tools: int = 3,
                 **params: Any) -> None:
        super().__init__(render_mode, tools=tools, **params)
