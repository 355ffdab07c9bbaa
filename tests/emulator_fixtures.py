"""Shared fixtures of the emulator tests: the emulator in a thread and an independent canopen master.

The emulator runs its one loop in a thread of its own, on one of the transports ``firmware-sim``
serves: a python-can ``virtual`` bus (in-process, a fresh channel per rig), the socketcand hub on a
free loopback port, served by the emulator's loop as in ``firmware-sim`` (the master and the raw
sender are its TCP clients), or SocketCAN ``vcan0`` (the vcan tier). The master is written with the
``canopen`` library only (never the project's driver): a ``canopen.Network`` on the same bus, with
``RemoteNode``/``BaseNode402`` objects made from the EDS files. The rig's log records every frame
the master's bus receives with its bus timestamp (python-can's virtual bus stamps a frame with
``time.time()`` when it is sent, the hub when it forwards it, the kernel when vcan0 delivers it),
which is how the tests observe the bus rather than the emulator's insides. The log is the first
listener of the master's notifier, so a frame that canopen has acted on (an SDO reply, say) is
already in the log: a mark taken after a canopen call never lands before that call's frames. A
second test participant sends raw frames (malformed ones, the master's heartbeat); the master's bus
receives those too, so they are in the log.

Waits are liveness guards (a condition must become true within ``LIVENESS_S``), never timing
assertions; the few protocol timings the tests check (heartbeat period, consumer timeout) carry their
own tolerances for the VM stalls described in docs/notes/vcan-vm.md.
"""

from __future__ import annotations

import contextlib
import functools
import queue
import struct
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar, cast

import can
import canopen
from canopen.profiles.p402 import BaseNode402, State402

from firmware_sim.bus.attach import serve_bus
from firmware_sim.config import EmulatorConfig, load_emulator_config
from firmware_sim.emulator import Emulator
from youbot_hil.infra.canbus import open_bus
from youbot_hil.protocol.canopen import EMCY_BASE, HEARTBEAT_BASE, SDO_RX_BASE, SDO_TX_BASE, SYNC_COB
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, DRIVE_TICKS_PER_RAD, POSE_NODE_ID

T = TypeVar("T")

LIVENESS_S = 10.0  #: how long a condition may take to become true before the test fails
SDO_TIMEOUT_S = 3.0  #: canopen's default 0.3 s does not survive this VM's stalls
STATE_TIMEOUT_S = 5.0  #: BaseNode402's state and mode switch timeouts (its defaults are 0.2-0.8 s)
SYNC_PERIOD_S = 0.01
ALL_NODE_IDS = (*DRIVE_NODE_IDS, POSE_NODE_ID)
TPDOS_PER_SYNC = 2 * len(DRIVE_NODE_IDS) + 2


@functools.lru_cache(maxsize=64)
def object_dictionary(eds: Path, node_id: int) -> canopen.ObjectDictionary:
    """The EDS as the master reads it (cached: the master never changes its dictionaries)."""
    return canopen.import_od(str(eds), node_id)


# ---------------------------------------------------------------------- the bus as the master sees it


