"""Fault injection: what can go wrong with the robot, applied to the running emulator.

A fault arrives as a SimFault (over Zenoh ``…/sim/fault``, from a scenario file, or from a
test in-process); it is applied at once, logged, reported to the event sink, and undone when
its duration ends (or on ``clear``). A scenario file lists faults with their start times.
"""

from __future__ import annotations

import heapq
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog

from firmware_sim.drive_node import error_register_for
from youbot_hil.protocol.canopen import EmcyCode
from youbot_hil.protocol.messages import SimFault, SimFaultScenario
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, POSE_NODE_ID

if TYPE_CHECKING:
    from firmware_sim.emulator import Emulator

log = structlog.get_logger("firmware_sim.faults")
EventSink = Callable[[str, str, dict[str, Any]], None]


class FaultError(ValueError):
    """A fault that cannot be applied (unknown node, missing value)."""


def load_scenario(path: Path) -> SimFaultScenario:
    """A scenario file: ``[[faults]]`` tables with ``at_s`` and the SimFault fields."""
    data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    return SimFaultScenario.model_validate(data)


class FaultInjector:
    """Applies faults to an emulator and undoes them when they expire."""

    def __init__(self, emulator: Emulator, on_event: EventSink) -> None:
        self.emu = emulator
        self.on_event = on_event
        self.frame_loss = 0.0
        self.frame_loss_node: int | None = None  # None: every node's frames
        self.extra_latency_s = 0.0
        self._undo: list[tuple[float, int, Callable[[], None], str]] = []
        self._scripted: list[tuple[float, int, SimFault]] = []
        self._seq = 0
        self.injected = 0

    def load(self, scenario: SimFaultScenario, start: float) -> None:
        """Schedule every fault of a scenario relative to start."""
        for f in scenario.faults:
            self._seq += 1
            heapq.heappush(self._scripted, (start + (f.at_s or 0.0), self._seq, f))

    def _node(self, fault: SimFault, allowed: tuple[int, ...]) -> int:
        if fault.node is None or fault.node not in allowed:
            raise FaultError(f"{fault.fault} needs node in {allowed}")
        return fault.node

    def _value(self, fault: SimFault) -> float:
        if fault.value is None:
            raise FaultError(f"{fault.fault} needs a value")
        return fault.value

    def apply(self, fault: SimFault, now: float) -> str:
        """Apply one fault now; returns a description. FaultError if it makes no sense."""
        emu = self.emu
        kind = fault.fault
        undo: Callable[[], None] | None = None
        duration = fault.duration_s  # when undo runs and "fault_ended" is published
        all_nodes = (*DRIVE_NODE_IDS, POSE_NODE_ID)
        if kind == "kill_node":
            node = emu.nodes[self._node(fault, all_nodes)]
            node.alive = False
            desc = f"node {node.id} killed (silent, heartbeat too)"
            undo = lambda: emu.revive(node.id)  # noqa: E731
        elif kind == "revive_node":
            emu.revive(self._node(fault, all_nodes))
            desc = f"node {fault.node} revived (boots)"
        elif kind == "emcy":
            code = fault.code if fault.code is not None else EmcyCode.FOLLOWING_ERROR
            nid = self._node(fault, all_nodes)
            if nid == POSE_NODE_ID:
                emu.pose.emcy(code, register=0x81)
            else:
                # the error register bit follows the code's class (over-current sets the current bit);
                # it was always 0x80 (manufacturer), whatever the code
                emu.drive(nid).raise_fault(code, error_register_for(code), now)
            desc = f"node {nid} EMCY 0x{code:04X}"
        elif kind == "stuck_encoder":
            drive = emu.drive(self._node(fault, DRIVE_NODE_IDS))
            drive.set_stuck_encoder(True)
            desc = f"node {drive.id} encoder stuck"
            undo = lambda: drive.set_stuck_encoder(False)  # noqa: E731
        elif kind == "pose_dropout":
            duration = fault.duration_s or self._value(fault)
            emu.pose.dropout_until = now + duration
            desc = f"pose dropout for {duration:.3f} s"
            undo = lambda: None  # noqa: E731 - it ends by itself (a later dropout may extend it); publish the end
        elif kind == "pose_noise_spike":
            duration = fault.duration_s or 0.1
            emu.pose.spike_m = self._value(fault)
            emu.pose.spike_until = now + duration
            desc = f"pose noise +{emu.pose.spike_m * 1e3:.2f} mm for {duration:.3f} s"
            undo = lambda: None  # noqa: E731 - it ends by itself, as a dropout does
        elif kind == "frame_loss":
            p = self._value(fault)
            if not 0.0 <= p <= 1.0:
                raise FaultError("frame_loss value is a probability in [0, 1]")
            if fault.node is not None and fault.node not in all_nodes:
                raise FaultError(f"frame_loss node must be in {all_nodes}")
            self.frame_loss = p
            self.frame_loss_node = fault.node
            desc = f"frame loss p = {p}" + (f" on node {fault.node}" if fault.node is not None else "")
            undo = lambda: setattr(self, "frame_loss", 0.0)  # noqa: E731
        elif kind == "extra_latency":
            s = self._value(fault)
            if not 0.0 <= s <= 1.0:
                raise FaultError("extra_latency value is seconds in [0, 1]")
            self.extra_latency_s = s
            desc = f"extra latency {s * 1e3:.1f} ms on every reply"
            undo = lambda: setattr(self, "extra_latency_s", 0.0)  # noqa: E731
        elif kind == "link_change":
            scale = self._value(fault)
            if not 0.5 <= scale <= 2.0:
                raise FaultError("link_change value is a scale in [0.5, 2]")
            emu.set_link_scale(scale)
            desc = f"arm links scaled by {scale}"
            undo = lambda: emu.set_link_scale(1.0)  # noqa: E731
        elif kind == "payload":
            kg = self._value(fault)
            if not 0.0 <= kg <= 10.0:
                raise FaultError("payload value is kg in [0, 10]")
            emu.plant.set_payload(kg)
            desc = f"payload {kg} kg"
            undo = lambda: emu.plant.set_payload(0.0)  # noqa: E731
        elif kind == "clear":
            self.clear(now)
            desc = "all faults cleared"
        else:  # pragma: no cover - SimFault's Literal admits nothing else
            raise FaultError(f"unknown fault {kind}")
        if undo is not None and duration is not None:
            self._seq += 1
            heapq.heappush(self._undo, (now + duration, self._seq, undo, desc))
        self.injected += 1
        detail = fault.model_dump(exclude_none=True)
        log.warning(
            "fault injected",
            fault=kind,
            description=desc,
            **{k: v for k, v in detail.items() if k != "fault"},
        )
        self.on_event("fault_injected", desc, detail)
        return desc

    def clear(self, now: float) -> None:
        """Undo every active fault."""
        while self._undo:
            _, _, undo, _ = heapq.heappop(self._undo)
            undo()
        self.frame_loss = 0.0
        self.extra_latency_s = 0.0
        self.emu.pose.dropout_until = 0.0
        self.emu.pose.spike_until = 0.0
        for d in self.emu.drives:
            d.set_stuck_encoder(False)
        for nid, node in self.emu.nodes.items():
            if not node.alive:
                self.emu.revive(nid)
        self.emu.set_link_scale(1.0)
        self.emu.plant.set_payload(0.0)

    def next_due(self) -> float:
        """When tick has something to do next (inf if nothing is scheduled)."""
        return min(self._scripted[0][0] if self._scripted else math.inf, self._undo[0][0] if self._undo else math.inf)

    def tick(self, now: float) -> None:
        """Run scripted faults that are due; undo faults whose duration ended."""
        while self._scripted and self._scripted[0][0] <= now:
            _, _, f = heapq.heappop(self._scripted)
            try:
                self.apply(f, now)
            except FaultError as err:
                log.error("scenario fault rejected", fault=f.fault, reason=str(err))
        while self._undo and self._undo[0][0] <= now:
            _, _, undo, desc = heapq.heappop(self._undo)
            undo()
            log.info("fault ended", description=desc)
            self.on_event("fault_ended", desc, {})
