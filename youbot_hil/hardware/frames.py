"""The master's frame path on the CAN bus: SYNC out, a cycle's TPDOs in, RPDOs and heartbeat out.

The loop thread is the only reader of the bus: ``collect`` gathers one cycle's TPDOs (until all
expected frames are in or the feedback deadline passes) and ``serve`` reads the time in between.
``sync`` first takes whatever is still queued, so that after a stall of the loop the frames of
an earlier SYNC are never counted as answers to the new one (counted, they pair one cycle's
pose with another's encoders: a sample no estimator survives). All three route the other frames
(heartbeats, boot-ups, EMCY, SDO responses) to where they belong. Frames land in preallocated
lists through the precompiled codecs of protocol.pdo (one C call per frame, written by hand
because canopen's PDO objects decode variable by variable in Python). Send and receive errors
become HardwareError reasons an operator understands (bus down, queue full, hub lost, gone).
"""

from __future__ import annotations

import contextlib
import errno
import struct
import threading
import time
from collections.abc import Callable, Sequence

import can
from canopen import objectdictionary as odmod

from youbot_hil.hardware.interface import Emergency, Feedback, HardwareError
from youbot_hil.infra.canbus import BatchReceiver, batch_receiver, open_bus, send_batch
from youbot_hil.protocol.canopen import EMCY_BASE, HEARTBEAT_BASE, SDO_TX_BASE, SYNC_COB, NmtState
from youbot_hil.protocol.pdo import DRIVE_RPDOS, DRIVE_TPDOS, POSE_TPDOS, rpdo_codec, tpdo_codec
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, MASTER_NODE_ID, N_DRIVES, NODE_ORDER, POSE_NODE_ID

#: node i (NODE_ORDER) owns bits 2i and 2i + 1 of a cycle's mask of received TPDOs
NODE_BITS = tuple(0b11 << (2 * i) for i in range(len(NODE_ORDER)))
_NODE_INDEX = {nid: i for i, nid in enumerate(NODE_ORDER)}
_EMCY = struct.Struct("<HB")
_LINK_LOST = (BrokenPipeError, ConnectionResetError, ConnectionAbortedError, ConnectionRefusedError)

SdoHandler = Callable[[int, bytes, float], None]
BootHandler = Callable[[int], None]


def classify(err: BaseException, action: str) -> HardwareError:
    """A python-can or socket error as a HardwareError with a reason an operator understands.

    python-can wraps socket errors in CanError (with a traceback in the message), so the cause
    is looked at first.
    """
    cause = err.__cause__ if err.__cause__ is not None else err
    code = getattr(err, "error_code", None) or getattr(cause, "errno", None)
    if code == errno.ENOBUFS:
        return HardwareError(f"{action}: transmit queue full (ENOBUFS)", transient=True)
    if code == errno.ENETDOWN:
        return HardwareError(f"{action}: bus down (ENETDOWN)")
    if code in (errno.ENODEV, errno.ENXIO):
        return HardwareError(f"{action}: CAN interface gone ({errno.errorcode[code]})")
    if isinstance(cause, _LINK_LOST):
        return HardwareError(f"{action}: connection to the bus hub lost ({type(cause).__name__})")
    first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return HardwareError(f"{action}: {first_line}")


def pending_tpdos(received: int) -> list[int]:
    """Per node (NODE_ORDER): how many of its two TPDOs a cycle's mask of received frames lacks."""
    return [(bits & ~received).bit_count() for bits in NODE_BITS]


class TpdoAccounting:
    """Feedback frames per node that missed a cycle's deadline, and those that never came.

    Lost = 2 per SYNC while supervised, less those received whenever they came, less those of
    the last cycle still pending (a late frame counts when it comes). One snapshot per cycle;
    the counts are computed when asked (telemetry, decimated), not on the hot path.
    """

    def __init__(self) -> None:
        self.missed = [0] * len(NODE_ORDER)
        self._lost_before = [0] * len(NODE_ORDER)
        self._base: tuple[int, list[int]] | None = None
        self._last: tuple[int, list[int], int] = (0, [0] * len(NODE_ORDER), 0)

    def arm(self) -> None:
        """A new supervised period begins (the SYNCs of a bring-up expect no TPDOs)."""
        self._lost_before = self._lost()
        self._base = None

    def cycle(self, syncs: int, tpdo_rx: list[int], received: int) -> None:
        """One collected cycle: its SYNC count, the frames received per node so far, its mask."""
        for i, bits in enumerate(NODE_BITS):
            if received & bits != bits:
                self.missed[i] += 1
        if self._base is None:  # as if this cycle's 2 per node were expected and all came
            pending = pending_tpdos(received)
            self._base = (syncs - 1, [r + p - 2 for r, p in zip(tpdo_rx, pending, strict=True)])
        self._last = (syncs, tpdo_rx.copy(), received)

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

    def lost(self) -> dict[int, int]:
        """Per node ID."""
        return dict(zip(NODE_ORDER, self._lost(), strict=True))


