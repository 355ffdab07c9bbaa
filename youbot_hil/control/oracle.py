"""Oracle "estimator": the true Jacobian from a callable, for evaluation only.

It gives the limit of the control law: the same SMC with a perfect equivalent model. The
callable comes from the emulator's ground truth (offline runs and benchmarks); the daemon never
offers it, because the controller it deploys is model-free.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from youbot_hil.control.estimator import Array, EstimatorStatus


class Oracle(EstimatorStatus):
    """J_hat(k) = truth(), refreshed at every update; the data are only used for the innovation."""

    name = "oracle"

    def __init__(self, truth: Callable[[], Array]) -> None:
        super().__init__()
        self._truth = truth
        self.frozen = False

    def reset(self, J0: Array) -> None:
        """Ignore J0: the oracle always knows."""
        self.J[...] = self._truth()

    def update(self, omega: Array, y: Array, follows: bool = True, settle_later: bool = False) -> None:
        """Take the true Jacobian; report how well it explained the last step."""
        np.subtract(y, self.J @ omega, out=self.innovation)
        self.J[...] = self._truth()
