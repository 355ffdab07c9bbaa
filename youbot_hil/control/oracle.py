"""Oracle "estimator": the true Jacobian from a callable, for evaluation only.

It gives the limit of the control law: the same SMC with a perfect equivalent model. The
callable comes from the emulator's ground truth (offline runs and benchmarks); the daemon never
offers it, because the controller it deploys is model-free.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from youbot_hil.control.estimator import M_TASK, N_JOINT, Array


class Oracle:
    """J_hat(k) = truth(), refreshed at every update; the data are only used for the innovation."""

    name = "oracle"

    def __init__(self, truth: Callable[[], Array]) -> None:
        self._truth = truth
        self.J = np.zeros((M_TASK, N_JOINT))
        self.innovation = np.zeros(M_TASK)
        self.lam = 1.0
        self.trace_p = 0.0
        self.frozen = False
        self.rejected = 0
        self.nis = math.nan  # no covariance, no S

    def reset(self, J0: Array) -> None:
        """Ignore J0: the oracle always knows."""
        self.J[...] = self._truth()

    def update(self, omega: Array, y: Array) -> None:
        """Take the true Jacobian; report how well it explained the last step."""
        np.subtract(y, self.J @ omega, out=self.innovation)
        self.J[...] = self._truth()
