"""Odometry of the mecanum base: wheel angle deltas integrated into the base pose.

The hardware interface reports the base as (x, y, phi) in the odometry frame, the way the
joint encoders measured it; the control law uses only its heading phi (the null-space heading
hold, control/limits.py), the telemetry and the 3D view all of it.
"""

from __future__ import annotations

import math

import numpy as np

from youbot_hil.protocol.mecanum import Array, wheels_to_twist_matrix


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
