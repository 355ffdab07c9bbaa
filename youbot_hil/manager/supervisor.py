"""Supervision: every path that must stop the robot, each with its limit from the configuration.

Checked once per cycle against the hardware's Feedback: emergency messages, heartbeat loss (or a
node leaving Operational), a node's feedback missing for N cycles in a row (a hold, with zero
velocity, after fewer: the robot does not move blind), a drive reporting
Fault or a statusword that names no state, a non-finite value in the feedback, send errors for N
cycles in a row, and a stale or missing pose (hold first, then fault). Each verdict carries a
reason an operator can act on.
Limits are configuration (supervision, canopen sections), never constants: tests on stalling VMs
need them loose, a PREEMPT_RT robot PC can have them tight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import Field, model_validator

from youbot_hil.control.linalg import all_finite
from youbot_hil.hardware.interface import Feedback
from youbot_hil.infra.config_files import Section
from youbot_hil.protocol.canopen import NmtState, emcy_name
from youbot_hil.protocol.cia402 import State as DriveState
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, NODE_ORDER

_FAULTED = (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)


class SupervisionConfig(Section):
    """Limits of every supervision path; tests on noisy VMs need about 300 ms or more."""

    pdo_missing_cycles: int = Field(
        60,
        ge=1,
        le=100_000,
        description="a node's TPDOs missing this many cycles in a row: fault (60: 300 ms at 200 Hz)",
    )
    pose_hold_s: float = Field(0.05, ge=0.0, description="stale pose: hold (zero velocity) after this long")
    feedback_hold_cycles: int = Field(
        10, ge=1, le=100_000, description="a node's feedback missing this many cycles in a row: hold (zero velocity)"
    )
    pose_fault_s: float = Field(0.5, gt=0.0, description="stale pose: fault after this long")
    tx_error_cycles: int = Field(5, ge=1, le=100_000, description="consecutive cycles with send errors: fault")
    watchdog_late_periods: float = Field(
        20.0, gt=1.0, description="no WATCHDOG=1 once the loop is this many periods late"
    )

    @model_validator(mode="after")
    def _pose(self) -> SupervisionConfig:
        if self.pose_fault_s <= self.pose_hold_s:
            raise ValueError("pose_fault_s must exceed pose_hold_s")
        return self


@dataclass
class Verdict:
    """The outcome of one cycle's checks."""

    fault: str | None = None
    hold: bool = False  #: stale pose: stop moving (zero velocity) but stay active


class Supervisor:
    """Per-cycle checks; ``arm`` once the network is configured."""

    def __init__(self, cfg: SupervisionConfig, heartbeat_timeout_s: float) -> None:
        self.cfg = cfg
        self.hb_timeout_s = heartbeat_timeout_s
        self.missing = [0] * len(NODE_ORDER)  # cycles in a row without a node's feedback
        self.armed_at = 0.0
        self.pose_stale_since: float | None = None
        self.emcy_seen = 0

    def arm(self, now: float) -> None:
        """Start supervising (after bring-up): counters back to zero."""
        self.armed_at = now
        self.missing = [0] * len(NODE_ORDER)
        self.pose_stale_since = None

    def check(self, fb: Feedback, now: float) -> Verdict:
        """All checks of one cycle; the first fault found is reported."""
        v = Verdict()
        for e in fb.emergencies:
            if e.code != 0 and e.t >= self.armed_at:
                self.emcy_seen += 1
                what = f"0x{e.code:04X} ({emcy_name(e.code)}), error register 0x{e.register:02X}"
                v.fault = v.fault or f"EMCY from node {e.node_id}: {what}"
        for i, nid in enumerate(NODE_ORDER):
            last = max(fb.heartbeat_t[i], self.armed_at)
            if now - last > self.hb_timeout_s:
                v.fault = v.fault or (
                    f"heartbeat of node {nid} lost ({(now - last) * 1e3:.0f} ms > {self.hb_timeout_s * 1e3:.0f} ms)"
                )
            state = fb.nmt_state[i]
            if state not in (-1, NmtState.OPERATIONAL) and fb.heartbeat_t[i] >= self.armed_at:
                v.fault = v.fault or f"node {nid} left Operational (NMT state 0x{state:02X})"
            if fb.received[i]:
                self.missing[i] = 0
            else:
                self.missing[i] += 1
                v.hold = v.hold or self.missing[i] >= self.cfg.feedback_hold_cycles  # moving blind: stop
                if self.missing[i] > self.cfg.pdo_missing_cycles:
                    v.fault = v.fault or f"PDOs of node {nid} missing for {self.missing[i]} cycles"
        for i, nid in enumerate(DRIVE_NODE_IDS):
            if self.missing[i] == 0:
                st = fb.drive_state[i]
                if st is None:
                    v.fault = v.fault or f"drive node {nid} sent statusword 0x{fb.statusword[i]:04X}"
                elif st in _FAULTED:
                    v.fault = v.fault or f"drive node {nid} reports {st.value}"
        if fb.tx_error_cycles >= self.cfg.tx_error_cycles:
            v.fault = v.fault or (
                f"send errors for {fb.tx_error_cycles} cycles in a row: transmit queue full (ENOBUFS)"
            )
        for what, values in (("pose chi", fb.chi), ("joint-space velocity", fb.omega), ("joint positions q", fb.q)):
            if not all_finite(values):
                bad = [i for i, x in enumerate(values.tolist()) if not math.isfinite(x)]
                v.fault = v.fault or f"non-finite feedback: {what}[{bad[0]}] = {values[bad[0]]}"
        if fb.pose_fresh:
            self.pose_stale_since = None
        else:
            if self.pose_stale_since is None:
                self.pose_stale_since = now
            age = now - self.pose_stale_since
            v.hold = v.hold or age >= self.cfg.pose_hold_s
            if age > self.cfg.pose_fault_s:
                v.fault = (
                    v.fault
                    or f"pose stale or missing for {age * 1e3:.0f} ms (limit {self.cfg.pose_fault_s * 1e3:.0f} ms)"
                )
        return v
