"""Sliding-mode control law in task space, eqs. 26-30, with a damped pseudo-inverse.

e(k) = chi(k) - chi_d(k) (eq. 26); s(k) = Delta e(k) + G(k) e(k) (eq. 27);
nu(k) = -tanh(s(k) / eps) (eq. 28); omega(k) = J_hat^+ nu(k) (eq. 29). The joints integrate
omega (eq. 30): the drives do that, in cyclic synchronous velocity mode.

Two modes: ``paper`` is eq. 28 as printed; ``feedforward`` adds the desired velocity
chi_d_dot to nu (an extension, not in the paper), which removes the lag a pure feedback law
has on a moving target. J^+ = J^T (J J^T + delta^2 I)^-1 stays bounded near singularities; the
damping grows as the smallest singular value of J_hat falls below a threshold (variable damping,
Nakamura and Hanafusa), so that holding at a singular pose (the candle, the paper's home) does not
turn small errors into large joint rates. omega is scaled as a whole to respect per-joint limits,
so its direction never changes.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from youbot_hil.control.estimator import M_TASK, N_JOINT, Array
from youbot_hil.control.linalg import spd3_inverse, sym3_eigvals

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

    def __init__(self, params: SMCParams, omega_max: Array) -> None:
        self.params = params
        self._inv_eps = 1.0 / params.epsilon
        self._d2_min = params.damping**2
        self._d2_span = max(0.0, params.damping_max**2 - self._d2_min)
        self._thr2 = params.singular_threshold**2
        self.damping2 = self._d2_min
        self._inv_limit = 1.0 / np.asarray(omega_max, dtype=float)
        if self._inv_limit.shape != (N_JOINT,) or not np.all(np.isfinite(self._inv_limit)):
            raise ValueError("omega_max must be 8 positive limits")
        self._feedforward = params.mode == "feedforward"
        self.e_prev = np.zeros(M_TASK)
        self.de = np.zeros(M_TASK)
        self.s = np.zeros(M_TASK)
        self.nu = np.zeros(M_TASK)
        self.omega = np.zeros(N_JOINT)
        self.scale = 1.0  #: factor the joint limits applied to omega (1.0 = none)
        self._A = np.empty((M_TASK, M_TASK))
        self._Ainv = np.empty((M_TASK, M_TASK))
        self._first = True

    def reset(self) -> None:
        """Forget Delta e history (next step uses Delta e = 0)."""
        self._first = True

    def step(self, e: Array, G: Array, J: Array, chi_d_dot: Array) -> Array:
        """omega(k) for error e(k), gains G(k), estimate J_hat(k); returns self.omega."""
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
        A = np.matmul(J, J.T, out=self._A)
        sigma2_min = sym3_eigvals(A)[0]  # smallest squared singular value of J_hat
        d2 = self._d2_min
        if sigma2_min < self._thr2:
            d2 += self._d2_span * (1.0 - max(0.0, sigma2_min) / self._thr2)
        self.damping2 = d2
        omega = self.omega
        np.matmul(J.T, spd3_inverse(A, self._Ainv, shift=d2) @ self.nu, out=omega)  # eq. 29, damped J^+
        worst = float(np.max(np.abs(omega) * self._inv_limit))
        if worst > 1.0 and math.isfinite(worst):
            self.scale = 1.0 / worst
            omega *= self.scale
        else:
            self.scale = 1.0
        return omega
