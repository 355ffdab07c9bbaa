"""The socketcand hub, over real loopback TCP, with python-can's own socketcand client and the
project's ``youbot_hub`` interface (infra/hubcan.py): every test runs with each.

No test asserts on timing: waits are liveness guards (generous deadlines on conditions that must
become true), and order or absence is proven through the bus order itself.
"""

from __future__ import annotations

import contextlib
import gc
import os
import random
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator

import can
import pytest

from firmware_sim.bus import hub as hub_module
from firmware_sim.bus.hub import SocketcandHub
from firmware_sim.bus.hub_bus import HubBus
from firmware_sim.bus.socketcand import parse_sends
from youbot_hil.infra.hubcan import HubBus as HubBusClient

pytestmark = pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")

LIVENESS_S = 20.0  # how long a condition may take to become true before the test fails

Key = tuple[int, bool, bytes]

#: the python-can interfaces that connect to the hub; every test that opens a client runs with each
CLIENTS = ("socketcand", "youbot_hub")


@pytest.fixture(params=CLIENTS)
def client_interface(request: pytest.FixtureRequest) -> str:
    interface: str = request.param
    return interface


def key(msg: can.Message | None) -> Key:
    assert msg is not None, "no frame came within the liveness guard"
    return (msg.arbitration_id, msg.is_extended_id, bytes(msg.data))


def frame(arb_id: int, data: bytes = b"", *, ext: bool = False) -> can.Message:
    return can.Message(arbitration_id=arb_id, data=data, is_extended_id=ext)


def wait_until(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + LIVENESS_S
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"never happened: {what}")
        time.sleep(0.002)


def recv_n(bus: can.BusABC, n: int) -> list[can.Message]:
    """Exactly ``n`` frames; a frame that does not come within the liveness guard fails the test."""
    got: list[can.Message] = []
    for _ in range(n):
        msg = bus.recv(timeout=LIVENESS_S)
        assert msg is not None, f"{bus.channel_info}: got {len(got)} of {n} frames"
        got.append(msg)
    return got


def read_exactly(sock: socket.socket, expected: bytes) -> None:
    got = b""
    while len(got) < len(expected):
        chunk = sock.recv(len(expected) - len(got))
        assert chunk, f"EOF after {got!r}, expected {expected!r}"
        got += chunk
    assert got == expected


class Participants:
    """Makes clients for one hub and closes whatever a test leaves open."""

    def __init__(self, hub: SocketcandHub, interface: str = "socketcand") -> None:
        self.hub = hub
        self.interface = interface
        self._buses: list[can.BusABC] = []
        self._socks: list[socket.socket] = []

    def client(self, channel: str = "can0") -> can.BusABC:
        bus = can.Bus(interface=self.interface, host="127.0.0.1", port=self.hub.port, channel=channel)
        self._buses.append(bus)
        return bus

    def local(self, name: str) -> HubBus:
        bus = self.hub.attach(name)
        self._buses.append(bus)
        return bus

    def raw(self, *, handshake: bool = True, rcvbuf: int | None = None) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._socks.append(sock)
        if rcvbuf is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.settimeout(LIVENESS_S)
        sock.connect(("127.0.0.1", self.hub.port))
        read_exactly(sock, b"< hi >")
        if handshake:
            sock.sendall(b"< open can0 >")
            read_exactly(sock, b"< ok >")
            sock.sendall(b"< rawmode >")
            read_exactly(sock, b"< ok >")
        return sock

    def close(self) -> None:
        for bus in self._buses:
            bus.shutdown()
        for sock in self._socks:
            sock.close()


@pytest.fixture(params=[True, False], ids=["sender-flush", "io-thread-flush"])
def hub(request: pytest.FixtureRequest) -> Iterator[SocketcandHub]:
    threads_before = set(threading.enumerate())
    with SocketcandHub(port=0, flush_in_sender=request.param) as h:
        yield h
    assert set(threading.enumerate()) <= threads_before


@pytest.fixture
def parts(hub: SocketcandHub, client_interface: str) -> Iterator[Participants]:
    p = Participants(hub, client_interface)
    yield p
    p.close()


