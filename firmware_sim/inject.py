"""``firmware-sim inject``: put one SimFault on a running emulator and report what it did.

The bench operator's way to break the simulated robot on purpose (the tests and the scenario files
use the same ``…/sim/fault`` key). A Zenoh client session connects to the emulator's listener,
checks its liveliness token, puts the fault and waits for the emulator's answer on ``…/sim/event``:
``fault_injected`` (exit 0) or ``rejected`` with the reason (exit 1).
"""

from __future__ import annotations

from typing import Any

import zenoh

from youbot_hil.infra.events import wait_for_event
from youbot_hil.infra.zenoh_session import json_encoding, open_session, tool_config
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import SimFault


class InjectError(RuntimeError):
    """The emulator could not be reached or did not answer; str() is for the operator."""


def inject(fault: SimFault, robot: str, connect: list[str], timeout_s: float = 3.0) -> tuple[bool, str]:
    """Put fault; (injected, the emulator's description or reason)."""
    keys = Keys(robot)
    try:
        session = open_session(tool_config(connect), listen=False)
    except Exception:
        raise InjectError(f"cannot reach {', '.join(connect)}: no emulator is listening there") from None
    try:
        replies = session.liveliness().get(f"{keys.sim}/alive", timeout=timeout_s)
        if not any(r.ok is not None for r in replies):
            raise InjectError(f"no emulator for robot {robot!r} at {', '.join(connect)}")
        events = session.declare_subscriber(keys.sim_event, zenoh.handlers.RingChannel(256))
        session.put(
            keys.sim_fault,
            fault.model_dump_json(exclude_none=True),
            encoding=json_encoding("SimFault"),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

        def answer(e: dict[str, Any]) -> bool:
            injected = e["reason"] == "fault_injected" and e["detail"]["fault"] == fault.fault
            return bool(injected or e["reason"] == "rejected")

        ev = wait_for_event(events, answer, timeout_s)
        if ev is not None:
            return ev["reason"] == "fault_injected", str(ev["message"])
        raise InjectError(f"the emulator did not answer {keys.sim_fault} within {timeout_s:g} s")
    finally:
        session.close()
