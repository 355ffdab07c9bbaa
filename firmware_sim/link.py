"""The emulator on Zenoh: ground truth out, fault injections in, its events out.

Under ``youbot/<robot>/sim``: ``truth`` (true chi and 3x8 J each SYNC, decimated; for
evaluation only, the controller never reads it), ``fault`` (SimFault commands, polled from a
ring like the daemon's inbound), ``event`` (every injected fault, with source "sim"), and a
liveliness token ``alive`` so tools and tests can wait for the emulator.
"""

from __future__ import annotations

from typing import Any

import structlog
import zenoh

from youbot_hil.infra.events import EventLog, LimitedEvents, event_publisher
from youbot_hil.infra.zenoh_session import json_encoding
from youbot_hil.protocol.inbound import decode
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import SimFault

log = structlog.get_logger("firmware_sim.link")


MAX_FAULT_BYTES = 4096  #: a fault injection is a few dozen bytes


class SimLink:
    """Publishers, the fault subscriber and the liveliness token of one emulator."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        cc = zenoh.CongestionControl
        self._truth = session.declare_publisher(
            keys.sim_truth, encoding=json_encoding("SimTruth"), congestion_control=cc.DROP
        )
        self._event = event_publisher(session, keys.sim_event)
        self._events = EventLog(self._event.put, "sim", log)
        self._rejections = LimitedEvents(self._events)
        self._faults = session.declare_subscriber(keys.sim_fault, zenoh.handlers.RingChannel(64))
        self._token = session.liveliness().declare_token(f"{keys.sim}/alive")

    def truth(self, payload: bytes) -> None:
        """…/sim/truth."""
        self._truth.put(payload)

    def event(self, kind: str, message: str, detail: dict[str, Any]) -> None:
        """…/sim/event: ``kind`` (fault_injected, fault_ended) is the event's reason."""
        self._events.put("warning" if kind == "fault_injected" else "info", message, reason=kind, detail=detail)

    def rejected(self, message: str, detail: dict[str, Any], now: float) -> None:
        """A fault injection refused: an event with reason "rejected", limited like the daemon's
        rejections, so that a flood of bad injections never makes the emulator publish once each."""
        self._rejections.put("sim/fault", now, "info", message, "rejected", detail, tally=message)

    def flush(self, now: float) -> None:
        """The summary of refused injections, when one is due."""
        self._rejections.flush(now, "info")

    def faults(self, limit: int = 16) -> list[SimFault | str]:
        """Fault injections received since the last call (or the reason one was invalid), at most limit."""
        out: list[SimFault | str] = []
        while len(out) < limit and (s := self._faults.try_recv()) is not None:
            size = len(s.payload)
            if size > MAX_FAULT_BYTES:  # refused before it is copied out of Zenoh
                out.append(f"invalid fault injection: payload of {size} bytes exceeds {MAX_FAULT_BYTES}")
                continue
            got = decode(SimFault, str(s.key_expr), s.payload.to_bytes(), MAX_FAULT_BYTES)
            out.append(got if isinstance(got, SimFault) else f"invalid fault injection: {got.reason}")
        return out

    def close(self) -> None:
        """Undeclare everything."""
        self._token.undeclare()
        self._faults.undeclare()
        self._event.undeclare()
        self._truth.undeclare()
