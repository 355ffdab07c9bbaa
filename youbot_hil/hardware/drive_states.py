"""The master's side of the CiA 402 state machine: which controlword moves each drive where it should be.

Each cycle the statuswords are decoded once (protocol.cia402's mask table) and each drive gets
the controlword that takes it one step towards what the manager asked for (DriveCommand):
Switched On while inactive, Operation Enabled while active, a quick stop first on an estop and
until every drive has stopped, a quick stop and nothing else in fault. Faults are the
supervisor's business: from Fault this only ever asks for a shutdown, never a fault reset.
"""

from __future__ import annotations

from youbot_hil.hardware.interface import DriveCommand, Feedback
from youbot_hil.protocol.cia402 import (
    CMD_DISABLE_OPERATION,
    CMD_ENABLE_OPERATION,
    CMD_QUICK_STOP,
    CMD_SHUTDOWN,
    CMD_SWITCH_ON,
    State,
    decode_statusword,
)
from youbot_hil.protocol.youbot import N_DRIVES

_MOVING = (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)


def controlword_towards(state: State | None, target: State, quick_stop: bool = False) -> int:
    """The controlword that moves a drive in ``state`` one step towards ``target``.

    Targets are SWITCHED_ON (inactive) and OPERATION_ENABLED (active). A drive in Quick Stop
    Active is held there until its ramp ends; with ``quick_stop`` an enabled drive is
    quick-stopped instead of disabled (estop).
    """
    if state is State.QUICK_STOP_ACTIVE or (quick_stop and state is State.OPERATION_ENABLED):
        return CMD_QUICK_STOP
    if state is State.SWITCH_ON_DISABLED:
        return CMD_SHUTDOWN
    if state is State.READY_TO_SWITCH_ON:
        return CMD_SWITCH_ON
    if state is State.SWITCHED_ON:
        return CMD_ENABLE_OPERATION if target is State.OPERATION_ENABLED else CMD_SWITCH_ON
    if state is State.OPERATION_ENABLED:
        return CMD_ENABLE_OPERATION if target is State.OPERATION_ENABLED else CMD_DISABLE_OPERATION
    return CMD_SHUTDOWN


class DriveStates:
    """The 9 drives' states from their statuswords, and the controlwords of a DriveCommand."""

    def __init__(self) -> None:
        self.controlword = [CMD_SHUTDOWN] * N_DRIVES
        self.stopping = False  #: a quick stop was asked for and not every drive has stopped yet

    def decode(self, fb: Feedback) -> None:
        """fb.drive_state (None: a statusword that names no state), fb.enabled and fb.stopped."""
        states = fb.drive_state
        for i, sw in enumerate(fb.statusword):
            states[i] = decode_statusword(sw)
        fb.enabled = all(s is State.OPERATION_ENABLED for s in states)
        fb.stopped = not any(s in _MOVING for s in states)
        if self.stopping and fb.stopped:
            self.stopping = False  # the quick stop is done: the drives walk back to Switched On

    def command(self, command: DriveCommand, fb: Feedback) -> list[int]:
        """This cycle's controlwords for command."""
        cw = self.controlword
        if command is DriveCommand.FAULT_STOP:
            cw[:] = [CMD_QUICK_STOP] * N_DRIVES
            return cw
        if command is DriveCommand.STOP:
            self.stopping = not fb.stopped
        elif command is DriveCommand.ENABLE:
            self.stopping = False
        target = State.OPERATION_ENABLED if command is DriveCommand.ENABLE else State.SWITCHED_ON
        for i, s in enumerate(fb.drive_state):
            cw[i] = controlword_towards(s, target, self.stopping)
        return cw
