"""What the daemon tells the world: telemetry each cycle, events, and the status queryable's answer.

Telemetry is encoded on the hot path by protocol.telemetry (decimated as configured). Events go
through one EventLog (sequence number, log line, payload). Rejections are limited per key class
(infra.events.LimitedEvents), so a sender cannot make the daemon publish and log once per
message; inputs over admission's rate limit are only counted, and summed up once a second, as
are estops beyond the first of a cycle.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from typing import Any, Protocol

from pydantic import Field

from youbot_hil.control.tracking import Note, ProbeDone, Reprobe, Started
from youbot_hil.infra.config_files import Section
from youbot_hil.infra.events import SUMMARY_S, EventLog, LimitedEvents, TokenBucket
from youbot_hil.protocol.inbound import Rejection
from youbot_hil.protocol.messages import EventKind


class TelemetryConfig(Section):
    """Which telemetry goes out how often (1 = every cycle)."""

    state_decimation: int = Field(1, ge=1, le=100_000)
    estimator_decimation: int = Field(10, ge=1, le=100_000)
    timing_decimation: int = Field(20, ge=1, le=100_000)
    status_publish_s: float = Field(1.0, gt=0.0, description="period of the published status summary")


class Outbound(Protocol):
    """Where telemetry, events and status go (ZenohOutbound, or the offline runner's memory)."""

    @property
    def events_dropped(self) -> int:
        """Events that could not be sent (a stuck subscriber)."""

    @property
    def telemetry_dropped(self) -> int:
        """Telemetry samples that could not be sent."""

    def state(self, payload: bytes) -> None: ...
    def estimator(self, payload: bytes) -> None: ...
    def timing(self, payload: bytes) -> None: ...
    def event(self, payload: bytes) -> None: ...
    def answer_status(self, payload: Callable[[], bytes]) -> int: ...
    def flush(self) -> None:
        """The cycle's telemetry is all handed over: send it (the loop's last call in a cycle)."""


def key_class(key: str) -> str:
    """The class a key's rejections are counted in: setpoint, cmd, or unknown (below them)."""
    tail = key.rsplit("/", 1)[-1]
    return tail if tail in ("setpoint", "cmd") else "unknown"


class Reporter:
    """Events with their limits, and the payload builders the loop hands to Outbound."""

    def __init__(self, outbound: Outbound, logger: Any, wall: Callable[[], float] = time.time) -> None:
        self.out = outbound
        self.events = EventLog(outbound.event, "daemon", logger, wall)
        self.limited = LimitedEvents(self.events)  # rejections over the event limit, by class
        self._rate_limited: Counter[str] = Counter()  # rate-limited inputs since the last summary
        self._estops = TokenBucket(-1e18)
        self._estops_summed = 0
        self._estop_this_cycle = False
        self._summary_at = -1e18
        self._rate_limited_total = 0

    @property
    def rejections_summed(self) -> int:
        """Rejections reported in summaries, not one by one."""
        return self.limited.summed + self._rate_limited_total

    def transition(self, old: str, new: str, reason: str, fault: bool) -> None:
        """A lifecycle transition."""
        kind: EventKind = "fault" if fault else "lifecycle"
        self.events.put(kind, f"{old} -> {new}", reason=reason, lifecycle=new, previous=old)

    def note(self, note: Note, estimator: str) -> None:
        """What the tracker noticed this cycle, as an event."""
        if isinstance(note, Started):
            detail = {"seq": note.seq, "kind": note.kind, "approach_s": note.approach_s, "duration_s": note.duration_s}
            self.events.put("info", f"setpoint {note.kind} accepted", detail=detail)
        elif isinstance(note, ProbeDone):
            detail = {"cycles": note.cycles, "estimator": estimator}
            self.events.put("info", "probe done: J_hat(0) fitted, tracking", reason="probe done", detail=detail)
        elif isinstance(note, Reprobe):
            detail = {"verdict": note.reason, "estimator": estimator}
            self.events.put(
                "warning", "estimator inconsistent: probing J_hat again, then holding", reason="reprobe", detail=detail
            )
        else:
            self.events.put("warning", "setpoint stream stopped: holding", reason="setpoint timeout")

    def rejected(self, r: Rejection, now: float) -> None:
        """A rejected input: its own event while the class is under its limit, else summed up."""
        cls = key_class(r.key)
        if r.rate_limited:  # a flood: never one event per message
            self._rate_limited[cls] += 1
            self._rate_limited_total += 1
            return
        detail = {"key": r.key, "bytes": r.size, "seq": r.seq}
        self.limited.put(cls, now, "rejected", f"rejected input on {r.key}", r.reason, detail)

    def refused(self, cls: str, message: str, reason: str, detail: dict[str, Any], now: float) -> None:
        """A valid input the lifecycle does not allow now: limited like a rejection, in its own class."""
        self.limited.put(f"{cls} refused", now, "rejected", message, reason, detail)

    def estop(self, seq: int, state: str, now: float) -> None:
        """An estop: the first of a cycle is announced, the others of a flood summed up."""
        if self._estop_this_cycle or not self._estops.take(now):
            self._estops_summed += 1
            return
        self._estop_this_cycle = True
        self.events.put("info", "command estop accepted", detail={"command": "estop", "seq": seq, "state": state})
        if state != "active":
            self.events.put("info", "estop", reason="estop", detail={"state": state})

    def flush(self, now: float) -> None:
        """End of a cycle's inputs: publish the summaries that are due."""
        self._estop_this_cycle = False
        self.limited.flush(now)
        if not (self._rate_limited or self._estops_summed) or now - self._summary_at < SUMMARY_S:
            return
        self._summary_at = now
        for cls, n in self._rate_limited.items():
            self.events.put(
                "rejected",
                f"{n} messages rejected by the rate limit",
                reason="rate limit",
                detail={"count": n, "key_class": cls},
            )
        if self._estops_summed:
            n = self._estops_summed
            self.events.put("info", f"{n} more estops in the last second", reason="estop", detail={"count": n})
        self._rate_limited.clear()
        self._estops_summed = 0
