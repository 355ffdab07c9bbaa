"""A CANopen slave as a device implements it: NMT, heartbeat, SDO server, PDOs on SYNC, EMCY.

The object dictionary comes from the node's EDS (the one file the master reads too). SDO
transfers are served by the canopen library's SdoServer over our own value store, so the
protocol (expedited and segmented transfers, abort codes) is the library's; what a device
adds is here: NMT states with boot-up, heartbeat producer (0x1017) and consumer (0x1016),
PDO mappings compiled from the dictionary whenever the master changes them by SDO, RPDOs
applied and TPDOs sampled at SYNC (transmission type 1-240), and emergency messages.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import canopen
import structlog
from canopen import SdoAbortedError
from canopen import objectdictionary as odmod
from canopen.sdo.server import SdoServer

from youbot_hil.protocol.canopen import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    SDO_ABORT_CANNOT_MAP,
    SDO_ABORT_PDO_LENGTH,
    SDO_ABORT_RANGE_HIGH,
    SDO_ABORT_RANGE_LOW,
    SDO_RX_BASE,
    SDO_TX_BASE,
    EmcyCode,
    NmtCommand,
    NmtState,
)
from youbot_hil.protocol.pdo import STRUCT_CODES

Send = Callable[[int, bytes], None]
log = structlog.get_logger("firmware_sim.canopen_slave")
SDO_ABORT_GENERAL = 0x08000000
SDO_ABORT_COMMAND = 0x05040001


class EmulatorNetwork(canopen.Network):
    """The canopen library's view of our bus: SDO responses go to the emulator's transmit path."""

    def __init__(self, send: Send) -> None:
        super().__init__(bus=None)
        self._send = send

    def send_message(self, can_id: int, data: Any, remote: bool = False) -> None:
        """Called by the SdoServer for its responses."""
        self._send(can_id, bytes(data))


@dataclass
class CompiledPdo:
    """One PDO with its mapping compiled to a struct format."""

    number: int  # 1-based
    cob_id: int
    valid: bool
    trans_type: int
    fmt: struct.Struct
    entries: tuple[tuple[int, int], ...]  # (index, subindex) per mapped object

    @property
    def size(self) -> int:
        """Bytes of the PDO."""
        return self.fmt.size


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
            raise SdoAbortedError(0x06020000)
        obj = od[index]
        if isinstance(obj, odmod.ODVariable):
            # A VAR has only subindex 0: any other subindex names no object (CiA 301: 0x06090011);
            # before this check, 0x1000:05 read the device type.
            if subindex != 0:
                raise SdoAbortedError(0x06090011)
            return obj
        # the subindices the EDS defines: canopen's ODArray makes up an entry for any subindex 1-255
        # (``in`` is true for all of them), so 0x1016:02 used to be accepted and stored
        if subindex not in obj.subindices:
            raise SdoAbortedError(0x06090011)
        var = obj[subindex]
        assert isinstance(var, odmod.ODVariable)
        return var

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        """SdoServer hook: the raw bytes of an entry."""
        var = self.variable(index, subindex)
        if check_readable and not var.readable:
            raise SdoAbortedError(0x06010001)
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
            raise SdoAbortedError(0x06010002)
        if var.data_type in odmod.NUMBER_TYPES and 8 * len(data) != len(var):
            raise SdoAbortedError(0x06070010)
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


class SlaveNode:
    """NMT, heartbeat, SDO, PDO and EMCY of one device; subclasses add the application."""

    def __init__(self, node_id: int, eds: Path, network: EmulatorNetwork, send: Send) -> None:
        self.id = node_id
        self.store = ObjectStore(canopen.import_od(str(eds), node_id))
        self.store.validate = self._validate
        self.store.changed = self._changed
        self.sdo = SdoServer(SDO_RX_BASE + node_id, SDO_TX_BASE + node_id, self.store)
        self.sdo.network = network
        # canopen's SdoServer packs its abort replies with the index of the last initiate request and
        # starts with None: a segment request or an invalid command specifier as a node's first SDO
        # request raised struct.error out of on_request, which ended the emulator's loop. Start at 0:0.
        self.sdo._index = 0
        self.sdo._subindex = 0
        self._send = send
        self.nmt = NmtState.BOOT_UP
        self.alive = True
        self.rpdos: list[CompiledPdo] = []
        self.tpdos: list[CompiledPdo] = []
        self._rpdo_by_cob: dict[int, CompiledPdo] = {}
        self._rpdo_pending: dict[int, bytes] = {}
        self._sync_count = 0
        self.hb_period_s = 0.0
        self._hb_next = float("inf")
        self.consumer_node = 0
        self.consumer_timeout_s = 0.0
        self._consumer_last: float | None = None
        self.consumer_expired = False
        self.rx_errors = 0
        self._now = 0.0

    # ------------------------------------------------------------------ NMT and boot

    def boot(self, now: float, communication_only: bool = False) -> None:
        """Power-on or reset: defaults, boot-up message, Pre-operational."""
        self.store.reset(communication_only)
        self._rpdo_pending.clear()
        self.nmt = NmtState.PRE_OPERATIONAL
        self._send(HEARTBEAT_BASE + self.id, b"\x00")  # boot-up
        self._configure_heartbeat(now)
        self._configure_consumer()
        self.compile_pdos()

    def on_nmt(self, command: int, now: float) -> None:
        """An NMT command addressed to this node (or to all)."""
        if command == NmtCommand.START:
            self.nmt = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            self.nmt = NmtState.STOPPED
        elif command == NmtCommand.PRE_OPERATIONAL:
            self.nmt = NmtState.PRE_OPERATIONAL
        elif command == NmtCommand.RESET_NODE:
            self.reset_application()
            self.boot(now)
        elif command == NmtCommand.RESET_COMMUNICATION:
            self.boot(now, communication_only=True)
        else:
            self.rx_errors += 1

    def reset_application(self) -> None:
        """Reset node: the application goes back to power-on state (subclasses)."""

    # ------------------------------------------------------------------ SDO

    def on_sdo(self, data: bytes, now: float) -> None:
        """An SDO request; served in Pre-operational and Operational only."""
        if self.nmt in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            self._now = now
            if data[0] & 0xE0 in (0x00, 0x60) and self.sdo._buffer is None:
                # a download or upload segment with no segmented transfer ever begun: canopen's server
                # would fail on its missing buffer; answer as CiA 301 says (command specifier not valid)
                self.rx_errors += 1
                self._send(SDO_TX_BASE + self.id, struct.pack("<BHBL", 0x80, 0, 0, SDO_ABORT_COMMAND))
                return
            try:
                self.sdo.on_request(SDO_RX_BASE + self.id, data, now)
            except Exception:  # a malformed request costs an abort, never the node (or the emulator's loop)
                self.rx_errors += 1
                log.exception("SDO request failed", node=self.id, request=data.hex())
                self._send(SDO_TX_BASE + self.id, struct.pack("<BHBL", 0x80, 0, 0, SDO_ABORT_GENERAL))

    def _validate(self, index: int, subindex: int, value: int) -> None:
        """Before an SDO write is kept: mapping entries must name mappable objects."""
        if 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF:
            if subindex == 0:
                self._check_mapping(index, value)
            elif value:
                self._check_entry(value)
        self.check_parameter(index, subindex, value)

    def check_parameter(self, index: int, subindex: int, value: int) -> None:
        """Device-specific validation of an SDO write; raise SdoAbortedError to refuse (subclasses)."""

    def _changed(self, index: int, subindex: int) -> None:
        """After an SDO write: apply what it configures."""
        if index == 0x1017:
            self._configure_heartbeat(self._now)
        elif index == 0x1016:
            self._configure_consumer()
        elif 0x1400 <= index <= 0x1BFF:
            self.compile_pdos()
        self.on_parameter(index, subindex)

    def on_parameter(self, index: int, subindex: int) -> None:
        """A parameter changed by SDO (subclasses)."""

    def _check_entry(self, entry: int) -> None:
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            var = self.store.variable(index, sub)
        except SdoAbortedError:
            raise SdoAbortedError(SDO_ABORT_CANNOT_MAP) from None
        if not var.pdo_mappable or len(var) != bits:
            raise SdoAbortedError(SDO_ABORT_CANNOT_MAP)

    def _check_mapping(self, index: int, count: int) -> None:
        if count > 8:
            raise SdoAbortedError(SDO_ABORT_PDO_LENGTH)
        total = 0
        for sub in range(1, count + 1):
            entry = self.store.get(index, sub)
            self._check_entry(entry)
            total += entry & 0xFF
        if total > 64:
            raise SdoAbortedError(SDO_ABORT_PDO_LENGTH)

    # ------------------------------------------------------------------ PDO

    def _compile(self, comm: int, mapping: int, number: int) -> CompiledPdo | None:
        if comm not in self.store.object_dictionary:
            return None
        cob = self.store.get(comm, 1)
        trans = self.store.get(comm, 2)
        entries = []
        fmt = "<"
        for sub in range(1, self.store.get(mapping, 0) + 1):
            e = self.store.get(mapping, sub)
            index, subindex = e >> 16, (e >> 8) & 0xFF
            fmt += STRUCT_CODES[self.store.variable(index, subindex).data_type or 0]
            entries.append((index, subindex))
        return CompiledPdo(number, cob & 0x7FF, not cob & 0x80000000, trans, struct.Struct(fmt), tuple(entries))

    def compile_pdos(self) -> None:
        """Rebuild the PDO codecs from the dictionary (after boot or an SDO change)."""
        self.rpdos = [p for n in range(4) if (p := self._compile(0x1400 + n, 0x1600 + n, n + 1)) is not None]
        self.tpdos = [p for n in range(4) if (p := self._compile(0x1800 + n, 0x1A00 + n, n + 1)) is not None]
        self._rpdo_by_cob = {p.cob_id: p for p in self.rpdos if p.valid and p.entries}

    def rpdo_cob_ids(self) -> list[int]:
        """COB-IDs this node receives PDOs on."""
        return list(self._rpdo_by_cob)

    def on_rpdo(self, cob_id: int, data: bytes) -> None:
        """An RPDO: kept until the next SYNC applies it (synchronous transmission types)."""
        if self.nmt != NmtState.OPERATIONAL:
            return
        pdo = self._rpdo_by_cob.get(cob_id)
        if pdo is None:
            return
        if len(data) < pdo.size:
            self.rx_errors += 1
            self.emcy(EmcyCode.PDO_LENGTH, register=0x11)  # generic + communication (bit 0 was missing)
            return
        if pdo.trans_type <= 240:
            self._rpdo_pending[cob_id] = data
        else:
            self.apply_rpdo(pdo, data)

    def apply_rpdo(self, pdo: CompiledPdo, data: bytes) -> None:
        """Write the mapped objects of one RPDO (subclasses act on them)."""
        values = pdo.fmt.unpack_from(data)
        for key, value in zip(pdo.entries, values, strict=True):
            self.store.values[key] = self.store.variable(*key).encode_raw(value)
            self.on_mapped_write(key, int(value))

    def on_mapped_write(self, key: tuple[int, int], value: int) -> None:
        """A process value arrived by RPDO (subclasses)."""

    def on_sync(self, now: float) -> None:
        """SYNC: apply pending RPDOs, sample the process, send synchronous TPDOs."""
        if self.nmt != NmtState.OPERATIONAL:
            return
        self._sync_count += 1
        if self._rpdo_pending:
            for cob, data in self._rpdo_pending.items():
                self.apply_rpdo(self._rpdo_by_cob[cob], data)
            self._rpdo_pending.clear()
        self.sample(now)
        readers = self.store.readers
        for p in self.tpdos:
            if p.valid and p.entries and 1 <= p.trans_type <= 240 and self._sync_count % p.trans_type == 0:
                self._send(
                    p.cob_id,
                    p.fmt.pack(*[readers[k]() if k in readers else self.store.get(*k) for k in p.entries]),
                )

    def sample(self, now: float) -> None:
        """Latch the process values the TPDOs will carry (subclasses)."""

    # ------------------------------------------------------------------ heartbeat and EMCY

    def _configure_heartbeat(self, now: float) -> None:
        ms = self.store.get(0x1017)
        self.hb_period_s = ms / 1000.0
        self._hb_next = now + self.hb_period_s if ms else float("inf")

    def _configure_consumer(self) -> None:
        entry = self.store.get(0x1016, 1) if 0x1016 in self.store.object_dictionary else 0
        self.consumer_node = (entry >> 16) & 0x7F
        self.consumer_timeout_s = (entry & 0xFFFF) / 1000.0
        self._consumer_last = None  # monitoring starts with the first heartbeat received
        self.consumer_expired = False

    def on_heartbeat(self, node_id: int, now: float) -> None:
        """A heartbeat (or boot-up) of another node."""
        if node_id == self.consumer_node and self.consumer_timeout_s > 0.0:
            self._consumer_last = now
            self.consumer_expired = False

    def tick(self, now: float) -> None:
        """Time passes: produce the heartbeat, watch the consumer."""
        self._now = now
        if now >= self._hb_next:
            self._send(HEARTBEAT_BASE + self.id, bytes((int(self.nmt),)))
            self._hb_next += self.hb_period_s
            if self._hb_next < now:  # we were stalled: no burst of heartbeats
                self._hb_next = now + self.hb_period_s
        last = self._consumer_last
        if last is not None and not self.consumer_expired and now - last > self.consumer_timeout_s:
            self.consumer_expired = True
            self.emcy(EmcyCode.HEARTBEAT, register=0x11)
            self.on_consumer_timeout(now)

    def next_timer(self) -> float:
        """When tick has something to do next: the heartbeat, or the consumer timeout (inf if neither)."""
        t = self._hb_next
        last = self._consumer_last
        if last is not None and not self.consumer_expired:
            t = min(t, last + self.consumer_timeout_s + 1e-4)  # tick fires once the timeout is exceeded
        return t

    def on_consumer_timeout(self, now: float) -> None:
        """The monitored producer (the master) fell silent (subclasses react)."""

    def emcy(self, code: int, register: int = 0x01, extra: bytes = b"\x00" * 5) -> None:
        """Send an emergency message: error code, error register, 5 manufacturer bytes."""
        if self.nmt != NmtState.STOPPED:
            self._send(EMCY_BASE + self.id, struct.pack("<HB", code, register) + extra[:5].ljust(5, b"\x00"))
