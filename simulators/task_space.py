"""An arm's tool centre point as its DOFs: position and yaw of a TCP pointing down.

A handover is linear in task space: the taker's TCP meets the tool a fixed offset from the
giver's, wherever the handover point is, while its joint angles depend on that point
through the inverse kinematics. :class:`TopDownTCP` maps an arm's joints to the four
coordinates ``(x, y, z, yaw)`` of its TCP (world frame, m and rad; ``yaw`` is the azimuth
of the TCP's x axis, unwrapped along a movement) and a commanded ``(x, y, z, yaw)`` back
to joint targets, by damped least squares continued from the arm's current targets, for
the TCP pointing straight down with that yaw.
"""

from __future__ import annotations

import math

import numpy as np

from .kinematics import ArmKinematics

__all__ = ["TopDownTCP", "top_down"]

#: Iterations of damped least squares per command: a command 20 ms after the last is a
#: few millimetres away, reached to 1e-9 in two or three.
ITERATIONS = 6


def top_down(position: np.ndarray, yaw: float) -> np.ndarray:
    """The TCP pose pointing down (z axis along ``-z``) with its x axis at azimuth ``yaw``.

    Parameters
    ----------
    position : ndarray, shape (3,)
    yaw : float
        rad.

    Returns
    -------
    ndarray, shape (4, 4)
        ``[[c, s, 0, x], [s, -c, 0, y], [0, 0, -1, z], [0, 0, 0, 1]]`` with ``c, s`` the
        cosine and sine of ``yaw``.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0, position[0]], [s, -c, 0.0, position[1]],
                     [0.0, 0.0, -1.0, position[2]], [0.0, 0.0, 0.0, 1.0]])


class TopDownTCP:
    """An arm's TCP position and yaw as its four DOFs, and joint targets from them.

    Parameters
    ----------
    arm : ArmKinematics
        The arm, placed in the world, with its TCP offset.
    yaw : float
        The yaw the first reading is unwrapped against (the home pose's), rad.

    Attributes
    ----------
    last_yaw : float
        The yaw of the last reading taken with ``keep=True``: every reading's yaw is the
        one within pi of it, so a movement's yaw is continuous.
    """

    dofs = 4

    def __init__(self, arm: ArmKinematics, yaw: float) -> None:
        self.arm = arm
        self.home_yaw = float(yaw)
        self.last_yaw = float(yaw)

    def reset(self) -> None:
        """Unwrap the next reading against the home yaw again (a new episode)."""
        self.last_yaw = self.home_yaw

    def values(self, q: np.ndarray, *, keep: bool = False) -> np.ndarray:
        """``(x, y, z, yaw)`` of the TCP at joints ``q`` (shape ``(6,)``), shape ``(4,)``.

        ``yaw`` is the azimuth of the TCP's x axis, ``atan2(x_y, x_x)``, taken within pi of
        :attr:`last_yaw`; ``keep`` makes it the new :attr:`last_yaw`.
        """
        frame = self.arm.tcp(q)
        yaw = math.atan2(frame[1, 0], frame[0, 0])
        last = self.last_yaw
        yaw = last + (yaw - last + math.pi) % (2.0 * math.pi) - math.pi
        if keep:
            self.last_yaw = yaw
        return np.array([frame[0, 3], frame[1, 3], frame[2, 3], yaw])

    def velocities(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Rates of :meth:`values` at joints ``q`` moving at ``qd`` (shapes ``(6,)``), ``(4,)``.

        The TCP's linear velocity and the z component of its angular velocity (the yaw rate
        of a TCP pointing down), from the geometric Jacobian.
        """
        jac = self.arm.jacobian(q)
        twist = jac @ np.asarray(qd, dtype=float)
        return np.array([twist[0], twist[1], twist[2], twist[5]])

    def joints(self, values: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """Joint targets putting the TCP at ``values`` (``(x, y, z, yaw)``), pointing down.

        Damped least squares from ``seed`` (the arm's current targets, shape ``(6,)``), at
        most :data:`ITERATIONS` steps of at most 0.3 rad each, within the joint limits: the
        target itself when it is near, the best of those steps towards it otherwise (an
        out-of-reach command moves the arm as far as it goes, and raises nothing).

        Returns
        -------
        ndarray, shape (6,)
        """
        target = top_down(values[:3], float(values[3]))
        q, _ = self.arm.solve(target, np.asarray(seed, dtype=float), iterations=ITERATIONS,
                              damping=1e-6, tolerance=1e-10)
        return q
