"""Mobile manipulators passing a tool down a chain: ``mobile-meet`` and ``brigade``.

The thesis's chapter 5 scenes with mobile bases.

Every agent is a UR5 on a holonomic mobile base. Its nine DOFs are the base's planar pose
``(x, y, yaw)`` (m, m, rad; world frame) and the arm's six joints. The base is kinematic:
each physics step it moves towards its target pose at no more than ``base_speed`` (m/s)
and 2 rad/s, as a velocity-controlled omnidirectional base does; the arm is position
controlled as in the other scenes. Agents ``0 .. N-1`` stand along the x axis, agent
``i`` at home ``(i * spacing, 0)``; agent ``i`` hands the tool to agent ``i + 1`` at a
meeting point between them, each holding one end of it (the giver the end behind, reaching
forward; the taker the end in front, reaching back, then swinging the tool round to face
the next agent); the last agent puts it on the destination platform past its home.

- ``brigade`` (``agents`` = 3 to 5): the tool starts on a platform placed at random behind
  agent 0, who fetches it; the meetings are midway between the homes.
- ``mobile-meet`` (2 agents): agent 0 starts holding the tool; the two meet at a point
  drawn uniformly on a circle of radius 1.5 m around the middle of their homes.

Agent 0 is observed and follows its script; the others are the controlled agents (their
scripted experts record the demonstrations). Grasps attach the tool to the gripper
kinematically. A taker's gripper closes when its tool centre point is within
``grasp_tolerance`` of the end it takes, while the giver holds it, moves slower than
``GRASP_SPEED`` and stops closing in;
the giver lets go once the taker holds it. The scripted agent 0 waits for that at its
release time (its clock, hence its true phase, stands still) for at most ``hold_s``. The
last agent lets go when the tool is at the destination (within ``place_tolerance``). The
episode succeeds when the tool rests on the destination, having never been dropped.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from mixip.agents import Agent

from .handover import DROPPED, GRIP, TCP_OFFSET, TOOL_HALF_EXTENTS, TOOL_MASS, _down
from .kinematics import ArmKinematics, JointPath, pose
from .scene import (
    Scene,
    _check_positive,
    _check_seconds,
    _check_timing,
    _matrix_quaternion,
    transform_point,
)

__all__ = ["Brigade", "MobileMeet", "Relay"]

MOUNT = 0.6
"""Height of the arm's base on the mobile base, m."""
BASE_HALF_EXTENTS = (0.3, 0.22, MOUNT / 2)
HANDOVER_HEIGHT = 1.0
"""Height of the tool's centre at a handover, m."""
PLATFORM_TOP = 0.55
"""Height of the platforms' tops, m."""
REACH = 0.45
"""Horizontal distance from the arm's base to its tool centre point when it reaches, m."""
STATION = REACH + GRIP[0]
"""Distance along x of a base from the tool's centre it holds out or takes, m."""
DROP_HEIGHT = 0.3
"""A free tool below this height has been dropped, m."""
GRASP_SPEED = 0.1
"""A taker's gripper closes only when its tool centre point moves slower than this, m/s
(not on the way past the tool)."""
_TURN_RATE = 2.0
"""Largest yaw rate of a base, rad/s."""
_IDENTITY = (0.0, 0.0, 0.0, 1.0)
_ZERO = (0.0, 0.0, 0.0)
_TCP_SHIFT = (0.0, 0.0, TCP_OFFSET)
_GRASP_POINTS = {end: (end * GRIP[0], 0.0, -GRIP[2]) for end in (-1.0, 1.0)}


