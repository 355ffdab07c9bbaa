"""The emulator on Zenoh: ground truth out, fault injections in, its events out.

Under ``youbot/<robot>/sim``: ``truth`` (true chi and 3x8 J each SYNC, decimated; for
evaluation only, the controller never reads it), ``fault`` (SimFault commands, polled from a
ring like the daemon's inbound), ``event`` (every injected fault, with source "sim"), and a
liveliness token ``alive`` so tools and tests can wait for the emulator.
"""

from __future__ import annotations

import time
from typing import Any

import zenoh
from pydantic import ValidationError

from youbot_hil.infra.zenoh_session import json_encoding
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import Event, SimFault


class SimLink:
    """Publishers, the fault subscriber and the liveliness token of one emulator."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        cc = zenoh.CongestionControl
        self._truth = session.declare_publisher(
            keys.sim_truth, encoding=json_encoding("SimTruth"), congestion_control=cc.DROP
        )
        self._event = session.declare_publisher(
            keys.sim_event, encoding=json_encoding("Event"), congestion_control=cc.BLOCK, express=True
        )
        self._faults = session.declare_subscriber(keys.sim_fault, zenoh.handlers.RingChannel(64))
        self._token = session.liveliness().declare_token(f"{keys.sim}/alive")
        self._seq = 0

    def truth(self, payload: bytes) -> None:
        """…/sim/truth."""
        self._truth.put(payload)

    def event(self, kind: str, message: str, detail: dict[str, Any]) -> None:
        """…/sim/event."""
        self._seq += 1
        ev = Event(
            stamp=time.time(),
            seq=self._seq,
            kind="warning" if kind == "fault_injected" else "info",
            message=message,
            source="sim",
            reason=kind,
            detail=detail,
        )
        self._event.put(ev.model_dump_json().encode())

    def faults(self) -> list[SimFault | str]:
        """Fault injections received since the last call (or the reason one was invalid)."""
        out: list[SimFault | str] = []
        while (s := self._faults.try_recv()) is not None:
            try:
                out.append(SimFault.model_validate_json(s.payload.to_bytes()))
            except ValidationError as err:
                out.append(f"invalid fault injection: {err.errors()[0]['msg']}")
        return out

    def close(self) -> None:
        """Undeclare everything."""
        self._token.undeclare()
        self._faults.undeclare()
        self._event.undeclare()
        self._truth.undeclare()
