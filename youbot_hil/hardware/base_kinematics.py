"""Mecanum base kinematics of the youBot, as in youbot_driver's FourSwedishWheelOmniBaseKinematic.

Base twist (vx forward, vy left, wz counter-clockwise, in the base's own frame) to the four
wheel velocities (front-left, front-right, rear-left, rear-right, in each wheel motor's sense)
and back. The two matrices are each other's pseudo-inverse; odometry integrates wheel deltas.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from youbot_hil.hardware.youbot import LENGTH_FRONT_TO_REAR, LENGTH_LEFT_TO_RIGHT, WHEEL_RADIUS

Array = NDArray[np.float64]


def twist_to_wheels_matrix(
    radius: float = WHEEL_RADIUS,
    front_rear: float = LENGTH_FRONT_TO_REAR,
    left_right: float = LENGTH_LEFT_TO_RIGHT,
) -> Array:
    """4x3 matrix: wheel rad/s = M @ (vx, vy, wz) (cartesianVelocityToWheelVelocities)."""
    g = (front_rear + left_right) / 2.0  # youbot_driver's geom_factor
    return np.array([[-1.0, 1.0, g], [1.0, 1.0, g], [-1.0, -1.0, g], [1.0, -1.0, g]]) / radius


def wheels_to_twist_matrix(
    radius: float = WHEEL_RADIUS,
    front_rear: float = LENGTH_FRONT_TO_REAR,
    left_right: float = LENGTH_LEFT_TO_RIGHT,
) -> Array:
    """3x4 matrix: (vx, vy, wz) = M @ wheel rad/s (wheelVelocitiesToCartesianVelocity)."""
    g = (front_rear + left_right) / 2.0
    return np.array([[-1.0, 1.0, -1.0, 1.0], [1.0, 1.0, -1.0, -1.0], [1.0 / g, 1.0 / g, 1.0 / g, 1.0 / g]]) * (
        radius / 4.0
    )


class Odometry:
    """Integrates wheel angle deltas into the base pose (x, y, phi) in the odometry frame."""

    def __init__(self, wheels_to_twist: Array | None = None) -> None:
        self._F = wheels_to_twist if wheels_to_twist is not None else wheels_to_twist_matrix()
        self.pose = np.zeros(3)
        self._d = np.zeros(3)

    def reset(self) -> None:
        """Pose back to (0, 0, 0)."""
        self.pose[...] = 0.0

    def update(self, wheel_delta: Array) -> Array:
        """Add one step of wheel angle deltas (rad, 4); returns the displacement in the base frame."""
        d = np.matmul(self._F, wheel_delta, out=self._d)
        x, y, phi = self.pose.tolist()
        phi_mid = phi + 0.5 * float(d[2])  # midpoint heading: exact for constant twist to 2nd order
        c, s = math.cos(phi_mid), math.sin(phi_mid)
        self.pose[0] = x + c * d[0] - s * d[1]
        self.pose[1] = y + s * d[0] + c * d[1]
        self.pose[2] = phi + float(d[2])
        return d