@functools.lru_cache(maxsize=2)
def _arm_poses() -> dict[str, np.ndarray]:
    """Joint positions of the arm's poses in its base's frame (base at the origin, yaw 0).

    ``front``/``back``: the tool centre point reaching forward (+x) / back (-x) at the
    handover height; ``*_low``: the same down at a platform; ``*_high``: 12 cm above that.
    """
    arm = ArmKinematics("ur5", pose([0.0, 0.0, MOUNT]), TCP_OFFSET)
    ready = np.array([math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2,
                      -math.pi / 2])
    tcp_high = HANDOVER_HEIGHT + GRIP[2]                 # the TCP is 2 cm above the centre
    tcp_low = PLATFORM_TOP + TOOL_HALF_EXTENTS[2] + GRIP[2]
    out = {}
    front = arm.inverse(pose([REACH, 0.0, tcp_high], _down([1.0, 0.0, 0.0])), ready)
    out["front"] = front
    out["front_high"] = arm.inverse(pose([REACH, 0.0, tcp_low + 0.12],
                                         _down([1.0, 0.0, 0.0])), front)
    out["front_low"] = arm.inverse(pose([REACH, 0.0, tcp_low], _down([1.0, 0.0, 0.0])),
                                   out["front_high"])
    for name in ("", "_high", "_low"):               # the same turned round by the shoulder
        back = out[f"front{name}"].copy()
        back[0] += math.pi
        out[f"back{name}"] = back
    return out


