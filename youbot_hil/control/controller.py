"""The task-space controller: estimator + gain schedule + sliding-mode law, one step per cycle.

This is the piece the loop manager calls: give it chi(k), the joint-space velocity measured
over the last period and the desired chi_d, chi_d_dot; it returns omega(k). It first probes
(probing.py) for J_hat(0), then tracks; a consistency monitor (consistency.py) watches the
estimate and, when it stays inconsistent, makes the controller probe again. Named variants,
all behind the same interface: ``stkf`` (STKF + FREN, the paper's method), ``broyden`` (Broyden
with the STKF's outlier gate + FREN), ``fixed_gains`` (STKF + fixed gains), ``frozen`` (J_hat(0)
of the probe, never updated, + FREN), and for evaluation only ``oracle_nominal`` /
``oracle_true`` (the Jacobian of the nominal model / of the world as it is now, from the truth
callable the offline runner gives, + FREN).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from youbot_hil.control.broyden import Broyden, BroydenParams
from youbot_hil.control.consistency import ConsistencyMonitor, ConsistencyParams
from youbot_hil.control.estimator import M_TASK, N_JOINT, Array, JacobianEstimator
from youbot_hil.control.frozen import Frozen
from youbot_hil.control.gains import FREN, FixedGains, FixedGainsParams, FRENParams, GainSchedule
from youbot_hil.control.limits import ActuatorParams
from youbot_hil.control.linalg import NotPositiveDefiniteError, all_finite
from youbot_hil.control.oracle import Oracle
from youbot_hil.control.probing import ProbeParams, Prober
from youbot_hil.control.smc import SlidingModeLaw, SMCParams
from youbot_hil.control.stkf import STKF, STKFParams

ControllerName = Literal["stkf", "broyden", "fixed_gains", "frozen", "oracle_nominal", "oracle_true"]
#: controller name -> (estimator, gain schedule)
VARIANTS: dict[str, tuple[str, str]] = {
    "stkf": ("stkf", "fren"),
    "broyden": ("broyden", "fren"),
    "fixed_gains": ("stkf", "fixed"),
    "frozen": ("frozen", "fren"),
    "oracle_nominal": ("oracle", "fren"),
    "oracle_true": ("oracle", "fren"),
}

Omega8 = tuple[float, float, float, float, float, float, float, float]


class ControllerParams(BaseModel):
    """Everything the control law needs; the [controller] section of the config."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    name: ControllerName = "stkf"
    stkf: STKFParams = STKFParams()
    broyden: BroydenParams = BroydenParams()
    fren: FRENParams = FRENParams()
    fixed: FixedGainsParams = FixedGainsParams()
    smc: SMCParams = SMCParams()
    probe: ProbeParams = ProbeParams()
    consistency: ConsistencyParams = ConsistencyParams()
    omega_max: Omega8 = Field(
        (0.8, 0.8, 1.0, 1.5708, 1.5708, 1.5708, 1.5708, 1.5708),
        description="limits on omega: vx, vy (m/s), wz (rad/s), arm joints (rad/s, youBot: pi/2)",
    )
    actuators: ActuatorParams = Field(
        ActuatorParams(), description="the drives' speed, acceleration and position limits; the null-space task"
    )


class Phase(enum.Enum):
    """Where the controller is: waiting for a start, probing for J_hat(0), or tracking."""

    IDLE = "idle"
    PROBING = "probing"
    TRACKING = "tracking"


def make_estimator(
    params: ControllerParams, name: str, truth: Callable[[], Array] | None, ts: float
) -> JacobianEstimator:
    """Build the named estimator for a loop of period ts."""
    if name == "stkf":
        return STKF(params.stkf, ts=ts)
    if name == "broyden":
        return Broyden(params.broyden)
    if name == "frozen":
        return Frozen()
    if name == "oracle":
        if truth is None:
            raise ValueError("the oracle needs the true Jacobian (evaluation only)")
        return Oracle(truth)
    raise ValueError(f"unknown estimator {name!r}")


def make_gains(params: ControllerParams, name: str) -> GainSchedule:
    """Build the named gain schedule."""
    if name == "fren":
        return FREN(params.fren)
    if name == "fixed":
        return FixedGains(params.fixed)
    raise ValueError(f"unknown gain schedule {name!r}")


