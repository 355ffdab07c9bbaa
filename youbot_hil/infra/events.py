"""Events on ``…/event`` (or ``…/sim/event``): one builder and one publisher for every process.

The daemon, the recorder and the emulator each announce what happens to them (transitions,
faults, rejected inputs, injected faults) as ``Event`` messages with a per-source sequence number
(so a missing one shows in a recording), mirrored as a structured log line. Events are reliable
and express: a consumer may decide something on them, so they never wait behind telemetry, and
``close`` waits for the last ones to leave before the session may be closed.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import structlog
import zenoh

from youbot_hil.infra.zenoh_session import json_encoding
from youbot_hil.protocol.messages import Event, EventKind

Sink = Callable[[bytes], None]
_LEVEL = {"fault": "error", "rejected": "warning", "warning": "warning"}
LINGER_S = 0.3  #: after the last event, how long a closing publisher keeps its session's link busy
LIMIT_BURST = 10  #: limited events per class published at once...
LIMIT_RATE = 10.0  #: ... and per second after that; the others are summed up
SUMMARY_S = 1.0  #: how often summed-up events are published


def event_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for events: reliable (congestion control BLOCK), high priority, express."""
    return session.declare_publisher(
        key,
        encoding=json_encoding("Event"),
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.DATA_HIGH,
        express=True,
    )


class EventLog:
    """Numbers, builds, logs and hands on the events of one source."""

    def __init__(self, sink: Sink, source: str, logger: Any = None, clock: Callable[[], float] = time.time) -> None:
        self._sink = sink
        self.source = source
        self._log = logger if logger is not None else structlog.get_logger(f"youbot_hil.{source}")
        self._clock = clock
        self.seq = 0  #: the last sequence number used

    def put(
        self,
        kind: EventKind,
        message: str,
        reason: str | None = None,
        detail: dict[str, Any] | None = None,
        lifecycle: str | None = None,
        previous: str | None = None,
    ) -> Event:
        """Publish one event (and log it); returns it."""
        self.seq += 1
        ev = Event.model_validate(
            {
                "stamp": self._clock(),
                "seq": self.seq,
                "kind": kind,
                "message": message,
                "source": self.source,
                "lifecycle": lifecycle,
                "previous": previous,
                "reason": reason,
                "detail": detail or {},
            }
        )
        getattr(self._log, _LEVEL.get(kind, "info"))(message, event_kind=kind, reason=reason, detail=detail or None)
        self._sink(ev.model_dump_json().encode())
        return ev


class TokenBucket:
    """``burst`` at once, ``rate`` a second after that."""

    def __init__(self, now: float, burst: float = LIMIT_BURST, rate: float = LIMIT_RATE) -> None:
        self.burst, self.rate = burst, rate
        self.tokens = burst
        self.last = now

    def take(self, now: float) -> bool:
        """One token if there is one."""
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class LimitedEvents:
    """Events that an outside sender causes (rejections), limited per class, so that a flood never
    makes a process publish and log once per message: over its class's bucket, an event is summed
    up by its reason, and ``flush`` publishes one summary per class and second."""

    def __init__(self, events: EventLog) -> None:
        self.events = events
        self._buckets: dict[str, TokenBucket] = {}
        self._summed: dict[str, Counter[str]] = {}
        self._summary_at = -1e18
        self.summed = 0  #: events reported in summaries, not one by one

    def put(
        self, cls: str, now: float, kind: EventKind, message: str, reason: str, detail: dict[str, Any], tally: str = ""
    ) -> None:
        """One event of class cls, or a count towards its summary (under ``tally``, else the reason's head)."""
        bucket = self._buckets.get(cls)
        if bucket is None:
            bucket = self._buckets[cls] = TokenBucket(now)
        if bucket.take(now):
            self.events.put(kind, message, reason=reason, detail=detail)
            return
        self.count(cls, (tally or reason).split(":", 1)[0][:80])

    def count(self, cls: str, reason: str) -> None:
        """One event of class cls summed up without an event of its own."""
        self._summed.setdefault(cls, Counter())[reason] += 1
        self.summed += 1

    def flush(self, now: float, kind: EventKind = "rejected") -> None:
        """The summaries that are due: one per class, with the reasons counted."""
        if not self._summed or now - self._summary_at < SUMMARY_S:
            return
        self._summary_at = now
        for cls, reasons in self._summed.items():
            n = sum(reasons.values())
            self.events.put(
                kind,
                f"{n} more on …/{cls} (over {LIMIT_RATE:g} events/s)",
                reason="too many rejections",
                detail={"count": n, "key_class": cls, "reasons": dict(reasons.most_common(10))},
            )
        self._summed.clear()


def wait_for_event(
    events: zenoh.Subscriber[Any], match: Callable[[dict[str, Any]], bool], timeout_s: float
) -> dict[str, Any] | None:
    """The first event (JSON) from the events subscriber that matches, or None after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sample = events.try_recv()
        if sample is None:
            time.sleep(0.005)
            continue
        ev: dict[str, Any] = json.loads(sample.payload.to_bytes())
        if match(ev):
            return ev
    return None
