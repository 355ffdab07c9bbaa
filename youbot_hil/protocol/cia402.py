"""CiA 402 (drives and motion control) definitions: states, statusword and controlword bits.

The standard's numbers, shared by the master (youbot_hil.hardware) and the simulated drives
(firmware_sim): no state machine lives here. A statusword is decoded with one mask table
(CiA 402 table 30), as canopen's BaseNode402 does.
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

#: the statusword bits a drive reports in each state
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

#: (mask, value) that identify each state in a statusword (CiA 402 table 30)
STATUSWORD_MASKS: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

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


def decode_statusword(sw: int) -> State | None:
    """The state a statusword reports, or None when its bits name no state."""
    for mask, value, state in STATUSWORD_MASKS:
        if sw & mask == value:
            return state
    return None
