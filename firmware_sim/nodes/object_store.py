"""A node's object dictionary values: what SDO reads and writes see, with the node's hooks.

The entries and their types, limits and access rights come from the node's EDS (canopen's
ObjectDictionary); the values are bytes as they travel; live process values (positions,
statusword) are read from the application when asked. Every violation is the SDO abort code
CiA 301 names.
"""

from __future__ import annotations

from collections.abc import Callable

from canopen import SdoAbortedError
from canopen import objectdictionary as odmod

from youbot_hil.protocol.canopen import (
    SDO_ABORT_LENGTH,
    SDO_ABORT_NOT_IN_OD,
    SDO_ABORT_RANGE_HIGH,
    SDO_ABORT_RANGE_LOW,
    SDO_ABORT_READ_ONLY,
    SDO_ABORT_SUBINDEX,
    SDO_ABORT_WRITE_ONLY,
)


class ObjectStore:
    """Object dictionary values: what SDO reads and writes see, with the node's hooks."""

    def __init__(self, od: odmod.ObjectDictionary) -> None:
        self.object_dictionary = od
        self.values: dict[tuple[int, int], bytes] = {}
        self.readers: dict[tuple[int, int], Callable[[], int]] = {}  # live process values
        self.validate: Callable[[int, int, int], None] | None = None  # may raise SdoAbortedError
        self.changed: Callable[[int, int], None] | None = None

    def variable(self, index: int, subindex: int) -> odmod.ODVariable:
        """The dictionary entry (SdoAbortedError if absent)."""
        od = self.object_dictionary
        if index not in od:
            raise SdoAbortedError(SDO_ABORT_NOT_IN_OD)
        obj = od[index]
        if isinstance(obj, odmod.ODVariable):
            # a VAR has only subindex 0: any other subindex names no object (CiA 301)
            if subindex != 0:
                raise SdoAbortedError(SDO_ABORT_SUBINDEX)
            return obj
        # the subindices the EDS defines: canopen's ODArray makes up an entry for any subindex 1-255
        # (``in`` is true for all of them)
        if subindex not in obj.subindices:
            raise SdoAbortedError(SDO_ABORT_SUBINDEX)
        var = obj[subindex]
        assert isinstance(var, odmod.ODVariable)
        return var

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        """SdoServer hook: the raw bytes of an entry."""
        var = self.variable(index, subindex)
        if check_readable and not var.readable:
            raise SdoAbortedError(SDO_ABORT_WRITE_ONLY)
        live = self.readers.get((index, subindex))
        if live is not None:
            return bytes(var.encode_raw(live()))
        key = (index, subindex)
        if key in self.values:
            return self.values[key]
        return bytes(var.encode_raw(var.default if var.default is not None else 0))

    def set_data(self, index: int, subindex: int, data: bytes, check_writable: bool = False) -> None:
        """SdoServer hook: store an entry after type, range and device checks."""
        var = self.variable(index, subindex)
        if check_writable and not var.writable:
            raise SdoAbortedError(SDO_ABORT_READ_ONLY)
        if var.data_type in odmod.NUMBER_TYPES and 8 * len(data) != len(var):
            raise SdoAbortedError(SDO_ABORT_LENGTH)
        if var.data_type in odmod.INTEGER_TYPES:
            value = int(var.decode_raw(bytes(data)))
            if var.max is not None and value > var.max:
                raise SdoAbortedError(SDO_ABORT_RANGE_HIGH)
            if var.min is not None and value < var.min:
                raise SdoAbortedError(SDO_ABORT_RANGE_LOW)
            if self.validate is not None:
                self.validate(index, subindex, value)
        self.values[(index, subindex)] = bytes(data)
        if self.changed is not None:
            self.changed(index, subindex)

    def get(self, index: int, subindex: int = 0) -> int:
        """Integer value of an entry."""
        var = self.variable(index, subindex)
        return int(var.decode_raw(self.get_data(index, subindex)))

    def reset(self, communication_only: bool) -> None:
        """Back to the EDS defaults (0x1000-0x1FFF only for a communication reset)."""
        if communication_only:
            self.values = {k: v for k, v in self.values.items() if not 0x1000 <= k[0] <= 0x1FFF}
        else:
            self.values.clear()