class TaskSpaceController:
    """One controller instance; ``step`` is the whole control law of one cycle."""

    def __init__(self, params: ControllerParams, ts: float, truth: Callable[[], Array] | None = None) -> None:
        est_name, gains_name = VARIANTS[params.name]
        self.params = params
        self.name = params.name
        self.ts = ts
        self.estimator: JacobianEstimator = make_estimator(params, est_name, truth, ts)
        self.gains: GainSchedule = make_gains(params, gains_name)
        self.smc = SlidingModeLaw(params.smc, np.asarray(params.omega_max, dtype=float), params.actuators, ts)
        self.fault: str | None = None  #: why the last step could not give a finite omega (zero was returned)
        self.phase = Phase.IDLE
        self.prober: Prober | None = None
        self.has_estimate = False
        self.e = np.zeros(M_TASK)
        self.y = np.zeros(M_TASK)
        self.omega = np.zeros(N_JOINT)
        self.monitor = ConsistencyMonitor(params.consistency)
        self.reprobe_reason: str | None = None  #: set when a sustained inconsistency started a re-probe
        self._predicted = np.zeros(M_TASK)
        self._chi_prev = np.zeros(M_TASK)
        self._have_prev = False
        self._fed_last = False  #: the last cycle gave the estimator its pair (the next one follows it)
        self._inv_ts = 1.0 / ts

    def hand_over(self, params: ControllerParams, truth: Callable[[], Array] | None = None) -> None:
        """Go on as the variant ``params`` names, from this one's J_hat and state (the evaluation's paired
        runs: every variant takes over one run at the same moment, so that all meet the same change).
        The estimator is kept when the variant has the same kind (``fixed_gains`` from ``stkf``)."""
        est_name, gains_name = VARIANTS[params.name]
        if est_name != VARIANTS[self.name][0]:
            J = self.estimator.J.copy()
            self.estimator = make_estimator(params, est_name, truth, self.ts)
            self.estimator.reset(J)
            self.monitor.reset()
            self._fed_last = False  # the new estimator's first sample follows nothing
        self.gains = make_gains(params, gains_name)
        self.params, self.name = params, params.name

    def start(self) -> None:
        """Begin: probe for J_hat(0) unless an estimate is held (or probing is off), then track."""
        self.smc.restart()
        self._have_prev = False
        self.fault = None
        if self.params.probe.enabled and not self.has_estimate:
            self.prober = Prober(self.params.probe, self.ts)
            self.phase = Phase.PROBING
        else:
            self.phase = Phase.TRACKING

    def stop(self) -> None:
        """Back to idle; the estimate is kept for the next start."""
        self.phase = Phase.IDLE
        self.omega[...] = 0.0

    def forget(self) -> None:
        """Drop the estimate: the next start probes again."""
        self.has_estimate = False

    def mark_gap(self) -> None:
        """The next chi does not follow the last one by one period (stale pose, skipped cycles)."""
        self._have_prev = False
        self.smc.reset()

    def hold(self) -> None:
        """This cycle commands zero (a stale pose): a gap, and the next command ramps up from rest."""
        self.mark_gap()
        self.smc.commanded(np.zeros(N_JOINT))

    def step(
        self,
        chi: Array,
        omega_measured: Array,
        chi_d: Array,
        chi_d_dot: Array,
        q: Array | None = None,
        sample: bool = True,
    ) -> Array:
        """omega(k) from chi(k), omega measured over the last period, chi_d(k), chi_d_dot(k).

        ``q``: the joint positions (base x, y, phi from odometry, then the 5 arm joints), for the
        null-space task and the position limits; without it omega = J^+ nu, limited in speed and
        acceleration. ``sample`` false: omega_measured does not cover the period Delta chi does (a
        drive's frame was lost), so the estimator and the probe skip this pair; the law still runs.
        Always a finite omega: when one is not possible it is zero and ``fault`` says why.
        """
        have_y = self._have_prev and sample
        follows, self._fed_last = self._fed_last, False
        if have_y:
            np.subtract(chi, self._chi_prev, out=self.y)
            self.y *= self._inv_ts  # Delta chi / Ts, the left side of eq. 3
        self._chi_prev[...] = chi
        self._have_prev = True
        if self.phase is Phase.TRACKING:
            if have_y:
                try:
                    inconsistent = self._estimate(omega_measured, follows)
                except NotPositiveDefiniteError as err:  # S = H P H^T + R lost its definiteness: P broken
                    return self._refuse(f"estimator update: S not positive definite ({err}): P not finite")
                if inconsistent:
                    self._reprobe()
                    return self.omega
            e = np.subtract(chi, chi_d, out=self.e)  # e(k) = chi(k) - chi_d(k) (eq. 26)
            G = self.gains.update(e)  # eq. 31
            J = self.estimator.J
            if not (all_finite(J) and math.isfinite(self.estimator.trace_p)):
                return self._refuse("J_hat or P not finite")
            self.omega[...] = self.smc.step(e, G, J, chi_d_dot, q)
            if not self.smc.finite:
                return self._refuse("omega not finite (error, gains or joint positions not finite)")
        elif self.phase is Phase.PROBING:
            assert self.prober is not None
            if have_y:
                self.prober.record(omega_measured, self.y)
            if self.prober.done:
                self.estimator.reset(self.prober.fit())
                self.monitor.reset()
                self.has_estimate = True
                self.prober = None
                self.phase = Phase.TRACKING
                self.smc.reset()
                self.omega[...] = 0.0
            else:
                self.omega[...] = self.prober.command()
            self.smc.commanded(self.omega)
        else:
            self.omega[...] = 0.0
        return self.omega

    def _estimate(self, omega_measured: Array, follows: bool) -> bool:
        """The estimator's update and the monitor's view of it; True on a sustained inconsistency."""
        est = self.estimator
        np.matmul(est.J, omega_measured, out=self._predicted)  # what J_hat(k) predicted, before the update
        rejected = est.rejected
        est.update(omega_measured, self.y, follows, settle_later=True)  # the covariance step: settle()
        self._fed_last = True
        if est.frozen or est.rejected != rejected:
            return False  # a sample the estimator did not use says nothing about it
        m = self.monitor
        return (
            m.observe(omega_measured, self.y, self._predicted, est.nis, est.lam, est.r)
            and m.sustained
            and m.params.reprobe
        )

    def settle(self) -> None:
        """What of this cycle's estimator update only the next cycle needs (the STKF's covariance step):
        the manager calls it once the command is sent; else the next step does it first. Same figures."""
        self.estimator.settle()

    def _reprobe(self) -> None:
        """Drop J_hat and probe again where the tool is (the tracker holds afterwards)."""
        self.reprobe_reason = self.monitor.verdict
        self.monitor.reset()
        self.forget()
        self.start()
        self.omega[...] = 0.0
        self.smc.commanded(self.omega)

    def _refuse(self, reason: str) -> Array:
        """No finite command: zero, and the reason for the manager (which faults)."""
        self.fault = self.fault or reason
        self.omega[...] = 0.0
        self.smc.commanded(self.omega)
        return self.omega
