"""CANopen network management of the youBot: boot-up and configuration by SDO.

Runs in a worker thread while the loop keeps reading the bus and hands this module the SDO
responses and boot-up messages (so there is only ever one reader of the bus). The steps are
those of a real master (CiA 302-style): NMT reset, wait for every node's boot-up, check
device type and identity, write heartbeat producer and consumer times, the abort-connection
reaction and mode 9, program the PDO mapping with the canopen library's PDO objects, check
it took, then NMT start. Any failure names the node and the step.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable

import canopen
import structlog
from canopen import objectdictionary as odmod
from pydantic import Field, model_validator

from youbot_hil.hardware.interface import NodeIdentity
from youbot_hil.infra.config_files import Section, data_file
from youbot_hil.infra.eds_paths import DriveEds, PoseEds
from youbot_hil.protocol.canopen import NMT_COB, RPDO_BASE, TPDO_BASE, NmtCommand, Send, SendOnlyNetwork
from youbot_hil.protocol.eds import DRIVE_OBJECTS, POSE_OBJECTS, load_eds
from youbot_hil.protocol.pdo import DRIVE_RPDOS, DRIVE_TPDOS, POSE_TPDOS
from youbot_hil.protocol.youbot import ARM_NODE_IDS, DRIVE_NODE_IDS, MASTER_NODE_ID, POSE_NODE_ID

log = structlog.get_logger("youbot_hil.canopen")

DEVICE_PROFILE_DRIVE = 402
DEVICE_PROFILE_SENSOR = 404
ABORT_QUICK_STOP = 3  # 0x6007: quick stop when the master's heartbeat is lost
MODE_CSV = 9


class CanopenConfig(Section):
    """CANopen network management: EDS files, heartbeats, boot-up, SDO."""

    drive_eds: DriveEds = Field(data_file("youbot_drive.eds"), description="EDS of the 9 drives")
    pose_eds: PoseEds = Field(data_file("youbot_pose_sensor.eds"), description="EDS of the pose sensor")
    master_heartbeat_ms: int = Field(50, ge=10, le=10_000, description="the master's own heartbeat (node 0x7F)")
    node_heartbeat_ms: int = Field(50, ge=10, le=10_000, description="0x1017 written to every node")
    node_heartbeat_timeout_ms: int = Field(
        400, ge=20, le=60_000, description="master's consumer time for each node's heartbeat"
    )
    drive_master_timeout_ms: int = Field(
        400, ge=20, le=60_000, description="0x1016 written to the drives: their consumer time for the master"
    )
    boot_timeout_s: float = Field(5.0, gt=0.0, le=120.0, description="wait for each node's boot-up after NMT reset")
    sdo_timeout_s: float = Field(0.5, gt=0.0, le=10.0)
    enable_timeout_s: float = Field(1.0, gt=0.0, le=30.0, description="wait for the CiA 402 state to follow")

    def object_dictionaries(self) -> dict[int, odmod.ObjectDictionary]:
        """Every node's object dictionary, from the two EDS files (parsed once)."""
        ods = {nid: load_eds(self.drive_eds, nid, DRIVE_OBJECTS) for nid in DRIVE_NODE_IDS}
        ods[POSE_NODE_ID] = load_eds(self.pose_eds, POSE_NODE_ID, POSE_OBJECTS)
        return ods

    @model_validator(mode="after")
    def _times(self) -> CanopenConfig:
        if self.node_heartbeat_timeout_ms <= self.node_heartbeat_ms:
            raise ValueError("node_heartbeat_timeout_ms must exceed node_heartbeat_ms")
        if self.drive_master_timeout_ms <= self.master_heartbeat_ms:
            raise ValueError("drive_master_timeout_ms must exceed master_heartbeat_ms")
        return self


class BringUpError(RuntimeError):
    """The network could not be brought up; the message names the node and the step."""


