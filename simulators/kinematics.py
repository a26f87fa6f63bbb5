"""Arm kinematics for the scripted experts: poses, damped least-squares IK, minimum-jerk paths.

Poses are homogeneous transforms, shape ``(4, 4)``. The inverse kinematics works on the DH
chain of :mod:`mixip.simulators.ur_models` (the frames of the URDF links), in the arm's
base frame, with a tool centre point (TCP) offset along the flange's z axis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .ur_models import URModel, get_model

__all__ = ["ArmKinematics", "JointPath", "minimum_jerk", "pose", "rotation_error"]


def pose(position: Sequence[float], rotation: np.ndarray | None = None) -> np.ndarray:
    """The transform of ``rotation`` (shape ``(3, 3)``, default identity) at ``position``."""
    out = np.eye(4)
    if rotation is not None:
        out[:3, :3] = rotation
    out[:3, 3] = position
    return out


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector taking ``current`` to ``target`` (both shape ``(3, 3)``), shape ``(3,)``.

    The exact axis times angle, for angles below pi.
    """
    r = target @ current.T
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    sin2 = float(np.linalg.norm(axis))
    cos = (np.trace(r) - 1.0) / 2.0
    angle = math.atan2(sin2 / 2.0, cos)
    if sin2 < 1e-12:
        return np.zeros(3)
    return axis / sin2 * angle


def minimum_jerk(s: np.ndarray | float) -> np.ndarray | float:
    """The minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` of ``s`` clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)


class ArmKinematics:
    """Forward and inverse kinematics of one UR arm placed in the world.

    Parameters
    ----------
    model : URModel or str
        The arm (``"ur10"``).
    base : ndarray, shape (4, 4)
        World pose of the arm's base frame (DH frame 0).
    tcp_offset : float
        Distance in metres of the tool centre point from the flange along its z axis.
    """

    def __init__(self, model: URModel | str, base: np.ndarray, tcp_offset: float = 0.0) -> None:
        self.model = get_model(model)
        self.base = np.array(base, dtype=float)
        self.tcp_offset = float(tcp_offset)
        self.lower = np.array(self.model.lower)
        self.upper = np.array(self.model.upper)
        m = self.model
        self._rows = [(m.a[i], m.d[i], math.cos(m.alpha[i]), math.sin(m.alpha[i]),
                       m.theta[i]) for i in range(6)]

    def frames(self, q: np.ndarray) -> list[np.ndarray]:
        """World poses of DH frames 0 .. 6 and of the TCP (8 arrays of shape ``(4, 4)``)."""
        out = [self.base]
        current = self.base
        for (a, d, ca, sa, theta), qi in zip(self._rows, q, strict=True):
            ct, st = math.cos(theta + qi), math.sin(theta + qi)
            step = np.array([[ct, -st * ca, st * sa, a * ct],
                             [st, ct * ca, -ct * sa, a * st],
                             [0.0, sa, ca, d],
                             [0.0, 0.0, 0.0, 1.0]])
            current = current @ step
            out.append(current)
        tcp = current.copy()
        tcp[:3, 3] += self.tcp_offset * current[:3, 2]
        out.append(tcp)
        return out

    def tcp(self, q: np.ndarray) -> np.ndarray:
        """World pose of the TCP at joint positions ``q`` (shape ``(6,)``), shape ``(4, 4)``."""
        return self.frames(np.asarray(q, dtype=float))[-1]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian of the TCP at joints ``q`` (shape ``(6,)``), shape ``(6, 6)``.

        Rows: the TCP's linear velocity, then its angular velocity (world frame), per unit
        joint rate.
        """
        return self._jacobian(self.frames(np.asarray(q, dtype=float)))

    def _jacobian(self, frames: list[np.ndarray]) -> np.ndarray:
        end = frames[-1][:3, 3]
        jac = np.empty((6, 6))
        for i in range(6):
            axis, origin = frames[i][:3, 2], frames[i][:3, 3]
            jac[:3, i] = np.cross(axis, end - origin)
            jac[3:, i] = axis
        return jac

    def solve(self, target: np.ndarray, q: np.ndarray, *, iterations: int, damping: float,
              tolerance: float) -> tuple[np.ndarray, float]:
        """Damped least squares towards the TCP pose ``target`` from joints ``q``.

        Each step is ``J^T (J J^T + damping I)^-1 r`` for the pose residual ``r`` (position,
        then rotation vector), scaled to at most 0.3 rad and clipped to the joint limits;
        it stops once ``|r| < tolerance`` or after ``iterations`` steps.

        Parameters
        ----------
        target : ndarray, shape (4, 4)
        q : ndarray, shape (6,)

        Returns
        -------
        q : ndarray, shape (6,)
        error : float
            ``|r|`` at the last pose evaluated (metres plus radians).
        """
        error = math.inf
        for _ in range(iterations):
            frames = self.frames(q)
            residual = np.concatenate([target[:3, 3] - frames[-1][:3, 3],
                                       rotation_error(target[:3, :3], frames[-1][:3, :3])])
            error = float(np.linalg.norm(residual))
            if error < tolerance:
                break
            jac = self._jacobian(frames)
            step = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), residual)
            scale = max(1.0, float(np.max(np.abs(step))) / 0.3)   # at most 0.3 rad a step
            q = np.clip(q + step / scale, self.lower, self.upper)
        return q, error

    def inverse(self, target: np.ndarray, seed: np.ndarray, *, tolerance: float = 1e-6,
                max_step: float = 0.05) -> np.ndarray:
        """Joint positions whose TCP is at the world pose ``target``, continued from ``seed``.

        The target is approached from the seed's TCP pose in Cartesian steps of at most
        ``max_step`` metres (and 0.2 rad), each solved by damped least squares from the
        previous solution, so the solution stays on the seed's branch (elbow, wrist).

        Parameters
        ----------
        target : ndarray, shape (4, 4)
            World pose of the TCP.
        seed : ndarray, shape (6,)
            Joint positions to start from.
        tolerance : float
            Largest accepted pose residual (metres plus radians).
        max_step : float
            Longest Cartesian step in metres.

        Returns
        -------
        ndarray, shape (6,)

        Raises
        ------
        RuntimeError
            When the target is not reached within ``tolerance`` (out of reach, a joint limit).
        """
        q = np.array(seed, dtype=float)
        start = self.tcp(q)
        turn = rotation_error(target[:3, :3], start[:3, :3])
        distance = float(np.linalg.norm(target[:3, 3] - start[:3, 3]))
        n = max(1, math.ceil(max(distance / max_step, float(np.linalg.norm(turn)) / 0.2)))
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            waypoint = pose((1 - s) * start[:3, 3] + s * target[:3, 3],
                            _rotate(start[:3, :3], s * turn))
            q, _ = self.solve(waypoint, q, iterations=30, damping=1e-4, tolerance=1e-9)
        q, error = self.solve(target, q, iterations=100, damping=1e-6, tolerance=1e-12)
        if error > tolerance:
            raise RuntimeError(f"inverse kinematics missed the target by {error:.2e} "
                               f"(tolerance {tolerance:g}): out of reach from the seed")
        return q


