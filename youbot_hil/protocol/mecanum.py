"""Mecanum base kinematics of the youBot, as in youbot_driver's FourSwedishWheelOmniBaseKinematic.

Base twist (vx forward, vy left, wz counter-clockwise, in the base's own frame) to the four
wheel velocities (front-left, front-right, rear-left, rear-right, in each wheel motor's sense)
and back. The two matrices are each other's pseudo-inverse.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from youbot_hil.protocol.youbot import LENGTH_FRONT_TO_REAR, LENGTH_LEFT_TO_RIGHT, WHEEL_RADIUS

Array = NDArray[np.float64]


def twist_to_wheels_matrix(
    radius: float = WHEEL_RADIUS,
    front_rear: float = LENGTH_FRONT_TO_REAR,
    left_right: float = LENGTH_LEFT_TO_RIGHT,
) -> Array:
    """4x3 matrix: wheel rad/s = M @ (vx, vy, wz) (cartesianVelocityToWheelVelocities)."""
    g = (front_rear + left_right) / 2.0  # youbot_driver's geom_factor
    m: Array = np.array([[-1.0, 1.0, g], [1.0, 1.0, g], [-1.0, -1.0, g], [1.0, -1.0, g]]) / radius
    return m


def wheels_to_twist_matrix(
    radius: float = WHEEL_RADIUS,
    front_rear: float = LENGTH_FRONT_TO_REAR,
    left_right: float = LENGTH_LEFT_TO_RIGHT,
) -> Array:
    """3x4 matrix: (vx, vy, wz) = M @ wheel rad/s (wheelVelocitiesToCartesianVelocity)."""
    g = (front_rear + left_right) / 2.0
    m: Array = np.array([[-1.0, 1.0, -1.0, 1.0], [1.0, 1.0, -1.0, -1.0], [1.0 / g, 1.0 / g, 1.0 / g, 1.0 / g]]) * (
        radius / 4.0
    )
    return m
