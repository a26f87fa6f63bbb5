"""An arm's tool centre point as its DOFs: position and yaw of a TCP pointing down.

A handover is linear in task space: the taker's TCP meets the tool a fixed offset from the
giver's, wherever the handover point is, while its joint angles depend on that point
through the inverse kinematics. :class:`TopDownTCP` maps an arm's joints to the four
coordinates ``(x, y, z, yaw)`` of its TCP (world frame, m and rad; ``yaw`` is the azimuth
of the TCP's x axis, unwrapped along a movement) and a commanded ``(x, y, z, yaw)`` back
to joint targets for the TCP pointing straight down with that yaw: the closed-form inverse
kinematics on the branch of the arm's current targets, or damped least squares from them
when that branch has no solution near.
"""

from __future__ import annotations

import math

import numpy as np

from .kinematics import ArmKinematics

__all__ = ["TopDownTCP", "top_down"]

#: Iterations of damped least squares per command, when the closed form has no solution
#: near the arm's targets.
ITERATIONS = 6
#: Largest joint change (rad) a command may ask of the closed form's solution; beyond it
#: (another branch, near a singularity) damped least squares moves the arm instead.
LARGEST_JUMP = 0.5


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
    arm : ArmKinematics
    home_yaw : float
        The ``yaw`` given: :meth:`reset` goes back to it.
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
        (x, _, _, p), _ = self.arm._chain(q)
        return self._values(x, p, keep)

    def _values(self, x: list[float], p: list[float], keep: bool) -> np.ndarray:
        """The values of a TCP at ``p`` whose x axis is ``x``."""
        yaw = math.atan2(x[1], x[0])
        last = self.last_yaw
        yaw = last + (yaw - last + math.pi) % (2.0 * math.pi) - math.pi
        if keep:
            self.last_yaw = yaw
        return np.array([p[0], p[1], p[2], yaw])

    def state(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`values` at joints ``q`` and their rates with the joints moving at ``qd``.

        The rates are the TCP's linear velocity and the z component of its angular velocity
        (the yaw rate of a TCP pointing down), from the geometric Jacobian.

        Parameters
        ----------
        q, qd : ndarray, shape (6,)

        Returns
        -------
        values, rates : ndarray, shape (4,)
        """
        (x, _, _, p), columns = self.arm.jacobian_columns(q)
        vx = vy = vz = wz = 0.0
        # the Jacobian's rows used (linear velocity, yaw rate), in floats
        for (jx, jy, jz, _, _, jyaw), rate in zip(columns, np.asarray(qd, dtype=float).tolist(),
                                                  strict=True):
            vx += rate * jx
            vy += rate * jy
            vz += rate * jz
            wz += rate * jyaw
        return self._values(x, p, False), np.array([vx, vy, vz, wz])

    def joints(self, values: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """Joint targets putting the TCP at ``values`` (``(x, y, z, yaw)``), pointing down.

        The closed-form solution nearest ``seed`` (the arm's current targets, shape
        ``(6,)``; :meth:`ArmKinematics.closed_form
        <mixip.simulators.kinematics.ArmKinematics.closed_form>`), exact to rounding. When
        there is none within :data:`LARGEST_JUMP` of the seed (out of reach, or on another
        branch), damped least squares from the seed instead: at most :data:`ITERATIONS`
        steps of at most 0.3 rad each, within the joint limits, so an out-of-reach command
        moves the arm as far as it goes and raises nothing.

        Returns
        -------
        ndarray, shape (6,)
        """
        target = top_down(values[:3], float(values[3]))
        seed = np.asarray(seed, dtype=float)
        q = self.arm.closed_form(target, seed)
        if q is not None and float(np.max(np.abs(q - seed))) <= LARGEST_JUMP:
            return q
        q, _ = self.arm.solve(target, seed, iterations=ITERATIONS, damping=1e-6,
                              tolerance=1e-10)
        return q
