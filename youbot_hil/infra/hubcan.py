"""A python-can interface for the emulator's socketcand hub: ``can.Bus(interface="youbot_hub", ...)``.

Registered through python-can's own plugin entry point (group ``can.interface`` in pyproject.toml),
so a bus is still opened by configuration (infra/canbus.py) and everything above sees a can.BusABC.
It speaks the socketcand raw-mode protocol like python-can's ``socketcand`` client, and differs where
that client costs the daemon its CPU on loopback:

- receive: one ``recv`` of up to 64 KiB takes every frame the hub wrote (python-can's reads 1024 bytes
  and re-scans a str buffer per frame); a read is tried before waiting, so a burst costs no ``select``;
  one ``findall`` parses the whole read; :meth:`recv_batch` hands over every frame of a read at once
  (BusABC.recv's bookkeeping and a Python call per frame were most of a cycle's receive cost);
- send: :meth:`send_batch` puts a cycle's frames in one TCP write (python-can's sends one write per
  frame); :meth:`send` is one write, as before; data bytes are written by ``bytes.hex`` (two digits
  each, which socketcand and the hub read as python-can's one-or-two);
- TCP_NODELAY is on by default (``nodelay=False`` turns it off, for the bus-path bench).

Only classic CAN data frames; a frame line it cannot parse is dropped and counted (``bad_lines``).
"""

from __future__ import annotations

import errno
import re
import select
import socket
from collections import deque
from collections.abc import Iterable
from typing import Any, Final

import can

_RECV: Final = 65536
_MAX_PENDING: Final = 4096  #: bytes of an unterminated message kept before the buffer is dropped
#: ``< frame ID SECONDS.USECONDS DATAHEX >`` as the hub writes it (hex data of an even length, maybe empty).
#: A str pattern over the read decoded as latin-1 (one byte, one character: never fails, and garbage never
#: matches the ASCII classes): findall on str with float() and bytearray.fromhex() per frame takes about half
#: the time of finditer on bytes with unhexlify (and python-can's copy of the bytes into a bytearray)
_FRAME: Final = re.compile(r"< frame ([0-9A-Fa-f]{1,8}) ([0-9]+\.[0-9]+) ((?:[0-9A-Fa-f]{2}){0,8}) ?>")
_SEND_STD: Final = "< send %03X %X %s >"
_SEND_EXT: Final = "< send %08X %X %s >"


