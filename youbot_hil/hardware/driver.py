"""The youBot's hardware interface over CAN: SYNC out, feedback in, commands out, in SI units.

The loop thread is the only reader of the bus: ``collect`` gathers one cycle's TPDOs (until
all expected frames are in or the feedback deadline passes) and ``poll_until`` serves the
time in between. ``sync`` first takes whatever is still queued, so that after a stall of the
loop the frames of an earlier SYNC are never counted as answers to the new one (counted, they
pair one cycle's pose with another's encoders: a sample no estimator survives). All three
route the other frames (heartbeats, boot-ups, EMCY, SDO responses) to where they belong.
Feedback lands in preallocated arrays through the precompiled codecs of hardware.pdo;
encoder counts are unwrapped (int32) and converted to rad, the pose to m.
Send and receive errors are classified into BusError reasons (bus down, queue full, hub
connection lost, interface gone) for the supervisor.
"""

from __future__ import annotations

import contextlib
import errno
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass

import can
import numpy as np

from youbot_hil.config import DaemonConfig
from youbot_hil.hardware.bus import open_bus
from youbot_hil.hardware.canopen_ids import EMCY_BASE, HEARTBEAT_BASE, SDO_TX_BASE, SYNC_COB, NmtState
from youbot_hil.hardware.canopen_master import CanopenMaster
from youbot_hil.hardware.pdo import DRIVE_RPDOS, DRIVE_TPDOS, POSE_TPDOS, rpdo_codec, tpdo_codec
from youbot_hil.hardware.youbot import DRIVE_NODE_IDS, MASTER_NODE_ID, POSE_NODE_ID

N_DRIVES = len(DRIVE_NODE_IDS)
NODE_ORDER = (*DRIVE_NODE_IDS, POSE_NODE_ID)  #: node i's two TPDOs are bits 2i, 2i + 1 of a cycle's mask
_NODE_BITS = {nid: 0b11 << (2 * i) for i, nid in enumerate(NODE_ORDER)}
POSE_UNIT_M = 1e-5  # 0x2100 counts are 10 um (0x2103 = 10000 nm)
POSE_VALID = 0x01
INT32_MAX = (1 << 31) - 1
_EMCY = struct.Struct("<HB")


