"""CiA 301 protocol numbers both sides of the bus use: COB-IDs, NMT, EMCY codes, SDO aborts.

The predefined connection set gives every node its COB-IDs from its node ID; the NMT and
heartbeat state codes and the emergency error codes are the standard's (CiA 301, CiA 402).
``SendOnlyNetwork`` is the canopen library's Network for a side that owns its bus itself: the
master's SDO client and the emulator's SDO servers both send through a function of theirs.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import Any

import canopen

NMT_COB = 0x000
SYNC_COB = 0x080
EMCY_BASE = 0x080
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580  # server -> client
SDO_RX_BASE = 0x600  # client -> server
HEARTBEAT_BASE = 0x700


class NmtCommand(enum.IntEnum):
    """NMT command specifiers (byte 0 of a COB-ID 0 frame)."""

    START = 0x01
    STOP = 0x02
    PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(enum.IntEnum):
    """NMT states as a heartbeat reports them."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class EmcyCode(enum.IntEnum):
    """Emergency error codes the youBot drives and sensor use (CiA 301 / CiA 402)."""

    ERROR_RESET = 0x0000
    OVER_CURRENT = 0x2310  # continuous over-current, device output side
    PDO_LENGTH = 0x8210  # PDO not processed due to length error
    HEARTBEAT = 0x8130  # life guard or heartbeat error
    ENCODER = 0x7305  # incremental sensor 1 fault
    FOLLOWING_ERROR = 0x8611
    POSITION_LIMIT = 0x8612  # reference limit (joint position limit)
    SENSOR = 0x5030  # sensor fault (pose sensor)


EMCY_NAMES = {c.value: c.name.lower() for c in EmcyCode}

# SDO abort codes (CiA 301 table 22)
SDO_ABORT_COMMAND = 0x05040001  # client/server command specifier not valid
SDO_ABORT_WRITE_ONLY = 0x06010001
SDO_ABORT_NOT_IN_OD = 0x06020000
SDO_ABORT_SUBINDEX = 0x06090011
SDO_ABORT_READ_ONLY = 0x06010002
SDO_ABORT_LENGTH = 0x06070010
SDO_ABORT_RANGE = 0x06090030
SDO_ABORT_RANGE_HIGH = 0x06090031
SDO_ABORT_RANGE_LOW = 0x06090032
SDO_ABORT_CANNOT_MAP = 0x06040041
SDO_ABORT_PDO_LENGTH = 0x06040042
SDO_ABORT_GENERAL = 0x08000000
SDO_ABORT_STATE = 0x08000022


def emcy_name(code: int) -> str:
    """A readable name of an EMCY error code."""
    return EMCY_NAMES.get(code, f"0x{code:04X}")


Send = Callable[[int, bytes], None]


class SendOnlyNetwork(canopen.Network):
    """canopen's Network with no bus of its own: what the library sends goes to ``send``.

    Received frames are handed to it by the owner of the bus (``notify``), so one thread reads
    the bus and the library never opens it.
    """

    def __init__(self, send: Send) -> None:
        super().__init__(bus=None)
        self._send = send

    def send_message(self, can_id: int, data: Any, remote: bool = False) -> None:
        """The library's outgoing frames (SDO requests or responses)."""
        self._send(can_id, bytes(data))
