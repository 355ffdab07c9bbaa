"""Sliding-mode control law in task space, eqs. 26-30, with a damped pseudo-inverse.

e(k) = chi(k) - chi_d(k) (eq. 26); s(k) = Delta e(k) + G(k) e(k) (eq. 27);
nu(k) = -tanh(s(k) / eps) (eq. 28); omega(k) = J_hat^+ nu(k) (eq. 29). The joints integrate
omega (eq. 30): the drives do that, in cyclic synchronous velocity mode.

Two modes: ``paper`` is eq. 28 as printed; ``feedforward`` adds the desired velocity
chi_d_dot to nu (an extension, not in the paper), which removes the lag a pure feedback law
has on a moving target. J^+ = J^T (J J^T + delta^2 I)^-1 stays bounded near singularities; the
damping grows as the smallest singular value of J_hat falls below a threshold (variable damping,
Nakamura and Hanafusa), so that holding at a singular pose (the candle, the paper's home) does not
turn small errors into large joint rates.

With the drives' limits (limits.py) the law adds a secondary task in the null space of J_hat,
omega = J^+ nu + (I - J^+ J) z = z + J^+ (nu - J z) (eq. 29 extended; not in the paper): heading
hold and joint-limit avoidance, from the joint positions q; an arm joint at a position limit that
omega moves further in is dropped from J^+ (its column zeroed: Jw), and omega is solved again as
z + Jw^+ (nu - J z), so the other joints also take up what z makes the dropped one do. Then
omega is scaled as a whole against the 8 task-space and 9 drive speed limits (its direction never
changes) and its change against the drives' acceleration limits. A non-finite omega is never
returned: the law returns zero and says so (``finite``).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from youbot_hil.control.estimator import M_TASK, N_JOINT, Array
from youbot_hil.control.limits import N_ARM, ActuatorLimiter, ActuatorParams, JointLimits
from youbot_hil.control.linalg import all_finite, spd3_inverse, sym3_eigvals

Mode = Literal["paper", "feedforward"]


class SMCParams(BaseModel):
    """Tuning of the sliding-mode law."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    mode: Mode = Field("paper", description="paper: eq. 28 as printed; feedforward: nu += chi_d_dot")
    epsilon: float = Field(
        0.02, gt=0.0, description="boundary layer of tanh(s / eps), eq. 28 (m); keep Ts x 1 m/s / eps <= 0.5"
    )
    damping: float = Field(0.02, gt=0.0, description="delta of the damped pseudo-inverse, away from singularities")
    damping_max: float = Field(0.1, gt=0.0, description="delta at a singularity (smallest singular value 0)")
    singular_threshold: float = Field(
        0.1, ge=0.0, description="smallest singular value of J_hat below which the damping grows"
    )


