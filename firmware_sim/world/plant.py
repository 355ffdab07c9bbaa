"""Drive physics of the simulated youBot: nine velocity-controlled joints and a mecanum base.

Each drive tracks its target velocity through a velocity limit, an acceleration limit and a
first-order lag (its velocity loop), and integrates its angle (eq. 30 happens here, in the
world). Arm joints stop at their limits (and say so); the wheels move the base through
youbot_driver's mecanum kinematics, integrated in the world frame. An added payload slows
the arm joints' response. Stepped at the physics rate (default 1 kHz), independent of SYNC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from firmware_sim.world.kinematics import Array, YoubotKinematics
from youbot_hil.protocol.mecanum import wheels_to_twist_matrix
from youbot_hil.protocol.youbot import ARM_SPEED_LIMIT

N_DRIVES = 9
ARM = slice(4, 9)


class PlantParams(BaseModel):
    """Dynamics of the drives and the starting pose (the [plant] section of the emulator config)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    tau: float = Field(0.02, gt=0.0, description="s, first-order lag of each drive's velocity loop")
    wheel_vmax: float = Field(20.0, gt=0.0, description="rad/s at the wheel (about 0.95 m/s rolling)")
    wheel_amax: float = Field(60.0, gt=0.0, description="rad/s^2 at the wheel")
    arm_vmax: float = Field(ARM_SPEED_LIMIT, gt=0.0, description="rad/s at the joint")
    arm_amax: float = Field(12.0, gt=0.0, description="rad/s^2 at the joint")
    payload_sensitivity: float = Field(
        1.0, gt=0.0, description="kg of payload that doubles the arm's lag and halves its acceleration"
    )
    initial_theta: tuple[float, float, float, float, float] = Field(
        (0.0, 0.0, 0.0, 0.0, 0.0), description="arm joints from the candle pose (rad)"
    )
    initial_base: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="x, y (m), phi (rad)")


@dataclass
class PlantState:
    """The world's state: drive angles and velocities, base pose."""

    angle: Array = field(default_factory=lambda: np.zeros(N_DRIVES))  #: 4 wheels then 5 arm theta (rad)
    velocity: Array = field(default_factory=lambda: np.zeros(N_DRIVES))  #: rad/s
    base: Array = field(default_factory=lambda: np.zeros(3))  #: x, y, phi in the world
    t: float = 0.0


class Plant:
    """Integrates the drives and the base; targets are set by the drive nodes (or the offline loop)."""

    def __init__(self, params: PlantParams | None = None, kinematics: YoubotKinematics | None = None) -> None:
        self.params = p = params or PlantParams()
        self.kinematics = kinematics or YoubotKinematics()
        self.state = PlantState()
        self.state.angle[ARM] = p.initial_theta
        self.state.base[...] = p.initial_base
        self.target = np.zeros(N_DRIVES)
        self._vmax = np.array([p.wheel_vmax] * 4 + [p.arm_vmax] * 5)
        self._amax_nominal = np.array([p.wheel_amax] * 4 + [p.arm_amax] * 5)
        self._tau_nominal = np.full(N_DRIVES, p.tau)
        self._tau = self._tau_nominal.copy()
        self._amax = self._amax_nominal.copy()
        self._lower = np.array(self.kinematics.geometry.lower)
        self._upper = np.array(self.kinematics.geometry.upper)
        self._F = wheels_to_twist_matrix()
        self.at_limit = np.zeros(5, dtype=bool)  #: arm joints held at a limit in the last step
        self._dv = np.zeros(N_DRIVES)
        self.payload_kg = 0.0

    def set_payload(self, kg: float) -> None:
        """Add a payload at the tool: the arm joints respond slower."""
        self.payload_kg = max(0.0, kg)
        f = 1.0 + self.payload_kg / self.params.payload_sensitivity
        self._tau[ARM] = self._tau_nominal[ARM] * f
        self._amax[ARM] = self._amax_nominal[ARM] / f

    def step(self, dt: float) -> None:
        """Advance the world by dt."""
        st = self.state
        v = st.velocity
        dv = self._dv
        np.clip(self.target, -self._vmax, self._vmax, out=dv)
        dv -= v
        dv *= -np.expm1(-dt / self._tau)  # exact first-order lag over dt
        lim = self._amax * dt
        np.clip(dv, -lim, lim, out=dv)
        v += dv
        st.angle += v * dt
        arm = st.angle[ARM]
        low, high = arm < self._lower, arm > self._upper
        self.at_limit = low | high
        if self.at_limit.any():
            np.clip(arm, self._lower, self._upper, out=arm)
            st.angle[ARM] = arm
            v[4:][self.at_limit] = 0.0
        vx, vy, wz = (self._F @ v[:4]).tolist()
        x, y, phi = st.base.tolist()
        ph = phi + 0.5 * wz * dt
        c, s = math.cos(ph), math.sin(ph)
        st.base[0] = x + (c * vx - s * vy) * dt
        st.base[1] = y + (s * vx + c * vy) * dt
        st.base[2] = phi + wz * dt
        st.t += dt

    def chi(self) -> Array:
        """True end-effector position in the world frame."""
        return self.kinematics.position(self.state.base, self.state.angle[ARM])

    def jacobian(self, out: Array | None = None) -> Array:
        """True 3x8 Jacobian at the current state."""
        return self.kinematics.jacobian(self.state.base, self.state.angle[ARM], out)
