"""An in-process participant of the emulator's bus: a python-can bus whose frames go through the hub.

The emulator's own nodes attach this way, so they see every frame of the TCP clients and theirs
reach every client, in one global order, without a socket of their own.
"""

from __future__ import annotations

import queue
from collections.abc import Callable

import can

Send = Callable[["HubBus", can.Message], None]
Detach = Callable[["HubBus"], None]


class HubBus(can.BusABC):
    """An in-process participant of the socketcand hub; make it with ``SocketcandHub.attach``.

    Thread-safe. It receives every frame that the other participants send, never its own.
    Received messages are shared with the other local participants and observers: treat them as read-only.
    Its receive queue is unbounded: a participant must keep reading.
    """

    def __init__(self, send: Send, detach: Detach, channel_info: str, name: str) -> None:
        self._send = send
        self._detach = detach
        # queue.Queue, not SimpleQueue: in CPython 3.11 SimpleQueue.get(timeout=...) can block for
        # ever when a signal lands near the end of its timeout, and firmware-sim stops on SIGTERM
        self._queue: queue.Queue[can.Message | None] = queue.Queue()
        self.channel_info = channel_info
        super().__init__(channel=name)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put ``msg`` on the bus (``timeout`` is ignored: sending never blocks on a slow reader)."""
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        self._send(self, msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        try:
            msg = self._queue.get(timeout=timeout)
        except queue.Empty:
            return None, False
        if msg is None:  # detached: keep the marker for later calls
            self._queue.put(None)
            raise can.CanOperationError(f"{self.channel_info} is detached from the hub")
        return msg, False

    def deliver(self, msg: can.Message) -> None:
        """A frame another participant put on the bus."""
        self._queue.put(msg)

    def detached_by_hub(self) -> None:
        """The hub stopped: every later receive fails."""
        self._queue.put(None)

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self._detach(self)
        self._queue.put(None)
