"""The simulated youBot on a CAN bus: nine drives and a pose sensor around one plant.

One loop, one thread: it advances the physics to every SYNC, exactly (and in steps of at most
1 / ``physics_hz`` in between, default 200 Hz, so that the drives look at their joints), lets every
node keep its time (heartbeats, consumer timeouts), applies fault injections, receives
frames from the bus and routes them to the nodes (NMT, SYNC, RPDO, SDO, heartbeats), and
releases the nodes' replies. Replies to one SYNC leave in COB-ID order, as arbitration
would order them, and with ``space_replies`` one frame time apart. Every frame seen or sent
is counted for the bus load. The same code serves SocketCAN, the socketcand hub and python-can's
virtual bus: it only ever talks to a can.BusABC.
"""

from __future__ import annotations

import heapq
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
import structlog

from firmware_sim.bus.load import BusLoadMeter
from firmware_sim.config import EmulatorConfig
from firmware_sim.faults import FaultInjector
from firmware_sim.nodes.drive import DriveNode, error_register_for
from firmware_sim.nodes.pose_sensor import PoseSensorNode
from firmware_sim.nodes.slave import SlaveNode
from firmware_sim.world.kinematics import YoubotKinematics
from firmware_sim.world.plant import Plant
from youbot_hil.infra.canbus import batch_receiver, send_batch
from youbot_hil.protocol.canopen import HEARTBEAT_BASE, NMT_COB, SDO_RX_BASE, SYNC_COB, SendOnlyNetwork
from youbot_hil.protocol.youbot import N_DRIVES, POSE_NODE_ID

log = structlog.get_logger("firmware_sim.emulator")
TruthSink = Callable[[bytes], None]
BURST_S = 0.0002  #: frames received within this of the last catch-up are handled without another
EventSink = Callable[[str, str, dict[str, Any]], None]


@dataclass
class EmulatorStats:
    """Counters of the emulator's bus traffic."""

    frames_rx: int = 0
    frames_tx: int = 0
    syncs: int = 0
    dropped: int = 0  # by the frame-loss fault
    malformed: int = 0
    tx_errors: int = 0
    sdo_requests: int = 0


