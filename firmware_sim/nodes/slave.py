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
from functools import partial
from pathlib import Path

import structlog
from canopen import SdoAbortedError
from canopen.sdo.server import SdoServer

from firmware_sim.nodes.object_store import ObjectStore
from firmware_sim.nodes.pdo_map import CompiledPdo, compile_pdo
from youbot_hil.protocol.canopen import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    SDO_ABORT_CANNOT_MAP,
    SDO_ABORT_COMMAND,
    SDO_ABORT_GENERAL,
    SDO_ABORT_PDO_LENGTH,
    SDO_RX_BASE,
    SDO_TX_BASE,
    EmcyCode,
    NmtCommand,
    NmtState,
    Send,
    SendOnlyNetwork,
)
from youbot_hil.protocol.eds import load_eds

log = structlog.get_logger("firmware_sim.nodes.slave")


class SlaveNode:
    """NMT, heartbeat, SDO, PDO and EMCY of one device; subclasses add the application."""

    def __init__(self, node_id: int, eds: Path, network: SendOnlyNetwork) -> None:
        self.id = node_id
        self.store = ObjectStore(load_eds(eds, node_id))
        self.store.validate = self._validate
        self.store.changed = self._changed
        self.sdo = SdoServer(SDO_RX_BASE + node_id, SDO_TX_BASE + node_id, self.store)
        self.sdo.network = network
        # canopen's SdoServer packs its abort replies with the index of the last initiate request and
        # starts with None, which a segment request as a node's first SDO request cannot be packed with
        self.sdo._index = 0
        self.sdo._subindex = 0
        self._send: Send = network.send_message  # NMT, PDO and EMCY frames go where the SDO replies go
        self.nmt = NmtState.BOOT_UP
        self.alive = True
        self.rpdos: list[CompiledPdo] = []
        self.tpdos: list[CompiledPdo] = []
        self._sync_tpdos: list[tuple[CompiledPdo, tuple[Callable[[], int], ...]]] = []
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

    def compile_pdos(self) -> None:
        """Rebuild the PDO codecs from the dictionary (after boot or an SDO change)."""
        self.rpdos = [p for n in range(4) if (p := compile_pdo(self.store, 0x1400 + n, 0x1600 + n, n + 1)) is not None]
        self.tpdos = [p for n in range(4) if (p := compile_pdo(self.store, 0x1800 + n, 0x1A00 + n, n + 1)) is not None]
        self._rpdo_by_cob = {p.cob_id: p for p in self.rpdos if p.valid and p.entries}
        # the synchronous TPDOs with a getter per mapped object, resolved here and not per SYNC: a live
        # process value's reader, else the stored value as SDO reads it (the readers are fixed at __init__)
        readers, get = self.store.readers, self.store.get
        self._sync_tpdos = [
            (p, tuple(readers.get(k) or partial(get, *k) for k in p.entries))
            for p in self.tpdos
            if p.valid and p.entries and 1 <= p.trans_type <= 240
        ]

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
        stored = self.store.values
        # an object's bytes in the PDO are its value as SDO reads it (little-endian, its own size):
        # kept as they came, without canopen's encode per value (the emulator's costliest step at SYNC)
        for key, span, value in zip(pdo.entries, pdo.spans, values, strict=True):
            stored[key] = data[span]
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
        for p, getters in self._sync_tpdos:
            if self._sync_count % p.trans_type == 0:
                self._send(p.cob_id, p.fmt.pack(*[g() for g in getters]))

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