class Relay(Scene):
    """``N`` mobile manipulators pass a tool down a chain (see the module docstring).

    Parameters
    ----------
    render_mode : {None, "rgb_array", "human"}
        See :class:`~mixip.simulators.scene.Scene`.
    agents : int
        Number of agents, ``>= 2``.
    spacing : float
        Distance between consecutive homes, m.
    speed : (float, float)
        Range of the experts' duration factors (drawn per agent and episode).
    delay : (float, float)
        Range of each taker's reaction delay, s.
    base_speed : float
        Largest speed of a base, m/s.
    grasp_tolerance, place_tolerance, hold_s, sensor_noise, time_step, position_gain
        As for :class:`~mixip.simulators.handover.Handover`.
    """

    observed = "agent0"
    faults = (DROPPED,)
    start_held = False

    def __init__(self, render_mode: str | None = None, *, agents: int = 3,
                 spacing: float = 1.6, speed: tuple[float, float] = (0.9, 1.1),
                 delay: tuple[float, float] = (0.1, 0.3), base_speed: float = 0.8,
                 grasp_tolerance: float = 0.03, place_tolerance: float = 0.05,
                 hold_s: float = 2.0, sensor_noise: float = 1e-3,
                 time_step: float = 1.0 / 120.0, position_gain: float = 0.8) -> None:
        if isinstance(agents, bool) or not isinstance(agents, int) or agents < 2:
            raise ValueError(f"agents must be an integer >= 2, got {agents!r}")
        self.speed, self.delay = _check_timing(speed, delay)
        _check_positive(spacing=spacing, base_speed=base_speed, grasp_tolerance=grasp_tolerance,
                        place_tolerance=place_tolerance)
        self.hold_s = _check_seconds("hold_s", hold_s)
        self.n_agents = int(agents)
        self.agents = tuple(Agent(f"agent{i}", 9) for i in range(self.n_agents))
        self.spacing = float(spacing)
        self.base_speed = float(base_speed)
        self.grasp_tolerance = float(grasp_tolerance)
        self.place_tolerance = float(place_tolerance)
        self.poses = _arm_poses()
        self.homes = [np.array([i * self.spacing, 0.0]) for i in range(self.n_agents)]
        self.destination = self.homes[-1] + [STATION + 0.35, 0.0]
        middle = (self.homes[-1][0] - 0.9) / 2 + 0.45
        self.camera = ((middle, 0.0, 0.6), 2.2 + 0.9 * self.n_agents, 10.0, -35.0)
        # (x, y, yaw) as floats: read and moved every physics step
        self._bases: dict[str, tuple[float, float, float]] = {}
        self._base_targets: dict[str, tuple[float, float, float]] = {}
        self._base_bodies: dict[str, int] = {}
        self._stale_bases: set[str] = set()           # bases whose boxes are not moved yet
        super().__init__(render_mode, sensor_noise=sensor_noise, time_step=time_step,
                         position_gain=position_gain)

    # ------------------------------------------------------------------ layout
    def _arm_model(self, name: str) -> str:
        return "ur5"

    def _joint_bounds(self, agent: Agent) -> tuple[np.ndarray, np.ndarray]:
        low, high = super()._joint_bounds(agent)
        return (np.concatenate([[-6.0, -6.0, -math.pi], low]),
                np.concatenate([[6.0, 6.0, math.pi], high]))

    def joints(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The base's ``(x, y, yaw)`` then the arm's joints; velocities (the base's 0)."""
        q, qd = super().joints(name)
        return np.concatenate([self._bases[name], q]), np.concatenate([np.zeros(3), qd])

    def _positions(self, name: str) -> list[float]:
        return [*self._bases[name], *super()._positions(name)]

    def set_target(self, name: str, q: np.ndarray) -> None:
        """Targets of the agent ``name``: the base's pose then the arm's joints (``(9,)``)."""
        q = np.asarray(q, dtype=float)
        self._base_targets[name] = tuple(q[:3].tolist())
        super().set_target(name, q[3:])

    # ------------------------------------------------------------------ episode
    def _meetings(self, rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray]:
        """The handovers' tool centres (x, y) and where agent 0 takes the tool from."""
        raise NotImplementedError

    def _segment(self, start: np.ndarray, end: np.ndarray, nominal: float,
                 factor: float) -> float:
        """A segment's duration: ``factor`` times the nominal one or the base's speed."""
        fastest = self.speed[0]
        drive = float(np.linalg.norm(end[:2] - start[:2])) * 1.875 / (fastest * self.base_speed)
        return max(nominal, drive) * factor

    def _draw(self, rng: np.random.Generator) -> None:
        meetings, source = self._meetings(rng)
        factors = rng.uniform(*self.speed, size=self.n_agents)
        delays = rng.uniform(*self.delay, size=self.n_agents)
        poses = self.poses
        paths, grasps, releases = [], [], []
        approach_at = math.nan           # when this agent sets off to take the tool
        for i in range(self.n_agents):
            f, home = factors[i], np.array([*self.homes[i], 0.0])
            points = [np.concatenate([home, poses["front"]])]
            times = [0.0]

            def go(base: np.ndarray, arm: str, nominal: float, f: float = f,
                   points: list = points, times: list = times) -> None:
                target = np.concatenate([base, poses[arm]])
                times.append(times[-1] + self._segment(points[-1], target, nominal, f))
                points.append(target)

            def hold(seconds: float, points: list = points, times: list = times) -> None:
                times.append(times[-1] + seconds)
                points.append(points[-1])

            if i == 0 and source is not None:         # fetch the tool from the platform
                at = np.array([source[0] + STATION, source[1], 0.0])
                go(at, "back_high", 1.2)
                go(at, "back_low", 0.5)
                hold(0.3)
                grasps.append(times[-1] - 0.15)
                go(at, "back_high", 0.5)
            elif i == 0:
                grasps.append(0.0)
            else:                                     # come in and take it
                hold(approach_at)
                go(self._taker_station(meetings[i - 1]), "back", 1.5)
                hold(0.6)
                grasps.append(times[-1] - 0.45)
            if i < self.n_agents - 1:                  # hold it out to the next agent
                go(np.array([meetings[i][0] - STATION, meetings[i][1], 0.0]), "front", 1.5)
                # the taker sets off to arrive a reaction delay after the tool is held out
                taker_home = np.concatenate([self.homes[i + 1], [0.0], poses["front"]])
                taker_goes = np.concatenate([self._taker_station(meetings[i]), poses["back"]])
                approach = self._segment(taker_home, taker_goes, 1.5, factors[i + 1])
                approach_at = max(times[-1] + delays[i + 1] - approach, 0.1)
                arrives = approach_at + approach
                hold(max(arrives - times[-1], 0.0) + 0.6)
                releases.append(times[-1])
                hold(0.2)
                go(np.array([*self.homes[i], 0.0]), "front_high", 1.2)
            else:                                     # put it on the destination
                place = np.array([self.destination[0] - STATION, self.destination[1], 0.0])
                go(place, "front_high", 1.5)
                go(place, "front_low", 0.5)
                hold(0.4)
                releases.append(times[-1] - 0.2)
                go(place, "front_high", 0.5)
            paths.append(JointPath(np.array(times), np.array(points)))
        self.episode = {"task": 0, "meetings": meetings, "source": source,
                        "factors": factors.tolist(), "delays": delays.tolist(),
                        "grasps": grasps, "releases": releases,
                        "duration": max(p.end for p in paths) + 0.3, "paths": paths}

    @staticmethod
    def _taker_station(meet: np.ndarray) -> np.ndarray:
        """Base pose ``(x, y, yaw)`` of a taker reaching back to a tool centred at ``meet``."""
        return np.array([meet[0] + STATION, meet[1], 0.0])

    def expert_action(self) -> np.ndarray:
        """The controlled agents' scripted targets one sample period ahead, ``(9 (N-1),)``."""
        t = self.clock() + 1.0 / self.sample_rate_hz
        return np.concatenate([path(t) for path in self.episode["paths"][1:]])

    # ------------------------------------------------------------------ world
    def _platform(self, centre: np.ndarray) -> int:
        p, client = self._p, self.client
        half = [0.2, 0.2, PLATFORM_TOP / 2]
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half,
                                     rgbaColor=[0.62, 0.48, 0.33, 1.0], physicsClientId=client)
        return p.createMultiBody(0.0, shape, visual, [centre[0], centre[1], PLATFORM_TOP / 2],
                                 physicsClientId=client)

    def _build(self) -> None:
        p, client, episode = self._p, self.client, self.episode
        floor = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
        world = [p.createMultiBody(0.0, floor, physicsClientId=client),
                 self._platform(self.destination)]
        if episode["source"] is not None:
            world.append(self._platform(episode["source"]))
        self._base_bodies = {}
        self._stale_bases = set()
        for agent, path in zip(self.agents, episode["paths"], strict=True):
            start = path(0.0)
            self._bases[agent.name] = tuple(start[:3].tolist())
            self._base_targets[agent.name] = tuple(start[:3].tolist())
            arm = self.load_arm(agent.name, self._mount(start[:3]), start[3:])
            visual = p.createVisualShape(p.GEOM_BOX, halfExtents=list(BASE_HALF_EXTENTS),
                                         rgbaColor=[0.95, 0.6, 0.1, 1.0],
                                         physicsClientId=client)
            self._base_bodies[agent.name] = p.createMultiBody(0.0, -1, visual,
                                                              physicsClientId=client)
            for link in range(-1, p.getNumJoints(arm.body, physicsClientId=client)):
                p.setCollisionFilterGroupMask(arm.body, link, 0, 0, physicsClientId=client)
            self._move_base(agent.name)
        self._sync_visuals()                          # the boxes where the episode starts
        for body in world:
            # the tool's group only: static bodies' contacts with one another change nothing
            p.setCollisionFilterGroupMask(body, -1, 0b01, 0b10, physicsClientId=client)
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(TOOL_HALF_EXTENTS),
                                       physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=list(TOOL_HALF_EXTENTS),
                                     rgbaColor=[0.85, 0.2, 0.15, 1.0], physicsClientId=client)
        if episode["source"] is not None:
            position = [*episode["source"], PLATFORM_TOP + TOOL_HALF_EXTENTS[2]]
        else:
            position = [0.0, 0.0, HANDOVER_HEIGHT]
        # the tool's frame as a gripper holds it: x along the bar, z down
        self.tool = p.createMultiBody(TOOL_MASS, shape, visual, position,
                                      _matrix_quaternion(_down([1.0, 0.0, 0.0])),
                                      physicsClientId=client)
        p.setCollisionFilterGroupMask(self.tool, -1, 0b10, 0b01, physicsClientId=client)
        self._tool_at = -1                            # no cached pose of the new tool
        self._holds: dict[str, tuple] = {}      # agent -> the tool's pose in its TCP's frame
        self._approach = {a.name: math.inf for a in self.agents}
        self._tcp_before = {a.name: (math.inf,) * 3 for a in self.agents}
        self._place = (*np.asarray(self.destination, dtype=float).tolist(),
                       PLATFORM_TOP + TOOL_HALF_EXTENTS[2])
        self._released_at = math.nan
        self._passes = 0
        if self.start_held:
            self._attach("agent0", snap=True)

    def _mount(self, base: np.ndarray) -> np.ndarray:
        """World pose of the arm's base on a mobile base at ``(x, y, yaw)``."""
        c, s = math.cos(base[2]), math.sin(base[2])
        return pose([base[0], base[1], MOUNT], np.array([[c, -s, 0.0], [s, c, 0.0],
                                                          [0.0, 0.0, 1.0]]))

    def _move_base(self, name: str) -> None:
        x, y, yaw = self._bases[name]
        self._p.resetBasePositionAndOrientation(
            self.arms[name].body, [x, y, MOUNT], [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)],
            physicsClientId=self.client)
        self._stale_bases.add(name)                   # its box is only seen: moved on render

    def _sync_visuals(self) -> None:
        p, client = self._p, self.client
        for name in self._stale_bases:
            x, y, yaw = self._bases[name]
            p.resetBasePositionAndOrientation(self._base_bodies[name], [x, y, MOUNT / 2],
                                              [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)],
                                              physicsClientId=client)
        self._stale_bases.clear()

    # ------------------------------------------------------------------ the tool
    # Poses as pybullet's (position, quaternion) tuples, composed by its multiplyTransforms:
    # every physics step moves the held tool and reads its ends, and 4 x 4 numpy frames
    # cost several times the arithmetic at this size.
    def _tcp_pose(self, name: str) -> tuple[Any, Any]:
        """The agent ``name``'s tool centre point: world position and quaternion."""
        p, arm = self._p, self.arms[name]
        state = p.getLinkState(arm.body, arm.tool, computeForwardKinematics=True,
                               physicsClientId=self.client)
        return p.multiplyTransforms(state[4], state[5], _TCP_SHIFT, _IDENTITY)

    def tcp_frame(self, name: str) -> np.ndarray:
        """World pose of the agent ``name``'s tool centre point, shape ``(4, 4)``."""
        return self.frame(*self._tcp_pose(name))

    def _tool_pose(self) -> tuple[Any, Any]:
        """The tool's world position and quaternion: read once per physics step.

        Only the physics step and :meth:`_place_held` move the tool, and both clear the
        cached pose (the step through its count, :meth:`_place_held` by resetting it).
        """
        if self._tool_at != self._steps:
            self._tool_cache = self._p.getBasePositionAndOrientation(
                self.tool, physicsClientId=self.client)
            self._tool_at = self._steps
        return self._tool_cache

    def grasp_point(self, end: float) -> np.ndarray:
        """World position of the tool's grasp point at its ``-x`` (``end=-1``) or ``+x`` end."""
        return np.array(self._grasp_point(end))

    def _grasp_point(self, end: float) -> tuple[float, float, float]:
        return transform_point(*self._tool_pose(), _GRASP_POINTS[end])

    def _free_end(self, taker: str) -> float:
        """The end a taker takes: the one nearer its base."""
        x, y, _ = self._bases[taker]
        ends = {e: math.hypot(point[0] - x, point[1] - y)
                for e in (-1.0, 1.0) for point in (self._grasp_point(e),)}
        return min(ends, key=ends.get)

    def _attach(self, name: str, *, snap: bool = False) -> None:
        if snap:                                     # the tool placed in the gripper
            relative = (tuple(GRIP), _IDENTITY)
        else:
            inverse = self._p.invertTransform(*self._tcp_pose(name))
            relative = self._p.multiplyTransforms(*inverse, *self._tool_pose())
        self._holds[name] = relative
        self._place_held()

    def _place_held(self) -> None:
        """Move a held tool with the gripper holding it (the last to take it)."""
        if not self._holds:
            return
        name = next(reversed(self._holds))
        p, client = self._p, self.client
        position, quaternion = p.multiplyTransforms(*self._tcp_pose(name), *self._holds[name])
        p.resetBasePositionAndOrientation(self.tool, position, quaternion,
                                          physicsClientId=client)
        self._tool_at = -1                            # moved: read its pose again
        p.resetBaseVelocity(self.tool, _ZERO, _ZERO, physicsClientId=client)

    # ------------------------------------------------------------------ events
    def _before_step(self, t: float) -> None:
        episode, dt = self.episode, self.time_step
        own = t - self._waited                        # agent 0's clock
        holds = self._holds
        if (episode["releases"] and "agent0" in holds and self.n_agents > 1
                and own >= episode["releases"][0] and self._waited + dt <= self.hold_s + 1e-9
                and "agent1" not in holds):
            self._waited += dt                        # hold still, waiting for the grasp
            own -= dt
        self.set_target("agent0", episode["paths"][0](own + dt))
        if (not holds and self._passes == 0 and episode["source"] is not None
                and own >= episode["grasps"][0]):
            if math.dist(self._tcp_pose("agent0")[0], self._grasp_point(1.0)) <= \
                    self.grasp_tolerance:
                self._attach("agent0")
            self._passes = -1 if "agent0" not in holds else 0     # missed: no retry
        reach, turn = self.base_speed * dt, _TURN_RATE * dt
        for agent in self.agents:                     # in floats: 3-vectors, every step
            name = agent.name
            x, y, yaw = self._bases[name]
            tx, ty, tyaw = self._base_targets[name]
            dx, dy = tx - x, ty - y
            dyaw = (tyaw - yaw + math.pi) % (2 * math.pi) - math.pi
            if dx != 0.0 or dy != 0.0 or dyaw != 0.0:  # a base at its target stays put
                self._bases[name] = (x + min(max(dx, -reach), reach),
                                     y + min(max(dy, -reach), reach),
                                     yaw + min(max(dyaw, -turn), turn))
                self._move_base(name)

    def _after_step(self, t: float) -> None:
        outcome = self.outcome
        if outcome.done:
            return
        holds = self._holds
        self._place_held()
        names = [a.name for a in self.agents]
        if holds:
            holder = next(reversed(holds))
            i = names.index(holder)
            if len(holds) == 1 and i + 1 < len(names):          # the next one comes in
                taker = names[i + 1]
                end = self._free_end(taker)
                tcp = self._tcp_pose(taker)[0]
                distance = math.dist(tcp, self._grasp_point(end))
                speed = math.dist(tcp, self._tcp_before[taker]) / self.time_step
                self._tcp_before[taker] = tcp
                if (distance <= self.grasp_tolerance and speed <= GRASP_SPEED
                        and distance > self._approach[taker] - 1e-5):
                    self._attach(taker)
                self._approach[taker] = distance
            elif len(holds) == 2:                               # the giver lets go
                del holds[names[i - 1]]
                self._passes += 1
            if len(holds) == 1 and holder == names[-1]:
                centre = self._tool_pose()[0]
                if math.dist(centre, self._place) <= self.place_tolerance:
                    holds.clear()
                    self._released_at = t
            if (holds and len(holds) == 1 and holder == "agent0" and self.n_agents > 1
                    and self._waited >= self.hold_s - 1e-9 and "agent1" not in holds):
                holds.clear()                                   # waited enough: let go
        position = self._tool_pose()[0]
        if not holds and position[2] < DROP_HEIGHT:
            self._finish(False, DROPPED)
        elif not holds and self._passes < 0:
            self._finish(False, "the tool was not picked up")
        elif not holds and t >= self._released_at + 0.5:
            error = [a - b for a, b in zip(position, self._place, strict=True)]
            if math.hypot(error[0], error[1]) <= self.place_tolerance and abs(error[2]) < 0.02:
                self._finish(True, "the tool is on the destination", self._released_at)
            elif not math.isnan(self._released_at):
                self._finish(False, "the tool is not on its place")

    def _fields(self) -> dict[str, Any]:
        return {"task": 0, "passes": max(self._passes, 0), "giver_waited": float(self._waited),
                "dropped": self.outcome.reason == DROPPED}

class Brigade(Relay):
    """``brigade``: 3 (to 5) agents fetch a tool from a random platform and pass it on."""

    def _meetings(self, rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray]:
        meetings = [(self.homes[i] + self.homes[i + 1]) / 2 for i in range(self.n_agents - 1)]
        source = np.array([-0.9 + rng.uniform(-0.3, 0.3), rng.uniform(-0.6, 0.6)])
        return meetings, source


class MobileMeet(Relay):
    """``mobile-meet``: two agents meet at a random point on a 1.5 m circle to pass a tool."""

    start_held = True

    def __init__(self, render_mode: str | None = None, *, agents: int = 2,
                 **params: Any) -> None:
        if agents != 2:
            raise ValueError(f"mobile-meet has 2 agents, got agents={agents!r}")
        super().__init__(render_mode, agents=2, **params)

    def _meetings(self, rng: np.random.Generator) -> tuple[list[np.ndarray], None]:
        angle = rng.uniform(0.0, 2 * math.pi)
        centre = (self.homes[0] + self.homes[1]) / 2
        return [centre + 1.5 * np.array([math.cos(angle), math.sin(angle)])], None
