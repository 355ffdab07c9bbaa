"""The robot's limits in actuator space, and the secondary task that keeps the robot inside them.

The SMC law's omega (8: vx, vy, wz, 5 arm joint rates) is not what the drives see: the four wheels
get T_w (vx, vy, wz) through the mecanum base's fixed wheel geometry (youbot_hil.protocol, the
pure conversion every hardware interface applies; not the arm's kinematics, which the controller
never has). So the limits are checked on all 9 drive velocities d = T omega:

- speed: omega is scaled as a whole by the worst ratio over the 8 task-space limits (omega_max)
  and the 9 drive limits, so omega's direction, and J omega's, is kept;
- acceleration: the change d(k) - d(k-1) is scaled as a whole so that no drive changes by more
  than a_max Ts in a period; the direction of the change is kept, and since the result lies
  between two commands within the speed limits, it is within them too. A joint dropped at a
  position limit (below) is out of the task: its change is limited on its own, at its drive's
  full acceleration, so it stops within the distance the drop assumed (scaled with the others,
  a busy base would slow its stop).

The secondary task (``secondary``) is the z of omega = J^+ nu + (I - J^+ J) z (eq. 29 with a
null-space term): the base heading held at its value when tracking began, and the arm joints
pushed out of a band near their position limits. The limits are the drives' software position
limits (configuration), and a joint at (within ``drop_margin`` plus its stopping distance of) a
limit that the command moves further in is dropped from J_hat^+ (its column zeroed), so the
primary task is solved without it and the joint only follows z, away from the limit.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from youbot_hil.control.estimator import N_JOINT, Array
from youbot_hil.protocol.joint_space import JointSpace
from youbot_hil.protocol.youbot import (
    ARM_JOINT_LOWER,
    ARM_JOINT_UPPER,
    ARM_SPEED_LIMIT,
    N_DRIVES,
    WHEEL_SPEED_LIMIT,
)

Vec5 = tuple[float, float, float, float, float]
Vec9 = tuple[float, float, float, float, float, float, float, float, float]
N_ARM = 5
ARM0 = 3  #: index of arm joint 1 in omega


class NullSpaceParams(BaseModel):
    """The secondary task z projected into the null space of J_hat (omega += (I - J^+ J) z)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    enabled: bool = Field(True, description="add the null-space term; off: omega = J^+ nu as in eq. 29")
    heading_gain: float = Field(
        1.0, ge=0.0, description="1/s: z_wz = -k (phi - phi_0), phi_0 the heading when tracking began"
    )
    heading_rate_max: float = Field(0.2, gt=0.0, description="rad/s: the heading term's bound")
    heading_damping: float = Field(
        0.05,
        gt=0.0,
        description="added to N_22 = [(I - J^+ J)]_wz,wz in the heading task's gain: bounds it where "
        "turning the base is barely in the null space",
    )
    joint_band: float = Field(
        0.35, gt=0.0, description="rad (20 deg): the joint-limit term acts this close to a position limit"
    )
    joint_rate: float = Field(
        0.5, ge=0.0, description="rad/s the joint-limit term asks at the limit (linear from 0 at the band's edge)"
    )


class ActuatorParams(BaseModel):
    """The drives' limits ([controller.actuators]): speeds, accelerations, arm position limits."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    speed_max: Vec9 = Field(
        (WHEEL_SPEED_LIMIT,) * 4 + (ARM_SPEED_LIMIT,) * 5,
        description="rad/s per drive, wheels FL, FR, RL, RR then arm 1-5 (the drives clip there)",
    )
    accel_max: Vec9 = Field(
        (60.0,) * 4 + (12.0,) * 5,
        description="rad/s^2 per drive: the change of each drive's command per period is at most this x Ts",
    )
    joint_min: Vec5 = Field(ARM_JOINT_LOWER, description="rad, arm joints' lower position limits (candle = 0)")
    joint_max: Vec5 = Field(ARM_JOINT_UPPER, description="rad, arm joints' upper position limits")
    drop_at_limit: bool = Field(True, description="drop a joint at a limit, commanded further in, from J_hat^+")
    drop_margin: float = Field(
        0.05,
        ge=0.0,
        description="rad: a joint this close to a limit (plus its stopping distance) and commanded further "
        "in is dropped from J_hat^+",
    )
    null_space: NullSpaceParams = NullSpaceParams()

    def with_joint_limits(self, lower: tuple[float, ...], upper: tuple[float, ...]) -> ActuatorParams:
        """These parameters with the drives' own position limits; ValueError when they do not validate."""
        return type(self).model_validate({**self.model_dump(), "joint_min": lower, "joint_max": upper})

    @model_validator(mode="after")
    def _check(self) -> ActuatorParams:
        if any(v <= 0.0 for v in (*self.speed_max, *self.accel_max)):
            raise ValueError("speed_max and accel_max must be positive")
        if any(lo >= hi for lo, hi in zip(self.joint_min, self.joint_max, strict=True)):
            raise ValueError("joint_min must be below joint_max for every joint")
        return self


