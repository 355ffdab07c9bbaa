"""Supervision of the CAN network: every path that must stop the robot, each with its limit.

Checked once per cycle against the driver's latest view: emergency messages, heartbeat loss
(or a node leaving Operational), a node's PDOs missing for N cycles, a drive reporting
Fault, and a stale or missing pose (hold first, then fault). Each verdict carries a reason an
operator can act on. Limits are configuration (supervision, canopen sections), never constants.
"""

from __future__ import annotations

from dataclasses import dataclass

from youbot_hil.config import CanopenConfig, SupervisionConfig
from youbot_hil.hardware.canopen_ids import NmtState, emcy_name
from youbot_hil.hardware.cia402 import State as DriveState
from youbot_hil.hardware.cia402 import state_from_statusword
from youbot_hil.hardware.driver import NODE_ORDER, YoubotCanDriver, pending_tpdos
from youbot_hil.hardware.youbot import DRIVE_NODE_IDS, POSE_NODE_ID

NODES = NODE_ORDER


@dataclass
class Verdict:
    """The outcome of one cycle's checks."""

    fault: str | None = None
    hold: bool = False  # stale pose: stop moving (zero velocity) but stay active
    pose_fresh: bool = False


class Supervisor:
    """Per-cycle checks; ``arm`` once the network is configured."""

    def __init__(self, cfg: SupervisionConfig, canopen: CanopenConfig) -> None:
        self.cfg = cfg
        self.hb_timeout_s = canopen.node_heartbeat_timeout_ms / 1000.0
        self.missing = dict.fromkeys(NODES, 0)
        self.missed_frames = dict.fromkeys(NODES, 0)  # node-cycles past the feedback deadline
        self._lost_before = [0] * len(NODES)  # lost TPDOs of earlier armed periods
        # (SYNCs, TPDOs per node) just before the first check after arming, and at the last check
        # (with that cycle's mask of received frames): all lost_frames needs, kept at the cost of a copy
        self._base: tuple[int, list[int]] | None = None
        self._last: tuple[int, list[int], int] = (0, [0] * len(NODES), 0)
        self.armed_at = 0.0
        self.pose_stale_since: float | None = None
        self._last_counter: int | None = None
        self.emcy_seen = 0

    def arm(self, now: float) -> None:
        """Start supervising (after bring-up): counters back to zero."""
        self.armed_at = now
        for nid in NODES:
            self.missing[nid] = 0
        self._lost_before = self._lost()  # the SYNCs of a bring-up expect no TPDOs: not counted
        self._base = None
        self.pose_stale_since = None
        self._last_counter = None

    def check(self, drv: YoubotCanDriver, now: float) -> Verdict:
        """All checks of one cycle; the first fault found is reported."""
        v = Verdict()
        while drv.emergencies:
            e = drv.emergencies.popleft()
            if e.code != 0 and e.t >= self.armed_at:
                self.emcy_seen += 1
                what = f"0x{e.code:04X} ({emcy_name(e.code)}), error register 0x{e.register:02X}"
                v.fault = v.fault or f"EMCY from node {e.node_id}: {what}"
        for nid in NODES:
            last = max(drv.heartbeat_t.get(nid, self.armed_at), self.armed_at)
            if now - last > self.hb_timeout_s:
                v.fault = v.fault or (
                    f"heartbeat of node {nid} lost ({(now - last) * 1e3:.0f} ms > {self.hb_timeout_s * 1e3:.0f} ms)"
                )
            state = drv.heartbeat_state.get(nid, NmtState.OPERATIONAL)
            if state != NmtState.OPERATIONAL and drv.heartbeat_t.get(nid, 0.0) >= self.armed_at:
                v.fault = v.fault or f"node {nid} left Operational (NMT state 0x{state:02X})"
            if drv.node_received(nid):
                self.missing[nid] = 0
            else:
                self.missing[nid] += 1
                self.missed_frames[nid] += 1
                if self.missing[nid] > self.cfg.pdo_missing_cycles:
                    v.fault = v.fault or f"PDOs of node {nid} missing for {self.missing[nid]} cycles"
        for i, nid in enumerate(DRIVE_NODE_IDS):
            if self.missing[nid] == 0:
                try:
                    st = state_from_statusword(drv.statusword[i])
                except ValueError:
                    v.fault = v.fault or f"drive node {nid} sent statusword 0x{drv.statusword[i]:04X}"
                    continue
                if st in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
                    v.fault = v.fault or f"drive node {nid} reports {st.value}"
        fresh = self.missing[POSE_NODE_ID] == 0 and drv.pose_valid and drv.pose_counter != self._last_counter
        if fresh:
            self._last_counter = drv.pose_counter
            self.pose_stale_since = None
        else:
            if self.pose_stale_since is None:
                self.pose_stale_since = now
            age = now - self.pose_stale_since
            v.hold = age >= self.cfg.pose_hold_s
            if age > self.cfg.pose_fault_s:
                v.fault = (
                    v.fault
                    or f"pose stale or missing for {age * 1e3:.0f} ms (limit {self.cfg.pose_fault_s * 1e3:.0f} ms)"
                )
        v.pose_fresh = fresh
        if self._base is None:  # as if this cycle's 2 per node were expected and all came
            pending = pending_tpdos(drv.received)
            self._base = (drv.syncs - 1, [r + p - 2 for r, p in zip(drv.tpdo_rx, pending, strict=True)])
        self._last = (drv.syncs, drv.tpdo_rx.copy(), drv.received)
        return v

    def lost_frames(self) -> dict[int, int]:
        """Per node, TPDOs that never came while supervised: 2 per SYNC, less those received and
        those of the last checked cycle still pending (a late one counts when it comes)."""
        return dict(zip(NODES, self._lost(), strict=True))

    def _lost(self) -> list[int]:
        if self._base is None:
            return self._lost_before.copy()
        syncs0, rx0 = self._base
        syncs, rx, received = self._last
        expected = 2 * (syncs - syncs0)
        return [
            before + max(0, expected - (r - r_0) - p)
            for before, r, r_0, p in zip(self._lost_before, rx, rx0, pending_tpdos(received), strict=True)
        ]
