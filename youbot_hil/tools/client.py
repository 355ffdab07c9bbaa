"""A tool's Zenoh client: find the daemon, send it something, learn what became of it.

Tools are Zenoh clients (no listener, no scouting) that connect to a daemon's or a router's
endpoint. Every put is checked: the daemon must be alive (its liveliness token) and must
answer with an event carrying the message's sequence number (accepted, refused or rejected),
or the tool fails with a message that says what did not answer and where it looked.
"""

from __future__ import annotations

import json
import random
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, cast

import zenoh

from youbot_hil.infra.events import wait_for_event
from youbot_hil.infra.zenoh_session import SessionError, build_config, json_encoding, tool_config, unreachable
from youbot_hil.protocol.keys import ALIVE_ALL, Keys, robot_of

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


class ToolError(RuntimeError):
    """The tool could not do what was asked; str() is the message for the operator."""


@dataclass(frozen=True)
class Answer:
    """The daemon's answer to one put: its event."""

    accepted: bool
    message: str
    reason: str | None
    event: dict[str, Any]


class ToolClient:
    """One client session to one robot's keys (context manager: the session is always closed)."""

    def __init__(
        self,
        robot: str,
        connect: list[str] | None = None,
        timeout_s: float = 3.0,
        user: str | None = None,
        password_file: Path | None = None,
    ) -> None:
        self.keys = Keys(robot)
        self.connect = connect or [DEFAULT_CONNECT]
        self.timeout_s = timeout_s
        self.user = user
        try:
            cfg = tool_config(self.connect, user=user, password_file=password_file)
            config = build_config(cfg, listen=False)
        except (SessionError, ValueError) as err:  # a bad endpoint, an unreadable password file
            raise ToolError(str(err).splitlines()[0]) from None
        try:
            self.session = zenoh.open(config)
        except (zenoh.ZError, OSError, ValueError):
            raise ToolError(unreachable(self.connect, user)) from None

    def __enter__(self) -> ToolClient:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Close the session."""
        self.session.close()

    # ------------------------------------------------------------------ discovery

    def robots(self, key: str = ALIVE_ALL) -> list[str]:
        """Robot names whose liveliness token is present."""
        names = set()
        for reply in self.session.liveliness().get(key, timeout=self.timeout_s):
            if reply.ok is not None and (name := robot_of(str(reply.ok.key_expr))) is not None:
                names.add(name)
        return sorted(names)

    def require_alive(self) -> None:
        """ToolError unless this robot's daemon holds its liveliness token."""
        if self.keys.robot not in self.robots(self.keys.alive):
            raise ToolError(
                f"no daemon for robot {self.keys.robot!r}: no liveliness token {self.keys.alive} "
                f"within {self.timeout_s:g} s via {', '.join(self.connect)} (is youbot-hil run up?)"
            )

    def status(self, robot: str | None = None) -> dict[str, Any]:
        """The daemon's Status as a dict; ToolError when no daemon answers in time."""
        key = Keys(robot).status if robot else self.keys.status
        for reply in self.session.get(key, timeout=self.timeout_s):
            if reply.ok is not None:
                doc: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
                return doc
        raise ToolError(f"no answer on {key} within {self.timeout_s:g} s via {', '.join(self.connect)}")

    def recorder_status(self) -> dict[str, Any] | None:
        """The recorder's RecorderStatus as a dict, or None while no recorder answers: it answers once it
        has subscribed to the robot's keys and opened its bus."""
        from youbot_hil.record.recorder import status_key

        for reply in self.session.get(status_key(self.keys), timeout=self.timeout_s):
            if reply.ok is not None:
                doc: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
                return doc
        return None

    def status_field(self, field: str, robot: str | None = None) -> Any:
        """One field of the status, or None while no daemon answers (for waiting loops)."""
        try:
            return self.status(robot).get(field)
        except ToolError:
            return None

    # ------------------------------------------------------------------ sending

    def send(self, key: str, doc: dict[str, Any], model: str, priority: zenoh.Priority) -> Answer:
        """Put doc (a seq is added) and wait for the daemon's event about it."""
        self.require_alive()
        self._require_permission(key)
        seq = random.randrange(1, 2**31)
        doc = {**doc, "seq": seq, "stamp": time.time()}
        events = self.session.declare_subscriber(self.keys.event, zenoh.handlers.RingChannel(256))
        try:
            self.session.put(
                key,
                json.dumps(doc),
                encoding=json_encoding(model),
                priority=priority,
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,
            )
            ev = wait_for_event(events, lambda e: (e.get("detail") or {}).get("seq") == seq, self.timeout_s)
            if ev is not None:
                return Answer(ev["kind"] not in ("rejected", "fault"), ev["message"], ev.get("reason"), ev)
        finally:
            events.undeclare()
        raise ToolError(f"the daemon did not answer {key} (seq {seq}) within {self.timeout_s:g} s")

    def _require_permission(self, key: str) -> None:
        """ToolError when, logged in, the daemon is alive but its subscriber on key never shows: the
        router's access control hides it from users who may not put there, and would drop the put
        silently (Zenoh gives the sender no error)."""
        if self.user is None:
            return
        pub = self.session.declare_publisher(key)
        try:
            end = time.monotonic() + min(1.0, self.timeout_s)
            while not cast(Any, pub.matching_status).matching:  # a MatchingStatus (the stubs say bool)
                if time.monotonic() > end:
                    raise ToolError(
                        f"permission denied: user {self.user!r} may not put on {key} "
                        "(the router's access control; only an operator may)"
                    )
                time.sleep(0.01)
        finally:
            pub.undeclare()

    def command(self, command: str, controller: str | None = None) -> Answer:
        """A command on …/cmd, at real-time priority (never queued behind telemetry)."""
        doc: dict[str, Any] = {"command": command}
        if controller is not None:
            doc["controller"] = controller
        return self.send(self.keys.cmd, doc, "Command", zenoh.Priority.REAL_TIME)

    def setpoint(self, target: dict[str, Any]) -> Answer:
        """A setpoint on …/setpoint."""
        return self.send(self.keys.setpoint, {"target": target}, "Setpoint", zenoh.Priority.INTERACTIVE_HIGH)

    # ------------------------------------------------------------------ watching

    def stream(self, keys: list[str], seconds: float | None) -> Iterator[tuple[str, dict[str, Any]]]:
        """(key, message) as they arrive on keys, for seconds (None: until the caller stops)."""
        subs = [self.session.declare_subscriber(k, zenoh.handlers.RingChannel(1024)) for k in keys]
        end = None if seconds is None else time.monotonic() + seconds
        try:
            while end is None or time.monotonic() < end:
                got = False
                for sub in subs:
                    while (s := sub.try_recv()) is not None:
                        got = True
                        yield str(s.key_expr), json.loads(s.payload.to_bytes())
                if not got:
                    time.sleep(0.01)
        finally:
            for sub in subs:
                sub.undeclare()
