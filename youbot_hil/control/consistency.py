"""A consistency monitor for the Jacobian estimate: a check that can fail, in place of eq. 25's.

Eq. 25 asks that the eigenvalues of H K_F lie in (0, 2). For the STKF they are mu / (mu + r)
with mu >= 0 the eigenvalues of H P H^T, inside [0, 1) by construction: the check cannot fail
and says nothing about whether J_hat is right. This monitor asks what the data can tell, over
windows of N samples the estimator used (frozen and refused samples do not count):

- NIS: the mean normalised innovation v^T S^-1 v of the window against the chi-square bounds
  of a consistent filter (mean of N chi-square(3) samples), widened by a tolerance: above, the
  innovations are larger than the filter believes (J_hat wrong, the robot changed, a dead
  estimator); below, the filter is more cautious than the data warrant (reported, not a
  failure: a new probe would not change it). Only for estimators that have an S (the STKF).
- Fading: the share of the window's samples with lambda_k > 1. A filter that follows the
  robot has lambda_k = 1 on nearly every steady step; one whose estimate does not move (a dead
  update) keeps finding its innovations too large, and its covariance inflation (lambda, the
  adapted R) can make even the NIS look normal: the fading share does not.
- Alignment: sum y^T p / sum p^T p with p = J_hat omega, the gain of the motion measured on
  the motion the estimate predicted (a regression slope: the sensor's noise in y averages out of
  the numerator, where a cosine would fall with the noise alone): J J_hat^+ positive definite in
  the excited directions keeps it near 1; a J_hat that drives the tool the wrong way makes it
  negative.
- Excitation: the eigenvalues of the window's mean omega omega^T, and the predicted motion against
  the estimator's noise R: the gain above has a standard error sqrt(R / sum p^T p) from the noise
  alone. Below max_gain_error's worth of motion (a robot holding still, moving only to answer the
  noise) nothing can be judged: the window is "unexcited", neither good nor bad.

fail_windows failing windows in a row are a sustained failure: the controller re-probes J_hat.
Pure arithmetic, no I/O; the 8x8 sum is the only per-sample matrix work (about 2 us).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from youbot_hil.control.estimator import M_TASK, N_JOINT, Array
from youbot_hil.protocol.messages import Consistency as Verdict

#: verdicts that say J_hat is wrong (nis_low says the filter is over-cautious: reported, not acted on)
FAILING: frozenset[str] = frozenset({"nis_high", "fading", "misaligned"})

#: standard normal quantile of the bounds' two-sided probability 1e-3 (0.05 % in each tail)
Z_BOUND = 3.2905


def chi2_mean_bounds(dof: int, n: int, z: float = Z_BOUND) -> tuple[float, float]:
    """Bounds of the mean of n chi-square(dof) samples: chi-square(n dof) / n, Wilson-Hilferty.

    (Wilson and Hilferty 1931: (X / k)^(1/3) is nearly normal with mean 1 - 2 / (9k) and variance
    2 / (9k); accurate to a few per cent for k >= 30, which every window here has.)
    """
    k = dof * n
    c = 2.0 / (9.0 * k)
    lo = k * (1.0 - c - z * math.sqrt(c)) ** 3
    hi = k * (1.0 - c + z * math.sqrt(c)) ** 3
    return max(lo, 0.0) / n, hi / n


class ConsistencyParams(BaseModel):
    """Tuning of the monitor; the [controller.consistency] section of the config."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    window: int = Field(200, ge=30, le=100_000, description="samples per window (200: 1 s at 200 Hz)")
    nis_tolerance: float = Field(
        3.0,
        ge=1.0,
        description="the chi-square bounds are widened by this factor: the innovations are neither white "
        "nor Gaussian (pose quantum, the Jacobian's own drift along the path)",
    )
    min_alignment: float = Field(
        0.5, ge=-1.0, le=1.0, description="a window whose measured/predicted motion gain is below this is misaligned"
    )
    min_excitation: float = Field(
        1e-4, ge=0.0, description="largest eigenvalue of mean omega omega^T below which a window is unexcited"
    )
    max_fading: float = Field(
        0.25, gt=0.0, le=1.0, description="a window with lambda > 1 on more than this share of samples fails"
    )
    max_gain_error: float = Field(
        0.1,
        gt=0.0,
        description="a window is judged only when the noise alone leaves the alignment gain this uncertain "
        "(standard error sqrt(R / sum p^T p)) or less: holding still, nothing is judged",
    )
    fail_windows: int = Field(3, ge=1, description="failing windows in a row that make a sustained failure")
    reprobe: bool = Field(True, description="re-probe J_hat (and hold) on a sustained failure")


