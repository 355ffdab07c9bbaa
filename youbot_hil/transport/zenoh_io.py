"""The daemon's Zenoh endpoints: inbound rings it polls, outbound publishers it feeds.

Inbound setpoints and commands land in RingChannel handlers (no Python callback ever runs on
Zenoh's threads, where it would take the loop's GIL at the sender's pace, and a full ring drops
the oldest sample instead of stalling the session); each cycle the loop drains them without
blocking, through admission, at most ``max_per_cycle`` per key: the rest are dropped unread and
counted (a small command is still parsed, so that an estop in a flood acts). A payload's size is
checked before it is copied out of Zenoh. Keys below setpoint/ and cmd/ are caught too, so a
mistyped key is rejected with a reason instead of vanishing. A ring found full when drained may
have dropped samples: Zenoh does not count them, so those cycles are counted instead.
Outbound: telemetry is best-effort (congestion control DROP, so the loop never blocks), events
and status replies are reliable and express. The encoding names the pydantic model of the payload.
"""

from __future__ import annotations

from collections.abc import Callable

import zenoh

from youbot_hil.infra.events import event_publisher
from youbot_hil.infra.zenoh_session import json_encoding
from youbot_hil.protocol.inbound import Rejection
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import Command, Setpoint
from youbot_hil.transport.admission import ESTOP_MAX_BYTES, Admission

UNKNOWN_RING = 16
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


class ZenohOutbound:
    """Telemetry, events, the status queryable and the liveliness token."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        cc, pr = zenoh.CongestionControl, zenoh.Priority
        self._state = session.declare_publisher(
            keys.state, encoding=json_encoding("StateTelemetry"), congestion_control=cc.DROP, priority=pr.DATA
        )
        self._estimator = session.declare_publisher(
            keys.estimator,
            encoding=json_encoding("EstimatorTelemetry"),
            congestion_control=cc.DROP,
            priority=pr.DATA,
        )
        self._timing = session.declare_publisher(
            keys.timing,
            encoding=json_encoding("TimingTelemetry"),
            congestion_control=cc.DROP,
            priority=pr.DATA_LOW,
        )
        self._event = event_publisher(session, keys.event)
        self._status = session.declare_queryable(keys.status, zenoh.handlers.RingChannel(16))
        self._status_encoding = json_encoding("Status")
        self._token = session.liveliness().declare_token(keys.alive)

    def state(self, payload: bytes) -> None:
        """…/telemetry/state."""
        self._state.put(payload)

    def estimator(self, payload: bytes) -> None:
        """…/telemetry/estimator."""
        self._estimator.put(payload)

    def timing(self, payload: bytes) -> None:
        """…/telemetry/timing."""
        self._timing.put(payload)

    def event(self, payload: bytes) -> None:
        """…/event."""
        self._event.put(payload)

    def answer_status(self, payload: Callable[[], bytes]) -> int:
        """Reply to every pending status query with payload() (built once, if any query is pending)."""
        n = 0
        data: bytes | None = None
        while (query := self._status.try_recv()) is not None:
            if data is None:
                data = payload()
            with query:
                query.reply(query.key_expr, data, encoding=self._status_encoding)
            n += 1
        return n

    def close(self) -> None:
        """Undeclare everything (the token first: the robot is gone)."""
        self._token.undeclare()
        self._status.undeclare()
        for pub in (self._event, self._timing, self._estimator, self._state):
            pub.undeclare()
