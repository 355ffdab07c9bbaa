"""Broyden rank-one Jacobian update: the classic baseline for uncalibrated visual servoing.

J(k+1) = J(k) + alpha (y - J omega) omega^T / (omega^T omega + mu). It has no covariance and
no fading, so it shows what the STKF's adaptation buys.

So that it is a fair baseline it gets the STKF's D9 outlier gate (stkf.py): without it one
glitch or the one-sample jump of a sudden change enters the secant step at full weight. Broyden
has no innovation covariance S, so the gate normalises the innovation by a running estimate of
its own per-axis variance: nis = v^T v / sigma2, sigma2 an exponential average of v^T v / 3 over
the accepted samples (floored at var_floor), so a consistent stream sits near 3 like the STKF's
v^T S^-1 v (chi-square with 3 degrees of freedom). A sample with nis > nis_gate is not used (J
and sigma2 untouched) unless nis_persist such samples came in a row: a real change persists and
is taken, exactly as in the STKF.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from youbot_hil.control.estimator import M_TASK, Array, EstimatorStatus
from youbot_hil.control.outlier_gate import OutlierGate


class BroydenParams(BaseModel):
    """Tuning of the Broyden update and of its outlier gate."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    alpha: float = Field(0.1, gt=0.0, le=1.0, description="step size of the rank-one update")
    mu: float = Field(1e-4, gt=0.0, description="regulariser of omega^T omega")
    omega_min: float = Field(1e-3, ge=0.0, description="freeze below this ||omega||")
    nis_gate: float = Field(100.0, gt=0.0, description="refuse a sample with v^T v / sigma2 above this (STKF's D9)")
    nis_persist: int = Field(5, ge=1, description="take the sample anyway when this many in a row exceed it (D9)")
    gate_hold: int = Field(20, ge=0, description="samples taken after a persistent change (D9; the STKF's window N)")
    var_weight: float = Field(0.02, gt=0.0, le=1.0, description="weight of a new sample in sigma2 (about 50 samples)")
    var0: float = Field(1e-4, gt=0.0, description="sigma2 after a reset, (m/s)^2 per axis")
    var_floor: float = Field(1e-6, gt=0.0, description="lower bound of sigma2, (m/s)^2 (the pose quantum's rate)")


class Broyden(EstimatorStatus):
    """Rank-one secant update of J_hat, behind the D9 outlier gate."""

    name = "broyden"

    def __init__(self, params: BroydenParams | None = None, J0: Array | None = None) -> None:
        self.params = params or BroydenParams()
        super().__init__()
        self.nis = 0.0  #: v^T v / r of the last sample (the gate's statistic)
        self.r = self.params.var0
        self._gate = OutlierGate(self.params.nis_gate, self.params.nis_persist, self.params.gate_hold)
        if J0 is not None:
            self.reset(J0)

    def reset(self, J0: Array) -> None:
        """Restart from J0."""
        self.J[...] = J0
        self.frozen = True
        self.rejected = 0
        self.r = self.params.var0
        self._gate.reset()

    def update(self, omega: Array, y: Array, follows: bool = True, settle_later: bool = False) -> None:
        """J += alpha v omega^T / (omega^T omega + mu), v = y - J omega, unless the gate refuses v."""
        p = self.params
        ww = float(omega @ omega)
        if math.sqrt(ww) < p.omega_min:
            self.frozen = True
            return
        self.frozen = False
        v = self.innovation
        np.subtract(y, self.J @ omega, out=v)
        vv = float(v @ v)
        self.nis = vv / self.r
        if not self._gate.admit(self.nis):  # D9, as in the STKF
            self.rejected += 1
            return
        self.r = max(p.var_floor, (1.0 - p.var_weight) * self.r + p.var_weight * vv / M_TASK)
        self.J += np.multiply.outer(v, omega * (p.alpha / (ww + p.mu)))
