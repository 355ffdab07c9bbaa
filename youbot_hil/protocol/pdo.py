"""The PDO plan of the youBot and its precompiled codecs.

The master decides what each PDO carries (and programs it into the nodes by SDO at boot);
the data types come from the EDS. Each PDO gets a struct.Struct built once, so the cyclic
path packs and unpacks with one C call per frame: written by hand because it must be fast
(canopen's PDO objects decode variable by variable in Python).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from canopen import objectdictionary as odmod

from youbot_hil.protocol.canopen import RPDO_BASE, TPDO_BASE
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, POSE_NODE_ID

Entry = tuple[int, int]  # (index, subindex)

#: What the master maps (number, entries); TPDOs are sent on every SYNC (transmission type 1).
DRIVE_RPDOS: tuple[tuple[int, tuple[Entry, ...]], ...] = ((1, ((0x6040, 0), (0x60FF, 0))),)
DRIVE_TPDOS: tuple[tuple[int, tuple[Entry, ...]], ...] = (
    (1, ((0x6041, 0), (0x6064, 0))),
    (2, ((0x606C, 0), (0x6078, 0))),
)
POSE_TPDOS: tuple[tuple[int, tuple[Entry, ...]], ...] = (
    (1, ((0x2100, 1), (0x2100, 2))),
    (2, ((0x2100, 3), (0x2101, 0), (0x2102, 0))),
)

#: struct format code of each CANopen basic type a PDO can carry (both sides of the bus use it)
STRUCT_CODES = {
    odmod.BOOLEAN: "?",
    odmod.REAL32: "f",
    odmod.INTEGER8: "b",
    odmod.INTEGER16: "h",
    odmod.INTEGER32: "i",
    odmod.UNSIGNED8: "B",
    odmod.UNSIGNED16: "H",
    odmod.UNSIGNED32: "I",
}


@dataclass(frozen=True)
class PdoCodec:
    """One PDO of one node: its COB-ID, entries and packed layout."""

    node_id: int
    number: int
    cob_id: int
    entries: tuple[Entry, ...]
    fmt: struct.Struct


def _struct_for(od: odmod.ObjectDictionary, entries: tuple[Entry, ...]) -> struct.Struct:
    fmt = "<"
    for index, sub in entries:
        obj = od[index]
        var = obj if isinstance(obj, odmod.ODVariable) else obj[sub]
        if var.data_type not in STRUCT_CODES:
            raise ValueError(f"0x{index:04X}:{sub} has a type a PDO of this plan cannot carry")
        if not var.pdo_mappable:
            raise ValueError(f"0x{index:04X}:{sub} is not PDO-mappable in the EDS")
        fmt += STRUCT_CODES[var.data_type]
    return struct.Struct(fmt)


def tpdo_codec(od: odmod.ObjectDictionary, node_id: int, number: int, entries: tuple[Entry, ...]) -> PdoCodec:
    """Codec of a transmit PDO (node to master) in the predefined connection set."""
    return PdoCodec(node_id, number, TPDO_BASE[number - 1] + node_id, entries, _struct_for(od, entries))


def rpdo_codec(od: odmod.ObjectDictionary, node_id: int, number: int, entries: tuple[Entry, ...]) -> PdoCodec:
    """Codec of a receive PDO (master to node)."""
    return PdoCodec(node_id, number, RPDO_BASE[number - 1] + node_id, entries, _struct_for(od, entries))


def cycle_frame_sizes(drive_od: odmod.ObjectDictionary, pose_od: odmod.ObjectDictionary) -> list[int]:
    """Data bytes of every frame of one cycle of this plan: SYNC, each drive's RPDOs and TPDOs, the pose.

    Raises ValueError when the EDS cannot carry the plan (an entry not mappable or of a type a
    PDO of this plan cannot carry).
    """
    sizes = [0]  # SYNC
    for nid in DRIVE_NODE_IDS:
        sizes += [rpdo_codec(drive_od, nid, n, e).fmt.size for n, e in DRIVE_RPDOS]
        sizes += [tpdo_codec(drive_od, nid, n, e).fmt.size for n, e in DRIVE_TPDOS]
    sizes += [tpdo_codec(pose_od, POSE_NODE_ID, n, e).fmt.size for n, e in POSE_TPDOS]
    return sizes