def test_all_participants_see_the_same_frames_in_the_same_order(hub: SocketcandHub, parts: Participants) -> None:
    bus_order: list[can.Message] = []
    hub.add_observer(bus_order.append)
    a = parts.client("can0")
    b = parts.client("vcan1")
    local = parts.local("nodes")
    senders: list[can.BusABC] = [a, b, local]

    # Unique ids, so every frame on the bus can be traced to its sender; standard and extended ids
    # including the extremes, and every length 0..8 (0 bytes is what a SYNC looks like).
    plan: list[list[can.Message]] = [[], [], []]
    for i in range(3):
        plan[i].append(frame([0x000, 0x7FF, 0x700][i]))
        plan[i].append(frame([0x00000000, 0x1FFFFFFF, 0x00000800][i], b"\x5a", ext=True))
        for j in range(60):
            ext = j % 2 == 1
            arb_id = (0x1000000 if ext else 0x100) + i * 0x80 + j
            plan[i].append(frame(arb_id, bytes((i * 16 + j + k) & 0xFF for k in range(j % 9)), ext=ext))
    own = [{key(m) for m in msgs} for msgs in plan]
    total = sum(len(msgs) for msgs in plan)
    assert len(set().union(*own)) == total

    def send_all(i: int) -> None:
        for msg in plan[i]:
            senders[i].send(msg)

    threads = [threading.Thread(target=send_all, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wait_until(lambda: len(bus_order) == total, "all frames on the bus")

    order = [key(m) for m in bus_order]
    for i in range(3):  # a bus keeps each sender's frames in the order it sent them
        assert [k for k in order if k in own[i]] == [key(m) for m in plan[i]]
    for i, participant in enumerate(senders):
        expected = [m for m in bus_order if key(m) not in own[i]]
        got = recv_n(participant, len(expected))
        assert [key(m) for m in got] == [key(m) for m in expected]
        for g, e in zip(got, expected, strict=True):
            assert abs(g.timestamp - e.timestamp) < 2e-6  # hub receive time, to socketcand's microsecond
    assert hub.stats().frames == total


def test_any_channel_name_joins_the_one_bus(parts: Participants) -> None:
    local = parts.local("nodes")
    clients = [parts.client(name) for name in ("can0", "vcan3", "anything_else")]
    for i, c in enumerate(clients):
        c.send(frame(0x181 + i, bytes([i])))
        assert key(local.recv(timeout=LIVENESS_S)) == (0x181 + i, False, bytes([i]))
    local.send(frame(0x80))
    for i, c in enumerate(clients):
        others = [(0x181 + j, False, bytes([j])) for j in range(len(clients)) if j != i]
        assert [key(m) for m in recv_n(c, len(others) + 1)] == [*others, (0x80, False, b"")]


def test_a_participant_does_not_receive_its_own_frames(parts: Participants) -> None:
    a = parts.client()
    local1 = parts.local("one")
    local2 = parts.local("two")
    a.send(frame(0x201, b"\x01"))
    assert key(local1.recv(timeout=LIVENESS_S))[0] == 0x201  # now 201 is on the bus, then 202, 203
    local1.send(frame(0x202, b"\x02"))
    local2.send(frame(0x203, b"\x03"))
    # Each participant gets the others' frames in bus order, and not its own, that came before them.
    assert [key(m)[0] for m in recv_n(a, 2)] == [0x202, 0x203]
    assert [key(m)[0] for m in recv_n(local1, 1)] == [0x203]
    assert [key(m)[0] for m in recv_n(local2, 2)] == [0x201, 0x202]


def test_a_local_batch_is_on_the_bus_in_order_and_reaches_everyone_else(
    hub: SocketcandHub, parts: Participants
) -> None:
    bus_order: list[Key] = []
    hub.add_observer(lambda m: bus_order.append(key(m)))
    a = parts.client()
    local1 = parts.local("one")
    local2 = parts.local("two")
    batch = [frame(0x181 + i, bytes([i] * (i % 9))) for i in range(20)]
    local1.send_batch(batch)
    want = [key(m) for m in batch]
    assert [key(m) for m in recv_n(a, 20)] == want
    assert [key(m) for m in recv_n(local2, 20)] == want
    assert bus_order == want
    local1.send_batch([])  # nothing, and no error
    with pytest.raises(can.CanOperationError):  # all or nothing: a bad frame in a batch sends none of it
        local1.send_batch([frame(0x100), can.Message(arbitration_id=0x101, is_remote_frame=True, is_extended_id=False)])
    local2.send(frame(0x80))
    assert key(a.recv(timeout=LIVENESS_S)) == (0x80, False, b"")
    assert key(local1.recv(timeout=LIVENESS_S)) == (0x80, False, b"")  # 0x100 never went on the bus


def test_a_local_batch_receive_takes_every_queued_frame_in_order_and_loses_none(
    hub: SocketcandHub, parts: Participants
) -> None:
    """recv_batch (what the emulator's loop reads with) while a client's frames keep coming through the
    hub's thread: every frame once, in bus order; an empty wait gives an empty batch; after stop it fails."""
    a = parts.client()
    local = parts.local("emulator")
    n = 600
    sender = threading.Thread(
        target=lambda: [a.send(frame(0x100 + i % 0x600, i.to_bytes(2, "little"))) for i in range(n)]
    )
    sender.start()
    got: list[int] = []
    deadline = time.monotonic() + LIVENESS_S
    while len(got) < n and time.monotonic() < deadline:
        got += [int.from_bytes(m.data, "little") for m in local.recv_batch(0.05)]
    sender.join()
    assert got == list(range(n))
    assert local.recv_batch(0.01) == []
    other = parts.local("other")
    other.send_batch([frame(0x181 + i) for i in range(20)])  # queued at once: taken in one call
    assert [m.arbitration_id for m in local.recv_batch(LIVENESS_S)] == [0x181 + i for i in range(20)]
    hub.stop()
    with pytest.raises(can.CanOperationError):
        local.recv_batch(0.01)


def test_clients_joining_a_busy_bus_complete_the_handshake(hub: SocketcandHub, parts: Participants) -> None:
    """Frames never share a read with a handshake reply, however busy the bus is when a client joins."""
    bus_order: list[bytes] = []
    hub.add_observer(lambda m: bus_order.append(bytes(m.data)))
    flood = parts.local("flood")
    stop = threading.Event()

    def run_flood() -> None:
        seq = 0
        while not stop.is_set():
            flood.send(frame(0x181, seq.to_bytes(4, "big")))
            seq += 1
            if seq % 20 == 0:
                time.sleep(0)

    sender = threading.Thread(target=run_flood)
    sender.start()
    try:
        wait_until(lambda: len(bus_order) > 100, "the bus is busy")
        joined = [parts.client(f"can{i}") for i in range(4)]  # raises if a reply came with a frame
    finally:
        stop.set()
        sender.join()
    flood.send(frame(0x181, b"last"))  # so that every client has a frame after it joined
    for c in joined:
        first = c.recv(timeout=LIVENESS_S)
        assert first is not None
        later = bus_order[bus_order.index(bytes(first.data)) + 1 :]
        # From the frame it joined at, a client has every later frame, in bus order.
        assert [bytes(m.data) for m in recv_n(c, len(later))] == later


def test_echo_is_answered_in_raw_mode(parts: Participants) -> None:
    sock = parts.raw()
    sock.sendall(b"< echo >")
    read_exactly(sock, b"< echo >")


def test_malformed_input_is_dropped_and_valid_frames_still_flow(hub: SocketcandHub, parts: Participants) -> None:
    local = parts.local("nodes")
    early = parts.raw(handshake=False)
    early.sendall(b"< send 123 0 >")  # before < open >: not on the bus yet
    early.sendall(b"\xff" * 100_000)  # one run of garbage, in any number of reads
    sock = parts.raw()
    wait_until(lambda: hub.stats().bytes_in == 14 + 100_000 + 13 + 11, "the hub read the handshakes")
    bytes_in = hub.stats().bytes_in

    def send(data: bytes) -> None:
        nonlocal bytes_in
        sock.sendall(data)
        bytes_in += len(data)

    bad = [
        b"\x00\xfe garbage ",  # bytes outside any < ... >
        b"< send 12G 1 00 >",  # id is not hex
        b"< send 123 2 01 >",  # LEN says 2, one byte given
        b"< send 800 0 >",  # 3 digits: standard, over 0x7FF
        b"< send 20000000 0 >",  # extended, over 0x1FFFFFFF
        b"< send 123456789 0 >",  # 9 digits
        b"< send 123 9 1 2 3 4 5 6 7 8 9 >",  # more than 8 bytes
        b"< send 123 1 100 >",  # byte over 0xFF
        b"< send 123 1 0x1 >",  # python-style hex is not socketcand's
        b"< send 1\xe93 0 >",  # not ASCII
        b"< send 123 >",  # no LEN
        b"<>",  # empty
        b"< frobnicate 1 2 >",  # unknown command
        b"< open can1 >",  # already open
        b"< send 123 1 ff",  # never closed: the next '<' starts over
        b"<" + b"A" * 2000 + b">",  # far longer than any command
    ]
    valid = [frame(0x300 + i, bytes([i]) * (i % 9)) for i in range(len(bad))]
    for b, v in zip(bad, valid, strict=True):
        send(b + f"< send {v.arbitration_id:03X} {v.dlc} {' '.join(f'{x:x}' for x in v.data)} >".encode())
    expected = [key(v) for v in valid]

    # Many messages in one segment.
    burst = [frame(0x400 + i, bytes([i, 0xAB])) for i in range(100)]
    send(b"".join(f"< send {m.arbitration_id:X} 2 {m.data[0]:X} AB >".encode() for m in burst))
    expected += [key(m) for m in burst]

    # One message trickled in a byte at a time, each byte read by the hub on its own.
    def read_all() -> bool:
        return hub.stats().bytes_in == bytes_in

    for byte in b"< send 1ABCDEF0 3 a B 0c >":
        send(bytes([byte]))
        wait_until(read_all, "the hub read the byte")
    expected.append((0x1ABCDEF0, True, b"\x0a\x0b\x0c"))

    assert [key(m) for m in recv_n(local, len(expected))] == expected
    stats = hub.stats()
    assert stats.malformed == len(bad) + 2  # + the send before open and the garbage run
    assert stats.frames == len(expected)

    client = parts.client()  # the hub still serves new clients, both ways
    client.send(frame(0x500, b"\x01"))
    assert key(local.recv(timeout=LIVENESS_S)) == (0x500, False, b"\x01")
    local.send(frame(0x501))
    assert key(client.recv(timeout=LIVENESS_S)) == (0x501, False, b"")


def test_a_disconnecting_client_does_not_disturb_the_others(hub: SocketcandHub, parts: Participants) -> None:
    a = parts.client()
    b = parts.client()
    local = parts.local("nodes")
    leaving = can.Bus(interface=parts.interface, host="127.0.0.1", port=hub.port, channel="can0")
    resetting = parts.raw()
    resetting.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    wait_until(lambda: hub.stats().clients == 4, "four clients connected")

    local.send(frame(0x100, b"\x01"))
    leaving.shutdown()  # a clean close, with a frame for it maybe still queued in the hub
    resetting.close()  # linger 0: the peer resets the connection
    for i in range(50):  # frames the hub may still try to write to the leaving ones
        local.send(frame(0x101, bytes([i])))
    wait_until(lambda: hub.stats().clients == 2, "the leaving clients removed")

    a.send(frame(0x102, b"\x02"))
    assert [key(m) for m in recv_n(a, 51)] == [key(frame(0x100, b"\x01"))] + [
        key(frame(0x101, bytes([i]))) for i in range(50)
    ]
    assert [key(m) for m in recv_n(b, 52)][-1] == (0x102, False, b"\x02")
    assert key(local.recv(timeout=LIVENESS_S)) == (0x102, False, b"\x02")
    assert hub.stats().dropped_clients == 0


def test_a_client_that_does_not_read_is_dropped_and_the_others_continue(client_interface: str) -> None:
    with SocketcandHub(port=0, max_client_backlog_bytes=64_000) as hub:
        p = Participants(hub, client_interface)
        try:
            stuck = p.raw(rcvbuf=4096)
            stuck.sendall(b"< echo >")  # input ends the handshake hold: frames flow to it from now on
            read_exactly(stuck, b"< echo >")
            reader = p.client()
            local = p.local("rx")
            tx = p.local("tx")
            batch = 200
            sent = 0
            while hub.stats().dropped_clients == 0:
                assert sent < 2_000_000, "the stuck client was never dropped"
                msgs = [frame(0x180 + i % 8, (sent + i).to_bytes(8, "little")) for i in range(batch)]
                for m in msgs:
                    tx.send(m)
                sent += batch
                want = [key(m) for m in msgs]
                assert [key(m) for m in recv_n(reader, batch)] == want
                assert [key(m) for m in recv_n(local, batch)] == want
            wait_until(lambda: hub.stats().clients == 1, "the stuck client closed")
            tx.send(frame(0x80))
            assert key(reader.recv(timeout=LIVENESS_S)) == (0x80, False, b"")
            assert key(local.recv(timeout=LIVENESS_S)) == (0x80, False, b"")
            with contextlib.suppress(ConnectionResetError):  # else EOF after the bytes in flight
                while stuck.recv(65536):
                    pass
            assert hub.stats().dropped_clients == 1
        finally:
            p.close()


def test_stop_is_clean(client_interface: str) -> None:
    gc.collect()
    fds_before = set(os.listdir("/proc/self/fd"))
    threads_before = set(threading.enumerate())
    hub = SocketcandHub(port=0)
    hub.start()
    port = hub.port
    p = Participants(hub, client_interface)
    client = p.client()
    local = p.local("nodes")
    half = p.raw(handshake=False)  # still in the handshake
    local.send(frame(0x80))
    assert key(client.recv(timeout=LIVENESS_S)) == (0x80, False, b"")

    hub.stop()
    assert set(threading.enumerate()) <= threads_before
    half.settimeout(LIVENESS_S)
    assert half.recv(100) == b""  # the hub closed its end
    with pytest.raises(can.CanOperationError):
        local.send(frame(0x80))
    with pytest.raises(can.CanOperationError):
        local.recv(timeout=LIVENESS_S)
    with pytest.raises(ConnectionRefusedError), socket.create_connection(("127.0.0.1", port)):
        pass
    with pytest.raises(RuntimeError):
        hub.attach("late")
    hub.stop()  # idempotent
    p.close()
    gc.collect()
    assert set(os.listdir("/proc/self/fd")) <= fds_before


class Pump:
    """The one local participant of a hub without an I/O thread, receiving in a thread as the emulator's loop
    does: that receive is what serves the hub's sockets."""

    def __init__(self, bus: HubBus) -> None:
        self.bus = bus
        self.got: list[Key] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="participant")
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if (msg := self.bus.recv(timeout=0.01)) is not None:
                self.got.append(key(msg))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=LIVENESS_S)


