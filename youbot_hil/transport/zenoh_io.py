"""The daemon's Zenoh endpoints: inbound rings it polls, outbound publishers it feeds.

Inbound setpoints and commands land in RingChannel handlers (no Python callback ever runs on
Zenoh's threads, where it would take the loop's GIL at the sender's pace, and a full ring drops
the oldest sample instead of stalling the session); each cycle the loop drains them without
blocking, through admission, at most ``max_per_cycle`` per key: the rest are dropped unread and
counted (a small command is still parsed, so that an estop in a flood acts). A payload's size is
checked before it is copied out of Zenoh. Keys below setpoint/ and cmd/ are caught too, so a
mistyped key is rejected with a reason instead of vanishing. A ring found full when drained may
have dropped samples: Zenoh does not count them, so those cycles are counted instead.
Outbound: telemetry is best-effort (congestion control DROP, with a short wait, so the loop never
blocks), events are reliable and express and are put by a thread of their own (a reliable put waits
for the slowest subscriber, which must never hold the loop), status replies are reliable. The
encoding names the pydantic model of the payload.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

from youbot_hil.infra.events import LINGER_S, event_publisher
from youbot_hil.infra.zenoh_session import json_encoding
from youbot_hil.protocol.inbound import Rejection
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import Command, Setpoint
from youbot_hil.transport.admission import ESTOP_MAX_BYTES, Admission

UNKNOWN_RING = 16
OUT_QUEUE = 4096  #: puts waiting for the sender thread; more are dropped and counted (about 2 s of telemetry)
Inbound = Command | Setpoint | Rejection


class ZenohInbound:
    """Setpoint and command subscribers with ring buffers, drained through admission."""

    def __init__(
        self, session: zenoh.Session, keys: Keys, admission: Admission, capacity: int, max_per_cycle: int
    ) -> None:
        ring = zenoh.handlers.RingChannel
        self.admission = admission
        self.max_per_cycle = max_per_cycle
        self._subs = [
            ("setpoint", capacity, session.declare_subscriber(keys.setpoint, ring(capacity))),
            ("cmd", capacity, session.declare_subscriber(keys.cmd, ring(capacity))),
            ("unknown", UNKNOWN_RING, session.declare_subscriber(f"{keys.setpoint}/*/**", ring(UNKNOWN_RING))),
            ("unknown", UNKNOWN_RING, session.declare_subscriber(f"{keys.cmd}/*/**", ring(UNKNOWN_RING))),
        ]
        self.dropped = 0  #: messages drained but not handled: over the per-cycle budget
        self.ring_full = 0  #: drains that found a ring full (Zenoh may have dropped samples then)

    def drain(self, now: float) -> list[Inbound]:
        """What arrived since the last call, admitted or rejected, at most max_per_cycle per key."""
        out: list[Inbound] = []
        adm = self.admission
        limit = adm.cfg.max_payload_bytes
        for kind, capacity, sub in self._subs:
            n = 0
            while (sample := sub.try_recv()) is not None:
                n += 1
                key = str(sample.key_expr)
                size = len(sample.payload)  # no copy: an oversized payload is never taken out of Zenoh
                over = n > self.max_per_cycle
                if kind == "unknown" or size > limit:
                    if over:
                        self.dropped += 1
                    else:
                        out.append(adm.unknown(key, size) if kind == "unknown" else adm.oversized(key, size))
                    continue
                if over and not (kind == "cmd" and size <= ESTOP_MAX_BYTES):
                    self.dropped += 1
                    continue
                payload = sample.payload.to_bytes()
                got = adm.setpoint(key, payload, now) if kind == "setpoint" else adm.command(key, payload, now)
                if over and not (isinstance(got, Command) and got.command == "estop"):
                    self.dropped += 1  # over the budget: only an estop is taken
                    continue
                out.append(got)
            if n >= capacity:
                self.ring_full += 1
        return out

    def close(self) -> None:
        """Undeclare the subscribers."""
        for _, _, sub in self._subs:
            sub.undeclare()
        self._subs = []


_STATE, _ESTIMATOR, _TIMING, _EVENT = range(4)


class _Sender:
    """A queue and the thread that empties it: the loop appends, the thread does the Zenoh calls.

    The thread starts with the first wake, after the loop has its real-time policy, so it inherits
    it: a thread of lower priority holding the GIL would otherwise stall the loop whenever the host
    preempts it.
    """

    def __init__(self, name: str, send: Callable[[Any], None]) -> None:
        self.name = name
        self._send = send
        self.queue: deque[Any] = deque()
        self._wake = threading.Event()
        self._closing = False
        self._thread: threading.Thread | None = None
        self.dropped = 0  #: items not sent: the queue was full

    def push(self, item: Any, wake: bool = True) -> None:
        """Queue one item (or count it dropped when OUT_QUEUE are waiting); wake the thread unless told
        not to (then :meth:`wake` sends it with what else is queued)."""
        if len(self.queue) >= OUT_QUEUE:
            self.dropped += 1
            return
        self.queue.append(item)
        if wake:
            self.wake()

    def wake(self) -> None:
        """Let the thread send what is queued (it starts with the first call)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
            self._thread.start()
        self._wake.set()

    def _run(self) -> None:
        queue, send = self.queue, self._send
        while True:
            self._wake.wait()
            self._wake.clear()
            while queue:
                send(queue.popleft())
            if self._closing:
                return

    def close(self, timeout: float) -> None:
        """Send what is queued, then end the thread."""
        self._closing = True
        if self._thread is None and not self.queue:
            return
        self.wake()
        if self._thread is not None:
            self._thread.join(timeout)


