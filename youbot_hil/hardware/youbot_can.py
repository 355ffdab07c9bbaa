"""The youBot over CANopen, as a hardware component: SI in, SI out, the protocol behind it.

``read`` sends SYNC, collects the cycle's TPDOs (frames.py), unwraps the int32 encoder counts,
converts increments to rad and the pose to m, integrates odometry, decodes the statuswords once
(drive_states.py) and says whether the pose is fresh (both of its frames, valid, a new counter:
only then is chi updated) and answers the SYNC as the last fresh pose did (a changed pairing means
the answers of different SYNCs met: not one period). ``write``
turns a DriveCommand and the 8 joint-space velocities into one RPDO per drive (controlword,
target velocity in increments/s) and keeps the master's heartbeat going. The bring-up
(canopen_master.py) runs in a worker thread while the loop serves the bus. Send errors that may
pass (a full transmit queue) are counted per cycle for the supervisor instead of raised.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import structlog
from pydantic import Field, field_validator

from youbot_hil.hardware.canopen_master import BringUpError, CanopenConfig, CanopenMaster
from youbot_hil.hardware.drive_states import DriveStates
from youbot_hil.hardware.frames import CanopenFrames
from youbot_hil.hardware.interface import BringUp, DriveCommand, Feedback, HardwareError
from youbot_hil.hardware.odometry import Odometry
from youbot_hil.infra.canbus import CanConfig
from youbot_hil.infra.clock import sleep_until
from youbot_hil.infra.config_files import Section
from youbot_hil.protocol.canopen import NmtCommand
from youbot_hil.protocol.cia402 import CMD_DISABLE_VOLTAGE, CMD_QUICK_STOP
from youbot_hil.protocol.joint_space import JointSpace
from youbot_hil.protocol.mecanum import Array
from youbot_hil.protocol.youbot import (
    ARM_NODE_IDS,
    DRIVE_NODE_IDS,
    DRIVE_TICKS_PER_RAD,
    N_DRIVES,
    NODE_ORDER,
    POSE_NODE_ID,
)

log = structlog.get_logger("youbot_hil.hardware")
POSE_UNIT_M = 1e-5  #: 0x2100 counts are 10 um (0x2103 = 10000 nm)
POSE_VALID = 0x01
INT32_MAX = (1 << 31) - 1
SHUTDOWN_S = 0.5  #: how long a shutdown waits for the drives to stop before it disables them anyway
_POSE = NODE_ORDER.index(POSE_NODE_ID)


class DrivesConfig(Section):
    """Unit conversion of the 9 drives (wheels FL, FR, RL, RR, then arm 1-5)."""

    ticks_per_rad: tuple[float, float, float, float, float, float, float, float, float] = Field(
        DRIVE_TICKS_PER_RAD,
        description="encoder increments per rad; velocity is in increments/s; negative inverts a joint",
    )

    @field_validator("ticks_per_rad")
    @classmethod
    def _nonzero(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(t == 0.0 for t in v):
            raise ValueError("a conversion factor of 0 cannot be inverted")
        return v


class YoubotCanHardware:
    """The 9 drives and the pose sensor on one CAN bus."""

    def __init__(self, can: CanConfig, canopen: CanopenConfig, drives: DrivesConfig, period: float) -> None:
        self.period = period
        self.feedback = fb = Feedback()
        ods = canopen.object_dictionaries()
        self.frames = CanopenFrames(can.bus, {nid: ods[nid] for nid in DRIVE_NODE_IDS}, ods[POSE_NODE_ID], fb)
        self.master = CanopenMaster(self.frames.send, canopen, ods)
        self.frames.on_sdo = self.master.on_sdo_response
        self.frames.on_bootup = self.master.on_bootup
        self.states = DriveStates()
        self.odometry = Odometry()
        self.js = JointSpace()
        self.tpr = np.asarray(drives.ticks_per_rad, dtype=float)
        self._inv_tpr = 1.0 / self.tpr
        self._hb_period = canopen.master_heartbeat_ms / 1000.0
        self._hb_next = 0.0
        self._zero = [0] * N_DRIVES
        self._count = [0] * N_DRIVES  # unwrapped encoder counts
        self._have_counts = False
        self.angle = np.zeros(N_DRIVES)  # rad, unwrapped
        self.delta = np.zeros(N_DRIVES)  # rad over the last cycle
        self._last_counter: int | None = None  # the pose sample counter of the last fresh cycle
        self._lag = -1  # (SYNCs sent - pose counter) mod 256 in the last fresh cycle
        self._tx_error = False
        self._cancel = threading.Event()
        self._worker: threading.Thread | None = None
        self._result: BringUp | None = None

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Open (or reopen) the bus; HardwareError if it cannot be."""
        self.frames.open()
        self._have_counts = False

    def close(self) -> None:
        """Close the bus."""
        self.frames.close()

    def begin_bring_up(self) -> None:
        """NMT reset, boot-up, SDO configuration and PDO mapping, in a worker thread."""
        self.cancel_bring_up()
        self._result = None
        # a reset starts counting send errors anew: the ones that faulted the robot were reset with it
        self._tx_error = False
        self.feedback.tx_error_cycles = 0
        cancel = self._cancel

        def work() -> None:
            try:
                ids = self.master.configure(cancel, lambda s: log.debug("bring-up", step=s))
                self._result = BringUp(True, "configured", tuple(ids), self._joint_limits())
            except BringUpError as err:
                self._result = BringUp(False, str(err))
            except HardwareError as err:
                self._result = BringUp(False, err.reason)

        self._worker = threading.Thread(target=work, name="bring-up", daemon=True)
        self._worker.start()

    def _joint_limits(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """The arm drives' software position limits in rad, when every arm drive holds a range (min < max)."""
        got = self.master.position_limits
        if any(nid not in got or got[nid][0] >= got[nid][1] for nid in ARM_NODE_IDS):
            return None
        tpr = [DRIVE_TICKS_PER_RAD[4 + i] for i in range(len(ARM_NODE_IDS))]
        lo = tuple(got[nid][0] / t for nid, t in zip(ARM_NODE_IDS, tpr, strict=True))
        hi = tuple(got[nid][1] / t for nid, t in zip(ARM_NODE_IDS, tpr, strict=True))
        return lo, hi

    def bring_up_result(self) -> BringUp | None:
        """The bring-up's outcome once it is over; a success starts a new supervised period."""
        res, self._result = self._result, None
        if res is not None and res.ok:
            self.frames.accounting.arm()
            self.odometry.reset()
            self._last_counter = None
            self._lag = -1
        return res

    def cancel_bring_up(self) -> None:
        """Stop a running bring-up and wait for it (at most 5 s)."""
        self._cancel.set()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
            self._worker = None
        self._cancel = threading.Event()

    # ------------------------------------------------------------------ the cycle

    def serve(self, until: float) -> None:
        """The master's heartbeat when due; while a bring-up runs, its SDO answers until ``until``.

        Otherwise nothing waits on the bus between cycles: heartbeats, EMCY and late frames stay
        queued (a few per period) until the next SYNC takes them, before the supervisor looks at them
        in the same cycle as when they were handled here. Each frame served here was a wake-up of the
        loop's thread, to a cold cache, for an answer no one needed before the next cycle. A frame's
        arrival time (a heartbeat's age) is then when the loop took it: up to a period late.
        """
        now = time.monotonic()
        if now >= self._hb_next:
            self._hb_next = now + self._hb_period
            self._try(self.frames.heartbeat)
        if self._worker is not None and self._worker.is_alive():
            self.frames.serve(until)

    def read(self, deadline: float) -> Feedback:
        """SYNC, this cycle's TPDOs until complete or ``deadline``, all of it in SI units."""
        frames, fb = self.frames, self.feedback
        complete = False
        try:
            frames.sync()
            complete = frames.collect(deadline)
        except HardwareError as err:
            if not err.transient:
                raise
            self._tx_error = True
        fb.t_sync = frames.t_sync
        fb.complete = complete
        fb.latency_s = frames.t_last_frame - frames.t_sync if complete else 0.0
        self._convert()
        fb.received[:] = frames.nodes_received()
        self.states.decode(fb)
        valid = bool(frames.pose_status & POSE_VALID)
        fresh = fb.received[_POSE] and valid and frames.pose_counter != self._last_counter
        if fresh:
            self._last_counter = frames.pose_counter
        fb.pose_fresh = fresh
        fb.paired = False
        if fresh:
            # the pose alone says which SYNC it answers; the drives' completeness is fb.complete, and the
            # loop needs both apart: a fresh pose with one drive's frame lost still serves the control law
            lag = (frames.syncs - frames.pose_counter) & 0xFF  # SYNCs the pose counter trails ours by
            fb.paired = lag == self._lag
            self._lag = lag
            p = frames.pose_raw
            # only a whole fresh sample: with one of the pose's two frames lost, pose_raw mixes two SYNCs
            # (x, y of one, z of the other), and chi keeps the last fresh pose instead
            fb.chi[0] = p[0] * POSE_UNIT_M
            fb.chi[1] = p[1] * POSE_UNIT_M
            fb.chi[2] = p[2] * POSE_UNIT_M
        # every cycle, complete or not: a lost frame's motion shows up in the next delta
        self.odometry.update(self.delta[:4])
        fb.q[:3] = self.odometry.pose
        fb.q[3:] = self.angle[4:]
        self.js.omega_from_deltas(self.delta, self.period)
        fb.omega[...] = self.js.omega_measured
        fb.emergencies, frames.emergencies = frames.emergencies, fb.emergencies
        frames.emergencies.clear()
        return fb

    def write(self, command: DriveCommand, omega: Array) -> None:
        """One RPDO per drive: the controlword towards ``command`` and, once enabled, omega's velocities."""
        fb = self.feedback
        cw = self.states.command(command, fb)
        target = self._zero
        if command is DriveCommand.ENABLE and fb.enabled:
            target = self._ticks(self.js.drives_from_omega(omega))
        self._try(lambda: self.frames.command(cw, target))
        fb.tx_error_cycles = fb.tx_error_cycles + 1 if self._tx_error else 0
        self._tx_error = False

    def shutdown(self) -> None:
        """Quick stop until the drives have stopped (at most SHUTDOWN_S), disable voltage, NMT stop."""
        frames, fb = self.frames, self.feedback
        end = time.monotonic() + SHUTDOWN_S
        try:
            while time.monotonic() < end:
                frames.sync()
                frames.collect(time.monotonic() + 0.6 * self.period)
                self.states.decode(fb)
                frames.command([CMD_QUICK_STOP] * N_DRIVES, self._zero)
                if fb.stopped:
                    break
                sleep_until(time.monotonic() + self.period)
            frames.sync()
            frames.command([CMD_DISABLE_VOLTAGE] * N_DRIVES, self._zero)
            self.master.nmt(NmtCommand.STOP)
        except HardwareError as err:
            log.error("shutdown on a failing bus", error=err.reason)

    # ------------------------------------------------------------------ counters

    def frame_counts(self) -> tuple[int, int]:
        """Frames received and sent since start."""
        return self.frames.frames_rx, self.frames.frames_tx

    def missed_frames(self) -> dict[int, int]:
        """Per node: cycles whose feedback missed the deadline."""
        return dict(zip(NODE_ORDER, self.frames.accounting.missed, strict=True))

    def lost_frames(self) -> dict[int, int]:
        """Per node: feedback frames that never came."""
        return self.frames.accounting.lost()

    # ------------------------------------------------------------------ helpers

    def _try(self, send: Callable[[], None]) -> None:
        """Send; a send error that may pass is counted, any other raised."""
        try:
            send()
        except HardwareError as err:
            if not err.transient:
                raise
            self._tx_error = True

    def _convert(self) -> None:
        """Raw encoder feedback to SI: unwrap the int32 counts (the pose is converted in ``read``, when fresh)."""
        raw = self.frames.position_raw
        if not self._have_counts:
            self._count = list(raw)
            self._have_counts = True
            self.delta[...] = 0.0
        else:
            counts = self._count
            d = [
                ((r - c + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
                for r, c in zip(raw, (c & 0xFFFFFFFF for c in counts), strict=True)
            ]
            self._count = [c + x for c, x in zip(counts, d, strict=True)]
            np.multiply(d, self._inv_tpr, out=self.delta)
        np.multiply(self._count, self._inv_tpr, out=self.angle)

    def _ticks(self, velocity: Array) -> list[int]:
        """Drive velocities (rad/s) to increments/s, saturated to int32."""
        t = np.rint(velocity * self.tpr)
        np.clip(t, -INT32_MAX, INT32_MAX, out=t)
        return [int(x) for x in t.tolist()]