class FrameLog(can.Listener):
    """Every frame a bus participant receives, in bus order, with waits on conditions."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self._cond = threading.Condition()

    def on_message_received(self, msg: can.Message) -> None:
        with self._cond:
            self.frames.append(msg)
            self._cond.notify_all()

    def mark(self) -> int:
        """A position in the log: later calls look at the frames after it."""
        with self._cond:
            return len(self.frames)

    def since(self, mark: int = 0, cob: int | None = None) -> list[can.Message]:
        """The frames after mark (only those with this COB-ID if given)."""
        with self._cond:
            got = self.frames[mark:]
        return [m for m in got if cob is None or m.arbitration_id == cob]

    def wait_for(
        self, pred: Callable[[can.Message], bool], mark: int = 0, what: str = "", timeout: float = LIVENESS_S
    ) -> can.Message:
        """The first frame after mark that satisfies pred (AssertionError if none comes)."""
        deadline = time.monotonic() + timeout
        pos = mark
        with self._cond:
            while True:
                while pos < len(self.frames):
                    msg = self.frames[pos]
                    pos += 1
                    if pred(msg):
                        return msg
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no frame came: {what or pred}")
                self._cond.wait(left)

    def wait_cob(self, cob: int, mark: int = 0, n: int = 1, timeout: float = LIVENESS_S) -> list[can.Message]:
        """The first n frames with this COB-ID after mark."""
        got: list[can.Message] = []
        pos = mark
        while len(got) < n:
            msg = self.wait_for(lambda m: m.arbitration_id == cob, pos, f"frame 0x{cob:03X} #{len(got) + 1}", timeout)
            got.append(msg)
            with self._cond:
                pos = self.frames.index(msg, pos) + 1
        return got


# ---------------------------------------------------------------------- the emulator in a thread


def open_while_serving(served: can.BusABC, *opens: Callable[[], can.BusABC]) -> list[can.BusABC]:
    """Open TCP clients of a hub that has no I/O thread (``firmware-sim``'s default): its participant's
    ``recv`` is what serves their handshakes, so it receives here while they connect in threads. No
    frame is on the bus yet, so the participant receives none."""
    out: list[can.BusABC | BaseException | None] = [None] * len(opens)

    def run(i: int, fn: Callable[[], can.BusABC]) -> None:
        try:
            out[i] = fn()
        except BaseException as err:
            out[i] = err

    threads = [threading.Thread(target=run, args=(i, fn), daemon=True) for i, fn in enumerate(opens)]
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        msg = served.recv(timeout=0.01)
        assert msg is None, f"a frame on the bus before anyone sent one: {msg}"
    for r in out:
        if isinstance(r, BaseException):
            raise r
    return [cast(can.BusABC, r) for r in out]


class EmulatorThread:
    """The emulator's loop (as ``firmware-sim`` runs it) in a thread, with calls into that thread."""

    def __init__(self, emu: Emulator) -> None:
        self.emu = emu
        self._stop = threading.Event()
        self._calls: queue.SimpleQueue[tuple[Callable[[Emulator], Any], queue.SimpleQueue[Any]]] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="emulator", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        emu = self.emu
        try:
            emu.start()
            while not self._stop.is_set():
                emu.poll(0.01)  # as serve() polls
                while True:
                    try:
                        fn, reply = self._calls.get_nowait()
                    except queue.Empty:
                        break
                    try:
                        reply.put((True, fn(emu)))
                    except Exception as err:
                        reply.put((False, err))
        except BaseException as err:  # the test must see a crashed loop, not a silent bus
            self.error = err
            raise

    def call(self, fn: Callable[[Emulator], T], timeout: float = LIVENESS_S) -> T:
        """Run fn(emulator) in the emulator's thread, between two iterations of its loop."""
        reply: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._calls.put((fn, reply))
        try:
            ok, value = reply.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"the emulator loop did not run the call (error: {self.error!r})") from None
        if not ok:
            raise value
        return value  # type: ignore[no-any-return]

    @property
    def alive(self) -> bool:
        return self._thread.is_alive() and self.error is None

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=LIVENESS_S)


# ---------------------------------------------------------------------- the rig


