r"""A family of two-arm reaching benchmarks that differ in what breaks phase and conditioning.

Defaults of mixip are judged across this family, never on one generator (DESIGN §4). The
generator here is independent of :mod:`mixip.datasets` (other kinematics, other timing,
other noise), so a default tuned on the embedded handover does not pass by construction.

Generative model
----------------
Two arms of ``dofs`` joints. Per demonstration ``n``:

* a latent goal ``u_n ~ U([-1, 1]^3)`` scaled by an amplitude ``a_n ~ U(a_lo, a_hi)``;
* the leader's goal ``g_L = r_L + A_L (a_n u_n)`` and the follower's goal
  ``g_F = r_F + B_F (a_n u_n) + 0.1 sin(C_F (a_n u_n))`` (``follower="nonlinear"``) or
  without the sine term (``"linear"``). ``A_L``, ``B_F``, ``C_F``, ``r_L``, ``r_F``
  are fixed, drawn once from a seed of this module;
* a start pose ``r + N(0, 0.02^2 I)``;
* a length ``T_n ~ U{T_lo..T_hi}``; a rest of ``U(0, rest_start) T_n`` samples at the start
  and ``U(0, rest_end) T_n`` at the end, in which neither arm moves;
* in between the leader reaches its goal with a velocity ``profile``: ``"min-jerk"``
  (``10u^3 - 15u^4 + 6u^5``), ``"trapezoid"`` (constant velocity with linear
  acceleration and deceleration over the first and last ``15 %``: the profile of the
  recorded robot reaches) or ``"skewed"`` (minimum jerk through a random power warp
  ``u^{e_n}``, ``e_n ~ U(0.6, 1.6)``: early or late peak velocity);
* with ``pause > 0`` the leader stops half way for ``U(0, pause) T_n`` samples;
* the follower moves the same way, starting after a delay ``U(0, max_delay)`` of the
  movement and arriving with the leader;
* sensor noise ``N(0, noise_std^2)`` on every sample.

:func:`benchmark_family` returns the named members used by ``mixip bench`` and
``benchmarks/peers.py``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .agents import Agent, DemonstrationSet

__all__ = ["FamilyMember", "reaching_pair", "benchmark_family", "FAMILY"]

_SEED = 0x66616D  # fixed kinematics of the family's arms
_PROFILES = ("min-jerk", "trapezoid", "skewed")
_FOLLOWERS = ("linear", "nonlinear")


@functools.lru_cache(maxsize=32)
def _arms(dofs: int) -> tuple[np.ndarray, ...]:
    """Fixed rest poses and maps of the two arms: ``r_L, r_F (dofs,)``, ``A, B, C (dofs, 3)``."""
    gen = np.random.default_rng([_SEED, dofs])
    rest_l, rest_f = gen.uniform(-0.8, 0.8, (2, dofs))
    a = gen.normal(0.0, 0.5, (dofs, 3))
    b = gen.normal(0.0, 0.5, (dofs, 3))
    c = gen.normal(0.0, 1.0, (dofs, 3))
    out = (rest_l, rest_f, a, b, c)
    for arr in out:
        arr.flags.writeable = False
    return out


def _profile(u: np.ndarray, kind: str, exponent: float) -> np.ndarray:
    """Progress ``s(u)`` in [0, 1] of a reach at normalised movement time ``u`` in [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    if kind == "skewed":
        u = u**exponent
    if kind in ("min-jerk", "skewed"):
        return u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    ramp = 0.15                                   # trapezoid: accelerate, cruise, decelerate
    v = 1.0 / (1.0 - ramp)                        # cruise speed so that s(1) = 1
    s = np.where(u < ramp, 0.5 * v * u**2 / ramp, v * (u - 0.5 * ramp))
    return np.where(u > 1.0 - ramp, 1.0 - 0.5 * v * (1.0 - u) ** 2 / ramp, s)


def _movement_clock(n_steps: int, rest0: int, rest1: int, pause_len: int) -> np.ndarray:
    """Movement time ``u`` in [0, 1] per sample: 0 during the start rest, 1 at the end rest.

    A pause holds ``u = 0.5`` for ``pause_len`` samples half way through the movement.
    """
    moving = max(n_steps - rest0 - rest1 - pause_len, 2)
    u_move = np.linspace(0.0, 1.0, moving)
    half = moving // 2
    u = np.concatenate([np.zeros(rest0), u_move[:half], np.full(pause_len, u_move[half]),
                        u_move[half:], np.ones(rest1)])
    return u[:n_steps] if u.size >= n_steps else np.concatenate(
        [u, np.ones(n_steps - u.size)])


def reaching_pair(n_demos: int, *, dofs: int = 6, lengths: tuple[int, int] = (100, 200),
                  profile: str = "min-jerk", follower: str = "nonlinear",
                  amplitude: tuple[float, float] = (0.8, 1.2), rest_start: float = 0.0,
                  rest_end: float = 0.0, pause: float = 0.0, max_delay: float = 0.2,
                  noise_std: float = 0.01, rng: Any = 0) -> list[np.ndarray]:
    """Draw two-arm reaching demonstrations (see the module docstring).

    Parameters
    ----------
    n_demos : int
        Number of demonstrations.
    dofs : int
        Joints per arm.
    lengths : (int, int)
        Inclusive range of samples per demonstration.
    profile : {"min-jerk", "trapezoid", "skewed"}
    follower : {"linear", "nonlinear"}
        The follower's goal as a function of the leader's latent goal.
    amplitude : (float, float)
        Range of the goal's scale.
    rest_start, rest_end : float
        Largest fraction of the samples at rest before and after the movement.
    pause : float
        Largest fraction of the samples the leader pauses half way.
    max_delay : float
        Largest reaction delay of the follower, a fraction of the movement.
    noise_std : float
        Sensor noise standard deviation (rad).
    rng : int or Generator

    Returns
    -------
    list of ndarray, shape (n_steps, 2 * dofs)
        Leader columns first.
    """
    if profile not in _PROFILES:
        raise ValueError(f"profile must be one of {list(_PROFILES)}, got {profile!r}")
    if follower not in _FOLLOWERS:
        raise ValueError(f"follower must be one of {list(_FOLLOWERS)}, got {follower!r}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    rest_l, rest_f, a_map, b_map, c_map = _arms(dofs)
    out = []
    for _ in range(n_demos):
        u_goal = gen.uniform(-1.0, 1.0, 3) * gen.uniform(*amplitude)
        goal_l = rest_l + a_map @ u_goal
        goal_f = rest_f + b_map @ u_goal
        if follower == "nonlinear":
            goal_f = goal_f + 0.1 * np.sin(c_map @ u_goal)
        start_l = rest_l + 0.02 * gen.standard_normal(dofs)
        start_f = rest_f + 0.02 * gen.standard_normal(dofs)
        n_steps = int(gen.integers(lengths[0], lengths[1], endpoint=True))
        rest0 = int(gen.uniform(0.0, rest_start) * n_steps)
        rest1 = int(gen.uniform(0.0, rest_end) * n_steps)
        pause_len = int(gen.uniform(0.0, pause) * n_steps)
        exponent = float(gen.uniform(0.6, 1.6))
        delay = float(gen.uniform(0.0, max_delay))
        u = _movement_clock(n_steps, rest0, rest1, pause_len)
        s_l = _profile(u, profile, exponent)
        s_f = _profile((u - delay) / (1.0 - delay), profile, exponent)
        traj = np.hstack([start_l + np.outer(s_l, goal_l - start_l),
                          start_f + np.outer(s_f, goal_f - start_f)])
        out.append(traj + noise_std * gen.standard_normal(traj.shape))
    return out


@dataclass(frozen=True)
class FamilyMember:
    """One benchmark set: training demonstrations and held-out trajectories.

    Attributes
    ----------
    name : str
    description : str
    train : DemonstrationSet
        Agents ``"leader"`` (observed, 6 DOF) and ``"follower"`` (6 DOF).
    test : list of ndarray, shape (n_steps, 12)
        Held-out demonstrations (phase ``i / (n_steps - 1)`` is the truth).
    settings : dict
        The :func:`reaching_pair` arguments.
    """

    name: str
    description: str
    train: DemonstrationSet
    test: list[np.ndarray]
    settings: dict = field(default_factory=dict)


#: name -> (description, number of training demonstrations, reaching_pair arguments)
FAMILY: dict[str, tuple[str, int, dict[str, Any]]] = {
    "narrow-speed": ("lengths 140-160, minimum jerk", 40, {"lengths": (140, 160)}),
    "wide-speed": ("lengths 70-210 (3x), skewed velocity peaks", 40,
                   {"lengths": (70, 210), "profile": "skewed"}),
    "rest-start": ("up to 30 % rest at the start and 15 % at the end", 40,
                   {"rest_start": 0.3, "rest_end": 0.15}),
    "trapezoid": ("constant velocity then stop, lengths 120-260, start rest", 40,
                  {"profile": "trapezoid", "lengths": (120, 260), "rest_start": 0.1}),
    "amplitude": ("goal scale 0.3-1.6", 40, {"amplitude": (0.3, 1.6)}),
    "noisy": ("sensor noise 0.04 rad, linear follower", 40,
              {"noise_std": 0.04, "follower": "linear"}),
    "pause": ("the leader pauses half way for up to 20 %", 40, {"pause": 0.2}),
    "lengths-50-500": ("lengths 50-500", 40, {"lengths": (50, 500)}),
    "few": ("10 demonstrations", 10, {}),
    "many": ("200 demonstrations", 200, {}),
}


def benchmark_family(names: list[str] | None = None, *, n_test: int = 20, seed: int = 0
                     ) -> list[FamilyMember]:
    """The benchmark family (all of :data:`FAMILY`, or ``names``), deterministic per seed.

    Parameters
    ----------
    names : list of str, optional
        Members to build (default: all, in :data:`FAMILY` order).
    n_test : int
        Held-out demonstrations per member.
    seed : int

    Returns
    -------
    list of FamilyMember
    """
    chosen = list(FAMILY) if names is None else list(names)
    unknown = [n for n in chosen if n not in FAMILY]
    if unknown:
        raise ValueError(f"unknown benchmark family members {unknown}; "
                         f"choose from {list(FAMILY)}")
    agents = [Agent("leader", 6), Agent("follower", 6)]
    members = []
    for index, name in enumerate(FAMILY):
        if name not in chosen:
            continue
        description, n_train, settings = FAMILY[name]
        trajs = reaching_pair(n_train + n_test, rng=np.random.default_rng([seed, index]),
                              **settings)
        members.append(FamilyMember(name, description,
                                    DemonstrationSet(trajs[:n_train], agents),
                                    trajs[n_train:], dict(settings)))
    return members
