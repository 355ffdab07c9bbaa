"""The CiA 402 drive state machine ("power drive system"), as a drive implements it.

Controlword commands move it between states (transitions 2-16 of CiA 402 figure 10); the
statusword reports the state with the standard bit patterns. Quick stop and the fault
reaction decelerate on the quick-stop ramp; quick stop option code 2 ends in Switch On
Disabled, 5/6 stay in Quick Stop Active. Pure logic: the drive node feeds it and reads it.
"""

from __future__ import annotations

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
        if st in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
            return
        enable_voltage = bool(cw & CW_ENABLE_VOLTAGE)
        quick_stop = not (cw & CW_QUICK_STOP)  # active low
        shutdown = (cw & 0x87) == 0x06
        switch_on = (cw & 0x8F) == 0x07
        enable_op = (cw & 0x8F) == 0x0F
        if st is State.SWITCH_ON_DISABLED:
            if shutdown:  # 2
                self.state = State.READY_TO_SWITCH_ON
        elif st is State.READY_TO_SWITCH_ON:
            if not enable_voltage or quick_stop:  # 7
                self.state = State.SWITCH_ON_DISABLED
            elif switch_on or enable_op:  # 3 (and 3 + 4 in one go for 0x0F)
                self.state = State.SWITCHED_ON
        elif st is State.SWITCHED_ON:
            if not enable_voltage or quick_stop:  # 10
                self.state = State.SWITCH_ON_DISABLED
            elif shutdown:  # 6
                self.state = State.READY_TO_SWITCH_ON
            elif enable_op:  # 4
                self.state = State.OPERATION_ENABLED
        elif st is State.OPERATION_ENABLED:
            if not enable_voltage:  # 9
                self.state = State.SWITCH_ON_DISABLED
            elif quick_stop:  # 11
                self.state = State.QUICK_STOP_ACTIVE
            elif shutdown:  # 8
                self.state = State.READY_TO_SWITCH_ON
            elif switch_on:  # 5
                self.state = State.SWITCHED_ON
        elif st is State.QUICK_STOP_ACTIVE:
            if not enable_voltage:  # 12
                self.state = State.SWITCH_ON_DISABLED
            elif enable_op and self.quick_stop_option >= 5:  # 16
                self.state = State.OPERATION_ENABLED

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