@dataclass
class Rig:
    """Emulator thread, canopen master, the master's frame log and a raw sender, on one virtual bus."""

    cfg: EmulatorConfig
    bus: str  #: the spec all three participants opened
    emulator: EmulatorThread
    network: canopen.Network
    log: FrameLog
    _raw_bus: can.BusABC
    _close_emulator_bus: Callable[[], None]
    nodes: dict[int, canopen.RemoteNode] = field(default_factory=dict)

    @property
    def emu(self) -> Emulator:
        return self.emulator.emu

    def eds(self, node_id: int) -> Path:
        return Path(self.cfg.pose_eds if node_id == POSE_NODE_ID else self.cfg.drive_eds)

    def node(self, node_id: int) -> canopen.RemoteNode:
        """A canopen RemoteNode (BaseNode402 for a drive) for this node ID, added to the master once."""
        if node_id not in self.nodes:
            od = object_dictionary(self.eds(node_id), node_id)
            node: canopen.RemoteNode
            if node_id == POSE_NODE_ID:
                node = canopen.RemoteNode(node_id, od)
            else:
                node = BaseNode402(node_id, od)
                for name in (
                    "TIMEOUT_SWITCH_STATE_SINGLE",
                    "TIMEOUT_SWITCH_STATE_FINAL",
                    "TIMEOUT_SWITCH_OP_MODE",
                    "TIMEOUT_CHECK_TPDO",
                    "TIMEOUT_RESET_FAULT",
                ):
                    setattr(node, name, STATE_TIMEOUT_S)
            node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
            self.network.add_node(node)
            self.nodes[node_id] = node
        return self.nodes[node_id]

    def drive(self, node_id: int) -> BaseNode402:
        node = self.node(node_id)
        assert isinstance(node, BaseNode402)
        return node

    def send(self, cob: int, data: bytes = b"", *, extended: bool = False, remote: bool = False) -> None:
        """A raw frame from a bus participant of the test's own (not the canopen master)."""
        self._raw_bus.send(
            can.Message(
                arbitration_id=cob,
                data=data,
                is_extended_id=extended,
                is_remote_frame=remote,
                dlc=len(data) if not remote else 0,
            )
        )

    def sync(self, n: int = 1, period: float = SYNC_PERIOD_S) -> None:
        """n SYNC frames, period apart."""
        for k in range(n):
            if k:
                time.sleep(period)
            self.send(SYNC_COB)

    def sdo_raw(self, node_id: int, request: bytes) -> bytes:
        """One raw SDO request and the node's reply (its 8 bytes)."""
        mark = self.log.mark()
        self.send(SDO_RX_BASE + node_id, request)
        return bytes(self.log.wait_cob(SDO_TX_BASE + node_id, mark)[0].data)

    def nmt_start_all(self) -> None:
        """NMT start of every node, and wait until every node reports Operational."""
        mark = self.log.mark()
        self.network.nmt.send_command(0x01)
        for node in self.nodes.values():
            node.nmt.state = "OPERATIONAL"  # canopen tracks per-node state; this sends one more start
        # the emulator acts on NMT in its loop: a SYNC answered by every node proves they all started
        self.wait_all_started(mark)

    def wait_all_started(self, mark: int) -> None:
        for _ in range(int(LIVENESS_S / SYNC_PERIOD_S)):  # TPDOs only come once started: count since mark
            self.send(SYNC_COB)
            time.sleep(SYNC_PERIOD_S)
            if len({f.arbitration_id for f in self.log.since(mark) if 0x180 < f.arbitration_id < 0x300}) >= 20:
                return
        raise AssertionError("the nodes never answered SYNC after NMT start")

    def emcys(self, node_id: int, mark: int = 0) -> list[tuple[int, int, bytes, float]]:
        """(code, error register, manufacturer bytes, send time) of the node's EMCY frames after mark."""
        out = []
        for m in self.log.since(mark, EMCY_BASE + node_id):
            assert len(m.data) == 8, f"EMCY of node {node_id} with {len(m.data)} bytes"
            code, reg = struct.unpack_from("<HB", m.data)
            out.append((code, reg, bytes(m.data[3:]), m.timestamp))
        return out

    def wait_emcy(self, node_id: int, code: int, mark: int = 0, timeout: float = LIVENESS_S) -> can.Message:
        return self.log.wait_for(
            lambda m: (
                m.arbitration_id == EMCY_BASE + node_id and len(m.data) == 8 and m.data[0] | m.data[1] << 8 == code
            ),
            mark,
            f"EMCY 0x{code:04X} of node {node_id}",
            timeout,
        )

    def heartbeats(self, node_id: int, mark: int = 0) -> list[can.Message]:
        return self.log.since(mark, HEARTBEAT_BASE + node_id)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.network.sync.stop()
        for node in self.nodes.values():
            with contextlib.suppress(Exception):
                node.rpdo.stop()
        self.emulator.stop()
        self.network.disconnect()
        self._raw_bus.shutdown()
        self._close_emulator_bus()


