"""Commands and setpoints, admitted by the transport, turned into what the loop should do this cycle.

The loop polls its Inbound once per cycle (after the feedback, so that an estop or a setpoint acts
in this cycle's commands). Each admitted message is checked against the lifecycle: a command
that cannot be carried out in this state is refused with the reason; estops are never refused
and coalesce (one stop per cycle, however many came); a setpoint is taken only while active, or
while inactive when the operator asked for it to be queued (``queue``), and then starts when
tracking does. Every outcome is an event for the sender (with its seq), and what is to be done is
returned as intents. Nothing here acts on the robot.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

from youbot_hil.manager.lifecycle import State
from youbot_hil.manager.reporter import Reporter
from youbot_hil.protocol.inbound import Rejection
from youbot_hil.protocol.messages import Command, Setpoint


class Inbound(Protocol):
    """Where admitted setpoints and commands come from (ZenohInbound, or a test's list)."""

    dropped: int  #: messages over the per-cycle budget, not handled
    ring_full: int  #: drains that found a ring full (samples may have been lost before them)

    def drain(self, now: float) -> Iterable[Command | Setpoint | Rejection]:
        """What arrived since the last call."""


@dataclass(frozen=True)
class Activate:
    """inactive -> active."""


@dataclass(frozen=True)
class Deactivate:
    """active -> inactive."""


@dataclass(frozen=True)
class Estop:
    """Quick stop now; inactive once every drive has stopped."""


@dataclass(frozen=True)
class Reset:
    """fault or inactive -> configuring (a new bring-up)."""


@dataclass(frozen=True)
class SelectController:
    """Use another controller from the next activation on."""

    name: str


@dataclass(frozen=True)
class Follow:
    """Follow this setpoint (now if tracking, else from when tracking begins)."""

    setpoint: Setpoint


Intent = Activate | Deactivate | Estop | Reset | SelectController | Follow


def command_refusal(command: str, state: State) -> str | None:
    """Why a command cannot be carried out in this state (None: it can). estop always can."""
    if command == "activate" and state is not State.INACTIVE:
        return f"activate needs inactive, not {state.value}"
    if command == "deactivate" and state is not State.ACTIVE:
        return f"deactivate needs active, not {state.value}"
    if command == "reset" and state not in (State.FAULT, State.INACTIVE):
        return f"reset needs fault or inactive, not {state.value}"
    if command == "controller" and state is State.ACTIVE:
        return "deactivate before selecting a controller"
    return None


class Inputs:
    """The state-dependent part of input handling; counts what it accepts and refuses."""

    def __init__(self, inbound: Inbound, reporter: Reporter) -> None:
        self.inbound = inbound
        self.reporter = reporter
        self.commands_accepted = 0
        self.setpoints_accepted = 0
        self.estops = 0
        self.rejected = 0

    def poll(self, now: float, state: State, tracking: bool) -> list[Intent]:
        """This cycle's intents; events for everything that came."""
        intents: list[Intent] = []
        stop = False
        for got in self.inbound.drain(now):
            if isinstance(got, Rejection):
                self.rejected += 1
                self.reporter.rejected(got, now)
            elif isinstance(got, Command):
                stop |= self._command(got, state, now, intents)
            else:
                self._setpoint(got, state, tracking, now, intents)
        if stop:
            intents.insert(0, Estop())  # first: nothing else of this cycle may move the robot
        self.reporter.flush(now)
        return intents

    def _command(self, cmd: Command, state: State, now: float, intents: list[Intent]) -> bool:
        c = cmd.command
        rep = self.reporter
        if c == "estop":
            self.estops += 1
            self.commands_accepted += 1
            rep.estop(cmd.seq, state.value, now)
            return True
        if (why := command_refusal(c, state)) is not None:
            self.rejected += 1
            rep.refused("cmd", f"command {c} refused", why, {"command": c, "seq": cmd.seq}, now)
            return False
        self.commands_accepted += 1
        rep.events.put("info", f"command {c} accepted", detail={"command": c, "seq": cmd.seq, "state": state.value})
        if c == "activate":
            intents.append(Activate())
        elif c == "deactivate":
            intents.append(Deactivate())
        elif c == "reset":
            intents.append(Reset())
        else:
            assert cmd.controller is not None
            intents.append(SelectController(cmd.controller))
        return False

    def _setpoint(self, sp: Setpoint, state: State, tracking: bool, now: float, intents: list[Intent]) -> None:
        rep = self.reporter
        kind = sp.target.kind
        if state is not State.ACTIVE and not (sp.queue and state is State.INACTIVE):
            self.rejected += 1
            why = f"setpoints are taken while active, not {state.value} (activate first, or send it with queue: true)"
            rep.refused("setpoint", f"setpoint {kind} refused", why, {"seq": sp.seq, "kind": kind}, now)
            return
        self.setpoints_accepted += 1
        if not tracking:
            detail = {"seq": sp.seq, "kind": kind}
            rep.events.put("info", f"setpoint {kind} accepted (starts when tracking)", detail=detail)
        intents.append(Follow(sp))
