"""The CiA 402 drive state machine ("power drive system"), as a drive implements it.

Controlword commands move it between states (transitions 2-16 of CiA 402 figure 10); the
statusword reports the state with the standard bit patterns. Quick stop and the fault
reaction decelerate on the quick-stop ramp; quick stop option code 2 ends in Switch On
Disabled, 5/6 stay in Quick Stop Active. Pure logic: the drive node feeds it and reads it.
"""

from __future__ import annotations

import enum

from youbot_hil.protocol.cia402 import (
    CW_ENABLE_VOLTAGE,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    STATE_BITS,
    SW_FOLLOWS_COMMAND,
    SW_INTERNAL_LIMIT,
    SW_REMOTE,
    SW_WARNING,
    State,
)


class Command(enum.Enum):
    """Controlword commands (CiA 402 table "device control commands"); disable operation is switch on."""

    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"
    ENABLE_OPERATION = "enable operation"


def command(cw: int) -> Command | None:
    """The command a controlword gives (bits 7, 3, 2, 1, 0); None for none (e.g. a fault reset)."""
    if not cw & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not cw & CW_QUICK_STOP:  # active low
        return Command.QUICK_STOP
    if cw & 0x87 == 0x06:
        return Command.SHUTDOWN
    return {0x07: Command.SWITCH_ON, 0x0F: Command.ENABLE_OPERATION}.get(cw & 0x8F)


S, C = State, Command
#: (state, command) -> next state; the comment is the transition's number in CiA 402 figure 10
TRANSITIONS: dict[tuple[State, Command], State] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 2
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 7
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 7
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): S.SWITCHED_ON,  # 3
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): S.SWITCHED_ON,  # 3 (4 follows on the next 0x0F)
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 10
    (S.SWITCHED_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 10
    (S.SWITCHED_ON, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 6
    (S.SWITCHED_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 4
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 9
    (S.OPERATION_ENABLED, C.QUICK_STOP): S.QUICK_STOP_ACTIVE,  # 11
    (S.OPERATION_ENABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 8
    (S.OPERATION_ENABLED, C.SWITCH_ON): S.SWITCHED_ON,  # 5 (disable operation)
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 12
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 16, with quick stop option 5 or 6 only
}


class PowerDriveSystem:
    """State, controlword handling and statusword of one drive."""

    def __init__(self, quick_stop_option: int = 2) -> None:
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.quick_stop_option = quick_stop_option
        self._last_cw = 0
        self.warning = False
        self.internal_limit = False
        self.error_code = 0

    def initialised(self) -> None:
        """Transition 1: self-test done, Switch On Disabled."""
        if self.state is State.NOT_READY_TO_SWITCH_ON:
            self.state = State.SWITCH_ON_DISABLED

    def controlword(self, cw: int) -> None:
        """Apply a controlword (transitions 2-12, 15, 16)."""
        rising_reset = bool(cw & CW_FAULT_RESET) and not (self._last_cw & CW_FAULT_RESET)
        self._last_cw = cw
        st = self.state
        if st is State.FAULT:
            if rising_reset:  # 15
                self.state = State.SWITCH_ON_DISABLED
                self.error_code = 0
            return
        cmd = command(cw)
        nxt = TRANSITIONS.get((st, cmd)) if cmd is not None else None
        if nxt is State.OPERATION_ENABLED and st is State.QUICK_STOP_ACTIVE and self.quick_stop_option < 5:
            return  # 16 only where the quick stop stays in Quick Stop Active
        if nxt is not None:
            self.state = nxt

    def quick_stop(self) -> None:
        """A quick stop requested by the drive itself (e.g. its master fell silent)."""
        if self.state is State.OPERATION_ENABLED:
            self.state = State.QUICK_STOP_ACTIVE
        elif self.state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON):
            self.state = State.SWITCH_ON_DISABLED

    def stopped(self) -> None:
        """The quick-stop or fault-reaction ramp reached zero speed (transitions 12, 14)."""
        if self.state is State.QUICK_STOP_ACTIVE and self.quick_stop_option < 5:
            self.state = State.SWITCH_ON_DISABLED
        elif self.state is State.FAULT_REACTION_ACTIVE:
            self.state = State.FAULT

    def fault(self, error_code: int) -> None:
        """Transition 13: a fault; the reaction ramps the motor down, then Fault."""
        if self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self.error_code = error_code
            self.state = State.FAULT_REACTION_ACTIVE

    @property
    def ramping_down(self) -> bool:
        """The drive decelerates on its quick-stop ramp."""
        return self.state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE)

    def statusword(self) -> int:
        """The statusword for the current state and flags."""
        sw = STATE_BITS[self.state] | SW_REMOTE
        if self.warning:
            sw |= SW_WARNING
        if self.internal_limit:
            sw |= SW_INTERNAL_LIMIT
        if self.state is State.OPERATION_ENABLED:
            sw |= SW_FOLLOWS_COMMAND
        return sw
