"""The scene base: a headless pybullet world of UR arms as a ``gymnasium.Env`` and a runtime.

A :class:`Scene` owns one physics client (``pybullet.DIRECT``, or the GUI with
``render_mode="human"``) and never touches pybullet's default client, so several scenes can
live in one process. Time is simulated: the physics advances in fixed steps of
:attr:`Scene.time_step` only when :meth:`Scene.sleep` (or :meth:`Scene.step`) asks for it,
so the runtime loop runs as fast as the CPU allows::

    scene.reset(seed=1)
    loop = Loop(scene.sensor(), model.session(), scene.robots(), rate_hz=50,
                clock=scene.clock, sleep=scene.sleep)
    loop.run()

Each physics step the observed agent follows its scripted expert; the controlled agents
hold the last targets given through :meth:`Scene.step` or their :class:`SceneRobot`.
Every ``1 / sample_rate_hz`` seconds the joints of all agents are sampled (with the
scene's sensor noise) and mapped to the agents' DOFs (the joints themselves, or a TCP
pose: :meth:`Scene._dof_values`): the observed columns feed :class:`SceneSensor`, all of
them a recording (:meth:`Scene.samples`).

A scene subclass builds its world in :meth:`Scene._build`, draws an episode in
:meth:`Scene._draw` (into :attr:`Scene.episode`, with its ``duration``), drives its script
in :meth:`Scene._before_step` and checks its events in :meth:`Scene._after_step`, deciding
the episode with :meth:`Scene._finish`. An agent's DOFs are its joints unless the scene maps
them: :meth:`Scene._dof_values` (joints to DOFs, for samples and states),
:meth:`Scene.command` (DOFs to joint targets), :meth:`Scene.dof_state` and
:meth:`Scene._dof_bounds` (the action's box); the handovers' task space is one such map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium
import numpy as np

from mixip.agents import Agent
from mixip.interfaces import Reading, RobotState

from .ur_models import JOINT_NAMES, TOOL_LINK, get_model, model_path

__all__ = ["Arm", "Outcome", "Scene", "SceneRobot", "SceneSensor", "quaternion_rotation",
           "transform_point"]


@dataclass
class Arm:
    """One UR arm loaded in a scene.

    Attributes
    ----------
    name : str
        The agent it plays.
    body : int
        Its pybullet body id.
    joints : tuple of int
        pybullet joint indices of the six revolute joints, base to wrist.
    tool : int
        pybullet link index of ``tool0``.
    effort : ndarray, shape (6,)
        Motor forces (the URDF's effort limits, N m).
    target : ndarray, shape (6,)
        The current joint-position targets.
    lower, upper : ndarray, shape (6,)
        Joint position limits (targets are clipped to them).
    """

    name: str
    body: int
    joints: tuple[int, ...]
    tool: int
    effort: np.ndarray
    target: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


@dataclass
class Outcome:
    """How an episode went so far.

    Attributes
    ----------
    done : bool
        Whether the episode is decided (success or failure).
    success : bool
    reason : str
        Why it ended (empty while running).
    completed_at : float
        Simulated time of success (``nan`` otherwise).
    fields : dict
        The scene's own measurements (e.g. distances at events).
    """

    done: bool = False
    success: bool = False
    reason: str = ""
    completed_at: float = math.nan
    fields: dict[str, Any] = field(default_factory=dict)


class Scene(gymnasium.Env):
    """A pybullet scene of UR arms: observed agent scripted, controlled agents commanded.

    Parameters
    ----------
    render_mode : {None, "rgb_array", "human"}
        ``"human"`` opens the pybullet GUI; otherwise the scene is headless and
        ``"rgb_array"`` frames come from the TINY renderer.
    sensor_noise : float
        Standard deviation (rad) of the Gaussian noise on every sampled joint position.
    time_step : float
        Physics time step in seconds.
    sample_rate_hz : float
        Rate of the joint samples, of :meth:`step` and of the recordings.
    position_gain : float
        pybullet's position-control gain of the motors (the fraction of the position error
        its velocity target closes in one time step).

    Attributes
    ----------
    agents : tuple of Agent
        The agents, observed first.
    observed : str
        The observed agent's name.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 50}
    agents: tuple[Agent, ...] = ()
    observed: str = ""
    #: Size of ``rgb_array`` frames.
    render_size = (320, 240)
    #: Reasons of a failed episode that are also faults of the controlled robots.
    faults: tuple[str, ...] = ()
    #: The camera of ``rgb_array`` frames: target (m), distance (m), yaw and pitch (deg).
    camera: tuple[tuple[float, float, float], float, float, float] = ((0.0, 0.0, 0.9), 3.2,
                                                                      30.0, -25.0)

    def __init__(self, render_mode: str | None = None, *, sensor_noise: float = 1e-3,
                 time_step: float = 1.0 / 120.0, sample_rate_hz: float = 50.0,
                 position_gain: float = 0.8) -> None:
        import pybullet

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        if not (sensor_noise >= 0 and math.isfinite(sensor_noise)):
            raise ValueError(f"sensor_noise must be a finite standard deviation >= 0, got "
                             f"{sensor_noise!r}")
        self.render_mode = render_mode
        self.sensor_noise = float(sensor_noise)
        self.time_step = float(time_step)
        self.sample_rate_hz = float(sample_rate_hz)
        self.position_gain = float(position_gain)
        self.metadata = {**self.metadata, "render_fps": int(round(self.sample_rate_hz))}
        self._p = pybullet
        mode = pybullet.GUI if render_mode == "human" else pybullet.DIRECT
        self.client = pybullet.connect(mode)
        self.arms: dict[str, Arm] = {}
        self._motors: dict[str, tuple[list, list, list]] = {}   # joints, forces, gains
        self.outcome = Outcome()
        self._steps = 0
        self._time = 0.0
        self._samples: list[tuple[float, np.ndarray]] = []
        self._next_sample = 0
        self._noise = np.random.default_rng(0)
        self._episode_ready = False
        self.episode: dict[str, Any] = {}
        self._waited = 0.0                    # how long the observed agent has stood waiting
        self._waits: list[float] = []         # that, at every physics step
        self._frame_every: float | None = None
        self._frames: list[tuple[float, np.ndarray]] = []
        n_joints = sum(self._n_joints(a) for a in self.agents)
        controlled = [a for a in self.agents if a.name != self.observed]
        bounds = [self._dof_bounds(a) for a in controlled]
        self.action_space = gymnasium.spaces.Box(np.concatenate([b[0] for b in bounds]),
                                                 np.concatenate([b[1] for b in bounds]),
                                                 dtype=np.float64)
        extra_low, extra_high = self._extra_bounds()
        joint_low = np.full(n_joints, -2 * math.pi)
        self.observation_space = gymnasium.spaces.Box(
            np.concatenate([joint_low, extra_low]), np.concatenate([-joint_low, extra_high]),
            dtype=np.float64)

    # ------------------------------------------------------------------ to override
    def _joint_bounds(self, agent: Agent) -> tuple[np.ndarray, np.ndarray]:
        model = get_model(self._arm_model(agent.name))
        return np.array(model.lower), np.array(model.upper)

    def _dof_bounds(self, agent: Agent) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of a controlled agent's DOFs, the action's (default: ``-|lower|, |lower|``).

        A symmetric box around the joint limits' (``check_env`` samples actions from it).
        """
        low = self._joint_bounds(agent)[0]
        return low, -low

    def _n_joints(self, agent: Agent) -> int:
        """Number of joints of the agent's arm (default: its DOFs, which are its joints)."""
        return agent.dofs

    def _dof_values(self, name: str, q: np.ndarray, *, keep: bool = False) -> np.ndarray:
        """The agent ``name``'s DOFs at its joints ``q`` (default: the joints themselves).

        ``keep``: ``q`` is a sample of the recording (a DOF map with a state, such as an
        unwrapped angle, keeps it).
        """
        return q

    def command(self, name: str, values: np.ndarray) -> None:
        """Set the agent ``name``'s targets from values of its DOFs (default: its joints)."""
        self.set_target(name, values)

    def dof_state(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Values and rates of the agent ``name``'s DOFs now (default: :meth:`joints`)."""
        return self.joints(name)

    def _arm_model(self, name: str) -> str:
        """The UR model the agent ``name`` is (``"ur10"``)."""
        raise NotImplementedError

    def _extra_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the observation entries after the joints, shapes ``(E,)``."""
        return np.zeros(0), np.zeros(0)

    def _extra_observation(self) -> np.ndarray:
        """The observation entries after the joints, shape ``(E,)``."""
        return np.zeros(0)

    def _build(self) -> None:
        """Load the world (after ``resetSimulation``) for the episode drawn by :meth:`_draw`."""
        raise NotImplementedError

    def _draw(self, rng: np.random.Generator) -> None:
        """Draw the episode's random parameters and plan its scripts."""
        raise NotImplementedError

    def _before_step(self, t: float) -> None:
        """Set the observed agent's targets and run its events due at time ``t``."""
        raise NotImplementedError

    def _after_step(self, t: float) -> None:
        """Check the scene's events (grasps, drops, success) after the step to ``t``."""
        raise NotImplementedError

    @property
    def duration(self) -> float:
        """Length in seconds of the expert's episode (the recorded demonstration).

        ``episode["duration"]``, which :meth:`_draw` plans.
        """
        return self.episode["duration"]

    @property
    def time_limit(self) -> float:
        """Simulated seconds after which an undecided episode is truncated: 1.3 x duration."""
        return 1.3 * self.duration

    def _fields(self) -> dict[str, Any]:
        """The scene's own measurements so far, merged into :meth:`info`."""
        return {}

    def _finish(self, success: bool, reason: str, completed_at: float = math.nan) -> None:
        """Decide the episode: its outcome, the time of success and the measurements."""
        outcome = self.outcome
        outcome.done, outcome.success, outcome.reason = True, success, reason
        outcome.completed_at = completed_at if success else math.nan
        outcome.fields.update(self._fields())

    def expert_action(self) -> np.ndarray:
        """The scripted expert's targets of the controlled agents one sample period ahead."""
        raise NotImplementedError

    # ------------------------------------------------------------------ pybullet helpers
    def load_arm(self, name: str, base: np.ndarray, q: np.ndarray) -> Arm:
        """Load the agent ``name``'s arm at world pose ``base`` (shape ``(4, 4)``), joints ``q``.

        The arm's base is fixed; its motors hold ``q``.
        """
        p, client = self._p, self.client
        quaternion = _matrix_quaternion(base[:3, :3])
        body = p.loadURDF(str(model_path(self._arm_model(name))), base[:3, 3].tolist(),
                          quaternion, useFixedBase=True, physicsClientId=client)
        joints, effort, tool = {}, {}, -1
        for j in range(p.getNumJoints(body, physicsClientId=client)):
            info = p.getJointInfo(body, j, physicsClientId=client)
            joint, link = info[1].decode(), info[12].decode()
            if joint in JOINT_NAMES:
                joints[joint], effort[joint] = j, info[10]
            if link == TOOL_LINK:
                tool = j
        indices = tuple(joints[n] for n in JOINT_NAMES)
        for j, qj in zip(indices, q, strict=True):
            p.resetJointState(body, j, float(qj), physicsClientId=client)
        model = get_model(self._arm_model(name))
        arm = Arm(name, body, indices, tool, np.array([effort[n] for n in JOINT_NAMES]),
                  np.array(q, dtype=float), np.array(model.lower), np.array(model.upper))
        self.arms[name] = arm
        self._motors[name] = (list(indices), arm.effort.tolist(),
                              [self.position_gain] * len(indices))
        self._apply_targets(arm)
        return arm

    def _apply_targets(self, arm: Arm) -> None:
        joints, forces, gains = self._motors[arm.name]
        self._p.setJointMotorControlArray(
            arm.body, joints, self._p.POSITION_CONTROL, targetPositions=arm.target.tolist(),
            forces=forces, positionGains=gains, physicsClientId=self.client)

    def set_target(self, name: str, q: np.ndarray) -> None:
        """Set the joint-position targets of the agent ``name`` (shape ``(6,)``)."""
        arm = self.arms[name]
        # np.clip's own overhead is twice that of the two ufuncs it comes to
        target = np.minimum(np.maximum(np.asarray(q, dtype=float), arm.lower), arm.upper)
        if (target == arm.target).all():      # the motors hold these already (a scripted
            return                            # agent standing still, every physics step)
        arm.target = target
        self._apply_targets(arm)

    def joints(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities of the agent ``name``, shapes ``(6,)``."""
        states = self._joint_states(name)
        return (np.array([s[0] for s in states]), np.array([s[1] for s in states]))

    def _positions(self, name: str) -> list[float]:
        """The positions of :meth:`joints` as floats: the sampling path, without the rates."""
        return [s[0] for s in self._joint_states(name)]

    def _joint_states(self, name: str) -> list:
        """The joint states (pybullet's tuples) of the agent ``name``'s arm."""
        arm = self.arms[name]
        return self._p.getJointStates(arm.body, list(arm.joints), physicsClientId=self.client)

    def tool_pose(self, name: str) -> np.ndarray:
        """World pose of the agent ``name``'s ``tool0`` link, shape ``(4, 4)``.

        pybullet's own link frame, rounded to float32 (about 1e-7 m; see
        :func:`~mixip.simulators.ur_models.link_frame` for the float64 one).
        """
        arm = self.arms[name]
        state = self._p.getLinkState(arm.body, arm.tool, computeForwardKinematics=True,
                                     physicsClientId=self.client)
        return self.frame(state[4], state[5])

    def frame(self, position: Any, quaternion: Any) -> np.ndarray:
        """The transform of a pybullet position and quaternion ``(x, y, z, w)``, ``(4, 4)``.

        The rotation of :func:`quaternion_rotation`.
        """
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = quaternion_rotation(quaternion)
        return np.array([[r00, r01, r02, position[0]], [r10, r11, r12, position[1]],
                         [r20, r21, r22, position[2]], [0.0, 0.0, 0.0, 1.0]])

    # ------------------------------------------------------------------ time
    def clock(self) -> float:
        """Simulated time in seconds since the episode's reset."""
        return self._time

    def sleep(self, seconds: float) -> None:
        """Advance the simulated time by ``seconds``, stepping the physics (fixed steps)."""
        if not self._episode_ready:
            raise RuntimeError("call reset() before running the scene")
        self._time += max(float(seconds), 0.0)
        dt = self.time_step
        while (self._steps + 0.5) * dt <= self._time:
            t = self._steps * dt
            self._before_step(t)
            self._waits.append(self._waited)
            self._p.stepSimulation(physicsClientId=self.client)
            self._steps += 1
            t = self._steps * dt
            self._after_step(t)
            if self.render_mode == "human":
                self._sync_visuals()
            while t + 1e-9 >= self._next_sample / self.sample_rate_hz:
                self._sample(self._next_sample / self.sample_rate_hz)
            if self._frame_every is not None and t + 1e-9 >= len(self._frames) * self._frame_every:
                self._frames.append((t, self.render()))

    def capture(self, every: float | None) -> None:
        """Keep an RGB frame (:meth:`render`) every ``every`` simulated seconds of an episode.

        Frames are taken from the next :meth:`reset` on (the first at ``t = 0``) and read
        with :meth:`frames`; ``None`` stops capturing.

        Raises
        ------
        ValueError
            When the scene was not made with ``render_mode="rgb_array"``, or ``every`` is
            not a positive number of seconds.
        """
        if every is not None:
            if self.render_mode != "rgb_array":
                raise ValueError(f"capturing frames needs render_mode='rgb_array', this scene "
                                 f"has render_mode={self.render_mode!r}")
            if not (every > 0 and math.isfinite(every)):
                raise ValueError(f"every must be a positive number of seconds, got {every!r}")
            every = float(every)
        self._frame_every = every

    def frames(self) -> list[tuple[float, np.ndarray]]:
        """The frames captured since the last reset, as ``(t, image)``.

        ``image`` has shape ``(height, width, 3)``, dtype uint8 (:attr:`render_size`).
        """
        return list(self._frames)

    def _sample(self, t: float) -> None:
        parts = [self._positions(a.name) for a in self.agents]
        q = np.array([v for part in parts for v in part])
        if self.sensor_noise > 0:
            q = q + self._noise.normal(0.0, self.sensor_noise, q.size)
        start, values = 0, []
        for agent, part in zip(self.agents, parts, strict=True):
            values.append(self._dof_values(agent.name, q[start:start + len(part)], keep=True))
            start += len(part)
        self._samples.append((t, np.concatenate(values)))
        self._next_sample += 1

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """Times and samples of all agents' DOFs so far, shapes ``(n,)`` and ``(n, D)``."""
        times = np.array([t for t, _ in self._samples])
        return times, np.array([q for _, q in self._samples])

    def true_phase(self, t: float) -> float:
        """The observed agent's phase at time ``t``: its own clock over the expert's duration.

        The observed agent's clock is the scene's, less ``_waited``: the time it has stood
        still waiting for a controlled agent (a giver for the taker's grasp), as the scene's
        :meth:`_before_step` counts it; it is logged every physics step.
        """
        waits = self._waits
        waited = waits[min(int(round(t / self.time_step)), len(waits) - 1)] if waits else 0.0
        return min(max((t - waited) / self.duration, 0.0), 1.0)

    @property
    def finished(self) -> bool:
        """Whether the episode is decided or past its time limit."""
        return self.outcome.done or self._time >= self.time_limit

    # ------------------------------------------------------------------ gymnasium
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; the same ``seed`` gives the same episode, bit for bit.

        Returns
        -------
        observation : ndarray, shape (observation_space.shape[0],)
        info : dict
            The episode's drawn parameters.
        """
        super().reset(seed=seed)
        p, client = self._p, self.client
        p.resetSimulation(physicsClientId=client)
        p.setPhysicsEngineParameter(fixedTimeStep=self.time_step, deterministicOverlappingPairs=1,
                                    physicsClientId=client)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
        self.arms, self._motors = {}, {}
        self.outcome = Outcome()
        self._waited, self._waits = 0.0, []
        self._steps, self._time = 0, 0.0
        self._samples, self._next_sample = [], 0
        episode, noise = self.np_random.spawn(2)
        self._noise = noise
        self._draw(episode)
        self._build()
        self._episode_ready = True
        self._sample(0.0)
        self._frames = [] if self._frame_every is None else [(0.0, self.render())]
        return self._observation(), self.info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the controlled agents' targets ``action`` for one sample period.

        Parameters
        ----------
        action : ndarray, shape (Q,)
            Targets of the controlled agents' DOFs, in agent order (:meth:`command`).

        Returns
        -------
        observation, reward, terminated, truncated, info
            ``reward`` is 1 on the step the episode succeeds, else 0; ``terminated`` when
            the episode is decided, ``truncated`` at the time limit.
        """
        action = np.asarray(action, dtype=float)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got "
                             f"{action.shape}")
        start = 0
        for agent in self.agents:
            if agent.name != self.observed:
                self.command(agent.name, action[start:start + agent.dofs])
                start += agent.dofs
        was_done = self.outcome.done
        self.sleep(1.0 / self.sample_rate_hz)
        reward = 1.0 if self.outcome.success and not was_done else 0.0
        terminated = bool(self.outcome.done)
        truncated = bool(not terminated and self._time >= self.time_limit)
        return self._observation(), reward, terminated, truncated, self.info()

    def _observation(self) -> np.ndarray:
        q = np.concatenate([self.joints(a.name)[0] for a in self.agents])
        obs = np.concatenate([q, self._extra_observation()])
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def info(self) -> dict[str, Any]:
        """The simulated time, the outcome so far and the scene's measurements."""
        return {"t": self._time, "success": self.outcome.success, "done": self.outcome.done,
                "reason": self.outcome.reason, **self.outcome.fields, **self._fields()}

    def _sync_visuals(self) -> None:
        """Bring bodies that are only seen (no collision shape) to where they belong.

        Called before a frame is rendered and, with the GUI, after every physics step; a
        scene that moves such bodies with its agents defers their moves to here.
        """

    def render(self) -> np.ndarray | None:
        """An RGB frame, shape ``(height, width, 3)`` (``rgb_array``), else ``None``."""
        if self.render_mode != "rgb_array":
            return None
        self._sync_visuals()
        p = self._p
        width, height = self.render_size
        target, distance, yaw, pitch = self.camera
        view = p.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw, pitch, 0.0, 2,
                                                   physicsClientId=self.client)
        projection = p.computeProjectionMatrixFOV(55.0, width / height, 0.05, 20.0,
                                                  physicsClientId=self.client)
        image = p.getCameraImage(width, height, view, projection,
                                 renderer=p.ER_TINY_RENDERER, physicsClientId=self.client)
        rgba = np.reshape(np.asarray(image[2], dtype=np.uint8), (height, width, 4))
        return rgba[:, :, :3].copy()

    def close(self) -> None:
        """Disconnect the physics client (may be called twice)."""
        if self.client is not None and self._p.isConnected(physicsClientId=self.client):
            self._p.disconnect(physicsClientId=self.client)
        self.client = None
        self._episode_ready = False

    # ------------------------------------------------------------------ runtime
    def sensor(self, *, known_phase: bool = True) -> SceneSensor:
        """A :class:`~mixip.interfaces.Sensor` of the observed agent's sampled joints.

        Parameters
        ----------
        known_phase : bool
            Put the true phase in every reading's ``data["phase"]`` (for a known-phase
            model); otherwise the readings carry no phase.
        """
        return SceneSensor(self, known_phase=known_phase)

    def robots(self) -> dict[str, SceneRobot]:
        """One :class:`~mixip.interfaces.Robot` per controlled agent, by agent name."""
        return {a.name: SceneRobot(self, a.name) for a in self.agents if a.name != self.observed}

    def fault(self, name: str) -> str | None:
        """Why the agent ``name`` cannot go on, or ``None``.

        The episode's reason once it failed with one of :attr:`faults` (a dropped tool).
        """
        reason = self.outcome.reason
        return reason if reason in self.faults else None


