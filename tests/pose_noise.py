"""Noise on y = Delta chi / Ts as the controller sees it: the difference of a noisy pose.

A pose sensor with white noise n(k) gives y the noise (n(k + 1) - n(k)) / Ts: consecutive samples
share one pose and are correlated (-1/2). The STKF's R (D1) and fading factor (D10) rest on that
structure, so the estimator tests feed it instead of white noise on y.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def pose_noise(rng: np.random.Generator, sigma_y: float) -> Callable[[], np.ndarray]:
    """A draw per cycle of the noise on y, sigma_y per axis."""
    s = sigma_y / np.sqrt(2.0)
    prev = rng.normal(size=3) * s

    def draw() -> np.ndarray:
        nonlocal prev
        n = rng.normal(size=3) * s
        out, prev = n - prev, n
        return out

    return draw
