"""Fault injection: what can go wrong with the robot, applied to the running emulator.

A fault arrives as a SimFault (over Zenoh ``…/sim/fault``, from a scenario file, or from a
test in-process); it is applied at once, logged, reported to the event sink, and undone when
its duration ends (or on ``clear``). A scenario file lists faults with their start times. The
injector acts on the robot only through the few operations of ``FaultTarget``; frame loss and
extra latency are its own state, which the bus side of the emulator reads.
"""

from __future__ import annotations

import heapq
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import structlog

from youbot_hil.protocol.canopen import EmcyCode
from youbot_hil.protocol.messages import SimFault, SimFaultScenario
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, POSE_NODE_ID

log = structlog.get_logger("firmware_sim.faults")
EventSink = Callable[[str, str, dict[str, Any]], None]


class FaultTarget(Protocol):
    """What a fault can do to the simulated robot."""

    def kill(self, node_id: int) -> None:
        """The node goes silent (its heartbeat too)."""

    def revive(self, node_id: int) -> None:
        """The node comes back: it boots."""

    def dead_nodes(self) -> list[int]:
        """The nodes that are silent."""

    def emergency(self, node_id: int, code: int) -> None:
        """The node reports an error (a drive faults with it)."""

    def stick_encoder(self, node_id: int, stuck: bool) -> None:
        """A drive's encoder stops counting (or counts again)."""

    def pose_dropout(self, until: float) -> None:
        """The pose sensor stops updating until then (0: now)."""

    def pose_noise(self, extra_m: float, until: float) -> None:
        """The pose sensor gets extra noise until then (0: now)."""

    def set_link_scale(self, scale: float) -> None:
        """The arm's links change length (the controller is not told)."""

    def set_payload(self, kg: float) -> None:
        """A load in the gripper."""


class FaultError(ValueError):
    """A fault that cannot be applied (unknown node, missing value)."""


def load_scenario(path: Path) -> SimFaultScenario:
    """A scenario file: ``[[faults]]`` tables with ``at_s`` and the SimFault fields."""
    data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    return SimFaultScenario.model_validate(data)


class FaultInjector:
    """Applies faults to an emulator and undoes them when they expire."""

    def __init__(self, target: FaultTarget, on_event: EventSink) -> None:
        self.robot = target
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

    def _value(self, fault: SimFault, bounds: tuple[float, float, str] | None = None) -> float:
        """The fault's value; with bounds (low, high, what it is), checked to lie in them."""
        if fault.value is None:
            raise FaultError(f"{fault.fault} needs a value")
        if bounds is not None and not bounds[0] <= fault.value <= bounds[1]:
            raise FaultError(f"{fault.fault} value is {bounds[2]} in [{bounds[0]:g}, {bounds[1]:g}]")
        return fault.value

    def apply(self, fault: SimFault, now: float) -> str:
        """Apply one fault now; returns a description. FaultError if it makes no sense."""
        robot = self.robot
        kind = fault.fault
        undo: Callable[[], None] | None = None
        duration = fault.duration_s  # when undo runs and "fault_ended" is published
        all_nodes = (*DRIVE_NODE_IDS, POSE_NODE_ID)
        if kind == "kill_node":
            nid = self._node(fault, all_nodes)
            robot.kill(nid)
            desc = f"node {nid} killed (silent, heartbeat too)"
            undo = lambda: robot.revive(nid)  # noqa: E731
        elif kind == "revive_node":
            robot.revive(self._node(fault, all_nodes))
            desc = f"node {fault.node} revived (boots)"
        elif kind == "emcy":
            code = fault.code if fault.code is not None else EmcyCode.FOLLOWING_ERROR
            nid = self._node(fault, all_nodes)
            robot.emergency(nid, code)
            desc = f"node {nid} EMCY 0x{code:04X}"
        elif kind == "stuck_encoder":
            nid = self._node(fault, DRIVE_NODE_IDS)
            robot.stick_encoder(nid, True)
            desc = f"node {nid} encoder stuck"
            undo = lambda: robot.stick_encoder(nid, False)  # noqa: E731
        elif kind == "pose_dropout":
            duration = fault.duration_s or self._value(fault)
            robot.pose_dropout(now + duration)
            desc = f"pose dropout for {duration:.3f} s"
            undo = lambda: None  # noqa: E731 - it ends by itself (a later dropout may extend it); publish the end
        elif kind == "pose_noise_spike":
            duration = fault.duration_s or 0.1
            spike = self._value(fault)
            robot.pose_noise(spike, now + duration)
            desc = f"pose noise +{spike * 1e3:.2f} mm for {duration:.3f} s"
            undo = lambda: None  # noqa: E731 - it ends by itself, as a dropout does
        elif kind == "frame_loss":
            p = self._value(fault, (0.0, 1.0, "a probability"))
            if fault.node is not None and fault.node not in all_nodes:
                raise FaultError(f"frame_loss node must be in {all_nodes}")
            self.frame_loss = p
            self.frame_loss_node = fault.node
            desc = f"frame loss p = {p}" + (f" on node {fault.node}" if fault.node is not None else "")
            undo = lambda: setattr(self, "frame_loss", 0.0)  # noqa: E731
        elif kind == "extra_latency":
            s = self._value(fault, (0.0, 1.0, "seconds"))
            self.extra_latency_s = s
            desc = f"extra latency {s * 1e3:.1f} ms on every reply"
            undo = lambda: setattr(self, "extra_latency_s", 0.0)  # noqa: E731
        elif kind == "link_change":
            scale = self._value(fault, (0.5, 2.0, "a scale"))
            robot.set_link_scale(scale)
            desc = f"arm links scaled by {scale}"
            undo = lambda: robot.set_link_scale(1.0)  # noqa: E731
        elif kind == "payload":
            kg = self._value(fault, (0.0, 10.0, "kg"))
            robot.set_payload(kg)
            desc = f"payload {kg} kg"
            undo = lambda: robot.set_payload(0.0)  # noqa: E731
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
        robot = self.robot
        robot.pose_dropout(0.0)
        robot.pose_noise(0.0, 0.0)
        for nid in DRIVE_NODE_IDS:
            robot.stick_encoder(nid, False)
        for nid in robot.dead_nodes():
            robot.revive(nid)
        robot.set_link_scale(1.0)
        robot.set_payload(0.0)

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
