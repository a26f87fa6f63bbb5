"""Arm kinematics for the scripted experts: poses, damped least-squares IK, minimum-jerk paths.

Poses are homogeneous transforms, shape ``(4, 4)``. The inverse kinematics works on the DH
chain of :mod:`mixip.simulators.ur_models` (the frames of the URDF links), in the arm's
base frame, with a tool centre point (TCP) offset along the flange's z axis.
"""

from __future__ import annotations

import bisect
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
    """The minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` of ``s`` clipped to [0, 1].

    A Python float stays a float, clipped without numpy (``np.clip`` of a scalar costs
    5 µs, and the scenes' paths call this every physics step).
    """
    s = min(max(s, 0.0), 1.0) if isinstance(s, float) else np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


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
        self._base_columns = [self.base[:3, j].tolist() for j in range(4)]
        self._base_inverse = np.linalg.inv(self.base)
        self._limits = list(zip(self.model.lower, self.model.upper, strict=True))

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

    def _chain(self, q: np.ndarray) -> tuple[list[list[float]], list[tuple[list[float],
                                                                       list[float]]]]:
        """The TCP's frame and every joint's axis and origin, in Python floats.

        The product of :meth:`frames`, one DH step at a time on the rotation's columns
        ``x, y, z`` and the origin ``p``: with ``u = cos t x + sin t y`` and
        ``v = -sin t x + cos t y``, the step gives ``x' = u``,
        ``y' = cos(alpha) v + sin(alpha) z``, ``z' = -sin(alpha) v + cos(alpha) z`` and
        ``p' = p + a u + d z``. Forty float operations a joint instead of a 4 x 4 product
        (the scenes read the TCP every sample).

        Returns
        -------
        frame : list of 4 lists of 3 floats
            The TCP's x, y and z axes and its position (world frame).
        joints : list of 6 (axis, origin)
            Joint ``i`` turns about ``axis`` (frame ``i``'s z) through ``origin``.
        """
        x, y, z, p = self._base_columns
        joints = []
        angles = q.tolist() if isinstance(q, np.ndarray) else q    # floats: 3x faster
        for (a, d, ca, sa, theta), qi in zip(self._rows, angles, strict=True):
            joints.append((z, p))
            ct, st = math.cos(theta + qi), math.sin(theta + qi)
            u = [ct * x[0] + st * y[0], ct * x[1] + st * y[1], ct * x[2] + st * y[2]]
            v = [ct * y[0] - st * x[0], ct * y[1] - st * x[1], ct * y[2] - st * x[2]]
            p = [p[0] + a * u[0] + d * z[0], p[1] + a * u[1] + d * z[1],
                 p[2] + a * u[2] + d * z[2]]
            y = [ca * v[0] + sa * z[0], ca * v[1] + sa * z[1], ca * v[2] + sa * z[2]]
            z = [ca * z[0] - sa * v[0], ca * z[1] - sa * v[1], ca * z[2] - sa * v[2]]
            x = u
        offset = self.tcp_offset
        tcp = [p[0] + offset * z[0], p[1] + offset * z[1], p[2] + offset * z[2]]
        return [x, y, z, tcp], joints

    def tcp(self, q: np.ndarray) -> np.ndarray:
        """World pose of the TCP at joint positions ``q`` (shape ``(6,)``), shape ``(4, 4)``."""
        return _transform(self._chain(q)[0])

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian of the TCP at joints ``q`` (shape ``(6,)``), shape ``(6, 6)``.

        Rows: the TCP's linear velocity, then its angular velocity (world frame), per unit
        joint rate: column ``i`` is ``(z_i x (p - o_i), z_i)`` for joint ``i``'s axis
        ``z_i`` through ``o_i`` and the TCP at ``p``.
        """
        return self.tcp_jacobian(q)[1]

    def tcp_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`tcp` and :meth:`jacobian` at ``q`` from one pass down the chain.

        Returns
        -------
        tcp : ndarray, shape (4, 4)
        jacobian : ndarray, shape (6, 6)
        """
        frame, columns = self.jacobian_columns(q)
        return _transform(frame), np.array(columns).T

    def jacobian_columns(self, q: np.ndarray) -> tuple[list[list[float]],
                                                        list[tuple[float, ...]]]:
        """The TCP's frame and the Jacobian's columns at ``q``, in Python floats.

        Returns
        -------
        frame : list of 4 lists of 3 floats
            The TCP's x, y and z axes and its position (as :meth:`_chain`).
        columns : list of 6 tuples of 6 floats
            Column ``i`` of :meth:`jacobian`: ``(z_i x (p - o_i), z_i)``.
        """
        frame, joints = self._chain(q)
        p = frame[3]
        columns = []
        for (ax, ay, az), (ox, oy, oz) in joints:
            lx, ly, lz = p[0] - ox, p[1] - oy, p[2] - oz
            columns.append((ay * lz - az * ly, az * lx - ax * lz, ax * ly - ay * lx, ax, ay, az))
        return frame, columns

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
            tcp, jac = self.tcp_jacobian(q)
            residual = np.concatenate([target[:3, 3] - tcp[:3, 3],
                                       rotation_error(target[:3, :3], tcp[:3, :3])])
            error = float(np.linalg.norm(residual))
            if error < tolerance:
                break
            step = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), residual)
            scale = max(1.0, float(np.max(np.abs(step))) / 0.3)   # at most 0.3 rad a step
            q = np.clip(q + step / scale, self.lower, self.upper)
        return q, error

    def closed_form(self, target: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        """The closed-form inverse kinematics solution on the seed's branches, or ``None``.

        The UR's geometry (DH ``a1 = a4 = a5 = a6 = 0``, alphas ``pi/2, 0, 0, pi/2, -pi/2,
        0``) has up to eight solutions: two shoulder angles ``q1``, two wrist angles ``q5``
        for each, two elbow angles ``q3`` for each of those (Hawkins, *Analytic inverse
        kinematics for the Universal Robots UR-5/UR-10 arms*, 2013). Each angle is taken
        within pi of the seed's, then within the joint limits; the branches are tried
        nearest the seed first (``q1``, then ``q5``, then ``q3``), and the first solution
        within the limits is returned: the seed's own branch, away from the singularities
        where two branches meet.

        Parameters
        ----------
        target : ndarray, shape (4, 4)
            World pose of the TCP.
        seed : ndarray, shape (6,)

        Returns
        -------
        ndarray, shape (6,), or None
            ``None`` when the pose is out of reach (or only reachable through a wrist
            singularity, ``sin(q5) = 0``) or no solution lies within the joint limits.
        """
        m = self.model
        d1, a2, a3, d4, d5, d6 = m.d[0], m.a[1], m.a[2], m.d[3], m.d[4], m.d[5]
        # the flange's pose in the base frame: base^-1 target, less the TCP offset
        t = self._base_inverse @ np.asarray(target, dtype=float)
        t[:3, 3] -= self.tcp_offset * t[:3, 2]
        (nx, ox, ax, px), (ny, oy, ay, py), (nz, oz, az, pz), _ = t.tolist()
        b, a = d6 * ax - px, d6 * ay - py
        reach = math.hypot(a, b)
        if reach <= abs(d4):
            return None
        shoulder, heading = math.acos(d4 / reach), math.atan2(-b, a)
        seed1, seed2, seed3, seed4, seed5, seed6 = np.asarray(seed, dtype=float).tolist()

        def near(angle: float, to: float) -> float:
            return to + math.remainder(angle - to, 2.0 * math.pi)

        for q1 in sorted((near(heading + shoulder, seed1), near(heading - shoulder, seed1)),
                         key=lambda v: abs(v - seed1)):
            c1, s1 = math.cos(q1), math.sin(q1)
            wrist = (px * s1 - py * c1 - d4) / d6
            if abs(wrist) > 1.0 + 1e-12:
                continue
            wrist = math.acos(min(max(wrist, -1.0), 1.0))    # a rounding past a stretched wrist
            for q5 in sorted((near(wrist, seed5), near(-wrist, seed5)),
                             key=lambda v: abs(v - seed5)):
                s5, c5 = math.sin(q5), math.cos(q5)
                if abs(s5) < 1e-10:
                    continue
                q6 = near(math.atan2((-ox * s1 + oy * c1) / s5, (nx * s1 - ny * c1) / s5), seed6)
                c6, s6 = math.cos(q6), math.sin(q6)
                x04x = -s5 * (ax * c1 + ay * s1) - c5 * (s6 * (ox * c1 + oy * s1)
                                                        - c6 * (nx * c1 + ny * s1))
                x04y = c5 * (nz * c6 - oz * s6) - az * s5
                p13x = (d5 * (s6 * (nx * c1 + ny * s1) + c6 * (ox * c1 + oy * s1))
                        - d6 * (ax * c1 + ay * s1) + px * c1 + py * s1)
                p13y = pz - d1 - d6 * az + d5 * (oz * c6 + nz * s6)
                c3 = (p13x * p13x + p13y * p13y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
                if abs(c3) > 1.0 + 1e-12:
                    continue
                elbow = math.acos(min(max(c3, -1.0), 1.0))    # a rounding past a straight elbow
                for q3 in sorted((near(elbow, seed3), near(-elbow, seed3)),
                                 key=lambda v: abs(v - seed3)):
                    s3 = math.sin(q3)
                    u, v = a2 + a3 * c3, a3 * s3
                    q2 = near(math.atan2(u * p13y - v * p13x, u * p13x + v * p13y), seed2)
                    c23, s23 = math.cos(q2 + q3), math.sin(q2 + q3)
                    q4 = near(math.atan2(c23 * x04y - s23 * x04x, x04x * c23 + x04y * s23), seed4)
                    q = [q1, q2, q3, q4, q5, q6]
                    for k, (low, high) in enumerate(self._limits):
                        if q[k] < low:
                            q[k] += 2.0 * math.pi
                        elif q[k] > high:
                            q[k] -= 2.0 * math.pi
                    if all(low <= v <= high for v, (low, high) in zip(q, self._limits,
                                                                     strict=True)):
                        return np.array(q)
        return None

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


def _transform(columns: Sequence[Sequence[float]]) -> np.ndarray:
    """The ``(4, 4)`` transform of a frame's x, y, z axes and origin (4 triples of floats)."""
    (x0, x1, x2), (y0, y1, y2), (z0, z1, z2), (p0, p1, p2) = columns
    return np.array([[x0, y0, z0, p0], [x1, y1, z1, p1], [x2, y2, z2, p2],
                     [0.0, 0.0, 0.0, 1.0]])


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
        object.__setattr__(self, "_times", times.tolist())     # floats, for bisect

    @property
    def end(self) -> float:
        """Time of the last waypoint."""
        return float(self.times[-1])

    def __call__(self, t: float) -> np.ndarray:
        """Joint positions at time ``t``, shape ``(n_joints,)``.

        The segment is found by bisection of the times as Python floats (the scenes call
        this every physics step; ``np.searchsorted`` of a scalar costs several times more).
        """
        times, t = self._times, float(t)
        if t <= times[0]:
            return self.positions[0].copy()
        if t >= times[-1]:
            return self.positions[-1].copy()
        i = bisect.bisect_right(times, t) - 1
        span = times[i + 1] - times[i]
        s = minimum_jerk((t - times[i]) / span) if span > 0 else 1.0
        return self.positions[i] + s * (self.positions[i + 1] - self.positions[i])