@contextlib.contextmanager
def emulator_rig(cfg: EmulatorConfig | None = None, transport: str = "virtual") -> Iterator[Rig]:
    """The emulator serving a bus in a thread, a canopen master and a raw sender on it.

    transport: ``virtual`` (a fresh channel), ``socketcand`` (a hub on a free loopback port, the master
    connected with the project's ``youbot_hub`` interface), ``socketcand?client=python-can`` (the same,
    with python-can's own ``socketcand`` client) or a ``socketcan:IFACE`` spec.

    The master is on the bus before the emulator boots, so the log starts with the ten boot-up messages.
    """
    if transport == "virtual":
        spec = f"virtual:emu-test-{uuid.uuid4().hex}"
        emu_bus = open_bus(spec)
        close_emu_bus = emu_bus.shutdown
    elif transport.startswith("socketcand"):
        emu_bus, close_emu_bus, hub = serve_bus("socketcand://127.0.0.1:0", io_thread=False)  # as firmware-sim
        assert hub is not None
        spec = f"socketcand://127.0.0.1:{hub.port}{transport.removeprefix('socketcand')}"
    else:
        spec = transport
        emu_bus = open_bus(spec)
        close_emu_bus = emu_bus.shutdown
    base = cfg or load_emulator_config(None)
    cfg = base.model_copy(update={"can": base.can.model_copy(update={"bus": spec})})
    log = FrameLog()
    raw, master_bus = open_while_serving(emu_bus, lambda: open_bus(spec), lambda: open_bus(spec))
    network = canopen.Network(master_bus)  # canopen's own master; python-can opens the transport
    cast(list[Any], network.listeners).insert(0, log)
    network.NOTIFIER_CYCLE = 0.05  # its notifier thread stops within one cycle (default 1 s)
    network.connect()
    emu = Emulator(cfg, emu_bus)
    thread = EmulatorThread(emu)
    rig = Rig(cfg, spec, thread, network, log, raw, close_emu_bus)
    try:
        thread.start()
        for nid in ALL_NODE_IDS:
            log.wait_cob(HEARTBEAT_BASE + nid)  # its boot-up message
        yield rig
        assert thread.alive, f"the emulator's loop ended: {thread.error!r}"
    finally:
        rig.close()


# ---------------------------------------------------------------------- CiA 402 helpers

CSV = "CYCLIC SYNCHRONOUS VELOCITY"


def sw_state(sw: int) -> str:
    """The CiA 402 state of a statusword, decoded with canopen's own masks."""
    for state, (mask, bits) in State402.SW_MASK.items():
        if sw & mask == bits:
            return state
    return "UNKNOWN"


def _tpdo(rig: Rig, cob: int, fmt: str, mark: int) -> list[tuple[float, int, int]]:
    return [(m.timestamp, *struct.unpack(fmt, m.data)) for m in rig.log.since(mark, cob)]


def tpdo1(rig: Rig, nid: int, mark: int = 0) -> list[tuple[float, int, int]]:
    """(send time, statusword, position actual) of the drive's default TPDO1 frames after mark."""
    return _tpdo(rig, 0x180 + nid, "<Hi", mark)


def tpdo2(rig: Rig, nid: int, mark: int = 0) -> list[tuple[float, int, int]]:
    """(send time, velocity actual, current actual) of the drive's default TPDO2 frames after mark."""
    return _tpdo(rig, 0x280 + nid, "<ih", mark)


def ticks(nid: int, rad_s: float) -> int:
    """A joint velocity in the drive's units (increments/s)."""
    return round(rad_s * DRIVE_TICKS_PER_RAD[DRIVE_NODE_IDS.index(nid)])


def operate(rig: Rig, velocities: dict[int, float]) -> dict[int, BaseNode402]:
    """Drives to Operation Enabled in mode 9 with SYNC and RPDOs running, then the target velocities (rad/s).

    The walk is canopen's own BaseNode402 state machine over the drives' default PDOs (statusword by
    TPDO1, controlword and target velocity by RPDO1), the mode by SDO.
    """
    nodes = {}
    for nid in velocities:
        node = rig.drive(nid)
        node.nmt.state = "PRE-OPERATIONAL"
        node.setup_402_state_machine(read_pdos=True)  # reads the PDO configuration by SDO
        nodes[nid] = node
    rig.network.sync.start(SYNC_PERIOD_S)
    rig.nmt_start_all()
    for node in nodes.values():
        node.rpdo[1][0x6040].raw = 0
        node.rpdo[1][0x60FF].raw = 0
        node.rpdo[1].start(SYNC_PERIOD_S)
        node.op_mode = CSV
        assert node.op_mode == CSV
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED"
    for nid, v in velocities.items():
        nodes[nid].rpdo[1][0x60FF].raw = ticks(nid, v)
    return nodes
