"""Between the controller's 8 inputs and the robot's 9 drives, in SI units.

omega = (vx, vy, wz, 5 arm joint rates) becomes 4 wheel + 5 arm joint velocities; 9 drive
angle deltas over one period become the omega that was actually executed, which the
estimator pairs with Delta chi (eq. 2 uses measured joint increments). Used by every hardware
interface: the CAN driver's and the emulator's simulated one.
"""

from __future__ import annotations

import numpy as np

from youbot_hil.protocol.mecanum import Array, twist_to_wheels_matrix, wheels_to_twist_matrix
from youbot_hil.protocol.youbot import N_DRIVES


class JointSpace:
    """Linear maps omega (8) <-> drive velocities (9); buffers allocated once."""

    def __init__(self) -> None:
        self.to_drives = np.zeros((N_DRIVES, 8))
        self.to_drives[:4, :3] = twist_to_wheels_matrix()
        self.to_drives[4:, 3:] = np.eye(5)
        self.from_drives = np.zeros((8, N_DRIVES))
        self.from_drives[:3, :4] = wheels_to_twist_matrix()
        self.from_drives[3:, 4:] = np.eye(5)
        self.drive_velocity = np.zeros(N_DRIVES)
        self.omega_measured = np.zeros(8)

    def drives_from_omega(self, omega: Array) -> Array:
        """9 drive velocities (rad/s) that realise omega; returns an internal buffer."""
        return np.matmul(self.to_drives, omega, out=self.drive_velocity)

    def omega_from_deltas(self, drive_delta: Array, dt: float) -> Array:
        """omega executed over dt, from the 9 drive angle deltas (rad); returns an internal buffer."""
        np.matmul(self.from_drives, drive_delta, out=self.omega_measured)
        self.omega_measured *= 1.0 / dt
        return self.omega_measured
