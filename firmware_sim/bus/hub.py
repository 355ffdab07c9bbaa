"""A CAN bus served as a socketcand hub on loopback TCP, for machines whose kernel has no SocketCAN.

The emulator's own CANopen nodes attach in-process (:meth:`SocketcandHub.attach`); the controller, the
recorder and the tools connect with the project's python-can interface ``youbot_hub``
(youbot_hil/infra/hubcan.py) or python-can's own ``socketcand`` interface. Every frame that any
participant sends reaches every other participant, in one global order, as on a real bus.

Only the part of the socketcand protocol that python-can's client uses is served: ``< hi >``,
``< open CHANNEL >`` (every channel name joins the one bus), ``< rawmode >``, ``< send ... >``,
``< frame ... >`` and ``< echo >``. All sockets are multiplexed with :mod:`selectors`, either by
the hub's own I/O thread or (``io_thread=False``) by its one local participant, inside that
participant's ``recv``: then the emulator's loop is the hub's loop, one thread and no GIL hand-over
between two threads at every burst. A local participant's frames are written by the sending thread
itself (``flush_in_sender``).
"""

from __future__ import annotations

import binascii
import contextlib
import dataclasses
import selectors
import socket
import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Final, Self

import can
import structlog

from firmware_sim.bus.hub_bus import HubBus
from firmware_sim.bus.socketcand import (
    ECHO,
    EXT_ID_MAX,
    FRAME_EXT,
    FRAME_STD,
    HI,
    MAX_DATA,
    MAX_MESSAGE,
    OK,
    STD_ID_MAX,
    Frame,
    parse_send,
    parse_sends,
)

__all__ = ["HubStats", "SocketcandHub"]

_log = structlog.get_logger(__name__)

_RECV_SIZE: Final = 65536
#: Malformed messages logged in full per client before the log is thinned to every 1000th.
_LOG_MALFORMED_FIRST: Final = 10
_EXCERPT: Final = 60

# Client protocol states, as in socketcand: greeted, bus opened (BCM mode), raw mode (on the bus).
_NO_BUS: Final = 0
_BCM: Final = 1
_RAW: Final = 2

_READ: Final = selectors.EVENT_READ
_WRITE: Final = selectors.EVENT_WRITE


@dataclasses.dataclass(frozen=True, slots=True)
class HubStats:
    """Counters since :meth:`SocketcandHub.start`."""

    clients: int  #: TCP clients connected now
    frames: int  #: frames put on the bus, by all participants
    bytes_in: int  #: bytes read from TCP clients
    bytes_out: int  #: bytes written to TCP clients
    malformed: int  #: client messages dropped as malformed or unknown
    dropped_clients: int  #: clients the hub disconnected (output backlog over the limit)


@dataclasses.dataclass(slots=True)
class _Counts:
    """The running counters that :meth:`SocketcandHub.stats` snapshots: a HubStats but its ``clients``."""

    frames: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    malformed: int = 0
    dropped_clients: int = 0


class _Client:
    """One TCP connection. ``outbuf`` is shared with sending threads under the hub lock."""

    __slots__ = (
        "bad_run",
        "close_reason",
        "ctrl",
        "dropped",
        "inbuf",
        "malformed",
        "outbuf",
        "peer",
        "quiet_until",
        "release_on_input",
        "sock",
        "state",
        "want_write",
        "writable",
    )

    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.peer = peer
        self.state = _NO_BUS
        self.inbuf = b""  # the unparsed tail of the input: a message split across reads
        self.bad_run = False  # inside a run of bad bytes that was already counted once
        self.ctrl = bytearray()  # handshake replies: always written before, never with, frames
        self.outbuf = bytearray()  # frames and echo replies, in bus order
        self.quiet_until = 0.0  # monotonic time before which outbuf is held back; 0 = not held
        self.release_on_input = False  # the next input from the client ends the hold early
        self.want_write = False  # registered for EVENT_WRITE
        self.writable = True  # the last send was not short
        self.malformed = 0
        self.close_reason: str | None = None  # set to have the I/O thread close the connection
        self.dropped = False


