"""The daemon's Zenoh endpoints: inbound rings it polls, outbound publishers it feeds.

Inbound setpoints and commands land in RingChannel handlers (no Python callback ever runs on
Zenoh's threads, and a full ring drops the oldest sample instead of stalling the session);
the loop drains them without blocking. Keys below setpoint/ and cmd/ are caught too, so a
mistyped key is rejected with a reason instead of vanishing. Outbound: telemetry is
best-effort (congestion control DROP, so the loop never blocks), events and status replies
are reliable and express. The encoding names the pydantic model of the payload.
"""

from __future__ import annotations

from collections.abc import Iterator

import zenoh

from youbot_hil.transport.keys import Keys


def json_encoding(model: str) -> zenoh.Encoding:
    """application/json with the wire model's name as schema."""
    return zenoh.Encoding.APPLICATION_JSON.with_schema(model)


class ZenohInbound:
    """Setpoint and command subscribers with ring buffers."""

    def __init__(self, session: zenoh.Session, keys: Keys, capacity: int) -> None:
        ring = zenoh.handlers.RingChannel
        self._subs = [
            ("setpoint", session.declare_subscriber(keys.setpoint, ring(capacity))),
            ("cmd", session.declare_subscriber(keys.cmd, ring(capacity))),
            ("unknown", session.declare_subscriber(f"{keys.setpoint}/*/**", ring(16))),  # not the key itself
            ("unknown", session.declare_subscriber(f"{keys.cmd}/*/**", ring(16))),
        ]

    def drain(self, max_per_key: int) -> Iterator[tuple[str, str, bytes]]:
        """(kind, key, payload) of what arrived, at most max_per_key per subscriber."""
        for kind, sub in self._subs:
            for _ in range(max_per_key):
                sample = sub.try_recv()
                if sample is None:
                    break
                yield kind, str(sample.key_expr), sample.payload.to_bytes()

    def close(self) -> None:
        """Undeclare the subscribers."""
        for _, sub in self._subs:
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
        self._event = session.declare_publisher(
            keys.event,
            encoding=json_encoding("Event"),
            congestion_control=cc.BLOCK,
            priority=pr.DATA_HIGH,
            express=True,
        )
        self._status = session.declare_queryable(keys.status, zenoh.handlers.RingChannel(16))
        self._status_encoding = json_encoding("Status")
        self._token = session.liveliness().declare_token(keys.alive)
        self.dropped = 0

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

    def answer_status(self, payload_for: object) -> int:
        """Reply to every pending status query with payload_for() (a callable returning bytes)."""
        n = 0
        while (query := self._status.try_recv()) is not None:
            with query:
                query.reply(query.key_expr, payload_for(), encoding=self._status_encoding)  # type: ignore[operator]
            n += 1
        return n

    def close(self) -> None:
        """Undeclare everything (the token first: the robot is gone)."""
        self._token.undeclare()
        self._status.undeclare()
        for pub in (self._event, self._timing, self._estimator, self._state):
            pub.undeclare()
