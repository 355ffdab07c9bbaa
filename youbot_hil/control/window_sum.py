"""The running sum of the last N samples, for the STKF's windows (eq. 9's C, D10's mean innovation).

Preallocated, no allocation per sample: a ring of N and its sum, updated by one subtraction and one
addition, and summed again exactly once per lap of the ring against round-off. ``reset`` forgets the
samples without touching the ring (a run of the STKF's innovations restarts often: every gap).
"""

from __future__ import annotations

import numpy as np

from youbot_hil.control.estimator import Array


class WindowSum:
    """``sum`` of the last ``n`` (<= N) samples pushed since the last reset, each of ``shape``."""

    def __init__(self, size: int, shape: tuple[int, ...]) -> None:
        self._ring = np.zeros((size, *shape))
        self.sum = np.zeros(shape)
        self.n = 0
        self._i = 0

    def reset(self) -> None:
        """Forget every sample."""
        self.sum[...] = 0.0
        self.n = 0
        self._i = 0

    def push(self, x: Array) -> None:
        """Add x; past N samples, drop the oldest."""
        ring, i = self._ring, self._i
        if self.n == len(ring):
            self.sum -= ring[i]
        else:
            self.n += 1
        ring[i] = x
        self.sum += x
        self._i = i = (i + 1) % len(ring)
        if i == 0:  # a full lap: every entry is a sample of this run
            np.sum(ring, axis=0, out=self.sum)
