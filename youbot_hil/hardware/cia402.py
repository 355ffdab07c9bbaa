"""CiA 402 (drives and motion control) protocol definitions: states, statusword, controlword.

Shared by the master (youbot_hil) and the simulated drives (firmware_sim): these are the
standard's numbers, not a model of the robot. The state decoding follows CiA 402 table 30.
"""

from __future__ import annotations

import enum


class State(enum.Enum):
    """States of the power drive system."""

    NOT_READY_TO_SWITCH_ON = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"


# statusword bits
SW_READY = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OP_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE = 1 << 4
SW_QUICK_STOP = 1 << 5  # active low: 1 = no quick stop
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_FOLLOWS_COMMAND = 1 << 12  # csv: drive follows the command value

STATE_BITS = {
    State.NOT_READY_TO_SWITCH_ON: 0,
    State.SWITCH_ON_DISABLED: SW_SWITCH_ON_DISABLED,
    State.READY_TO_SWITCH_ON: SW_READY | SW_QUICK_STOP | SW_VOLTAGE,
    State.SWITCHED_ON: SW_READY | SW_SWITCHED_ON | SW_QUICK_STOP | SW_VOLTAGE,
    State.OPERATION_ENABLED: SW_READY | SW_SWITCHED_ON | SW_OP_ENABLED | SW_QUICK_STOP | SW_VOLTAGE,
    State.QUICK_STOP_ACTIVE: SW_READY | SW_SWITCHED_ON | SW_OP_ENABLED | SW_VOLTAGE,
    State.FAULT_REACTION_ACTIVE: SW_READY | SW_SWITCHED_ON | SW_OP_ENABLED | SW_FAULT | SW_VOLTAGE,
    State.FAULT: SW_FAULT,
}

# controlword bits
CW_SWITCH_ON = 1 << 0
CW_ENABLE_VOLTAGE = 1 << 1
CW_QUICK_STOP = 1 << 2  # active low
CW_ENABLE_OPERATION = 1 << 3
CW_FAULT_RESET = 1 << 7

# controlword commands (the values a master writes)
CMD_SHUTDOWN = 0x0006
CMD_SWITCH_ON = 0x0007
CMD_ENABLE_OPERATION = 0x000F
CMD_DISABLE_VOLTAGE = 0x0000
CMD_QUICK_STOP = 0x0002
CMD_DISABLE_OPERATION = 0x0007
CMD_FAULT_RESET = 0x0080


def state_from_statusword(sw: int) -> State:
    """Decode the state from a statusword (the mask rules of CiA 402 table 30)."""
    if sw & 0x4F == 0x00:
        return State.NOT_READY_TO_SWITCH_ON
    if sw & 0x4F == 0x40:
        return State.SWITCH_ON_DISABLED
    if sw & 0x6F == 0x21:
        return State.READY_TO_SWITCH_ON
    if sw & 0x6F == 0x23:
        return State.SWITCHED_ON
    if sw & 0x6F == 0x27:
        return State.OPERATION_ENABLED
    if sw & 0x6F == 0x07:
        return State.QUICK_STOP_ACTIVE
    if sw & 0x4F == 0x0F:
        return State.FAULT_REACTION_ACTIVE
    if sw & 0x4F == 0x08:
        return State.FAULT
    raise ValueError(f"statusword 0x{sw:04X} names no CiA 402 state")


def controlword_towards(state: State, target: State, quick_stop: bool = False) -> int:
    """The controlword that moves a drive in ``state`` one step towards ``target``.

    Targets are SWITCHED_ON (inactive) and OPERATION_ENABLED (active). A drive in Quick Stop
    Active is held there until its ramp ends; with ``quick_stop`` an enabled drive is quick-stopped
    instead of disabled (estop). Faults are the supervisor's business: from Fault this only asks
    for a shutdown, never a fault reset.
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
