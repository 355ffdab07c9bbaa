"""Broyden rank-one Jacobian update: the classic baseline for uncalibrated visual servoing.

J(k+1) = J(k) + alpha (y - J omega) omega^T / (omega^T omega + mu). It has no covariance and
no fading, so it shows what the STKF's adaptation buys.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from youbot_hil.control.estimator import M_TASK, N_JOINT, Array


class BroydenParams(BaseModel):
    """Tuning of the Broyden update."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    alpha: float = Field(0.1, gt=0.0, le=1.0, description="step size of the rank-one update")
    mu: float = Field(1e-4, gt=0.0, description="regulariser of omega^T omega")
    omega_min: float = Field(1e-3, ge=0.0, description="freeze below this ||omega||")


class Broyden:
    """Rank-one secant update of J_hat."""

    name = "broyden"

    def __init__(self, params: BroydenParams | None = None, J0: Array | None = None) -> None:
        self.params = params or BroydenParams()
        self.J = np.zeros((M_TASK, N_JOINT))
        self.innovation = np.zeros(M_TASK)
        self.lam = 1.0
        self.trace_p = 0.0
        self.frozen = True
        self.rejected = 0
        self.nis = math.nan  # no covariance, no S
        if J0 is not None:
            self.reset(J0)

    def reset(self, J0: Array) -> None:
        """Restart from J0."""
        self.J[...] = J0
        self.frozen = True

    def update(self, omega: Array, y: Array) -> None:
        """J += alpha v omega^T / (omega^T omega + mu), v = y - J omega."""
        p = self.params
        ww = float(omega @ omega)
        if math.sqrt(ww) < p.omega_min:
            self.frozen = True
            return
        self.frozen = False
        np.subtract(y, self.J @ omega, out=self.innovation)
        self.J += np.multiply.outer(self.innovation, omega * (p.alpha / (ww + p.mu)))