class SocketcandHub:
    """A CAN bus shared by socketcand TCP clients and in-process :class:`HubBus` participants.

    ``handshake_quiet_s``: python-can's client reads each handshake reply with one ``recv`` and compares
    it exactly, and it sends nothing after ``< rawmode >`` until its constructor returns. A frame written
    right after the rawmode ``< ok >`` can reach the client's socket before that ``recv`` runs and be read
    together with the ``< ok >``, and the client then fails with "Expected '< ok >' got ...". TCP gives no
    sign of when the peer has read the ``< ok >``, so frames for a new client are queued from the moment it
    enters raw mode (nothing is lost) but written only ``handshake_quiet_s`` after the ``< ok >``, or as soon
    as the client sends anything later, which proves its constructor has returned.

    ``max_client_backlog_bytes``: the frames queued in the hub for one client (beyond what the kernel
    buffers hold); a client whose backlog passes it is disconnected, so it never blocks the bus.

    ``flush_in_sender``: a local participant's frames are written to the clients' sockets by the sending
    thread itself, right after they are on the bus (non-blocking; what a socket does not take is left
    to the I/O thread). Off, the sender wakes the I/O thread, which writes them: one more thread
    wake-up per burst, and a burst can leave in several writes while the sender is still adding to it.

    ``io_thread``: off, the hub has no thread of its own: its one local participant (``attach`` refuses
    a second) runs the hub's I/O whenever it waits in ``recv``, so TCP clients are served (accepted,
    read, their frames forwarded) only while it keeps receiving, as the emulator's loop does. A client
    that connects before that blocks in its handshake until then. :meth:`stop` then runs in the
    participant's thread, or after it stopped receiving.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 29536,
        *,
        handshake_quiet_s: float = 0.1,
        max_client_backlog_bytes: int = 4_000_000,
        flush_in_sender: bool = True,
        io_thread: bool = True,
    ) -> None:
        self.host = host
        self._io_thread = io_thread
        self.port = port
        self._flush_in_sender = flush_in_sender
        self._locals_pending = False  # a frame was delivered to a local participant, not yet woken
        self._io_needed = False  # the I/O thread has work a sender cannot do (close a dropped client)
        self._quiet_s = handshake_quiet_s
        self._max_backlog = max_client_backlog_bytes
        # _lock serialises the bus: every frame is dispatched to all participants under it, which gives
        # one global order. It also guards the client output buffers and the participant tuples.
        self._lock = threading.Lock()
        self._receivers: tuple[_Client, ...] = ()  # clients in raw mode (copy-on-write)
        self._locals: tuple[HubBus, ...] = ()
        self._observers: tuple[Callable[[can.Message], None], ...] = ()
        self._clients: list[_Client] = []  # all connections; the I/O thread's own
        self._listener: socket.socket | None = None
        self._selector: selectors.BaseSelector | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._wake_pending = False
        self._thread: threading.Thread | None = None
        self._started = False
        self._stopping = False
        self._stopped = False
        self._counts = _Counts()

    # ----------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Bind and listen (port 0 picks a free port, then read :attr:`port`), start the I/O thread."""
        if self._started:
            raise RuntimeError("SocketcandHub.start() called twice")
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((self.host, self.port))
            listener.listen(64)
            listener.setblocking(False)
        except OSError:
            listener.close()
            raise
        self.port = listener.getsockname()[1]
        wake_r, wake_w = socket.socketpair()
        wake_r.setblocking(False)
        wake_w.setblocking(False)
        selector = selectors.DefaultSelector()
        selector.register(listener, _READ)
        selector.register(wake_r, _READ)
        self._listener, self._wake_r, self._wake_w, self._selector = listener, wake_r, wake_w, selector
        self._started = True
        if self._io_thread:
            self._thread = threading.Thread(target=self._run, name=f"socketcand-hub:{self.port}", daemon=True)
            self._thread.start()
        _log.info("hub listening", host=self.host, port=self.port, io_thread=self._io_thread)

    def stop(self) -> None:
        """Close every connection and the listener, join the I/O thread, detach local participants."""
        if self._stopped:
            return
        self._stopped = True
        thread = self._thread
        if thread is not None:
            self._stopping = True
            assert self._wake_w is not None
            # Full: the thread is awake anyway. Broken pipe: it saw _stopping and closed its end already.
            with contextlib.suppress(OSError):
                self._wake_w.send(b"\0")
            thread.join()
        elif self._started:  # no thread: the participant's thread, which is here, owns the sockets
            self._stopping = True
            self._close_all()
        with self._lock:
            local_buses, self._locals = self._locals, ()
        for bus in local_buses:
            bus.detached_by_hub()
        if self._wake_w is not None:
            self._wake_w.close()
        _log.info("hub stopped", port=self.port, **dataclasses.asdict(self.stats()))

    def __enter__(self) -> Self:
        if not self._started:
            self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # ----------------------------------------------------------------- public API

    def attach(self, name: str) -> HubBus:
        """A new in-process participant; ``shutdown()`` it to detach."""
        if self._stopped:
            raise RuntimeError("hub is stopped")
        if self._locals and not self._io_thread:
            raise RuntimeError("a hub without an I/O thread has one local participant: it runs the hub's I/O")
        bus = HubBus(
            self._send_local,
            self._detach,
            f"socketcand hub {self.host}:{self.port} participant {name!r}",
            name,
            serve=None if self._io_thread else self._serve,
        )
        with self._lock:
            self._locals = (*self._locals, bus)
        return bus

    def add_observer(self, callback: Callable[[can.Message], None]) -> None:
        """Call ``callback`` once for every frame on the bus, in bus order.

        It runs in the thread that put the frame on the bus: the hub's I/O thread for a TCP client's
        frame, the caller of :meth:`HubBus.send` for a local one.
        It runs with the bus locked: keep it short, treat the message as read-only, and never call the hub
        (send, stats) from it. An exception it raises is logged and does not stop the bus.
        """
        with self._lock:
            self._observers = (*self._observers, callback)

    def stats(self) -> HubStats:
        """A consistent snapshot of the counters."""
        with self._lock:
            return HubStats(clients=len(self._clients), **dataclasses.asdict(self._counts))

    # ----------------------------------------------------------------- the bus

    def _dispatch_locked(self, frames: Sequence[Frame], source: _Client | HubBus) -> bool:
        """Put frames on the bus one after another, at one instant (one timestamp: the hub has no bit
        timing); the caller holds ``_lock``. True if a client got bytes to write.

        A batch, not a frame: a TCP receiver's lines are formatted into one block and appended to its
        buffer once (per frame, this was the emulator's costliest function), and the clock read once.
        """
        ns = time.time_ns()
        self._counts.frames += len(frames)
        queued = False
        receivers = self._receivers
        if receivers:
            sec, rem = divmod(ns, 1_000_000_000)
            usec = rem // 1000
            hexlify = binascii.hexlify
            block = b"".join(
                [
                    (FRAME_EXT if is_ext else FRAME_STD) % (arb_id, sec, usec, hexlify(data).upper())
                    for arb_id, is_ext, data in frames
                ]
            )
            limit = self._max_backlog
            for client in receivers:
                if client is not source:
                    buf = client.outbuf
                    buf += block
                    queued = True
                    if len(buf) > limit:
                        self._drop_locked(client, f"output backlog over {limit} bytes")
        local = self._locals
        # a message only for someone to receive it: the emulator is usually the one local participant, and
        # its own frames (most of the bus) need none
        if self._observers or (local and (len(local) > 1 or local[0] is not source)):
            t = ns / 1e9
            for arb_id, is_ext, data in frames:
                # positional (timestamp, id, extended, remote, error, channel, dlc, data): keyword parsing cost
                # as much as the rest of python-can's constructor
                msg = can.Message(t, arb_id, is_ext, False, False, None, None, data)
                for bus in local:
                    if bus is not source:
                        bus.deliver(msg)
                        self._locals_pending = True
                for observer in self._observers:
                    try:
                        observer(msg)
                    except Exception:
                        _log.exception("hub observer failed", observer=repr(observer))
        return queued

    def _send_local(self, bus: HubBus, msgs: Sequence[can.Message]) -> None:
        frames = []
        for msg in msgs:
            if msg.is_fd or msg.is_remote_frame or msg.is_error_frame:
                raise can.CanOperationError("socketcand hub carries only classic CAN data frames")
            arb_id: int = msg.arbitration_id
            is_ext: bool = msg.is_extended_id
            if not 0 <= arb_id <= (EXT_ID_MAX if is_ext else STD_ID_MAX):
                raise can.CanOperationError(f"CAN id {arb_id:#x} out of range")
            data = bytes(msg.data)
            if len(data) > MAX_DATA:
                raise can.CanOperationError(f"{len(data)} data bytes, at most {MAX_DATA}")
            frames.append((arb_id, is_ext, data))
        with self._lock:
            if bus not in self._locals:
                raise can.CanOperationError(f"hub participant {bus.channel_info!r} is detached")
            queued = self._dispatch_locked(frames, bus)
            self._wake_locals_locked()
            rest = queued and (not self._flush_in_sender or self._write_locked())
            if rest or self._io_needed:  # frames left to write, or a dropped client to close
                self._io_needed = False
                self._wake()

    def _wake_locals_locked(self) -> None:
        if self._locals_pending:
            self._locals_pending = False
            for b in self._locals:
                b.wake()

    def _write_locked(self) -> bool:
        """The sender's flush: write each raw-mode client's frames now; True if the I/O thread must finish."""
        rest = False
        for client in self._receivers:
            if not client.outbuf:
                continue
            if client.close_reason is not None or not client.writable or client.ctrl or client.quiet_until:
                rest = True
                continue
            try:
                sent = client.sock.send(client.outbuf)
            except BlockingIOError:
                sent = 0
            except OSError as exc:
                client.close_reason = f"send failed: {exc}"
                rest = True
                continue
            self._counts.bytes_out += sent
            del client.outbuf[:sent]
            if client.outbuf:  # the socket is full: the I/O thread waits until it is writable
                client.writable = False
                rest = True
        return rest

    def _detach(self, bus: HubBus) -> None:
        with self._lock:
            self._locals = tuple(b for b in self._locals if b is not bus)

    def _drop_locked(self, client: _Client, reason: str) -> None:
        """Take a client off the bus now; the I/O thread closes it. Caller holds ``_lock``."""
        client.close_reason = reason
        client.dropped = True
        self._io_needed = True  # the I/O thread closes it
        self._receivers = tuple(c for c in self._receivers if c is not client)

    def _wake(self) -> None:
        """Make the I/O thread run a flush soon (callable from any thread)."""
        if self._wake_pending or self._wake_w is None:
            return
        self._wake_pending = True
        with contextlib.suppress(OSError):  # full (a wake-up is pending anyway) or closed by stop()
            self._wake_w.send(b"\0")

    # ----------------------------------------------------------------- I/O turns (thread or participant)

    def _run(self) -> None:
        """The I/O thread: turns until stop()."""
        try:
            while not self._stopping:
                self._turn(self._select_timeout())
        except Exception:
            _log.exception("hub I/O thread failed")
        finally:
            self._close_all()

    def _serve(self, timeout: float | None) -> None:
        """One turn of the hub's I/O in the local participant's thread (no I/O thread): up to timeout."""
        if self._stopping:
            raise can.CanOperationError("the socketcand hub is stopped")
        held = self._select_timeout()  # a client's handshake hold ends before the caller's timeout
        if held is not None and (timeout is None or held < timeout):
            timeout = held
        self._turn(timeout)

    def _turn(self, timeout: float | None) -> None:
        """Wait up to timeout for the sockets, handle what is ready, wake local readers, write."""
        selector, listener, wake_r = self._selector, self._listener, self._wake_r
        assert selector is not None and listener is not None and wake_r is not None
        for key, mask in selector.select(timeout):
            if key.fileobj is listener:
                self._accept(listener, selector)
            elif key.fileobj is wake_r:
                try:
                    while wake_r.recv(4096):
                        pass
                except BlockingIOError:
                    pass
                # Cleared after draining: a wake-up that finds it still set has its frames
                # queued before the flush below, which sends them.
                self._wake_pending = False
            else:
                client: _Client = key.data
                if mask & _WRITE:
                    client.writable = True
                if mask & _READ and client.close_reason is None:
                    try:
                        self._read(client)
                    except Exception as exc:  # a bug must cost one client, never the bus
                        _log.exception("hub client handler failed", peer=client.peer)
                        client.close_reason = f"internal error: {exc!r}"
        if self._locals_pending:  # one wake-up for all the frames of this turn's reads
            with self._lock:
                self._wake_locals_locked()
        self._flush(selector)

    def _close_all(self) -> None:
        """Close every connection, the selector, the listener and the wake-up socket."""
        selector, listener, wake_r = self._selector, self._listener, self._wake_r
        assert selector is not None and listener is not None
        for client in list(self._clients):
            self._close(client, selector, "hub stopping")
        selector.close()
        listener.close()
        if wake_r is not None:
            wake_r.close()

    def _select_timeout(self) -> float | None:
        held = [c.quiet_until for c in self._clients if c.quiet_until]
        if not held:
            return None
        return max(0.0, min(held) - time.monotonic())

    def _accept(self, listener: socket.socket, selector: selectors.BaseSelector) -> None:
        while True:
            try:
                sock, addr = listener.accept()
            except BlockingIOError:
                return
            except OSError as exc:  # e.g. out of file descriptors: keep serving the others
                _log.error("hub accept failed", error=str(exc))
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock, f"{addr[0]}:{addr[1]}")
            client.ctrl += HI
            selector.register(sock, _READ, client)
            with self._lock:
                self._clients.append(client)
            _log.info("hub client connected", peer=client.peer)

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(_RECV_SIZE)
        except BlockingIOError:
            return
        except OSError as exc:
            client.close_reason = f"receive failed: {exc}"
            return
        if not data:
            client.close_reason = "closed by peer"
            return
        # Ack at once: python-can's client does not set TCP_NODELAY by default, and Nagle's algorithm
        # there would otherwise hold each burst's later frames until a delayed ack (up to 40 ms).
        client.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
        self._counts.bytes_in += len(data)
        if client.release_on_input:
            client.release_on_input = False
            client.quiet_until = 0.0
        self._parse(client, client.inbuf + data if client.inbuf else data)
        if client.quiet_until:
            client.release_on_input = True

    def _parse(self, client: _Client, buf: bytes) -> None:
        """Handle every complete ``< ... >`` message in ``buf``; keep an incomplete tail for later."""
        if client.state != _NO_BUS and (frames := parse_sends(buf)) is not None:
            # the common read, a client's burst of sends: on the bus under one hold of the lock
            client.bad_run = False
            client.inbuf = b""
            with self._lock:
                self._dispatch_locked(frames, client)
            return
        self._parse_messages(client, buf)

    def _parse_messages(self, client: _Client, buf: bytes) -> None:
        """Message by message, each malformed one rejected with its reason."""
        n = len(buf)
        pos = 0
        find = buf.find
        while pos < n:
            start = find(b"<", pos)
            stray_end = n if start < 0 else start
            if stray_end > pos:
                if not client.bad_run and not buf[pos:stray_end].isspace():
                    self._reject(client, "bytes outside a message", buf[pos:stray_end])
                    client.bad_run = True
                if start < 0:
                    pos = n
                    break
            client.bad_run = False
            end = find(b">", start + 1)
            reopen = find(b"<", start + 1, n if end < 0 else end)
            if reopen >= 0:
                self._reject(client, "message not closed", buf[start:reopen])
                pos = reopen
                continue
            if end < 0:
                if n - start > MAX_MESSAGE:
                    self._reject(client, "message too long", buf[start:])
                    client.bad_run = True  # its tail, up to the next '<', is not counted again
                    pos = n
                else:
                    pos = start
                break
            if end - start > MAX_MESSAGE:
                self._reject(client, "message too long", buf[start : end + 1])
            else:
                self._command(client, buf[start + 1 : end])
            pos = end + 1
        client.inbuf = buf[pos:] if pos < n else b""

    def _command(self, client: _Client, body: bytes) -> None:
        tokens = body.split()
        if not tokens:
            self._reject(client, "empty message", body)
            return
        command = tokens[0]
        if command == b"send":
            if client.state == _NO_BUS:
                self._reject(client, "send before open", body)
                return
            frame = parse_send(tokens)
            if isinstance(frame, str):
                self._reject(client, frame, body)
                return
            with self._lock:
                self._dispatch_locked((frame,), client)
        elif command == b"echo" and len(tokens) == 1:
            if client.state == _RAW:
                with self._lock:
                    client.outbuf += ECHO  # in bus order, after the frames queued before it
            else:
                client.ctrl += ECHO
        elif command == b"open" and len(tokens) == 2 and client.state == _NO_BUS:
            client.state = _BCM
            client.ctrl += OK
            _log.info("hub client opened bus", peer=client.peer, channel=tokens[1].decode("ascii", "replace"))
        elif command == b"rawmode" and len(tokens) == 1 and client.state == _BCM:
            client.state = _RAW
            client.ctrl += OK
            if self._quiet_s > 0:
                client.quiet_until = time.monotonic() + self._quiet_s
            with self._lock:
                self._receivers = (*self._receivers, client)
        else:
            self._reject(client, "unsupported command", body)

    def _reject(self, client: _Client, reason: str, raw: bytes) -> None:
        self._counts.malformed += 1
        client.malformed += 1
        if client.malformed <= _LOG_MALFORMED_FIRST or client.malformed % 1000 == 0:
            _log.warning(
                "hub dropped malformed message",
                peer=client.peer,
                reason=reason,
                message=raw[:_EXCERPT].decode("ascii", "backslashreplace"),
                count=client.malformed,
            )

    def _flush(self, selector: selectors.BaseSelector) -> None:
        """Write what each client has pending, in as few ``send`` calls as possible; close the doomed."""
        now = time.monotonic()
        doomed: list[_Client] = []
        with self._lock:
            for client in self._clients:
                if client.close_reason is None and client.writable:
                    sock = client.sock
                    try:
                        if client.ctrl:
                            sent = sock.send(client.ctrl)
                            del client.ctrl[:sent]
                            self._counts.bytes_out += sent
                        if client.quiet_until and now >= client.quiet_until:
                            client.quiet_until = 0.0
                        if client.outbuf and not client.ctrl and not client.quiet_until:
                            sent = sock.send(client.outbuf)
                            del client.outbuf[:sent]
                            self._counts.bytes_out += sent
                    except BlockingIOError:
                        pass
                    except OSError as exc:
                        client.close_reason = f"send failed: {exc}"
                if client.close_reason is not None:
                    doomed.append(client)
                    continue
                pending = bool(client.ctrl) or (bool(client.outbuf) and not client.quiet_until)
                client.writable = not pending
                if pending != client.want_write:
                    client.want_write = pending
                    selector.modify(client.sock, _READ | _WRITE if pending else _READ, client)
        for client in doomed:
            self._close(client, selector, client.close_reason or "")

    def _close(self, client: _Client, selector: selectors.BaseSelector, reason: str) -> None:
        with self._lock:
            self._clients.remove(client)
            self._receivers = tuple(c for c in self._receivers if c is not client)
            backlog = len(client.outbuf)
            if client.dropped:
                self._counts.dropped_clients += 1
        selector.unregister(client.sock)
        client.sock.close()
        if client.dropped:
            _log.warning("hub dropped client", peer=client.peer, reason=reason, backlog_bytes=backlog)
        else:
            _log.info("hub client disconnected", peer=client.peer, reason=reason)