class CanopenFrames:
    """The bus, the codecs, and the raw content of the latest frames of the 9 drives and the pose sensor."""

    def __init__(
        self,
        bus_spec: str,
        drive_ods: dict[int, odmod.ObjectDictionary],
        pose_od: odmod.ObjectDictionary,
        feedback: Feedback,
    ) -> None:
        self.bus_spec = bus_spec
        self.bus: can.BusABC | None = None
        self._recv_batch: BatchReceiver | None = None
        self._send_lock = threading.Lock()
        self.fb = feedback  # heartbeats and NMT states land here as they come
        self.emergencies: list[Emergency] = []  #: EMCY frames not yet handed to a cycle's feedback
        self.on_sdo: SdoHandler = lambda cob, data, t: None
        self.on_bootup: BootHandler = lambda nid: None
        self._rpdo = [rpdo_codec(drive_ods[nid], nid, n, e) for nid in DRIVE_NODE_IDS for n, e in DRIVE_RPDOS]
        self._rpdo_msgs = [
            can.Message(arbitration_id=c.cob_id, data=bytearray(c.fmt.size), is_extended_id=False) for c in self._rpdo
        ]
        self._slots: dict[int, tuple[int, int, struct.Struct]] = {}  # cob -> (slot, bit, codec)
        bit = 0
        for i, nid in enumerate(DRIVE_NODE_IDS):
            for n, e in DRIVE_TPDOS:
                c = tpdo_codec(drive_ods[nid], nid, n, e)
                self._slots[c.cob_id] = (i * 2 + n - 1, bit, c.fmt)
                bit += 1
        for n, e in POSE_TPDOS:
            c = tpdo_codec(pose_od, POSE_NODE_ID, n, e)
            self._slots[c.cob_id] = (2 * N_DRIVES + n - 1, bit, c.fmt)
            bit += 1
        self.expected_mask = (1 << bit) - 1
        # the frames' content, raw, as the last ones carried it
        self.statusword = feedback.statusword
        self.position_raw = [0] * N_DRIVES
        self.velocity_raw = [0] * N_DRIVES
        self.current = [0] * N_DRIVES
        self.pose_raw = [0, 0, 0]
        self.pose_counter = 0
        self.pose_status = 0
        self.received = 0  #: bit mask of this cycle's frames
        self.tpdo_rx = [0] * len(NODE_ORDER)  #: TPDOs received per node, whenever they came
        self.syncs = 0  #: SYNCs sent
        self.t_sync = 0.0
        self.t_last_frame = 0.0
        self.frames_rx = 0
        self.frames_tx = 0
        self.accounting = TpdoAccounting()
        self._hb_msg = can.Message(
            arbitration_id=HEARTBEAT_BASE + MASTER_NODE_ID, data=bytes((NmtState.OPERATIONAL,)), is_extended_id=False
        )
        self._sync_msg = can.Message(arbitration_id=SYNC_COB, data=b"", is_extended_id=False)

    # ------------------------------------------------------------------ bus

    def open(self) -> None:
        """Open (or reopen) the bus; HardwareError if it cannot be."""
        self.close()
        try:
            self.bus = open_bus(self.bus_spec)
            self._recv_batch = batch_receiver(self.bus)
        except (can.CanError, OSError, ValueError) as err:
            raise classify(err, f"open {self.bus_spec}") from err

    def close(self) -> None:
        """Close the bus if open."""
        if self.bus is not None:
            with contextlib.suppress(can.CanError, OSError):
                self.bus.shutdown()
            self.bus = None
            self._recv_batch = None

    def _send_msg(self, msg: can.Message, action: str) -> None:
        bus = self.bus
        if bus is None:
            raise HardwareError(f"{action}: bus not open")
        try:
            with self._send_lock:
                bus.send(msg)
        except (can.CanError, OSError) as err:
            raise classify(err, action) from err
        self.frames_tx += 1

    def send(self, cob_id: int, data: bytes) -> None:
        """Send one frame (thread-safe: the bring-up's SDO requests come through here)."""
        self._send_msg(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False), f"send 0x{cob_id:03X}")

    def sync(self) -> None:
        """Take what is queued (late frames of earlier cycles), send SYNC, start a new cycle."""
        dispatch = self._dispatch
        while msgs := self._recv(0.0):
            for msg in msgs:
                dispatch(msg)
        self.received = 0
        self.syncs += 1
        self.t_sync = time.monotonic()
        self._send_msg(self._sync_msg, "send SYNC")

    def heartbeat(self) -> None:
        """The master's own heartbeat (node 0x7F, operational)."""
        self._send_msg(self._hb_msg, "send heartbeat")

    def command(self, controlword: list[int], target_ticks: list[int]) -> None:
        """One RPDO per drive: controlword and target velocity (increments/s), in one batch where the
        bus can (the hub: one TCP write), one frame at a time elsewhere (SocketCAN: as before)."""
        msgs = self._rpdo_msgs
        for i, codec in enumerate(self._rpdo):
            codec.fmt.pack_into(msgs[i].data, 0, controlword[i], target_ticks[i])
        bus = self.bus
        if bus is None:
            raise HardwareError("send RPDOs: bus not open")
        try:
            with self._send_lock:
                send_batch(bus, msgs)
        except (can.CanError, OSError) as err:
            raise classify(err, "send RPDOs") from err
        self.frames_tx += len(msgs)

    # ------------------------------------------------------------------ receive

    def _recv(self, timeout: float) -> Sequence[can.Message]:
        """The frames that came within ``timeout``: a whole read's on a bus that batches (the hub's),
        one frame elsewhere; a Python call per read instead of per frame is what the hub's batch saves."""
        recv = self._recv_batch
        if recv is None:
            time.sleep(timeout)
            return ()
        try:
            return recv(timeout)
        except (can.CanError, OSError) as err:
            raise classify(err, "receive") from err

    def collect(self, deadline: float) -> bool:
        """Receive until this cycle's frames are all in or the monotonic deadline passes.

        Past the deadline, frames already queued are still taken: when the loop itself was
        late (descheduled), they arrived in time. The frames that came with the last expected one
        (a heartbeat in the same read) are handled with it, in order, instead of in ``serve``.
        """
        mask = self.expected_mask
        dispatch = self._dispatch
        while self.received & mask != mask:
            left = deadline - time.monotonic()
            msgs = self._recv(max(left, 0.0))
            for msg in msgs:
                dispatch(msg)
            if not msgs and left <= 0.0:
                break
        self.accounting.cycle(self.syncs, self.tpdo_rx, self.received)
        return self.received & mask == mask

    def serve(self, until: float) -> None:
        """Handle heartbeats, EMCY, SDO and late frames until the monotonic time ``until``: blocked on
        the bus between frames (a wait with a timeout, never a poll)."""
        dispatch = self._dispatch
        while True:
            left = until - time.monotonic()
            if left <= 0.0:
                return
            for msg in self._recv(left):
                dispatch(msg)

    def nodes_received(self) -> list[bool]:
        """Per node of NODE_ORDER: both its TPDOs arrived this cycle."""
        received = self.received
        return [received & bits == bits for bits in NODE_BITS]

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
            return
        now = time.monotonic()
        if HEARTBEAT_BASE < cid <= HEARTBEAT_BASE + 0x7F and msg.data:
            nid = cid - HEARTBEAT_BASE
            state = msg.data[0]
            i = _NODE_INDEX.get(nid)
            if i is not None:
                self.fb.heartbeat_t[i] = now
                self.fb.nmt_state[i] = state
            if state == NmtState.BOOT_UP:
                self.on_bootup(nid)
        elif EMCY_BASE < cid <= EMCY_BASE + 0x7F and len(msg.data) >= 3:
            code, register = _EMCY.unpack_from(msg.data)
            if len(self.emergencies) < 256:  # a babbling node cannot grow the list without bound
                self.emergencies.append(Emergency(cid - EMCY_BASE, code, register, now))
        elif SDO_TX_BASE < cid <= SDO_TX_BASE + 0x7F:
            self.on_sdo(cid, bytes(msg.data), msg.timestamp)
