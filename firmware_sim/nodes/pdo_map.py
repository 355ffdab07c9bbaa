"""A node's PDO mappings compiled to struct codecs: rebuilt whenever the master changes them by SDO.

Communication parameters (0x1400-0x15FF, 0x1800-0x19FF: COB-ID, validity, transmission type)
and mappings (0x1600-0x17FF, 0x1A00-0x1BFF) are read from the node's object store; the types of
the mapped objects give one struct format per PDO (protocol.pdo's type codes, shared with the
master), so a PDO packs and unpacks with one C call.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from firmware_sim.nodes.object_store import ObjectStore
from youbot_hil.protocol.pdo import STRUCT_CODES


@dataclass
class CompiledPdo:
    """One PDO with its mapping compiled to a struct format."""

    number: int  # 1-based
    cob_id: int
    valid: bool
    trans_type: int
    fmt: struct.Struct
    entries: tuple[tuple[int, int], ...]  # (index, subindex) per mapped object
    spans: tuple[slice, ...]  # where each mapped object's bytes are in the PDO's data

    @property
    def size(self) -> int:
        """Bytes of the PDO."""
        return self.fmt.size


def compile_pdo(store: ObjectStore, comm: int, mapping: int, number: int) -> CompiledPdo | None:
    """The PDO of communication parameter ``comm`` and mapping ``mapping``, or None if the node has none."""
    if comm not in store.object_dictionary:
        return None
    cob = store.get(comm, 1)
    trans = store.get(comm, 2)
    entries = []
    spans = []
    fmt = "<"
    for sub in range(1, store.get(mapping, 0) + 1):
        e = store.get(mapping, sub)
        index, subindex = e >> 16, (e >> 8) & 0xFF
        start = struct.calcsize(fmt)
        fmt += STRUCT_CODES[store.variable(index, subindex).data_type or 0]
        entries.append((index, subindex))
        spans.append(slice(start, struct.calcsize(fmt)))
    return CompiledPdo(
        number, cob & 0x7FF, not cob & 0x80000000, trans, struct.Struct(fmt), tuple(entries), tuple(spans)
    )