class HubBus(can.BusABC):
    """One TCP connection to a socketcand server (the emulator's hub), in raw mode."""

    def __init__(
        self,
        channel: str = "can0",
        host: str = "127.0.0.1",
        port: int = 29536,
        nodelay: bool = True,
        connect_timeout: float = 1.0,
        can_filters: can.typechecking.CanFilters | None = None,
        **kwargs: Any,
    ) -> None:
        self.channel = channel
        self.channel_info = f"youbot_hub {channel}@{host}:{port}"
        self.bad_lines = 0
        self._rx: deque[can.Message] = deque()
        self._buf = b""
        self._sock = socket.create_connection((host, port), timeout=connect_timeout)
        try:
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1 if nodelay else 0)
            self._handshake(channel, connect_timeout)
        except BaseException:
            self._sock.close()
            raise
        self._sock.settimeout(None)
        self._fd = self._sock.fileno()
        self._fds = (self._fd,)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    # ------------------------------------------------------------------ handshake

    def _expect(self, want: bytes) -> None:
        """Read up to the next ``< ... >`` and require it to be ``want``; the rest stays buffered."""
        while (end := self._buf.find(b">")) < 0:
            chunk = self._sock.recv(_RECV)
            if not chunk:
                raise can.CanInitializationError(f"{self.channel_info}: closed during the handshake")
            self._buf += chunk
        got, self._buf = self._buf[: end + 1].strip(), self._buf[end + 1 :]
        if got != want:
            raise can.CanInitializationError(f"{self.channel_info}: expected {want!r}, got {got!r}")

    def _handshake(self, channel: str, timeout: float) -> None:
        self._sock.settimeout(timeout)
        self._expect(b"< hi >")
        self._sock.sendall(f"< open {channel} >".encode("ascii"))
        self._expect(b"< ok >")
        self._sock.sendall(b"< rawmode >")
        self._expect(b"< ok >")  # frames that came with it stay in the buffer

    # ------------------------------------------------------------------ receive

    def _parse(self, data: bytes) -> None:
        buf = self._buf + data if self._buf else data
        end = buf.rfind(b">") + 1  # complete messages end here; the rest waits for the next read
        channel = self.channel
        Message = can.Message
        fromhex = bytearray.fromhex
        # positional arguments (timestamp, id, extended, remote, error, channel, dlc, data): python-can's
        # keyword parsing per frame cost as much as the rest of the constructor
        frames = [
            Message(float(ts), int(ident, 16), len(ident) != 3, False, False, channel, None, fromhex(data))
            for ident, ts, data in _FRAME.findall(buf[:end].decode("latin-1"))
        ]
        self._rx.extend(frames)
        n = len(frames)
        if n != buf.count(b"<", 0, end):  # something that is not a frame: an echo reply, or garbage
            self.bad_lines += buf.count(b"<", 0, end) - n - buf.count(b"< echo >", 0, end)
        rest = buf[end:]
        if len(rest) > _MAX_PENDING:
            self.bad_lines += 1
            rest = b""
        self._buf = rest

    def _read(self, flags: int) -> bool:
        """One recv; True if it got bytes, False if none were there (non-blocking)."""
        try:
            data = self._sock.recv(_RECV, flags)
        except BlockingIOError:
            return False
        except OSError as err:
            if err.errno == errno.EAGAIN:
                return False
            raise can.CanOperationError(f"{self.channel_info}: receive failed: {err}") from err
        if not data:
            raise can.CanOperationError(f"{self.channel_info}: the hub closed the connection") from (
                ConnectionResetError(errno.ECONNRESET, "closed by the hub")
            )
        self._parse(data)
        return True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """A frame already read comes without BusABC.recv's bookkeeping (when no filters are set)."""
        if self._rx and self._filters is None:
            return self._rx.popleft()
        return super().recv(timeout)

    def recv_batch(self, timeout: float | None = None) -> list[can.Message]:
        """Every frame already read, else those of the next read within ``timeout`` (empty: none came).

        In bus order, filtered as :meth:`recv` filters. What canbus.batch_receiver uses on this bus: a
        cycle's 20 TPDOs come in one or two reads, and one call per read instead of one per frame
        spares the master's loop BusABC.recv's bookkeeping and a Python call per frame.
        """
        rx = self._rx
        if not rx:
            self._fill(timeout)
        out = list(rx)
        rx.clear()
        if self._filters is not None:
            out = [m for m in out if self._matches_filters(m)]
        return out

    def _fill(self, timeout: float | None) -> None:
        """Read once if bytes are there, else wait up to ``timeout`` for them and read (rx may stay empty)."""
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        # a burst already in the socket costs no poll
        if (self._read(socket.MSG_DONTWAIT) and self._rx) or (timeout is not None and timeout <= 0.0):
            return
        try:
            # select, not poll: poll's timeout is in whole milliseconds (rounded up), and the loop serves the
            # bus up to a guard before the next cycle: 0.3 ms left must not become 1 ms
            ready, _, _ = select.select(self._fds, (), (), timeout)
        except OSError as err:
            raise can.CanOperationError(f"{self.channel_info}: receive failed: {err}") from err
        if ready:
            self._read(socket.MSG_DONTWAIT)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        rx = self._rx
        if not rx:
            self._fill(timeout)
        return (rx.popleft() if rx else None), False

    # ------------------------------------------------------------------ send

    @staticmethod
    def _line(msg: can.Message) -> str:
        if msg.is_fd or msg.is_remote_frame or msg.is_error_frame:
            raise can.CanOperationError("the socketcand hub carries only classic CAN data frames")
        data = msg.data
        # one C call for the data bytes ("0f 00 e8 03"), where a %x per byte was most of a frame's cost
        return (_SEND_EXT if msg.is_extended_id else _SEND_STD) % (msg.arbitration_id, len(data), data.hex(" "))

    def _write(self, text: str) -> None:
        try:
            self._sock.sendall(text.encode("ascii"))
        except OSError as err:
            raise can.CanOperationError(f"{self.channel_info}: send failed: {err}") from err

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """One frame, one TCP write (``timeout`` is ignored, as python-can's socketcand client does)."""
        self._write(self._line(msg))

    def send_batch(self, msgs: Iterable[can.Message]) -> None:
        """Several frames in one TCP write, in order (the hub puts them on the bus one after another)."""
        self._write("".join([self._line(m) for m in msgs]))

    def fileno(self) -> int:
        return self._fd

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self._sock.close()