class SceneSensor:
    """The observed agent's joints, sampled by the scene (a :class:`~mixip.interfaces.Sensor`).

    ``read(0)`` returns the next sample already taken or ``None``; a positive or ``None``
    timeout lets simulated time pass (the physics steps) until the next sample, as waiting
    on a real sensor would. ``finished`` is true once the episode is decided or past its
    time limit (the runtime loop then ends with ``"sensor end"``).
    """

    def __init__(self, scene: Scene, *, known_phase: bool = True) -> None:
        self.scene = scene
        self.known_phase = bool(known_phase)
        self.topic = f"/scene/{scene.observed}"
        self._next = 0
        self._closed = False
        names = [a.name for a in scene.agents]
        start = sum(a.dofs for a in scene.agents[:names.index(scene.observed)])
        self._columns = slice(start, start + scene.agents[names.index(scene.observed)].dofs)

    @property
    def finished(self) -> bool:
        """Whether the scene's episode is over."""
        return self.scene.finished

    def read(self, timeout: float | None = None) -> Reading | None:
        """The next sample of the observed agent, or ``None`` within ``timeout`` seconds.

        Parameters
        ----------
        timeout : float or None
            Simulated seconds to wait (``0``: poll, ``None``: until the next sample).

        Returns
        -------
        Reading or None
            ``values`` shape ``(P,)``; ``data`` holds ``phase`` (with ``known_phase``).
        """
        scene = self.scene
        if self._closed:
            return None
        if self._next >= len(scene._samples):
            due = scene._next_sample / scene.sample_rate_hz - scene.clock()
            if timeout is not None and due > timeout:
                if timeout > 0:
                    scene.sleep(timeout)
                return None
            scene.sleep(max(due, 0.0) + 0.5 * scene.time_step)
        t, q = scene._samples[self._next]
        self._next += 1
        data = {"phase": scene.true_phase(t)} if self.known_phase else {}
        return Reading(float(t), self._next, q[self._columns].copy(), data)

    def close(self) -> None:
        """Stop reading (may be called twice)."""
        self._closed = True