def test_a_hub_without_an_io_thread_is_served_by_its_participants_receive(client_interface: str) -> None:
    gc.collect()
    fds_before = set(os.listdir("/proc/self/fd"))
    threads_before = set(threading.enumerate())
    hub = SocketcandHub(port=0, io_thread=False)
    hub.start()
    assert set(threading.enumerate()) == threads_before  # no thread of its own
    order: list[Key] = []
    hub.add_observer(lambda m: order.append(key(m)))
    p = Participants(hub, client_interface)
    local = p.local("emulator")
    with pytest.raises(RuntimeError, match="one local participant"):
        hub.attach("second")
    pump = Pump(local)
    try:
        a, b = p.client(), p.client()  # their handshakes complete: the participant's receive serves them
        for i in range(5):
            a.send(frame(0x100 + i, bytes([i])))
            b.send(frame(0x200 + i, bytes([i, i])))
        local.send_batch([frame(0x300 + i) for i in range(3)])  # from another thread than the one receiving
        got_a = [key(m) for m in recv_n(a, 8)]
        got_b = [key(m) for m in recv_n(b, 8)]
        wait_until(lambda: len(pump.got) == 10, "the participant received both clients' frames")
    finally:
        pump.stop()
    assert len(order) == 13
    assert got_a == [k for k in order if not 0x100 <= k[0] < 0x200]
    assert got_b == [k for k in order if not 0x200 <= k[0] < 0x300]
    assert pump.got == [k for k in order if k[0] < 0x300]
    hub.stop()  # the participant stopped receiving: stop closes the sockets here
    with pytest.raises(can.CanOperationError):
        local.recv(timeout=LIVENESS_S)
    p.close()
    gc.collect()
    assert set(threading.enumerate()) <= threads_before
    assert set(os.listdir("/proc/self/fd")) <= fds_before


