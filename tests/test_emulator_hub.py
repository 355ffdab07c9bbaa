"""The emulator served through the socketcand hub: every participant sees one bus, in one order.

The emulator serves ``socketcand://127.0.0.1:0`` (a free port) as ``firmware-sim`` does
(``firmware_sim.bus.attach.serve_bus``); two clients (python-can's ``socketcand`` or the project's
``youbot_hub``) talk to it over loopback TCP,
one as the cyclic master (NMT, SYNC, RPDOs), one as a configuration tool (SDO, its heartbeat). The
hub's own tests (tests/test_hub.py) cover the hub alone; this is the emulator on it. The reference order
is the hub's observer (the order frames went on the bus); each participant must have received exactly
the others' frames, in that order, and the emulator's sends are in it in the order it sent them.
"""

from __future__ import annotations

import contextlib
import struct
import threading
import time
from collections.abc import Iterator

import can
import pytest

from firmware_sim.bus.attach import serve_bus
from firmware_sim.config import load_emulator_config
from firmware_sim.emulator import Emulator
from tests.emulator_fixtures import ALL_NODE_IDS, LIVENESS_S, TPDOS_PER_SYNC, EmulatorThread, open_while_serving
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS

Key = tuple[int, bool, bytes]
N_SYNC = 40


def key(msg: can.Message) -> Key:
    return (msg.arbitration_id, msg.is_extended_id, bytes(msg.data))


def source(k: Key) -> str:
    """Who sent a frame, by its COB-ID: the cyclic master, the tool, or the emulator."""
    cob = k[0]
    if cob in (0x000, 0x080) or 0x200 <= cob < 0x280:
        return "master"
    if 0x600 <= cob < 0x680 or cob == 0x77F:
        return "tool"
    return "emulator"