class BusError(Exception):
    """The bus failed; ``reason`` is what the supervisor reports, ``transient`` if it may pass."""

    def __init__(self, reason: str, transient: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.transient = transient


_LINK_LOST = (BrokenPipeError, ConnectionResetError, ConnectionAbortedError, ConnectionRefusedError)


def classify(err: BaseException, action: str) -> BusError:
    """Turn a python-can or socket error into a BusError with a reason an operator understands.

    python-can wraps socket errors in CanError (with a traceback in the message), so the
    cause is looked at first.
    """
    cause = err.__cause__ if err.__cause__ is not None else err
    code = getattr(err, "error_code", None) or getattr(cause, "errno", None)
    if code == errno.ENOBUFS:
        return BusError(f"{action}: transmit queue full (ENOBUFS)", transient=True)
    if code == errno.ENETDOWN:
        return BusError(f"{action}: bus down (ENETDOWN)")
    if code in (errno.ENODEV, errno.ENXIO):
        return BusError(f"{action}: CAN interface gone ({errno.errorcode[code]})")
    if isinstance(cause, _LINK_LOST):
        return BusError(f"{action}: connection to the bus hub lost ({type(cause).__name__})")
    first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return BusError(f"{action}: {first_line}")


def pending_tpdos(received: int) -> list[int]:
    """Per node (NODE_ORDER): how many of its two TPDOs a cycle's mask of received frames lacks."""
    return [(bits & ~received).bit_count() for bits in _NODE_BITS.values()]


@dataclass
class Emergency:
    """An EMCY frame as the master saw it."""

    node_id: int
    code: int
    register: int
    t: float


class YoubotCanDriver:
    """Bus, master, codecs and the latest feedback of the 9 drives and the pose sensor."""

    def __init__(self, cfg: DaemonConfig) -> None:
        self.cfg = cfg
        self._send_lock = threading.Lock()
        self.bus: can.BusABC | None = None
        self.master = CanopenMaster(self.send, cfg.canopen)
        self.tpr = np.asarray(cfg.drives.ticks_per_rad, dtype=float)
        self._inv_tpr = 1.0 / self.tpr
        # codecs, from the EDS types of the planned entries
        self._rpdo = [
            rpdo_codec(self.master.drives[nid].object_dictionary, nid, n, e)
            for nid in DRIVE_NODE_IDS
            for n, e in DRIVE_RPDOS
        ]
        self._rpdo_msgs = [
            can.Message(arbitration_id=c.cob_id, data=bytearray(c.fmt.size), is_extended_id=False) for c in self._rpdo
        ]
        self._slots: dict[int, tuple[int, int, struct.Struct]] = {}  # cob -> (slot, bit, codec)
        bit = 0
        for i, nid in enumerate(DRIVE_NODE_IDS):
            od = self.master.drives[nid].object_dictionary
            for n, e in DRIVE_TPDOS:
                self._slots[tpdo_codec(od, nid, n, e).cob_id] = (
                    i * 2 + n - 1,
                    bit,
                    tpdo_codec(od, nid, n, e).fmt,
                )
                bit += 1
        pose_od = self.master.pose.object_dictionary
        for n, e in POSE_TPDOS:
            c = tpdo_codec(pose_od, POSE_NODE_ID, n, e)
            self._slots[c.cob_id] = (2 * N_DRIVES + n - 1, bit, c.fmt)
            bit += 1
        self.expected_mask = (1 << bit) - 1
        # feedback (raw, as the last frames carried it)
        self.statusword = [0] * N_DRIVES
        self.position_raw = [0] * N_DRIVES
        self.velocity_raw = [0] * N_DRIVES
        self.current = [0] * N_DRIVES
        self.pose_raw = [0, 0, 0]
        self.pose_counter = 0
        self.pose_status = 0
        self.received = 0  # bit mask of this cycle's frames
        self.tpdo_rx = [0] * len(NODE_ORDER)  # TPDOs received per node (NODE_ORDER), whenever they came
        self.syncs = 0  # SYNCs sent
        self.t_sync = 0.0
        self.t_last_frame = 0.0
        # feedback in SI
        self.angle = np.zeros(N_DRIVES)  # rad, unwrapped
        self.delta = np.zeros(N_DRIVES)  # rad over the last cycle
        self.chi = np.zeros(3)
        self._count = [0] * N_DRIVES  # unwrapped counts
        self._have_counts = False
        # non-cyclic traffic
        self.heartbeat_t: dict[int, float] = {}
        self.heartbeat_state: dict[int, int] = {}
        self.emergencies: deque[Emergency] = deque(maxlen=256)
        self.bootups: deque[tuple[int, float]] = deque(maxlen=64)
        self.frames_rx = 0
        self.frames_tx = 0
        self.error_frames = 0
        self._hb_msg = can.Message(
            arbitration_id=HEARTBEAT_BASE + MASTER_NODE_ID,
            data=bytes((NmtState.OPERATIONAL,)),
            is_extended_id=False,
        )
        self._sync_msg = can.Message(arbitration_id=SYNC_COB, data=b"", is_extended_id=False)

    # ------------------------------------------------------------------ bus

    def open(self) -> None:
        """Open (or reopen) the bus named by the config; BusError if it cannot be."""
        self.close()
        try:
            self.bus = open_bus(self.cfg.can.bus)
        except (can.CanError, OSError, ValueError) as err:
            raise classify(err, f"open {self.cfg.can.bus}") from err
        self._have_counts = False

    def close(self) -> None:
        """Close the bus if open."""
        if self.bus is not None:
            with contextlib.suppress(can.CanError, OSError):
                self.bus.shutdown()
            self.bus = None

    def _send_msg(self, msg: can.Message, action: str) -> None:
        bus = self.bus
        if bus is None:
            raise BusError(f"{action}: bus not open")
        try:
            with self._send_lock:
                bus.send(msg)
        except (can.CanError, OSError) as err:
            raise classify(err, action) from err
        self.frames_tx += 1

    def send(self, cob_id: int, data: bytes) -> None:
        """Send one frame (thread-safe; the bring-up's SDO requests come through here)."""
        self._send_msg(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False), f"send 0x{cob_id:03X}")

    def sync(self) -> None:
        """Take what is queued (late frames of earlier cycles), send SYNC, start a new cycle."""
        while (msg := self._recv(0.0)) is not None:
            self._dispatch(msg)
        self.received = 0
        self.syncs += 1
        self.t_sync = time.monotonic()
        self._send_msg(self._sync_msg, "send SYNC")

    def heartbeat(self) -> None:
        """The master's own heartbeat (node 0x7F, operational)."""
        self._send_msg(self._hb_msg, "send heartbeat")

    def command(self, controlword: list[int], target_ticks: list[int]) -> None:
        """One RPDO per drive: controlword and target velocity (increments/s)."""
        for i, (codec, msg) in enumerate(zip(self._rpdo, self._rpdo_msgs, strict=True)):
            codec.fmt.pack_into(msg.data, 0, controlword[i], target_ticks[i])
            self._send_msg(msg, f"send RPDO to node {codec.node_id}")

    # ------------------------------------------------------------------ receive

    def _recv(self, timeout: float) -> can.Message | None:
        bus = self.bus
        if bus is None:
            time.sleep(timeout)
            return None
        try:
            return bus.recv(timeout)
        except (can.CanError, OSError) as err:
            raise classify(err, "receive") from err

    def collect(self, deadline: float) -> bool:
        """Receive until this cycle's frames are all in or the monotonic deadline passes.

        Past the deadline, frames already queued are still taken: when the loop itself was
        late (descheduled), they arrived in time.
        """
        mask = self.expected_mask
        while self.received & mask != mask:
            left = deadline - time.monotonic()
            msg = self._recv(max(left, 0.0))
            if msg is not None:
                self._dispatch(msg)
            elif left <= 0.0:
                break
        complete = self.received & mask == mask
        self._convert()
        return complete

    def poll_until(self, deadline: float) -> None:
        """Serve the bus (heartbeats, EMCY, SDO, late frames) until the monotonic deadline."""
        while True:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return
            msg = self._recv(left)
            if msg is not None:
                self._dispatch(msg)

    def _dispatch(self, msg: can.Message) -> None:
        self.frames_rx += 1
        cid = msg.arbitration_id
        slot = self._slots.get(cid)
        if slot is not None and not msg.is_extended_id:
            index, bit, fmt = slot
            data = msg.data
            if len(data) < fmt.size:
                return
            if index < 2 * N_DRIVES:
                drive, second = divmod(index, 2)
                a, b = fmt.unpack_from(data)
                if second:
                    self.velocity_raw[drive], self.current[drive] = a, b
                else:
                    self.statusword[drive], self.position_raw[drive] = a, b
            elif index == 2 * N_DRIVES:
                self.pose_raw[0], self.pose_raw[1] = fmt.unpack_from(data)
            else:
                self.pose_raw[2], self.pose_counter, self.pose_status = fmt.unpack_from(data)
            self.received |= 1 << bit
            self.tpdo_rx[index >> 1] += 1  # slots 2i, 2i + 1 are node i's
            self.t_last_frame = time.monotonic()
            return
        if msg.is_error_frame:
            self.error_frames += 1
            return
        now = time.monotonic()
        if HEARTBEAT_BASE < cid <= HEARTBEAT_BASE + 0x7F and msg.data:
            nid = cid - HEARTBEAT_BASE
            state = msg.data[0]
            self.heartbeat_t[nid] = now
            self.heartbeat_state[nid] = state
            if state == NmtState.BOOT_UP:
                self.bootups.append((nid, now))
                self.master.on_bootup(nid)
        elif EMCY_BASE < cid <= EMCY_BASE + 0x7F and len(msg.data) >= 3:
            code, register = _EMCY.unpack_from(msg.data)
            self.emergencies.append(Emergency(cid - EMCY_BASE, code, register, now))
        elif SDO_TX_BASE < cid <= SDO_TX_BASE + 0x7F:
            self.master.on_sdo_response(cid, bytes(msg.data), msg.timestamp)

    def _convert(self) -> None:
        """Raw feedback to SI: unwrap the int32 counts, pose counts to metres."""
        raw = self.position_raw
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
        p = self.pose_raw
        self.chi[0] = p[0] * POSE_UNIT_M
        self.chi[1] = p[1] * POSE_UNIT_M
        self.chi[2] = p[2] * POSE_UNIT_M

    # ------------------------------------------------------------------ helpers for the supervisor

    def node_received(self, node_id: int) -> bool:
        """Both TPDOs of the node arrived this cycle."""
        bits = _NODE_BITS[node_id]
        return self.received & bits == bits

    @property
    def pose_valid(self) -> bool:
        """The sensor flags its sample as valid."""
        return bool(self.pose_status & POSE_VALID)

    def ticks(self, velocity: np.ndarray) -> list[int]:
        """Drive velocities (rad/s) to increments/s, saturated to int32."""
        t = np.rint(velocity * self.tpr)
        np.clip(t, -INT32_MAX, INT32_MAX, out=t)
        return [int(x) for x in t.tolist()]