class Emulator:
    """Nodes, plant and bus; drive it with ``run`` (a thread) or ``poll`` (tests)."""

    def __init__(
        self,
        cfg: EmulatorConfig,
        bus: can.BusABC,
        on_event: EventSink | None = None,
        on_truth: TruthSink | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.bus = bus
        self._receive = batch_receiver(bus)
        self.clock = clock
        self._on_event = on_event
        self._on_truth = on_truth
        self.nominal = YoubotKinematics()
        self.plant = Plant(cfg.plant, YoubotKinematics())
        self.network = SendOnlyNetwork(self._transmit)
        self.drives = [
            DriveNode(j, cfg.drive_eds, self.network, self.plant, cfg.encoder_fault_delay_s) for j in range(N_DRIVES)
        ]
        self.pose = PoseSensorNode(
            POSE_NODE_ID,
            cfg.pose_eds,
            self.network,
            self.plant,
            noise_m=cfg.pose.noise_m,
            latency_s=cfg.pose.latency_s,
            seed=cfg.seed,
        )
        self.nodes: dict[int, SlaveNode] = {n.id: n for n in [*self.drives, self.pose]}
        self.meter = BusLoadMeter(cfg.can.bitrate)
        self.faults = FaultInjector(self, self._event)
        self.stats = EmulatorStats()
        self.rng = np.random.default_rng(cfg.seed + 1)
        self.now = clock()
        self._dt = 1.0 / cfg.physics_hz
        self._phys_t = self.now
        self._out: list[tuple[float, int, int, bytes]] = []
        self._seq = 0
        self._bus_free = 0.0
        self._batch: list[tuple[int, bytes]] | None = None
        self._rpdo_route: dict[int, SlaveNode] = {}
        self._J = np.zeros((3, 8))
        self._started = False

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Power on: every node boots and says so on the bus."""
        self.now = self._phys_t = self.clock()
        for node in self.nodes.values():
            node.boot(self.now)
        self._routes()
        self._flush(self.now)
        self._started = True
        log.info("emulator started", nodes=sorted(self.nodes), bus=self.cfg.can.bus, physics_hz=self.cfg.physics_hz)

    def run(self, stop: threading.Event) -> None:
        """Serve the bus until stop is set."""
        if not self._started:
            self.start()
        while not stop.is_set():
            self.poll(0.002)

    def drive(self, node_id: int) -> DriveNode:
        """The drive with this node ID."""
        node = self.nodes[node_id]
        if not isinstance(node, DriveNode):
            raise KeyError(f"node {node_id} is not a drive")
        return node

    # ------------------------------------------------------------------ what faults do (FaultTarget)

    def kill(self, node_id: int) -> None:
        """The node goes silent, its heartbeat too."""
        self.nodes[node_id].alive = False

    def revive(self, node_id: int) -> None:
        """A killed node comes back: it reboots."""
        node = self.nodes[node_id]
        node.alive = True
        node.reset_application()
        node.boot(self.now)
        self._routes()

    def dead_nodes(self) -> list[int]:
        """The nodes that are silent."""
        return [nid for nid, n in self.nodes.items() if not n.alive]

    def emergency(self, node_id: int, code: int) -> None:
        """A drive faults with this EMCY code (its error register bit by the code's class); the sensor reports it."""
        if node_id == POSE_NODE_ID:
            self.pose.emcy(code, register=0x81)
        else:
            self.drive(node_id).raise_fault(code, error_register_for(code), self.now)

    def stick_encoder(self, node_id: int, stuck: bool) -> None:
        """A drive's encoder stops counting (or counts again)."""
        self.drive(node_id).set_stuck_encoder(stuck)

    def pose_dropout(self, until: float) -> None:
        """The pose sensor stops updating until then."""
        self.pose.dropout_until = until

    def pose_noise(self, extra_m: float, until: float) -> None:
        """Extra pose noise until then."""
        self.pose.spike_m = extra_m
        self.pose.spike_until = until

    def set_link_scale(self, scale: float) -> None:
        """Model mismatch: the world's arm links change length (the controller is not told)."""
        self.plant.kinematics = YoubotKinematics(self.nominal.geometry.scaled(scale))

    def set_payload(self, kg: float) -> None:
        """A load in the gripper: the arm joints respond slower."""
        self.plant.set_payload(kg)

    def inject(self, fault: Any) -> str:
        """Apply a SimFault now (tests and the Zenoh link call this)."""
        return self.faults.apply(fault, self.now)

    # ------------------------------------------------------------------ the loop

    def poll(self, max_wait: float) -> None:
        """One iteration: advance time, wait for frames up to max_wait, handle what came."""
        now = self.clock()
        self._advance(now)
        # Physics catches up whenever the loop runs (_advance), so it needs no wake-up of its own (a
        # wake-up per physics step would cost more CPU than the physics): sleep until a frame comes, a
        # reply or a node or fault timer is due, or max_wait passes. Heartbeats and consumer timeouts
        # keep their exact times; a fault the physics detects (joint limit, stuck encoder) is reported
        # at the next wake-up: the next frame (every SYNC) or max_wait at the latest.
        wake = self._out[0][0] if self._out else math.inf
        for node in self.nodes.values():
            if node.alive:
                wake = min(wake, node.next_timer())
        wake = min(wake, self.faults.next_due())
        wait = max(0.0, min(max_wait, wake - self.clock()))
        try:
            msgs = self._receive(wait)
        except can.CanError as err:
            self.stats.tx_errors += 1
            log.error("bus receive failed", error=str(err))
            time.sleep(max_wait)
            return
        while msgs:
            for msg in msgs:
                now = self.clock()
                # the frames of one burst (a cycle's RPDOs come in one read) share one catch-up: physics
                # steps are 5 ms apart by default, and a node timer is kept to within BURST_S
                if now - self.now >= BURST_S:
                    self._advance(now)
                self._on_frame(msg, now)
            try:
                msgs = self._receive(0.0)
            except can.CanError:
                msgs = ()
        self._flush(self.clock())

    def _advance(self, now: float) -> None:
        """Physics up to now, node timers, fault timers, due replies (nothing if already done for now)."""
        if now == self.now:  # a SYNC's frame caught up, then _physics_to asks again for the same instant
            return
        self.now = now
        if now - self._phys_t > 10.0:  # suspended for long: do not replay more than 10 s
            self._phys_t = now - 10.0
        dt = self._dt
        drives = self.drives
        plant = self.plant
        while self._phys_t + dt <= now:
            t = self._phys_t
            for d in drives:
                d.update(t)
            if plant.at_rest():
                # nothing moves and nothing is told to: the world stays as it is until the next event
                # (every state change of a drive is one): the whole interval in one exact piece
                plant.advance(now - t)
                self._phys_t = now
                break
            plant.step(dt)
            self._phys_t = t + dt
        for node in self.nodes.values():
            if node.alive:
                node.tick(now)
        self.faults.tick(now)
        self._flush(now)

    def _physics_to(self, now: float) -> None:
        """Physics exactly up to now: the 1 ms steps, then the part of one step left (the integration is
        exact for any length). A SYNC latches encoders and pose at its own time, as real drives and a
        tracker do; at the last whole step instead, the sample was up to 1 ms old (0.16 mm along the
        paper's circle), an age that jumps as the SYNC's arrival jitters across the grid: over the bus
        the tracking error followed the feedback latency by 0.13 mm per ms. The next steps count from
        here, so the drives' new targets (applied at this SYNC) act from it too."""
        self._advance(now)
        rest = now - self._phys_t
        if rest > 0.0:
            t = self._phys_t
            for d in self.drives:
                d.update(t)
            self.plant.step(rest)
            self._phys_t = now

    # ------------------------------------------------------------------ receive

    def _on_frame(self, msg: can.Message, now: float) -> None:
        st = self.stats
        st.frames_rx += 1
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            st.malformed += 1
            return
        cid = msg.arbitration_id
        data = bytes(msg.data)
        self.meter.add(now, len(data))
        if cid == SYNC_COB:
            st.syncs += 1
            self._on_sync(now)
        elif (rnode := self._rpdo_route.get(cid)) is not None:
            if rnode.alive:
                rnode.on_rpdo(cid, data)
        elif cid == NMT_COB:
            if len(data) != 2:
                st.malformed += 1
                return
            command, target = data[0], data[1]
            for node in self.nodes.values():
                if node.alive and target in (0, node.id):
                    node.on_nmt(command, now)
            self._routes()
        elif SDO_RX_BASE < cid <= SDO_RX_BASE + 0x7F:
            server = self.nodes.get(cid - SDO_RX_BASE)
            if server is None or not server.alive:
                return
            if len(data) != 8:
                st.malformed += 1
                return
            st.sdo_requests += 1
            server.on_sdo(data, now)
            self._routes()
        elif HEARTBEAT_BASE < cid <= HEARTBEAT_BASE + 0x7F and len(data) >= 1:
            producer = cid - HEARTBEAT_BASE
            for node in self.nodes.values():
                if node.alive:
                    node.on_heartbeat(producer, now)

    def _on_sync(self, now: float) -> None:
        """Every node acts on SYNC; their replies leave in arbitration (COB-ID) order."""
        self._physics_to(now)
        self._batch = []
        for node in self.nodes.values():
            if node.alive:
                node.on_sync(now)
        batch, self._batch = self._batch, None
        for cob, data in sorted(batch, key=lambda f: f[0]):
            self._schedule(cob, data, now)
        if self._on_truth is not None and self.stats.syncs % self.cfg.truth_decimation == 0:
            self._on_truth(self.truth_json(now))

    def _routes(self) -> None:
        self._rpdo_route = {cob: n for n in self.nodes.values() for cob in n.rpdo_cob_ids()}

    # ------------------------------------------------------------------ transmit

    def _transmit(self, cob_id: int, data: bytes) -> None:
        """A node sends a frame (it is released by _flush)."""
        node = self.nodes.get(cob_id & 0x7F)
        if node is not None and not node.alive:
            return
        if self._batch is not None:
            self._batch.append((cob_id, data))
        else:
            self._schedule(cob_id, data, self.now)

    def _schedule(self, cob_id: int, data: bytes, now: float) -> None:
        f = self.faults
        if f.frame_loss > 0.0 and f.frame_loss_node in (None, cob_id & 0x7F) and self.rng.random() < f.frame_loss:
            self.stats.dropped += 1
            return
        release = now + self.faults.extra_latency_s
        if self.cfg.space_replies:
            release = max(release, self._bus_free)
            self._bus_free = release + self.meter.transmit_s(len(data))
        self._seq += 1
        heapq.heappush(self._out, (release, self._seq, cob_id, data))

    def _flush(self, now: float) -> None:
        """Release the due replies, all in one batch (the hub: one write per client; SocketCAN and the
        virtual bus: one frame at a time, as before). A failed send costs the frames not yet sent."""
        out = self._out
        if not out or out[0][0] > now:
            return
        msgs = []
        while out and out[0][0] <= now:
            _, _, cob, data = heapq.heappop(out)
            # positional: python-can's keyword parsing cost as much as the rest of the constructor
            msgs.append(can.Message(0.0, cob, False, False, False, None, None, data))
        try:
            send_batch(self.bus, msgs)
        except can.CanError as err:
            self.stats.tx_errors += 1
            if self.stats.tx_errors % 1000 == 1:
                log.error("bus send failed", error=str(err), errors=self.stats.tx_errors)
            return
        self.stats.frames_tx += len(msgs)
        self.meter.add_batch(now, [len(m.data) for m in msgs])

    # ------------------------------------------------------------------ ground truth and events

    def truth_json(self, now: float) -> bytes:
        """The SimTruth message of this instant, encoded directly (the hot path of the emulator)."""
        st = self.plant.state
        chi = self.plant.chi()
        J = self.plant.jacobian(self._J)
        doc = {
            "t": now,
            "stamp": time.time(),
            "chi": chi.tolist(),
            "J": J.tolist(),
            "base": st.base.tolist(),
            "theta": st.angle[4:].tolist(),
            "bus_load_pct": self.meter.load_pct(now),
            "frames": self.meter.frames,
        }
        return json.dumps(doc).encode()

    def _event(self, kind: str, message: str, detail: dict[str, Any]) -> None:
        if self._on_event is not None:
            self._on_event(kind, message, detail)

    def bus_load_pct(self) -> float:
        """Bus load over the last second."""
        return self.meter.load_pct(self.clock())