class RecordingBus(can.BusABC):
    """The emulator's bus, recording what it receives and sends (one thread uses it: the emulator's)."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.rx: list[Key] = []
        self.tx: list[Key] = []
        super().__init__(channel=inner.channel_info)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        self.tx.append(key(msg))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.inner.recv(timeout)
        if msg is not None:
            self.rx.append(key(msg))
        return msg, False

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


def drain(bus: can.BusABC, into: list[Key], until: int) -> None:
    """Receive until `into` holds `until` frames (liveness guard), then check nothing more comes."""
    deadline = time.monotonic() + LIVENESS_S
    while len(into) < until and time.monotonic() < deadline:
        msg = bus.recv(timeout=0.1)
        if msg is not None:
            into.append(key(msg))


@contextlib.contextmanager
def emulator_on_hub(io_thread: bool) -> Iterator[tuple[EmulatorThread, RecordingBus, int, list[Key]]]:
    hub_bus, close, hub = serve_bus("socketcand://127.0.0.1:0", handshake_quiet_s=0.1, io_thread=io_thread)
    assert hub is not None
    order: list[Key] = []
    hub.add_observer(lambda m: order.append(key(m)))  # runs with the bus locked: the bus order
    bus = RecordingBus(hub_bus)
    cfg = load_emulator_config(None, bus=f"socketcand://127.0.0.1:{hub.port}")
    thread = EmulatorThread(Emulator(cfg, bus))
    try:
        yield thread, bus, hub.port, order
    finally:
        thread.stop()
        bus.shutdown()
        close()


@pytest.mark.parametrize("io_thread", [False, True], ids=["served-by-emulator", "hub-io-thread"])
@pytest.mark.parametrize("interface", ["socketcand", "youbot_hub"])
def test_the_emulator_and_two_clients_see_one_bus_in_one_order(interface: str, io_thread: bool) -> None:
    with emulator_on_hub(io_thread) as (emulator, emu_bus, port, order):
        tune = {"tcp_tune": True} if interface == "socketcand" else {}  # youbot_hub: TCP_NODELAY by default

        def client() -> can.BusABC:
            return can.Bus(interface=interface, host="127.0.0.1", port=port, channel="can0", **tune)

        master, tool = open_while_serving(emu_bus, client, client)
        got: dict[str, list[Key]] = {"master": [], "tool": []}
        try:
            emulator.start()  # after both clients are on the bus: they see the boot-up messages too

            def cyclic() -> None:
                rx = got["master"]
                while sum(1 for k in rx if k[0] >= 0x700) < len(ALL_NODE_IDS):  # the ten boot-ups
                    if (m := master.recv(timeout=LIVENESS_S)) is None:
                        return
                    rx.append(key(m))
                master.send(can.Message(arbitration_id=0x000, data=b"\x01\x00", is_extended_id=False))
                for k in range(N_SYNC):
                    master.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
                    for nid in DRIVE_NODE_IDS:
                        rpdo = struct.pack("<Hi", 0x06 if k < N_SYNC // 2 else 0x07, 1000 * nid)
                        master.send(can.Message(arbitration_id=0x200 + nid, data=rpdo, is_extended_id=False))
                    end = time.monotonic() + 0.01
                    while (left := end - time.monotonic()) > 0:
                        if (m := master.recv(timeout=left)) is not None:
                            rx.append(key(m))

            def configure() -> None:
                rx = got["tool"]
                for nid in ALL_NODE_IDS:
                    for sub in (1, 2, 4):
                        req = struct.pack("<BHB4x", 0x40, 0x1018, sub)
                        tool.send(can.Message(arbitration_id=0x600 + nid, data=req, is_extended_id=False))
                        tool.send(can.Message(arbitration_id=0x77F, data=b"\x05", is_extended_id=False))
                        while True:  # until this node's reply
                            m = tool.recv(timeout=LIVENESS_S)
                            assert m is not None, f"no SDO reply from node {nid}"
                            rx.append(key(m))
                            if m.arbitration_id == 0x580 + nid:
                                break

            threads = [threading.Thread(target=cyclic), threading.Thread(target=configure)]
            for t in threads:
                t.start()
            for t in threads:
                t.join(timeout=3 * LIVENESS_S)
            # let the last replies out, then stop the emulator: the bus order is final
            time.sleep(0.2)
            emulator.stop()
            assert emulator.error is None
            final = list(order)
            drain(master, got["master"], sum(1 for k in final if source(k) != "master"))
            drain(tool, got["tool"], sum(1 for k in final if source(k) != "tool"))
        finally:
            master.shutdown()
            tool.shutdown()
    # each participant received exactly the others' frames, in the bus order
    assert got["master"] == [k for k in final if source(k) != "master"]
    assert got["tool"] == [k for k in final if source(k) != "tool"]
    assert emu_bus.rx == [k for k in final if source(k) != "emulator"]
    assert emu_bus.tx == [k for k in final if source(k) == "emulator"]
    # and the emulator did its job on this bus: boot-ups, 20 TPDOs per SYNC, an SDO reply per request
    assert [k[0] for k in final if k[0] >= 0x700 and k[2] == b"\x00"] == [0x700 + n for n in ALL_NODE_IDS]
    syncs = [i for i, k in enumerate(final) if k[0] == 0x080 and not k[2]]
    assert len(syncs) == N_SYNC
    tpdos = [k for k in final if 0x180 < k[0] < 0x300 and source(k) == "emulator"]
    assert len(tpdos) == N_SYNC * TPDOS_PER_SYNC
    replies = [k for k in final if 0x580 < k[0] < 0x600]
    assert len(replies) == 3 * len(ALL_NODE_IDS)
    assert all(r[2][:4] in (b"\x43\x18\x10\x01", b"\x43\x18\x10\x02", b"\x43\x18\x10\x04") for r in replies)
    assert len({k for k in final if source(k) == "tool" and k[0] == 0x77F}) == 1
    assert struct.unpack_from("<I", replies[0][2], 4)[0] == 0x00594248
