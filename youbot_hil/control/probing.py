"""Start-up probing: the initial estimate J_hat(0) from a few small joint excursions.

The paper assumes J_v(0) is given (Assumption 2). A data-driven controller gets it the way an
uncalibrated visual-servoing loop does: move each of the 8 joints a little, one at a time
(+a for a pulse, -a for a pulse, back to where it was), record omega(k) and Delta chi / Ts,
and fit J0 by least squares. Joints that do not move the end effector get a zero column.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from youbot_hil.control.estimator import M_TASK, N_JOINT, Array


class ProbeParams(BaseModel):
    """Amplitudes and timing of the probing motion."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    enabled: bool = True
    amplitude: tuple[float, float, float, float, float, float, float, float] = Field(
        (0.05, 0.05, 0.15, 0.2, 0.2, 0.2, 0.2, 0.2),
        description="per joint: vx, vy (m/s), wz (rad/s), 5 arm joints (rad/s)",
    )
    pulse_s: float = Field(0.15, gt=0.0, le=5.0, description="length of each +a and -a pulse")
    gap_s: float = Field(0.05, ge=0.0, le=5.0, description="rest between joints")


class Prober:
    """Generates the probing commands and fits J0 from what was measured during them."""

    def __init__(self, params: ProbeParams, ts: float) -> None:
        self.params = params
        pulse = max(1, round(params.pulse_s / ts))
        gap = round(params.gap_s / ts)
        per_joint = [1.0] * pulse + [-1.0] * pulse + [0.0] * gap
        n = len(per_joint)
        self._plan = np.zeros((N_JOINT * n + gap + 2, N_JOINT))  # 2 extra cycles: the last data arrive late
        for j in range(N_JOINT):
            self._plan[j * n : (j + 1) * n, j] = np.array(per_joint) * params.amplitude[j]
        self.steps = len(self._plan)
        self._W = np.zeros((self.steps, N_JOINT))
        self._Y = np.zeros((self.steps, M_TASK))
        self._k = 0
        self._n = 0
        self._zero = np.zeros(N_JOINT)

    @property
    def done(self) -> bool:
        """True once every planned command was issued."""
        return self._k >= self.steps

    def record(self, omega_measured: Array, y: Array) -> None:
        """Store one pair (omega(k), Delta chi / Ts) measured over the last period."""
        if self._n < self.steps:
            self._W[self._n] = omega_measured
            self._Y[self._n] = y
            self._n += 1

    def command(self) -> Array:
        """The next probing command omega (zero once done)."""
        if self._k >= self.steps:
            return self._zero
        row: Array = self._plan[self._k]
        self._k += 1
        return row

    def fit(self) -> Array:
        """J0 = argmin sum ||y - J omega||^2 over the recorded pairs (3x8)."""
        W, Y = self._W[: self._n], self._Y[: self._n]
        Jt, *_ = np.linalg.lstsq(W, Y, rcond=1e-6)
        J0: Array = np.array(Jt.T, dtype=np.float64)
        return J0
