"""Drive physics of the simulated youBot: nine velocity-controlled joints and a mecanum base.

Each drive tracks its target velocity through a velocity limit, an acceleration limit and a
first-order lag (its velocity loop), and integrates its angle (eq. 30 happens here, in the
world). Arm joints stop at their limits (and say so); the wheels move the base through
youbot_driver's mecanum kinematics, integrated in the world frame.

Integration is exact between events (a target only changes at an event: a SYNC, an RPDO, a
drive's state change), so one ``advance(dt)`` covers any interval with constant targets and
gives the same state as any number of shorter ones. With u the clipped target, a drive obeys
dv/dt = clip((u - v) / tau, -amax, amax): a ramp at amax while |u - v| > amax tau, then the
first-order lag v(t) = u + (v1 - u) exp(-t / tau); both phases and their angle integrals are
closed forms. The base pose is the integral of the rotated twist; its heading is exact (a
linear map of the wheel angles) and x, y take 3-point Gauss-Legendre quadrature on each piece
between the wheels' phase switches, each at most tau / 4 long (a 5 ms period is one piece;
tests/test_plant.py checks it against a fine integration to 1e-9 m). An arm joint that
passes its limit within the interval is put back on the limit with zero velocity, as the
mechanical stop does.

Scenario knobs of the evaluation: ``mecanum_effectiveness`` (wheel slip: the base makes only
this fraction of the wheels' kinematic twist, so the true Jacobian's base columns shrink by it)
and a payload that slows the arm joints' response and, with ``payload_droop`` and
``payload_length``, droops the arm (joint 2 pitch offset) and lengthens the tool (the object held).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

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
    payload_droop: float = Field(0.0, ge=0.0, description="rad of joint 2 pitch droop per kg of payload")
    payload_length: float = Field(0.0, ge=0.0, description="m of tool length added per kg of payload")
    mecanum_effectiveness: float = Field(
        1.0, gt=0.0, le=1.0, description="wheel slip: fraction of the wheels' kinematic twist the base makes"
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
        self._F_l: list[list[float]] = self._F.tolist()
        self._vmax_l: list[float] = self._vmax.tolist()
        self.at_limit = np.zeros(5, dtype=bool)  #: arm joints held at a limit in the last step
        self.payload_kg = 0.0
        self.mecanum_effectiveness = p.mecanum_effectiveness  #: wheel slip, changeable at run time

    def set_payload(self, kg: float) -> None:
        """Add a payload at the tool: the arm joints respond slower, the arm droops, the tool lengthens."""
        p = self.params
        old = self.payload_kg
        self.payload_kg = max(0.0, kg)
        f = 1.0 + self.payload_kg / p.payload_sensitivity
        self._tau[ARM] = self._tau_nominal[ARM] * f
        self._amax[ARM] = self._amax_nominal[ARM] / f
        if p.payload_droop > 0.0 or p.payload_length > 0.0:
            g = self.kinematics.geometry
            self.kinematics = YoubotKinematics(
                replace(
                    g,
                    tool=g.tool + p.payload_length * (self.payload_kg - old),
                    droop=g.droop + p.payload_droop * (self.payload_kg - old),
                )
            )

    def at_rest(self) -> bool:
        """Every drive stands and is told to stand: an interval of any length changes nothing."""
        return not (self.state.velocity.any() or self.target.any())

    def step(self, dt: float) -> None:
        """Advance the world by dt (the emulator's physics step; the same exact integration)."""
        self.advance(dt)

    def advance(self, dt: float) -> None:
        """Advance the world by dt with the targets held: exact, whatever dt (module docstring).

        On Python floats: for nine drives that is several times cheaper than numpy's per-call cost.
        """
        if dt <= 0.0:
            return
        st = self.state
        v0s, us = st.velocity.tolist(), self.target.tolist()
        vmax, amax, tau = self._vmax_l, self._amax.tolist(), self._tau.tolist()
        prof: list[tuple[float, float, float, float, float]] = []  # per drive: v0, u, sa, t1, tau
        gained, v_end = [0.0] * N_DRIVES, [0.0] * N_DRIVES
        for i in range(N_DRIVES):
            v0, a, ta = v0s[i], amax[i], tau[i]
            u = min(max(us[i], -vmax[i]), vmax[i])
            d = u - v0
            sa = a if d > 0.0 else -a if d < 0.0 else 0.0
            t1 = min(max((abs(d) - a * ta) / a, 0.0), dt)  # length of the ramp at amax
            v1 = v0 + sa * t1
            r = dt - t1
            g = -math.expm1(-r / ta)  # 1 - exp(-r / tau)
            gained[i] = (v0 + 0.5 * sa * t1) * t1 + u * r + (v1 - u) * ta * g
            v_end[i] = u + (v1 - u) * (1.0 - g)
            prof.append((v0, u, sa, t1, ta))
        if any(v0s[:4]) or any(v_end[:4]):
            self._advance_base(dt, prof[:4], gained[:4])
        angle = st.angle
        angle += gained
        st.velocity[...] = v_end
        arm = angle[ARM]
        low, high = arm < self._lower, arm > self._upper
        self.at_limit = low | high
        if self.at_limit.any():
            np.clip(arm, self._lower, self._upper, out=arm)
            angle[ARM] = arm
            st.velocity[4:][self.at_limit] = 0.0
        st.t += dt

    def _advance_base(self, dt: float, wheels: list[tuple[float, float, float, float, float]], dq: list[float]) -> None:
        """The base pose over dt from the wheels' closed-form profiles: exact heading, Gauss-Legendre x, y."""
        eff = self.mecanum_effectiveness
        (fx, fy, fz) = self._F_l
        cuts = sorted({w[3] for w in wheels if 0.0 < w[3] < dt})
        breaks = [0.0]
        longest = 0.25 * min(w[4] for w in wheels)  # pieces of at most tau / 4: the lag is a near-polynomial there
        for b in [*cuts, dt]:
            n = math.ceil((b - breaks[-1]) / longest - 1e-9)
            if n > 1:
                breaks += [breaks[-1] + (b - breaks[-1]) * k / n for k in range(1, n)]
            breaks.append(b)
        base = self.state.base
        x, y, phi0 = base.tolist()
        for lo, hi in itertools.pairwise(breaks):
            half, mid = 0.5 * (hi - lo), 0.5 * (hi + lo)
            for xn, wn in _GL:
                t = mid + half * xn
                vx = vy = wz = th = 0.0
                for j, (v0, u, sa, t1, ta) in enumerate(wheels):
                    if t <= t1:
                        vel, ang = v0 + sa * t, (v0 + 0.5 * sa * t) * t
                    else:
                        tr = t - t1
                        g = -math.expm1(-tr / ta)
                        v1 = v0 + sa * t1
                        vel = u + (v1 - u) * (1.0 - g)
                        ang = (v0 + 0.5 * sa * t1) * t1 + u * tr + (v1 - u) * ta * g
                    vx += fx[j] * vel
                    vy += fy[j] * vel
                    wz += fz[j] * vel
                    th += fz[j] * ang
                ph = phi0 + eff * th  # the heading at the node, exact
                c, sn = math.cos(ph), math.sin(ph)
                w = wn * half * eff
                x += w * (c * vx - sn * vy)
                y += w * (sn * vx + c * vy)
        base[0], base[1] = x, y
        base[2] = phi0 + eff * sum(fz[j] * dq[j] for j in range(4))

    def chi(self) -> Array:
        """True end-effector position in the world frame."""
        return self.kinematics.position(self.state.base, self.state.angle[ARM])

    def jacobian(self, out: Array | None = None) -> Array:
        """True 3x8 Jacobian at the current state, against the omega the encoders measure (slip included)."""
        J = self.kinematics.jacobian(self.state.base, self.state.angle[ARM], out)
        if self.mecanum_effectiveness != 1.0:
            J[:, :3] *= self.mecanum_effectiveness
        return J


#: 3-point Gauss-Legendre nodes on [-1, 1] and their weights (exact for polynomials of degree 5)
_GL = ((-math.sqrt(0.6), 5.0 / 9.0), (0.0, 8.0 / 9.0), (math.sqrt(0.6), 5.0 / 9.0))
