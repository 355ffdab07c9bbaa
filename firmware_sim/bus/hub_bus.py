"""An in-process participant of the emulator's bus: a python-can bus whose frames go through the hub.

The emulator's own nodes attach this way, so they see every frame of the TCP clients and theirs
reach every client, in one global order, without a socket of their own.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence

import can

Send = Callable[["HubBus", Sequence[can.Message]], None]
Detach = Callable[["HubBus"], None]
Serve = Callable[[float | None], None]


class HubBus(can.BusABC):
    """An in-process participant of the socketcand hub; make it with ``SocketcandHub.attach``.

    Thread-safe. It receives every frame that the other participants send, never its own.
    Received messages are shared with the other local participants and observers: treat them as read-only.
    Its receive queue is unbounded: a participant must keep reading.

    ``serve``: the hub has no I/O thread; a receive that finds the queue empty runs the hub's I/O
    (``serve(timeout)``, one turn) until a frame is queued or the timeout has passed.
    """

    def __init__(self, send: Send, detach: Detach, channel_info: str, name: str, serve: Serve | None = None) -> None:
        self._send = send
        self._detach = detach
        self._serve = serve
        # a deque and a condition, not queue.Queue: the hub appends a whole read's frames and wakes a
        # waiting reader once (wake), and a reader with frames queued takes them without a lock
        self._queue: deque[can.Message | None] = deque()
        self._cv = threading.Condition(threading.Lock())
        self._waiting = False
        self.channel_info = channel_info
        super().__init__(channel=name)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put ``msg`` on the bus (``timeout`` is ignored: sending never blocks on a slow reader)."""
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        self._send(self, (msg,))

    def send_batch(self, msgs: Sequence[can.Message]) -> None:
        """Put ``msgs`` on the bus one after another, in one turn of the hub (one write per client)."""
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        if msgs:
            self._send(self, msgs)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """A queued frame comes without BusABC.recv's bookkeeping (when no filters are set)."""
        q = self._queue
        if q and q[0] is not None and self._filters is None and not self._is_shutdown:
            try:
                return q.popleft()
            except IndexError:
                pass
        return super().recv(timeout)

    def recv_batch(self, timeout: float | None = None) -> list[can.Message]:
        """Every queued frame, else what one receive gives within ``timeout`` (empty: nothing came).

        What canbus.batch_receiver uses on this bus: the emulator takes a whole read's frames (a cycle's
        RPDOs) in one call instead of one Python call per frame.
        """
        q = self._queue
        out: list[can.Message] = []
        if self._filters is None and not self._is_shutdown:
            pop = q.popleft  # the hub appends from its thread while this one pops: a deque allows both
            while q and (msg := q[0]) is not None:
                pop()
                out.append(msg)
        if out:
            return out
        msg = self.recv(timeout)
        return [] if msg is None else [msg]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        q = self._queue
        if not q and self._serve is not None:
            deadline = None if timeout is None else time.monotonic() + timeout
            self._serve(timeout)
            while not q and (deadline is None or (timeout := deadline - time.monotonic()) > 0.0):
                self._serve(timeout)
        elif not q and (timeout is None or timeout > 0.0):
            with self._cv:
                # set before the check: a deliverer that appends after it sees _waiting and notifies
                self._waiting = True
                if not q:
                    self._cv.wait(timeout)
                self._waiting = False
        try:
            msg = q.popleft()
        except IndexError:  # empty (or another reader took the last one)
            return None, False
        if msg is None:  # detached: keep the marker for later calls
            q.appendleft(None)
            raise can.CanOperationError(f"{self.channel_info} is detached from the hub")
        return msg, False

    def deliver(self, msg: can.Message) -> None:
        """A frame another participant put on the bus; the hub calls :meth:`wake` after a batch."""
        self._queue.append(msg)

    def wake(self) -> None:
        """Wake a reader waiting in recv (after one or more deliver calls)."""
        if self._waiting:
            with self._cv:
                self._cv.notify()

    def detached_by_hub(self) -> None:
        """The hub stopped: every later receive fails."""
        self._queue.append(None)
        self.wake()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self._detach(self)
        self._queue.append(None)
        self.wake()