class ConsistencyMonitor:
    """Windows of the estimator's samples and the verdict of the last complete one."""

    def __init__(self, params: ConsistencyParams | None = None) -> None:
        self.params = p = params or ConsistencyParams()
        lo, hi = chi2_mean_bounds(M_TASK, p.window)
        self.nis_bounds = (lo / p.nis_tolerance, hi * p.nis_tolerance)
        self._ww = np.zeros((N_JOINT, N_JOINT))
        # the window's sums y.p, p.p, NIS and the noise variance, in place: Python float accumulators would be new
        # objects every sample, and the allocation check (bench step) would see their count move
        self._sums = np.zeros(4)
        self._outer = np.empty((N_JOINT, N_JOINT))
        self.reset()

    def reset(self) -> None:
        """Forget everything: a new estimate (after a probe) is judged afresh."""
        self.verdict: Verdict = "pending"
        self.failing_windows = 0
        self.nis_window = math.nan  #: mean NIS of the last complete window (NaN: none or no S)
        self.alignment = math.nan  #: gain of measured on predicted motion, last window (1: right)
        self.excitation = (math.nan, math.nan)  #: min, max eigenvalue of mean omega omega^T, last window
        self.fading = math.nan  #: share of the last window's samples with lambda > 1
        self._clear()

    def _clear(self) -> None:
        self._n = 0
        self._n_nis = 0
        self._n_noise = 0
        self._sums[...] = 0.0
        self._faded = 0
        self._ww[...] = 0.0

    @property
    def sustained(self) -> bool:
        """fail_windows failing windows in a row."""
        return self.failing_windows >= self.params.fail_windows

    def observe(
        self, omega: Array, y: Array, predicted: Array, nis: float, lam: float = 1.0, noise: float = math.nan
    ) -> bool:
        """One sample the estimator used: omega(k), y(k), J_hat(k) omega(k) before the update, NIS,
        lambda, and the estimator's noise variance of y per axis (its R; NaN: unknown).

        Returns True when this sample completed a window (the verdict is new).
        """
        a, b, c = y.tolist()
        pa, pb, pc = predicted.tolist()
        sums = self._sums
        sums[0] += a * pa + b * pb + c * pc
        sums[1] += pa * pa + pb * pb + pc * pc
        if math.isfinite(nis):
            sums[2] += nis
            self._n_nis += 1
        if math.isfinite(noise):
            sums[3] += noise
            self._n_noise += 1
        if lam > 1.0:
            self._faded += 1
        self._ww += np.multiply.outer(omega, omega, out=self._outer)
        self._n += 1
        if self._n < self.params.window:
            return False
        self._judge()
        self._clear()
        return True

    def _judge(self) -> None:
        p = self.params
        eig = np.linalg.eigvalsh(self._ww / self._n)  # once per window: 8x8, about 10 us
        self.excitation = (float(eig[0]), float(eig[-1]))
        yp, pp, nis_sum, noise_sum = self._sums.tolist()
        noise = noise_sum / self._n_noise if self._n_noise else 0.0
        self.alignment = yp / pp if pp > 0.0 else math.nan
        self.fading = self._faded / self._n
        self.nis_window = nis_sum / self._n_nis if self._n_nis >= p.window // 2 else math.nan
        lo, hi = self.nis_bounds
        verdict: Verdict
        # the gain's standard error from the noise alone is sqrt(r / sum p^T p): below the motion
        # that makes it max_gain_error, the window says nothing (a robot holding still, noise-driven)
        if self.excitation[1] < p.min_excitation or pp * p.max_gain_error**2 < noise:
            verdict = "unexcited"
        elif not self.alignment >= p.min_alignment:  # NaN (no motion measured) counts as misaligned
            verdict = "misaligned"
        elif math.isfinite(self.nis_window) and self.nis_window > hi:
            verdict = "nis_high"
        elif self.fading > p.max_fading:
            verdict = "fading"
        elif math.isfinite(self.nis_window) and self.nis_window < lo:
            verdict = "nis_low"
        else:
            verdict = "ok"
        self.verdict = verdict
        if verdict in FAILING:
            self.failing_windows += 1
        elif verdict != "unexcited":  # without motion, no evidence either way
            self.failing_windows = 0