class CanopenMaster:
    """Brings up the 9 drives and the pose sensor; ``configure`` blocks (call it from a worker)."""

    def __init__(self, send: Send, cfg: CanopenConfig, ods: dict[int, odmod.ObjectDictionary]) -> None:
        self.cfg = cfg
        self._send = send
        self.network = SendOnlyNetwork(send)
        self.nodes: dict[int, canopen.RemoteNode] = {nid: self._add(nid, od) for nid, od in ods.items()}
        self.drives = {nid: self.nodes[nid] for nid in DRIVE_NODE_IDS}
        self.position_limits: dict[int, tuple[int, int]] = {}  #: arm node -> 0x607D min, max (increments)
        self._booted = {nid: threading.Event() for nid in self.nodes}

    def _add(self, node_id: int, od: odmod.ObjectDictionary) -> canopen.RemoteNode:
        node = self.network.add_node(node_id, od)
        node.sdo.RESPONSE_TIMEOUT = self.cfg.sdo_timeout_s
        node.sdo.MAX_RETRIES = 2
        return node

    # --------------------------------------------------------------- fed by the loop

    def on_sdo_response(self, cob_id: int, data: bytes, timestamp: float) -> None:
        """An SDO server response (0x580 + id) seen by the loop."""
        self.network.notify(cob_id, bytearray(data), timestamp)

    def on_bootup(self, node_id: int) -> None:
        """A boot-up message (0x700 + id, state 0) seen by the loop."""
        ev = self._booted.get(node_id)
        if ev is not None:
            ev.set()

    # --------------------------------------------------------------- NMT

    def nmt(self, command: NmtCommand, node_id: int = 0) -> None:
        """Send an NMT command (node 0: all nodes)."""
        self._send(NMT_COB, bytes((int(command), node_id)))

    # --------------------------------------------------------------- bring-up

    def configure(
        self, cancel: threading.Event, progress: Callable[[str], None] = lambda s: None
    ) -> list[NodeIdentity]:
        """Reset, boot-up, SDO configuration, PDO mapping, start; BringUpError on any failure."""
        for ev in self._booted.values():
            ev.clear()
        progress("nmt reset")
        self.nmt(NmtCommand.RESET_NODE)
        self._wait_bootup(cancel)
        identities = []
        for nid, node in self.nodes.items():
            if cancel.is_set():
                raise BringUpError("bring-up cancelled")
            progress(f"configuring node {nid}")
            try:
                identities.append(self._configure_node(nid, node))
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as err:
                raise BringUpError(f"node {nid}: SDO failed: {err}") from err
        progress("nmt start")
        self.nmt(NmtCommand.START)
        return identities

    def _wait_bootup(self, cancel: threading.Event) -> None:
        deadline = time.monotonic() + self.cfg.boot_timeout_s
        for nid, ev in self._booted.items():
            while not ev.wait(0.05):
                if cancel.is_set():
                    raise BringUpError("bring-up cancelled")
                if time.monotonic() > deadline:
                    missing = sorted(n for n, e in self._booted.items() if not e.is_set())
                    raise BringUpError(
                        f"no boot-up from node(s) {missing} within {self.cfg.boot_timeout_s:g} s of NMT reset"
                    )
            log.debug("node booted", node=nid)

    def _configure_node(self, nid: int, node: canopen.RemoteNode) -> NodeIdentity:
        sdo = node.sdo
        device_type = int(sdo[0x1000].raw)
        expected = DEVICE_PROFILE_SENSOR if nid == POSE_NODE_ID else DEVICE_PROFILE_DRIVE
        if device_type & 0xFFFF != expected:
            raise BringUpError(f"node {nid}: device type 0x{device_type:08X} is not CiA {expected}")
        ident = NodeIdentity(
            node_id=nid,
            device_type=device_type,
            name=str(sdo[0x1008].raw),
            vendor=int(sdo[0x1018][1].raw),
            product=int(sdo[0x1018][2].raw),
            revision=int(sdo[0x1018][3].raw),
            serial=int(sdo[0x1018][4].raw),
        )
        sdo[0x1017].raw = self.cfg.node_heartbeat_ms
        if nid in self.drives:
            sdo[0x1016][1].raw = (MASTER_NODE_ID << 16) | self.cfg.drive_master_timeout_ms
            sdo[0x6007].raw = ABORT_QUICK_STOP
            sdo[0x6060].raw = MODE_CSV
            self._program(nid, node, DRIVE_TPDOS, DRIVE_RPDOS)
            if nid in ARM_NODE_IDS and 0x607D in node.object_dictionary:
                # software position limits (increments): the joint limits the controller keeps to
                self.position_limits[nid] = (int(sdo[0x607D][1].raw), int(sdo[0x607D][2].raw))
            if int(sdo[0x6061].raw) != MODE_CSV:
                raise BringUpError(f"node {nid}: mode of operation did not become 9 (csv)")
        else:
            self._program(nid, node, POSE_TPDOS, ())
        log.info("node configured", node=nid, name=ident.name, serial=f"0x{ident.serial:08X}")
        return ident

    def _program(
        self,
        nid: int,
        node: canopen.RemoteNode,
        tpdos: Iterable[tuple[int, tuple[tuple[int, int], ...]]],
        rpdos: Iterable[tuple[int, tuple[tuple[int, int], ...]]],
    ) -> None:
        """Write the PDO plan by SDO (canopen's PdoMap.save: disable, map, enable); others disabled."""
        plan = {("t", n): e for n, e in tpdos} | {("r", n): e for n, e in rpdos}
        for kind, maps, bases in (("t", node.tpdo, TPDO_BASE), ("r", node.rpdo, RPDO_BASE)):
            assert maps.map is not None
            for number, pdo in maps.map.items():
                entries = plan.get((kind, number))
                pdo.clear()
                pdo.cob_id = bases[number - 1] + nid
                pdo.trans_type = 1
                pdo.enabled = entries is not None
                for index, sub in entries or ():
                    pdo.add_variable(index, sub)
                pdo.save()
        for kind, maps in (("t", node.tpdo), ("r", node.rpdo)):
            assert maps.map is not None
            for number, pdo in maps.map.items():
                entries = plan.get((kind, number))
                if entries is None:
                    continue
                pdo.read(from_od=False)  # read back by SDO: what the node really holds
                got = tuple((v.index, v.subindex) for v in pdo.map)
                if got != entries or not pdo.enabled:
                    raise BringUpError(f"node {node.id}: {kind.upper()}PDO{number} mapping read back as {got}")
