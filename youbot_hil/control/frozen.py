"""Frozen "estimator": J_hat stays the probe's J_hat(0), never updated (an evaluation baseline).

It shows what the online estimation buys at all: the same sliding-mode law on the initial
least-squares fit of the start-up probe (probing.py). The update only computes the innovation
v(k) = Delta chi / Ts - J_hat omega (eq. 7) for telemetry and the evaluation's NIS-like figures.
"""

from __future__ import annotations

import numpy as np

from youbot_hil.control.estimator import Array, EstimatorStatus


class Frozen(EstimatorStatus):
    """J_hat(k) = J_hat(0) for every k."""

    name = "frozen"

    def __init__(self, J0: Array | None = None) -> None:
        super().__init__()
        if J0 is not None:
            self.reset(J0)

    def reset(self, J0: Array) -> None:
        """Take J0 and keep it."""
        self.J[...] = J0

    def update(self, omega: Array, y: Array, follows: bool = True, settle_later: bool = False) -> None:
        """No update: only the innovation v(k) = y - J_hat omega (eq. 7)."""
        np.subtract(y, self.J @ omega, out=self.innovation)