class SceneRobot:
    """A controlled arm of a scene (a :class:`~mixip.interfaces.Robot`).

    ``command(q, dt)`` sets the arm's joint-position targets (pybullet position control at
    the URDF's effort limits); ``state()`` reads its joints, with ``fault`` set when the
    scene reports one (a dropped tool); ``stop()`` holds the joints where they are.
    """

    def __init__(self, scene: Scene, name: str) -> None:
        self.scene = scene
        self.name = name
        self.topic = f"/robot/{name}/state"
        self.n_joints = next(a.dofs for a in scene.agents if a.name == name)
        self.commands = 0

    def state(self) -> RobotState:
        """The values and rates of the agent's DOFs now (its joints', or its TCP's)."""
        q, qd = self.scene.dof_state(self.name)
        return RobotState(self.scene.clock(), q, qd, self.scene.fault(self.name))

    def command(self, q: np.ndarray, dt: float) -> None:
        """Set the targets of the agent's DOFs, ``q`` (shape ``(n_joints,)``), due in ``dt`` s.

        Through :meth:`Scene.command`: joint targets, or a TCP pose the scene's inverse
        kinematics turns into joint targets.
        """
        target = np.asarray(q, dtype=float)
        if target.shape != (self.n_joints,) or not np.all(np.isfinite(target)):
            raise ValueError(f"command must be {self.n_joints} finite values of the agent's "
                             f"DOFs, got shape {target.shape}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.scene.command(self.name, target)
        self.commands += 1

    def stop(self) -> None:
        """Hold the joints where they are."""
        self.scene.set_target(self.name, self.scene.joints(self.name)[0])

    def close(self) -> None:
        """Nothing to release (the scene owns the physics)."""


def _check_timing(speed: Any, delay: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """The experts' ranges of duration factors (low > 0) and of reaction delays, as floats."""
    for label, pair in (("speed", speed), ("delay", delay)):
        if len(pair) != 2 or not 0 <= pair[0] <= pair[1] or (label == "speed" and pair[0] <= 0):
            raise ValueError(f"{label} must be a range (low, high) with 0 <= low <= high, got "
                             f"{pair!r}")
    return (float(speed[0]), float(speed[1])), (float(delay[0]), float(delay[1]))


def _check_positive(**values: Any) -> None:
    """Raise naming the first of ``values`` that is not a positive finite number."""
    for label, value in values.items():
        if not (value > 0 and math.isfinite(value)):
            raise ValueError(f"{label} must be a positive number, got {value!r}")


def _check_seconds(label: str, value: Any) -> float:
    """``value`` as a float if it is a finite number of seconds >= 0, else raise."""
    if not (value >= 0 and math.isfinite(value)):
        raise ValueError(f"{label} must be a number of seconds >= 0, got {value!r}")
    return float(value)


def quaternion_rotation(quaternion: Any) -> tuple[tuple[float, float, float], ...]:
    """Rows of the rotation of a quaternion ``(x, y, z, w)``, in floats.

    Bullet's own formula (``btMatrix3x3::setRotation``, ``s = 2 / |q|^2``), so the rows equal
    pybullet's ``getMatrixFromQuaternion`` bit for bit; written out because the scenes
    read poses every physics step, and that call and the array it fills cost five times as
    much.
    """
    x, y, z, w = quaternion
    s = 2.0 / (x * x + y * y + z * z + w * w)
    xs, ys, zs = x * s, y * s, z * s
    wx, wy, wz, xx, xy, xz, yy, yz, zz = (w * xs, w * ys, w * zs, x * xs, x * ys, x * zs,
                                          y * ys, y * zs, z * zs)
    return ((1.0 - (yy + zz), xy - wz, xz + wy), (xy + wz, 1.0 - (xx + zz), yz - wx),
            (xz - wy, yz + wx, 1.0 - (xx + yy)))


def transform_point(position: Any, quaternion: Any, point: Any) -> tuple[float, float, float]:
    """World coordinates of ``point`` (3 floats) given in the frame of a pybullet pose."""
    rows = quaternion_rotation(quaternion)
    return tuple(o + r[0] * point[0] + r[1] * point[1] + r[2] * point[2]
                 for o, r in zip(position, rows, strict=True))


def _matrix_quaternion(rotation: np.ndarray) -> list[float]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix (shape ``(3, 3)``).

    Shepperd's method: from the largest of the trace and the diagonal, so the division is
    always by a number >= 1/2 (scipy's ``Rotation.from_matrix`` gives the same, up to the
    sign, at a hundred times the cost of this loop-free form, which the scenes call every
    physics step).
    """
    # in Python floats (the same IEEE arithmetic as numpy's scalars, at a tenth the cost)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(rotation,
                                                                   dtype=float).tolist()
    trace = r00 + r11 + r22
    if trace > max(r00, r11, r22):
        w = 0.5 * math.sqrt(1.0 + trace)
        f = 0.25 / w
        q = ((r21 - r12) * f, (r02 - r20) * f, (r10 - r01) * f, w)
    elif r00 >= r11 and r00 >= r22:
        x = 0.5 * math.sqrt(1.0 + r00 - r11 - r22)
        f = 0.25 / x
        q = (x, (r01 + r10) * f, (r02 + r20) * f, (r21 - r12) * f)
    elif r11 >= r22:
        y = 0.5 * math.sqrt(1.0 - r00 + r11 - r22)
        f = 0.25 / y
        q = ((r01 + r10) * f, y, (r12 + r21) * f, (r02 - r20) * f)
    else:
        z = 0.5 * math.sqrt(1.0 - r00 - r11 + r22)
        f = 0.25 / z
        q = ((r02 + r20) * f, (r12 + r21) * f, z, (r10 - r01) * f)
    norm = math.sqrt(sum(v * v for v in q))
    return [float(v) / norm for v in q]