def test_without_an_io_thread_a_client_is_served_only_while_the_participant_receives() -> None:
    with SocketcandHub(port=0, io_thread=False) as hub:
        p = Participants(hub)
        local = p.local("emulator")
        sock = socket.create_connection(("127.0.0.1", hub.port))
        try:
            sock.settimeout(0.2)  # nothing can come: no thread runs the hub while nobody receives
            with pytest.raises(TimeoutError):
                sock.recv(100)
            assert local.recv(timeout=0.05) is None  # one receive: accepted, greeted
            sock.settimeout(LIVENESS_S)
            read_exactly(sock, b"< hi >")
        finally:
            sock.close()
            p.close()


# ---------------------------------------------------------------------------------------------------- parsing

#: pieces of a client's input: what the fast path takes (youbot_hub's lines, whitespace), and what it leaves to
#: the general parser (python-can's socketcand lines, every kind of bad input, whitespace to str but not to bytes)
_SENDS = [
    *(HubBusClient._line(frame(cob, bytes(range(n)))) for cob, n in ((0x080, 0), (0x201, 8), (0x7FF, 3))),
    "< send 201 8 0F 00 E8 03 00 00 00 00 >",  # upper-case digits
    " ",
    "\r\n\t",
]
_OTHERS = [
    "< send 123 2 f 1a >",  # python-can's 1-digit byte
    "< send 1ABCDEF0 1 ab >",  # extended
    "< send 123 2 01 >",  # LEN does not match
    "< send 800 0  >",  # over 0x7FF
    "< send 123 9 00 00 00 00 00 00 00 00 00 >",  # LEN over 8
    "< send 123 1 00>",  # no space before '>': general parser only
    "< echo >",
    "< frobnicate >",
    "<>",
    "< send 123 1 ff",  # never closed
    "garbage",
    "\x85",  # whitespace to str, not to bytes.isspace
    "\xa0",
    "\xe9",
]


