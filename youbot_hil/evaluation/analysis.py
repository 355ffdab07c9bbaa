"""Run histories and the accuracy figures computed from them.

One shape for a tracking run, whether it comes from the offline loop, from a live daemon's
telemetry or from an MCAP recording, and the metrics every report quotes: RMS and maximum
error over the last lap, and the mean relative Frobenius error of J_hat when the truth is known.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass
class RunHistory:
    """Per-cycle samples of a tracking run (K cycles); t is trajectory time in s."""

    t: Array  # (K,)
    chi: Array  # (K, 3)
    chi_d: Array  # (K, 3)
    G: Array  # (K, 3)
    omega: Array  # (K, 8)
    jacobian_error: Array | None = None  # (K,), ||J_hat - J||_F / ||J||_F

    @property
    def e(self) -> Array:
        """e(k) = chi(k) - chi_d(k) (eq. 26)."""
        out: Array = self.chi - self.chi_d
        return out


@dataclass(frozen=True)
class TrackingMetrics:
    """Accuracy over a window of the run (by default the last lap)."""

    rms_error_mm: float
    max_error_mm: float
    jacobian_rel_error: float | None
    samples: int


def window_mask(t: Array, start: float, end: float) -> NDArray[np.bool_]:
    """Samples with start <= t <= end."""
    mask: NDArray[np.bool_] = (t >= start) & (t <= end)
    return mask


def tracking_metrics(history: RunHistory, start: float, end: float) -> TrackingMetrics:
    """RMS and max of ||e|| (mm) and mean Jacobian error over start <= t <= end."""
    m = window_mask(history.t, start, end)
    n = int(m.sum())
    if n == 0:
        raise ValueError(f"no samples between t = {start} and {end}")
    err = np.linalg.norm(history.e[m], axis=1)
    jac = None
    if history.jacobian_error is not None:
        jac = float(np.mean(history.jacobian_error[m]))
    return TrackingMetrics(
        rms_error_mm=float(np.sqrt(np.mean(err * err)) * 1e3),
        max_error_mm=float(err.max() * 1e3),
        jacobian_rel_error=jac,
        samples=n,
    )


def last_lap(duration: float, laps: float) -> tuple[float, float]:
    """(start, end) of the last full lap of a circle run of the given duration."""
    lap = duration / laps
    return max(0.0, duration - lap), duration


def jacobian_rel_error(J_hat: Array, J: Array) -> float:
    """||J_hat - J||_F / ||J||_F."""
    return float(np.linalg.norm(J_hat - J)) / max(float(np.linalg.norm(J)), 1e-12)