class ZenohOutbound:
    """Telemetry, events, the status queryable and the liveliness token; threads do the puts.

    The loop only appends to queues: a put into Zenoh can wait (a reliable one for the slowest
    subscriber, a best-effort one for room in a congested queue, both for the transport's locks while
    Zenoh routes a flood), and none of that may take time from the loop. Each queue has a thread of
    its own, so that none waits behind another: telemetry (best effort, up to drop_wait_us per put
    on a congested link, as when a flood is forwarded to the recorder), status replies (to one
    querier; behind telemetry they waited up to 50 ms under a flood), events (an event may wait for
    seconds on a stuck subscriber).
    """

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        cc, pr = zenoh.CongestionControl, zenoh.Priority
        self._pubs = (
            session.declare_publisher(
                keys.state, encoding=json_encoding("StateTelemetry"), congestion_control=cc.DROP, priority=pr.DATA
            ),
            session.declare_publisher(
                keys.estimator,
                encoding=json_encoding("EstimatorTelemetry"),
                congestion_control=cc.DROP,
                priority=pr.DATA,
            ),
            session.declare_publisher(
                keys.timing,
                encoding=json_encoding("TimingTelemetry"),
                congestion_control=cc.DROP,
                priority=pr.DATA_LOW,
            ),
            event_publisher(session, keys.event),
        )
        self._status = session.declare_queryable(keys.status, zenoh.handlers.RingChannel(16))
        self._status_encoding = json_encoding("Status")
        self._token = session.liveliness().declare_token(keys.alive)
        self._telemetry = _Sender("zenoh-telemetry", self._put_one)
        self._replies = _Sender("zenoh-status", self._reply_one)
        self._events = _Sender("zenoh-events", self._put_one)

    @property
    def events_dropped(self) -> int:
        """Events not sent: the queue was full (a subscriber stuck for seconds)."""
        return self._events.dropped

    @property
    def telemetry_dropped(self) -> int:
        """Telemetry samples not sent: the queue was full."""
        return self._telemetry.dropped

    def _put_one(self, item: tuple[int, bytes]) -> None:
        kind, payload = item
        self._pubs[kind].put(payload)

    def _reply_one(self, item: tuple[zenoh.Query, bytes]) -> None:
        query, data = item
        with query:
            query.reply(query.key_expr, data, encoding=self._status_encoding)

    def state(self, payload: bytes) -> None:
        """…/telemetry/state (sent at the next :meth:`flush`)."""
        self._telemetry.push((_STATE, payload), wake=False)

    def estimator(self, payload: bytes) -> None:
        """…/telemetry/estimator (sent at the next :meth:`flush`)."""
        self._telemetry.push((_ESTIMATOR, payload), wake=False)

    def timing(self, payload: bytes) -> None:
        """…/telemetry/timing (sent at the next :meth:`flush`)."""
        self._telemetry.push((_TIMING, payload), wake=False)

    def flush(self) -> None:
        """The cycle's telemetry is queued: wake its thread once, as the loop goes to sleep.

        Woken at each put, the thread woke up to twice a cycle, each time to wait for the GIL that the
        loop still held, and the loop paid for the wake-up (a futex) at each put.
        """
        if self._telemetry.queue:
            self._telemetry.wake()

    def event(self, payload: bytes) -> None:
        """…/event: a reliable put, which waits for the slowest subscriber."""
        self._events.push((_EVENT, payload))

    def answer_status(self, payload: Callable[[], bytes]) -> int:
        """Hand every pending status query its answer, payload() (built once, if any query is pending)."""
        n = 0
        data: bytes | None = None
        while (query := self._status.try_recv()) is not None:
            if data is None:
                data = payload()
            self._replies.push((query, data))
            n += 1
        return n

    def close(self) -> None:
        """Send what is queued, then undeclare everything (the token first: the robot is gone)."""
        for sender in (self._replies, self._telemetry, self._events):
            sender.close(LINGER_S + 2.0)
        time.sleep(LINGER_S)  # the last event leaves before the session closes
        self._token.undeclare()
        self._status.undeclare()
        for pub in reversed(self._pubs):
            pub.undeclare()