def _rotate(rotation: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """``exp([vector]) @ rotation`` (Rodrigues)."""
    angle = float(np.linalg.norm(vector))
    if angle < 1e-15:
        return rotation
    k = vector / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return (np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx) @ rotation


@dataclass(frozen=True)
class JointPath:
    """Joint positions through waypoints, minimum-jerk between consecutive ones.

    Attributes
    ----------
    times : ndarray, shape (n_waypoints,)
        Increasing times in seconds at which the waypoints are reached (held before the
        first and after the last).
    positions : ndarray, shape (n_waypoints, n_joints)
        The waypoints.
    """

    times: np.ndarray
    positions: np.ndarray

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=float)
        positions = np.asarray(self.positions, dtype=float)
        if times.ndim != 1 or positions.shape[0] != times.size or np.any(np.diff(times) < 0):
            raise ValueError(f"a path needs increasing times, one per waypoint; got times "
                             f"{times} for positions of shape {positions.shape}")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "positions", positions)

    @property
    def end(self) -> float:
        """Time of the last waypoint."""
        return float(self.times[-1])

    def __call__(self, t: float) -> np.ndarray:
        """Joint positions at time ``t``, shape ``(n_joints,)``."""
        times = self.times
        if t <= times[0]:
            return self.positions[0].copy()
        if t >= times[-1]:
            return self.positions[-1].copy()
        i = int(np.searchsorted(times, t, side="right")) - 1
        span = times[i + 1] - times[i]
        s = minimum_jerk((t - times[i]) / span) if span > 0 else 1.0
        return self.positions[i] + s * (self.positions[i + 1] - self.positions[i])
