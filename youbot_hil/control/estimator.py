"""The interface every Jacobian estimator offers the controller.

The controller only needs J_hat (3x8) and a way to feed it one input-output pair per cycle:
the joint-space velocity omega(k) measured over the last period and the end-effector velocity
Delta chi / Ts over the same period (eq. 3). STKF, Broyden and the oracle implement it.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

M_TASK = 3  #: m, task-space dimension (end-effector x, y, z)
N_JOINT = 8  #: n, joint-space dimension (vx, vy, wz of the base, then 5 arm joints)


class JacobianEstimator(Protocol):
    """What the controller needs of an estimator; status fields feed telemetry."""

    name: str
    J: Array  #: current estimate J_hat(k), shape (3, 8); a view the estimator updates in place
    lam: float  #: fading factor lambda_k (1.0 where not applicable)
    trace_p: float  #: trace of the error covariance (0.0 where not applicable)
    innovation: Array  #: v(k) = Delta chi / Ts - J_hat omega, shape (3,)
    frozen: bool  #: True when the last update was skipped for lack of excitation
    rejected: int  #: samples refused as outliers since the last reset (0 where not applicable)
    nis: float  #: v^T S^-1 v of the last sample (NaN for an estimator without S)
    r: float  #: its variance of the noise on y per axis, (m/s)^2 (NaN where it keeps none)

    def reset(self, J0: Array) -> None:
        """Restart from the initial estimate J0 (3x8)."""

    def update(self, omega: Array, y: Array, follows: bool = True, settle_later: bool = False) -> None:
        """One estimation step with omega(k) (8,) and y(k) = Delta chi / Ts (3,).

        ``follows``: this y starts at the chi where the previous update's ended (no cycle without
        an update in between), so consecutive innovations share one pose sample. ``settle_later``:
        J_hat and the status fields now, what only the next update needs (a covariance step) at
        ``settle`` or at the start of the next update, whichever comes first.
        """

    def settle(self) -> None:
        """Finish the last update if ``settle_later`` left part of it (nothing otherwise)."""


class EstimatorStatus:
    """The status fields of the protocol with the values of an estimator without a covariance."""

    def __init__(self) -> None:
        self.J = np.zeros((M_TASK, N_JOINT))
        self.innovation = np.zeros(M_TASK)
        self.lam = 1.0
        self.trace_p = 0.0
        self.frozen = True
        self.rejected = 0
        self.nis = math.nan
        self.r = math.nan

    def settle(self) -> None:
        """Nothing to finish: an update without a covariance is done when it returns."""