def wrap(angle: float) -> float:
    """An angle in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class ActuatorLimiter:
    """Speed scaling over the 8 omega and 9 drive limits, then the acceleration limit; buffers once.

    Without drive limits (speed_max, accel_max None) only omega_max applies, as before drive limits.
    """

    def __init__(self, omega_max: Array, speed_max: Array | None, accel_max: Array | None, ts: float) -> None:
        self.T = JointSpace().to_drives.copy()  #: 9x8, d = T omega (fixed wheel geometry, identity for the arm)
        inv_omega = 1.0 / np.asarray(omega_max, dtype=float)
        if inv_omega.shape != (N_JOINT,) or not np.all(np.isfinite(inv_omega)) or np.any(inv_omega <= 0.0):
            raise ValueError("omega_max must be 8 positive limits")
        inv_drive = np.zeros(N_DRIVES) if speed_max is None else 1.0 / np.asarray(speed_max, dtype=float)
        self._M = np.vstack([np.eye(N_JOINT), self.T])  # the 17 limited quantities, linear in omega
        self._inv_limit = np.concatenate([inv_omega, inv_drive])
        # 1 / (a_max Ts) per drive: the largest change of a drive's command in one period is a_max Ts
        self._inv_step = np.zeros(N_DRIVES) if accel_max is None else 1.0 / (np.asarray(accel_max, dtype=float) * ts)
        self.prev = np.zeros(N_JOINT)  #: the last command (omega), from which the next one may change
        self.scale = 1.0  #: factor the speed limits applied (1.0: none)
        self.accel_scale = 1.0  #: factor the acceleration limits applied to the change (1.0: none)
        self._r = np.empty(N_JOINT + N_DRIVES)
        self._delta = np.empty(N_JOINT)
        self._dd = np.empty(N_DRIVES)

    @classmethod
    def of(cls, params: ActuatorParams, omega_max: Array, ts: float) -> ActuatorLimiter:
        """The limiter of a configuration."""
        return cls(omega_max, np.asarray(params.speed_max), np.asarray(params.accel_max), ts)

    def drives(self, omega: Array) -> Array:
        """The 9 drive velocities omega asks for (a new array)."""
        out: Array = self.T @ omega
        return out

    def apply(self, omega: Array, dropped: Array | None = None) -> Array:
        """Limit omega in place (speed, then acceleration from ``prev``); prev becomes the result.

        ``dropped`` (8 booleans): arm joints out of the task (at a position limit). Their change is
        limited on its own, at their drive's full acceleration, so that they stop within the
        distance the drop assumed; the change of the others is scaled as a whole.
        """
        r = np.matmul(self._M, omega, out=self._r)
        np.abs(r, out=r)
        r *= self._inv_limit
        worst = max(r.tolist())  # on Python floats: a third of ndarray.max() at this size (NaN: caught by the caller)
        self.scale = 1.0
        if worst > 1.0:
            self.scale = 1.0 / worst
            omega *= self.scale
        delta = np.subtract(omega, self.prev, out=self._delta)
        dd = np.matmul(self.T, delta, out=self._dd)
        np.abs(dd, out=dd)
        dd *= self._inv_step
        own: list[tuple[int, float]] = []
        if dropped is not None and True in dropped.tolist():  # ndarray.any() costs 4x this at 8 elements
            for k in np.flatnonzero(dropped).tolist():  # arm joint k of omega is drive k + 1
                step = 1.0 / float(self._inv_step[k + 1]) if self._inv_step[k + 1] > 0.0 else math.inf
                own.append((k, max(-step, min(step, float(delta[k])))))
                dd[k + 1] = 0.0
        ratio = max(dd.tolist())
        self.accel_scale = 1.0
        if ratio > 1.0 or own:
            if ratio > 1.0:
                self.accel_scale = 1.0 / ratio
                delta *= self.accel_scale
            for k, d in own:
                delta[k] = d
            np.add(self.prev, delta, out=omega)
        self.prev[...] = omega
        return omega


class JointLimits:
    """The secondary task z and the dropped columns, from the arm joint positions and the heading."""

    def __init__(self, params: ActuatorParams) -> None:
        self.params = params
        self.lo = np.asarray(params.joint_min, dtype=float)
        self.hi = np.asarray(params.joint_max, dtype=float)
        self._half_inv_a = 0.5 / np.asarray(params.accel_max[4:], dtype=float)
        self._lo: list[float] = self.lo.tolist()
        self._hi: list[float] = self.hi.tolist()
        self._reach_max = params.drop_margin + max(ARM_SPEED_LIMIT, *params.speed_max[4:]) ** 2 * float(
            self._half_inv_a.max()
        )  # the widest reach blocked() can have: at full speed
        self.z = np.zeros(N_JOINT)
        self.heading_ref: float | None = None  #: phi_0, set at the first tracking step

    def _nearest(self, q: Array) -> float:
        """The smallest distance of an arm joint to one of its limits (rad; negative: past it)."""
        arm: list[float] = q[ARM0:].tolist()
        return min(min(a - lo, hi - a) for a, lo, hi in zip(arm, self._lo, self._hi, strict=True))

    def secondary(self, q: Array) -> Array:
        """z (8) of the joint-limit band at joint positions q (x, y, phi, 5 arm joints); an internal buffer."""
        ns = self.params.null_space
        z = self.z
        z[...] = 0.0
        if not ns.enabled:
            return z
        band, rate = ns.joint_band, ns.joint_rate
        if self._nearest(q) > band:  # the usual case: no joint in its band
            return z
        for i in range(N_ARM):
            qi = float(q[ARM0 + i])
            into_hi = qi - (float(self.hi[i]) - band)
            into_lo = (float(self.lo[i]) + band) - qi
            if into_hi > 0.0:
                z[ARM0 + i] = -rate * min(1.0, into_hi / band)
            elif into_lo > 0.0:
                z[ARM0 + i] = rate * min(1.0, into_lo / band)
        return z

    def heading_rate(self, q: Array) -> float | None:
        """The base turn rate the heading hold asks, -k wrap(phi - phi_0) bounded; None when off."""
        ns = self.params.null_space
        if not ns.enabled or ns.heading_gain == 0.0:
            return None
        if self.heading_ref is None:
            self.heading_ref = float(q[2])
        dphi = wrap(float(q[2]) - self.heading_ref)
        return max(-ns.heading_rate_max, min(ns.heading_rate_max, -ns.heading_gain * dphi))

    def blocked(self, q: Array, omega: Array, rate_now: Array) -> list[int]:
        """omega indices of arm joints at a limit that omega, or the rate they still have, moves further in.

        At a limit means within drop_margin plus the stopping distance v^2 / (2 a_max) at the rate
        commanded last (rate_now): a joint still moving in must be stopped at its own full
        deceleration even when the new omega turns it round, which a change scaled with the others'
        would not do.
        """
        out: list[int] = []
        m = self.params.drop_margin
        if self._nearest(q) > self._reach_max:  # no joint anywhere near a limit
            return out
        for i in range(N_ARM):
            k = ARM0 + i
            w = float(omega[k])
            vk = float(rate_now[k])
            reach = m + vk * vk * float(self._half_inv_a[i])  # margin + v^2 / (2 a_max)
            qi = float(q[k])
            if ((w > 0.0 or vk > 0.0) and qi >= float(self.hi[i]) - reach) or (
                (w < 0.0 or vk < 0.0) and qi <= float(self.lo[i]) + reach
            ):
                out.append(k)
        return out