class SlidingModeLaw:
    """Computes omega(k) from e(k), G(k), J_hat(k) and chi_d_dot(k); buffers allocated once."""

    def __init__(
        self, params: SMCParams, omega_max: Array, actuators: ActuatorParams | None = None, ts: float = 0.005
    ) -> None:
        self.params = params
        self._inv_eps = 1.0 / params.epsilon
        self._d2_min = params.damping**2
        self._d2_span = max(0.0, params.damping_max**2 - self._d2_min)
        self._thr2 = params.singular_threshold**2
        self.damping2 = self._d2_min
        omega_max = np.asarray(omega_max, dtype=float)
        if actuators is None:  # omega_max alone: no drive limits, no secondary task
            self.limiter = ActuatorLimiter(omega_max, None, None, ts)
            self.joints: JointLimits | None = None
        else:
            self.limiter = ActuatorLimiter.of(actuators, omega_max, ts)
            self.joints = JointLimits(actuators)
        self._feedforward = params.mode == "feedforward"
        self.e_prev = np.zeros(M_TASK)
        self.de = np.zeros(M_TASK)
        self.s = np.zeros(M_TASK)
        self.nu = np.zeros(M_TASK)
        self.omega = np.zeros(N_JOINT)
        self.dropped = np.zeros(N_JOINT, dtype=bool)  #: columns zeroed for J^+ this step (joints at a limit)
        self.finite = True  #: False: this step's omega was not finite and zero was returned
        self._A = np.empty((M_TASK, M_TASK))
        self._Ainv = np.empty((M_TASK, M_TASK))
        self._Jw = np.empty((M_TASK, N_JOINT))
        self._r = np.empty(M_TASK)
        self._g = np.empty(N_JOINT)
        self._heading_damping = actuators.null_space.heading_damping if actuators is not None else 1.0
        self._first = True

    @property
    def scale(self) -> float:
        """Factor the speed limits applied to omega (1.0 = none)."""
        return self.limiter.scale

    def reset(self) -> None:
        """Forget Delta e history (next step uses Delta e = 0)."""
        self._first = True

    def restart(self) -> None:
        """A new activation: the drives stand still, and the heading to hold is taken afresh."""
        self._first = True
        self.limiter.prev[...] = 0.0
        if self.joints is not None:
            self.joints.heading_ref = None

    def commanded(self, omega: Array) -> None:
        """What was sent this cycle when the law did not run (probe, hold): the next change starts there."""
        self.limiter.prev[...] = omega

    def step(self, e: Array, G: Array, J: Array, chi_d_dot: Array, q: Array | None = None) -> Array:
        """omega(k) for error e(k), gains G(k), estimate J_hat(k), joint positions q; returns self.omega."""
        # The 3-vectors are done on Python floats: at this size that beats numpy's dispatch.
        ek = e.tolist()
        if self._first:
            de = [0.0, 0.0, 0.0]
            self._first = False
        else:
            de = [a - b for a, b in zip(ek, self.e_prev.tolist(), strict=True)]  # Delta e(k)
        s = [d + g * x for d, g, x in zip(de, G.tolist(), ek, strict=True)]  # eq. 27
        nu = [-math.tanh(x * self._inv_eps) for x in s]  # eq. 28
        if self._feedforward:
            nu = [a + b for a, b in zip(nu, chi_d_dot.tolist(), strict=True)]
        self.e_prev[:] = ek
        self.de[:] = de
        self.s[:] = s
        self.nu[:] = nu
        omega = self.omega
        self.dropped[...] = False
        joints = self.joints
        if joints is None or q is None:
            self._solve(J, J, None, None)
        else:
            z = joints.secondary(q)
            r_wz = joints.heading_rate(q)
            self._solve(J, J, z, r_wz)
            Jw = self._Jw
            for _ in range(N_ARM if joints.params.drop_at_limit else 0):  # drop joints driven into a limit
                new = [k for k in joints.blocked(q, omega, self.limiter.prev) if not self.dropped[k]]
                if not new:
                    break
                if not self.dropped.any():
                    Jw[...] = J
                self.dropped[new] = True
                Jw[:, new] = 0.0
                self._solve(Jw, J, z, r_wz)
        self.finite = all_finite(omega) and (q is None or all_finite(q))
        if not self.finite:
            omega[...] = 0.0
            return omega
        return self.limiter.apply(omega, self.dropped)

    def _solve(self, Jw: Array, J: Array, z: Array | None, r_wz: float | None) -> None:
        """self.omega = J^+ nu (eq. 29), or with z: z + Jw^+ (nu - J z) = Jw^+ nu + (I - Jw^+ J) z.

        Jw is J_hat with the dropped joints' columns zeroed: they are not used for the task, but
        what z makes them do is (J z), so the other joints take it up and J omega = nu still.
        r_wz: the heading hold's turn rate, a task of lower priority (Nakamura's task priority with
        the 1x8 task e_wz^T): omega += N e_wz (r_wz - omega_wz) / (N_22 + heading_damping), with
        N = I - Jw^+ J, so the base turns at about r_wz and the task is still met.
        """
        A = np.matmul(Jw, Jw.T, out=self._A)
        sigma2_min = sym3_eigvals(A)[0]  # smallest squared singular value of J_hat
        d2 = self._d2_min
        if sigma2_min < self._thr2:
            d2 += self._d2_span * (1.0 - max(0.0, sigma2_min) / self._thr2)
        self.damping2 = d2
        r = self._r
        if z is None:
            r[...] = self.nu
        else:
            np.matmul(J, z, out=r)
            np.subtract(self.nu, r, out=r)
        Ainv = spd3_inverse(A, self._Ainv, shift=d2)
        np.matmul(Jw.T, Ainv @ r, out=self.omega)  # eq. 29, damped J^+
        if z is not None:
            self.omega += z
        if r_wz is not None:
            g = self._g
            np.matmul(Jw.T, Ainv @ J[:, 2], out=g)  # Jw^+ J e_wz
            g *= -1.0
            g[2] += 1.0  # N e_wz = e_wz - Jw^+ J e_wz
            c = (r_wz - float(self.omega[2])) / (float(g[2]) + self._heading_damping)
            g *= c
            self.omega += g