def _observed_parse(buf_reads: list[bytes], parse: str) -> tuple[list[Key], int, bytes, bool]:
    """What one parse method puts on the bus for these reads, with the hub's malformed count, the client's
    unparsed tail and its bad-run flag after the last read."""
    got: list[Key] = []
    hub = SocketcandHub(port=0)
    hub.add_observer(lambda m: got.append(key(m)))
    a, b = socket.socketpair()
    try:
        client = hub_module._Client(a, "test")
        client.state = hub_module._RAW
        for data in buf_reads:
            getattr(hub, parse)(client, client.inbuf + data if client.inbuf else data)  # as _read does
        return got, hub.stats().malformed, client.inbuf, client.bad_run
    finally:
        a.close()
        b.close()


def test_the_fast_path_for_a_burst_of_sends_puts_on_the_bus_what_the_general_parser_does() -> None:
    rng = random.Random(15)
    fast_taken = 0
    for _ in range(3000):
        text = "".join(rng.choice(_SENDS if rng.random() < 0.8 else _OTHERS) for _ in range(rng.randint(1, 8)))
        raw = text.encode("latin-1")
        cut = sorted(rng.sample(range(len(raw) + 1), rng.randint(0, 2)))
        reads = [raw[i:j] for i, j in zip([0, *cut], [*cut, len(raw)], strict=True) if j > i]
        fast_taken += any(parse_sends(r) is not None for r in reads)
        assert _observed_parse(reads, "_parse") == _observed_parse(reads, "_parse_messages"), reads
    assert fast_taken > 100  # the comparison covered the fast path, not only the fallback


def test_a_cycle_of_master_frames_takes_the_fast_path_and_anything_else_does_not() -> None:
    cycle = [frame(0x080), *(frame(0x200 + n, bytes([n, 0, 0xE8, 3, 0, 0, 0, 0])) for n in range(1, 10))]
    text = "".join(HubBusClient._line(m) for m in cycle).encode()
    assert parse_sends(text) == [(m.arbitration_id, False, bytes(m.data)) for m in cycle]
    assert parse_sends(text + b" \r\n") is not None
    for other in (text[:-1], text + b"< echo >", text + b"\xa0", b"< send 1ABCDEF0 1 ab >", b"< send 123 2 01 >"):
        assert parse_sends(other) is None, other
