r"""Synthetic multi-agent interaction benchmarks (pure numpy).

These generators are the embedded default data of mixip (used by ``mixip demo``,
``mixip bench`` and the test-suite). They are deterministic given a seed, fast
(50 demonstrations take a few milliseconds) and produce joint-space trajectories
in radians that stay within about :math:`\pm 2.5`.

Generative model
----------------
**Fixed kinematic maps.** Every agent :math:`a` (index 0, 1, ...) with :math:`D`
joints owns a fixed, smooth, nonlinear map from a task-space point
:math:`p \in \mathbb{R}^3` (metres) to a joint target,

.. math::

    g_a(p) = r_a + \alpha_a \odot \tanh\big(W_a (p - o_a) + b_a\big),

with rest pose :math:`r_{a,j} \sim U(-0.6, 0.6)`, amplitude
:math:`\alpha_{a,j} \sim U(0.8, 1.4)`, gain :math:`W_{a,jk} \sim N(0, 4^2)` and bias
:math:`b_{a,j} \sim U(-1, 1)`. These parameters are drawn **once** from a
generator seeded by ``(_MODEL_SEED, a, j)``, so they are the same for every call,
differ between agents, and joint :math:`j` of a 7-dof agent equals joint :math:`j`
of a 6-dof agent. :math:`o_a` is the centre of the agent's workspace. Hence
:math:`|g_{a,j}| < 2` and, for :math:`D \ge 3` (:math:`W_a` of rank 3 almost
surely, :math:`\tanh` strictly monotone), :math:`g_a` is injective: the point, and
therefore every other agent's target, is a deterministic function of one agent's
final pose.

**Per demonstration** :math:`n`:

* length :math:`T_n \sim U\{T_{min}, \dots, T_{max}\}` samples at normalised time
  :math:`t_i = i / (T_n - 1)`;
* a smooth, strictly monotone time warp shared by all agents (one common phase),

  .. math::

      z(t) = t + c_1 \frac{\sin(\pi t)}{\pi} + c_2 \frac{\sin(2\pi t)}{2\pi},
      \qquad c_1, c_2 \sim U(-w/2, w/2),

  with :math:`w` = ``time_warp`` :math:`\in [0, 1)`, so :math:`z(0) = 0`,
  :math:`z(1) = 1` and :math:`z'(t) \ge 1 - |c_1| - |c_2| \ge 1 - w > 0`;
* a start pose :math:`q^0_a = r_a + \epsilon_a`, :math:`\epsilon_a \sim N(0, 0.02^2 I)`
  (rest pose plus small jitter);
* minimum-jerk reaching segments with :math:`s(u) = 10u^3 - 15u^4 + 6u^5`: an agent
  that moves to goals :math:`h_1, h_2, \dots` during phase intervals
  :math:`[\tau^0_m, \tau^1_m]` follows

  .. math::

      q_a(z) = q^0_a + \sum_m (h_m - h_{m-1})\,
      s\Big(\mathrm{clip}\big(\tfrac{z - \tau^0_m}{\tau^1_m - \tau^0_m}, 0, 1\big)\Big),
      \qquad h_0 = q^0_a,

  which is :math:`C^2` (zero velocity and acceleration at every segment end) and
  holds the last goal afterwards (reach-and-hold, no return movement);
* i.i.d. sensor noise: :math:`y_{i} = q(z(t_i)) + \eta_i`,
  :math:`\eta_i \sim N(0, \sigma^2 I)` with :math:`\sigma` = ``noise_std`` on every
  sample of every column. The noise is always drawn, so for a given seed the
  noise-free signal does not depend on ``noise_std``.

**Handover** (:func:`synthetic_handover`): agents ``"leader"`` (observed, index 0)
and ``"follower"`` (controlled, index 1) share the workspace centre
:math:`c = (0.6, 0, 0.3)`. Task :math:`k` of :math:`K` has centre :math:`c` if
:math:`K = 1`, else :math:`c + 0.4 (\cos\theta_k, \sin\theta_k, 0)` with
:math:`\theta_k = 2\pi k / K`. The point is uniform in a ball of radius
:math:`\rho_K = \min(0.15, d_K / 8)` around its task centre, :math:`d_K` being the
smallest distance between two centres, so tasks are well separated. The leader moves
to :math:`g_0(p)` over :math:`z \in [0, 1]`; the follower reacts with a delay
:math:`\delta \sim U(0, \delta_{max})` and moves to :math:`g_1(p)` over
:math:`z \in [\delta, 1]`: both reach the interaction point at the end.

**Bucket brigade** (:func:`synthetic_bucket_brigade`): :math:`A` agents
``"agent0"`` (observed) ... ``"agent{A-1}"`` stand in a row; agent :math:`a` has
workspace centre :math:`o_a = c + (0, 0.4 (a - 1/2), 0)`. Handover :math:`k` (from
agent :math:`k` to :math:`k + 1`, :math:`k = 0..A-2`) happens at

.. math::

    p_k = c + (0, 0.4 k, 0) + e_k, \qquad
    e_0 \sim \mathcal{B}(0.12), \qquad
    e_k = 0.8\, e_{k-1} + \mathcal{B}(0.072),

where :math:`\mathcal{B}(r)` is the uniform distribution on the ball of radius
:math:`r`, so consecutive handover points are correlated along the chain. The phase
is split into :math:`A - 1` equal slots :math:`[\beta_k, \beta_{k+1}]`,
:math:`\beta_k = k / (A - 1)`. Agent 0 moves to :math:`g_0(p_0)` during slot 0. Agent
:math:`a \ge 1` reacts with delay :math:`\delta_a \sim U(0, \delta_{max})` (a fraction
of the slot), reaches :math:`g_a(p_{a-1})` at :math:`\beta_a`, exactly when its
predecessor reaches the same point, then, unless it is last, carries the object on to
:math:`g_a(p_a)` during slot :math:`a`. With :math:`A = 2` this is the handover
structure.

Examples
--------
>>> from mixip.datasets import synthetic_handover
>>> data = synthetic_handover(20, n_tasks=2, rng=1)
>>> len(data), data.trajectories[0].shape[1], data.agents
(20, 12, (('leader', 6), ('follower', 6)))
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from .agents import Agent, DemonstrationSet
from .validation import check_int

__all__ = ["SyntheticInteraction", "synthetic_bucket_brigade", "synthetic_handover"]

#: Seed of the fixed per-agent kinematic maps (same for every call).
_MODEL_SEED = 0x6D697869
_REST_HALF_RANGE = 0.6
_AMPLITUDE_LOW, _AMPLITUDE_HIGH = 0.8, 1.4
_GAIN_STD = 4.0
_BIAS_HALF_RANGE = 1.0
#: Standard deviation (rad) of the per-demonstration jitter of the start pose.
_REST_JITTER_STD = 0.02
#: Centre of the shared workspace (metres).
_WORKSPACE_CENTRE = (0.6, 0.0, 0.3)
_TASK_RING_RADIUS = 0.4
_MAX_TASK_RADIUS = 0.15
_BRIGADE_SPACING = 0.4
_BRIGADE_RADIUS = 0.12
_CHAIN_CORRELATION = 0.8


@dataclass(frozen=True)
class SyntheticInteraction:
    """A set of synthetic multi-agent demonstrations.

    Attributes
    ----------
    trajectories : list of ndarray, shape (n_steps, n_dofs)
        One float array per demonstration; ``n_steps`` varies between
        demonstrations, ``n_dofs`` is the sum of the agents' dofs and the columns are
        ordered by agent (see `agents`).
    agents : tuple of (str, int)
        ``(name, dofs)`` of every agent in column order; the first agent is the
        observed one.
    labels : ndarray of int, shape (n_demos,)
        Task label of every demonstration (all 0 for a single task).
    interaction_points : ndarray, shape (n_demos, 3)
        Task-space point (metres) reached by the observed agent in every
        demonstration.
    noise_std : float
        Standard deviation of the i.i.d. Gaussian sensor noise added to every sample.
    handover_points : ndarray, shape (n_demos, n_handovers, 3), optional
        Every handover point of every demonstration in chain order (one per
        consecutive pair of agents); ``handover_points[:, 0]`` equals
        `interaction_points`. ``None`` if unknown.
    """

    trajectories: list[np.ndarray]
    agents: tuple[tuple[str, int], ...]
    labels: np.ndarray
    interaction_points: np.ndarray
    noise_std: float
    handover_points: np.ndarray | None = None

    def __len__(self) -> int:
        """Return the number of demonstrations."""
        return len(self.trajectories)

    def demonstrations(self, indices: Sequence[int] | None = None) -> DemonstrationSet:
        """The demonstrations (all, or those at ``indices``) as a :class:`DemonstrationSet`.

        The task labels travel with them (``DemonstrationSet.labels``) only for several
        tasks, so a one-task set fits without supervision.
        """
        idx = range(len(self)) if indices is None else [int(i) for i in indices]
        labels = self.labels[list(idx)] if np.unique(self.labels).size > 1 else None
        return DemonstrationSet([self.trajectories[i] for i in idx],
                                [Agent(n, d) for n, d in self.agents],
                                sources=[f"synthetic demonstration {i}" for i in idx],
                                labels=labels)


# ----------------------------------------------------------------------------- validation


def _check_real(name: str, value: object, *, upper: float | None = None) -> float:
    """Check ``0 <= value`` (and ``value < upper`` if given), return it as a float."""
    expected = "a finite float >= 0" if upper is None else f"a float in [0, {upper:g})"
    ok = (
        not isinstance(value, bool)
        and isinstance(value, Real)
        and np.isfinite(value)
        and value >= 0
        and (upper is None or value < upper)
    )
    if not ok:
        raise ValueError(f"{name} must be {expected}, got {value!r}")
    return float(value)


def _check_lengths(min_length: object, max_length: object) -> tuple[int, int]:
    low = check_int(min_length, "min_length", minimum=2)
    high = check_int(max_length, "max_length", minimum=2)
    if low > high:
        raise ValueError(f"min_length must be <= max_length, got {low} > {high}")
    return low, high


def _make_rng(rng: object) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, Integral) and not isinstance(rng, bool) and rng >= 0):
        return np.random.default_rng(None if rng is None else int(rng))
    raise ValueError(
        f"rng must be None, a non-negative integer seed or a numpy.random.Generator, got {rng!r}"
    )


# ----------------------------------------------------------------------------- model


@functools.lru_cache(maxsize=512)
def _agent_parameters(agent_index: int, dofs: int) -> tuple[np.ndarray, ...]:
    """Return the fixed kinematic parameters of one agent (read-only, cached).

    Returns
    -------
    rest : ndarray, shape (dofs,)
    amplitude : ndarray, shape (dofs,)
    gain : ndarray, shape (dofs, 3)
    bias : ndarray, shape (dofs,)
    """
    rest = np.empty(dofs)
    amplitude = np.empty(dofs)
    gain = np.empty((dofs, 3))
    bias = np.empty(dofs)
    for j in range(dofs):
        joint_rng = np.random.default_rng([_MODEL_SEED, agent_index, j])
        rest[j] = joint_rng.uniform(-_REST_HALF_RANGE, _REST_HALF_RANGE)
        amplitude[j] = joint_rng.uniform(_AMPLITUDE_LOW, _AMPLITUDE_HIGH)
        gain[j] = joint_rng.normal(0.0, _GAIN_STD, size=3)
        bias[j] = joint_rng.uniform(-_BIAS_HALF_RANGE, _BIAS_HALF_RANGE)
    for array in (rest, amplitude, gain, bias):
        array.flags.writeable = False
    return rest, amplitude, gain, bias


def _rest_pose(agent_index: int, dofs: int) -> np.ndarray:
    """Return the fixed rest pose ``r_a`` of an agent, shape (dofs,)."""
    return _agent_parameters(agent_index, dofs)[0].copy()


def _joint_targets(
    points: np.ndarray, agent_index: int, dofs: int, origin: np.ndarray
) -> np.ndarray:
    """Joint target ``g_a(p)`` of an agent, shape (..., dofs) for points of shape (..., 3)."""
    rest, amplitude, gain, bias = _agent_parameters(agent_index, dofs)
    return rest + amplitude * np.tanh((np.asarray(points) - origin) @ gain.T + bias)


def _min_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile ``s(u) = 10u^3 - 15u^4 + 6u^5`` of ``u`` clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u))


def _time_warp(t: np.ndarray, c1: float, c2: float) -> np.ndarray:
    """Monotone warp ``z(t) = t + c1 sin(pi t)/pi + c2 sin(2 pi t)/(2 pi)`` on [0, 1].

    Strictly increasing with ``z(0) = 0`` and ``z(1) = 1`` whenever
    ``|c1| + |c2| < 1``.
    """
    z = t + c1 * np.sin(np.pi * t) / np.pi + c2 * np.sin(2.0 * np.pi * t) / (2.0 * np.pi)
    z = np.clip(z, 0.0, 1.0)
    z[t <= 0.0] = 0.0
    z[t >= 1.0] = 1.0
    return z


def _piecewise_reach(
    z: np.ndarray, start: np.ndarray, segments: list[tuple[float, float, np.ndarray]]
) -> np.ndarray:
    """Chain of minimum-jerk reaches from ``start`` through ``(tau0, tau1, goal)`` segments."""
    q = np.broadcast_to(start, (z.size, start.size)).copy()
    previous = start
    for tau0, tau1, goal in segments:
        q += np.outer(_min_jerk((z - tau0) / (tau1 - tau0)), goal - previous)
        previous = goal
    return q


def _sample_ball(rng: np.random.Generator, size: int, radius: float) -> np.ndarray:
    """Points uniform in the 3-D ball of the given radius, shape (size, 3)."""
    direction = rng.standard_normal((size, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return direction * (radius * rng.random((size, 1)) ** (1.0 / 3.0))


def _task_centres(n_tasks: int) -> tuple[np.ndarray, float]:
    """Task centres, shape (n_tasks, 3), and the within-task ball radius."""
    centre = np.asarray(_WORKSPACE_CENTRE)
    if n_tasks == 1:
        return centre[None, :], _MAX_TASK_RADIUS
    theta = 2.0 * np.pi * np.arange(n_tasks) / n_tasks
    ring = np.stack([np.cos(theta), np.sin(theta), np.zeros(n_tasks)], axis=1)
    min_distance = 2.0 * _TASK_RING_RADIUS * np.sin(np.pi / n_tasks)
    return centre + _TASK_RING_RADIUS * ring, min(_MAX_TASK_RADIUS, min_distance / 8.0)


def _sample_timing(
    rng: np.random.Generator,
    n_demos: int,
    min_length: int,
    max_length: int,
    time_warp: float,
) -> list[np.ndarray]:
    """Warped phases ``z(t_i)`` of every demonstration, shape (T_n,) each."""
    lengths = rng.integers(min_length, max_length, endpoint=True, size=n_demos)
    coefficients = time_warp * (rng.random((n_demos, 2)) - 0.5)
    return [
        _time_warp(np.linspace(0.0, 1.0, int(length)), c1, c2)
        for length, (c1, c2) in zip(lengths, coefficients, strict=True)
    ]


def _add_noise(
    rng: np.random.Generator, clean: list[np.ndarray], noise_std: float
) -> list[np.ndarray]:
    # Always draw the noise so that the clean signal of a seed does not depend on noise_std.
    return [q + noise_std * rng.standard_normal(q.shape) for q in clean]


# ----------------------------------------------------------------------------- public API


def synthetic_handover(
    n_demos: int = 50,
    *,
    n_tasks: int = 1,
    dofs: int = 6,
    min_length: int = 100,
    max_length: int = 200,
    noise_std: float = 0.01,
    time_warp: float = 0.3,
    max_delay: float = 0.15,
    rng: np.random.Generator | int | None = 0,
) -> SyntheticInteraction:
    """Generate leader/follower handover demonstrations.

    The observed ``"leader"`` and the controlled ``"follower"`` both reach, with
    minimum-jerk profiles, their own joint target for a random interaction point; the
    follower starts after a random reaction delay. With ``n_tasks > 1`` the point is
    drawn from one of ``n_tasks`` well-separated regions. See the module docstring for
    the exact generative model.

    Parameters
    ----------
    n_demos : int, default 50
        Number of demonstrations, ``>= 2``.
    n_tasks : int, default 1
        Number of tasks (point regions), ``1 <= n_tasks <= n_demos``; every task
        appears at least once and labels are balanced and shuffled.
    dofs : int, default 6
        Joints per agent, ``>= 1``. The follower's joints are a deterministic function
        of the leader's final pose when ``dofs >= 3``.
    min_length, max_length : int, default 100, 200
        Inclusive range of the number of samples per demonstration, ``2 <= min_length
        <= max_length``.
    noise_std : float, default 0.01
        Standard deviation (rad) of the i.i.d. Gaussian sensor noise, ``>= 0``.
    time_warp : float, default 0.3
        Strength of the random monotone time warp in ``[0, 1)``; 0 means none.
    max_delay : float, default 0.15
        Largest reaction delay of the follower as a fraction of the movement, in
        ``[0, 1)``.
    rng : numpy.random.Generator or int or None, default 0
        Random generator or seed; the same seed gives identical output. A Generator
        is advanced in place. numpy's global random state is never used.

    Returns
    -------
    SyntheticInteraction
        ``trajectories`` of shape (n_steps, 2 * dofs) (leader columns first),
        ``agents == (("leader", dofs), ("follower", dofs))``, ``labels`` of shape
        (n_demos,), ``interaction_points`` of shape (n_demos, 3) and
        ``handover_points`` of shape (n_demos, 1, 3).

    Raises
    ------
    ValueError
        If an argument is out of range or of the wrong type.

    Examples
    --------
    >>> data = synthetic_handover(10, dofs=4, rng=3)
    >>> data.trajectories[0].shape[1], data.labels.shape
    (8, (10,))
    """
    n_demos = check_int(n_demos, "n_demos", minimum=2)
    n_tasks = check_int(n_tasks, "n_tasks", minimum=1)
    if n_tasks > n_demos:
        raise ValueError(
            "n_tasks must be <= n_demos so that every task is demonstrated, "
            f"got n_tasks={n_tasks} > n_demos={n_demos}"
        )
    dofs = check_int(dofs, "dofs", minimum=1)
    min_length, max_length = _check_lengths(min_length, max_length)
    noise_std = _check_real("noise_std", noise_std)
    time_warp = _check_real("time_warp", time_warp, upper=1.0)
    max_delay = _check_real("max_delay", max_delay, upper=1.0)
    gen = _make_rng(rng)

    centres, radius = _task_centres(n_tasks)
    labels = gen.permutation(np.arange(n_demos) % n_tasks)
    points = centres[labels] + _sample_ball(gen, n_demos, radius)
    phases = _sample_timing(gen, n_demos, min_length, max_length, time_warp)
    delays = max_delay * gen.random(n_demos)
    jitter = _REST_JITTER_STD * gen.standard_normal((n_demos, 2, dofs))

    origin = np.asarray(_WORKSPACE_CENTRE)
    rests = [_agent_parameters(a, dofs)[0] for a in range(2)]
    targets = [_joint_targets(points, a, dofs, origin) for a in range(2)]
    clean = []
    for n, z in enumerate(phases):
        leader = _piecewise_reach(z, rests[0] + jitter[n, 0], [(0.0, 1.0, targets[0][n])])
        follower = _piecewise_reach(
            z, rests[1] + jitter[n, 1], [(float(delays[n]), 1.0, targets[1][n])]
        )
        clean.append(np.hstack([leader, follower]))

    return SyntheticInteraction(
        trajectories=_add_noise(gen, clean, noise_std),
        agents=(("leader", dofs), ("follower", dofs)),
        labels=labels.astype(int),
        interaction_points=points,
        noise_std=noise_std,
        handover_points=points[:, None, :].copy(),
    )


def synthetic_bucket_brigade(
    n_demos: int = 50,
    *,
    n_agents: int = 3,
    dofs: int = 6,
    min_length: int = 100,
    max_length: int = 200,
    noise_std: float = 0.01,
    time_warp: float = 0.3,
    max_delay: float = 0.15,
    rng: np.random.Generator | int | None = 0,
) -> SyntheticInteraction:
    """Generate bucket-brigade demonstrations: an object passed along a chain of agents.

    Agent ``i + 1`` receives the object from agent ``i`` at the handover point
    ``p_i``: agent ``i`` reaches ``p_i``, agent ``i + 1`` reacts with a random delay,
    reaches the same point at the same moment and, unless it is last, carries the
    object on toward ``p_{i+1}``. Consecutive handover points are correlated, so each
    agent's movement depends on its predecessor's. See the module docstring for the
    exact generative model.

    Parameters
    ----------
    n_demos : int, default 50
        Number of demonstrations, ``>= 2``.
    n_agents : int, default 3
        Number of agents, ``>= 2``, named ``"agent0"`` (observed) to
        ``"agent{n_agents - 1}"``.
    dofs : int, default 6
        Joints per agent, ``>= 1``.
    min_length, max_length : int, default 100, 200
        Inclusive range of the number of samples per demonstration, ``2 <= min_length
        <= max_length``.
    noise_std : float, default 0.01
        Standard deviation (rad) of the i.i.d. Gaussian sensor noise, ``>= 0``.
    time_warp : float, default 0.3
        Strength of the random monotone time warp in ``[0, 1)``; 0 means none.
    max_delay : float, default 0.15
        Largest reaction delay of a receiving agent as a fraction of its handover slot,
        in ``[0, 1)``.
    rng : numpy.random.Generator or int or None, default 0
        Random generator or seed; the same seed gives identical output. A Generator
        is advanced in place. numpy's global random state is never used.

    Returns
    -------
    SyntheticInteraction
        ``trajectories`` of shape (n_steps, n_agents * dofs) (columns by agent),
        ``labels`` all 0, ``interaction_points`` of shape (n_demos, 3) (the first
        handover point, reached by the observed ``"agent0"``) and ``handover_points``
        of shape (n_demos, n_agents - 1, 3).

    Raises
    ------
    ValueError
        If an argument is out of range or of the wrong type.

    Examples
    --------
    >>> data = synthetic_bucket_brigade(10, n_agents=4, dofs=3, rng=2)
    >>> [name for name, _ in data.agents], data.handover_points.shape
    (['agent0', 'agent1', 'agent2', 'agent3'], (10, 3, 3))
    """
    n_demos = check_int(n_demos, "n_demos", minimum=2)
    n_agents = check_int(n_agents, "n_agents", minimum=2)
    dofs = check_int(dofs, "dofs", minimum=1)
    min_length, max_length = _check_lengths(min_length, max_length)
    noise_std = _check_real("noise_std", noise_std)
    time_warp = _check_real("time_warp", time_warp, upper=1.0)
    max_delay = _check_real("max_delay", max_delay, upper=1.0)
    gen = _make_rng(rng)

    n_handovers = n_agents - 1
    centre = np.asarray(_WORKSPACE_CENTRE)
    lateral = np.array([0.0, _BRIGADE_SPACING, 0.0])
    innovation = _BRIGADE_RADIUS * np.sqrt(1.0 - _CHAIN_CORRELATION**2)
    offsets = np.empty((n_demos, n_handovers, 3))
    offsets[:, 0] = _sample_ball(gen, n_demos, _BRIGADE_RADIUS)
    for k in range(1, n_handovers):
        offsets[:, k] = _CHAIN_CORRELATION * offsets[:, k - 1] + _sample_ball(
            gen, n_demos, innovation
        )
    points = centre + np.arange(n_handovers)[:, None] * lateral + offsets
    phases = _sample_timing(gen, n_demos, min_length, max_length, time_warp)
    delays = max_delay * gen.random((n_demos, n_agents))
    jitter = _REST_JITTER_STD * gen.standard_normal((n_demos, n_agents, dofs))

    # targets[a][n, k]: joint target of agent a for handover point k of demo n.
    targets = [
        _joint_targets(points, a, dofs, centre + (a - 0.5) * lateral) for a in range(n_agents)
    ]
    rests = [_agent_parameters(a, dofs)[0] for a in range(n_agents)]
    slot = 1.0 / n_handovers
    clean = []
    for n, z in enumerate(phases):
        columns = []
        for a in range(n_agents):
            segments = []
            if a > 0:  # receive from agent a - 1 at the end of slot a - 1
                onset = (a - 1 + float(delays[n, a])) * slot
                segments.append((onset, a * slot, targets[a][n, a - 1]))
            if a < n_handovers:  # hand over to agent a + 1 at the end of slot a
                segments.append((a * slot, (a + 1) * slot, targets[a][n, a]))
            columns.append(_piecewise_reach(z, rests[a] + jitter[n, a], segments))
        clean.append(np.hstack(columns))

    return SyntheticInteraction(
        trajectories=_add_noise(gen, clean, noise_std),
        agents=tuple((f"agent{a}", dofs) for a in range(n_agents)),
        labels=np.zeros(n_demos, dtype=int),
        interaction_points=points[:, 0].copy(),
        noise_std=noise_std,
        handover_points=points,
    )
