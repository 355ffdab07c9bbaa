"""The offline runner: the daemon's own control loop on simulated time, with no bus and no Zenoh.

It runs ``manager.loop.ControlLoop`` (the very loop of ``youbot-hil run``: its lifecycle,
inputs, supervision, tracking, controller and telemetry) against a hardware component it is
given (dependency injection: the emulator's simulated youBot, which youbot_hil never imports),
on a clock whose sleep only moves time forward. An operator script activates the robot and sends
one setpoint once the probe is done (and, if asked, more setpoints at given times along the
first one's trajectory: a trajectory change); the run's history is rebuilt from the loop's own state
telemetry, as a recording's is. So offline figures come from the daemon's cycle, faster than
real time.
"""

from __future__ import annotations

import json
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from youbot_hil.evaluation.analysis import Array, RunHistory
from youbot_hil.hardware.interface import Hardware
from youbot_hil.manager.loop import ControlLoop
from youbot_hil.manager.settings import ManagerSettings
from youbot_hil.protocol.inbound import Rejection
from youbot_hil.protocol.messages import Command, Setpoint


class QuietLog:
    """A logger that says nothing: offline runs report through their result, not the log."""

    def __getattr__(self, level: str) -> Callable[..., None]:
        return lambda *args, **kwargs: None


class SimClock:
    """Simulated time: sleeping to a deadline jumps there."""

    real_time = False

    def __init__(self, t0: float = 1000.0, wall0: float = 1.8e9) -> None:
        self.t = t0
        self._wall = wall0 - t0

    def monotonic(self) -> float:
        """Now (s)."""
        return self.t

    def wall(self) -> float:
        """Now, as a wall-clock time (s since the epoch)."""
        return self._wall + self.t

    def sleep_until(self, deadline: float) -> None:
        """Jump to the deadline (never back)."""
        self.t = max(self.t, deadline)


class ScriptInbound:
    """Admitted messages handed to the loop at its next cycle (what Zenoh and admission would deliver)."""

    def __init__(self) -> None:
        self.queue: list[Command | Setpoint | Rejection] = []
        self.dropped = 0
        self.ring_full = 0

    def drain(self, now: float) -> list[Command | Setpoint | Rejection]:
        """Everything queued since the last cycle."""
        out, self.queue = self.queue, []
        return out


def decoded(payloads: Sequence[bytes]) -> list[dict[str, Any]]:
    """State telemetry payloads as documents."""
    return [json.loads(p) for p in payloads]


@dataclass
class MemoryOutbound:
    """What the loop publishes, kept in memory: the state telemetry as it came, decoded on demand,
    and the events decoded. Bytes, because the garbage collector never scans them: kept decoded, the
    40,000 states of a 200 s run made each of its full collections cost as much as a tenth of the run."""

    payloads: list[bytes] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    estimator_payloads: int = 0
    events_dropped: int = 0
    telemetry_dropped: int = 0

    def state(self, payload: bytes) -> None:
        """…/telemetry/state."""
        self.payloads.append(payload)

    def last_state(self) -> dict[str, Any] | None:
        """The latest state telemetry, decoded (None before the first)."""
        return json.loads(self.payloads[-1]) if self.payloads else None

    @property
    def states(self) -> list[dict[str, Any]]:
        """Every state telemetry so far, decoded."""
        return decoded(self.payloads)

    def estimator(self, payload: bytes) -> None:
        """…/telemetry/estimator (counted only)."""
        self.estimator_payloads += 1

    def timing(self, payload: bytes) -> None:
        """…/telemetry/timing (not kept)."""

    def event(self, payload: bytes) -> None:
        """…/event."""
        self.events.append(json.loads(payload))

    def answer_status(self, payload: Callable[[], bytes]) -> int:
        """Nobody asks offline."""
        return 0

    def flush(self) -> None:
        """Nothing waits to be sent."""


_HISTORY_VECTORS = ("chi", "chi_d", "G", "omega")  #: what the history takes of each state telemetry

#: called after every cycle with the loop and the time along the setpoint's trajectory proper
#: (after its approach; None before the setpoint started): the scenario's hook
CycleHook = Callable[[ControlLoop, float | None], None]


@dataclass
class _Script:
    """The operator of an offline run: activate once inactive, send the setpoint once tracking."""

    activated: bool = False
    sent: bool = False
    approach_s: float | None = None  #: from the daemon's event about the setpoint
    probe_cycles: int = 0
    offset: float | None = None  #: loop time minus trajectory time, once the first setpoint's trajectory runs
    later_sent: int = 0  #: how many of the later setpoints were sent


@dataclass
class OfflineResult:
    """The history of one run and what the loop said."""

    history: RunHistory
    state_payloads: list[bytes]
    events: list[dict[str, Any]]
    cycles: int
    probe_cycles: int
    approach_s: float
    wall_s: float
    loop: ControlLoop

    @property
    def states(self) -> list[dict[str, Any]]:
        """The loop's state telemetry, decoded."""
        return decoded(self.state_payloads)


def run(
    settings: ManagerSettings,
    hardware: Hardware,
    clock: SimClock,
    setpoint: Setpoint,
    duration_s: float,
    truth: Callable[[], Array] | None = None,
    true_jacobian: Callable[[], Array] | None = None,
    on_cycle: CycleHook | None = None,
    timeout_s: float = 600.0,
    later: Sequence[tuple[float, Setpoint]] = (),
) -> OfflineResult:
    """Bring up, activate, probe, follow ``setpoint`` for duration_s past its approach; the history.

    ``truth``: the oracle's Jacobian (evaluation only); ``true_jacobian``: the world's, for the
    Jacobian error of every cycle. ``timeout_s`` of simulated time ends a run that never gets there.
    ``later``: (time along the first setpoint's trajectory, setpoint) pairs, sent in order when
    that time comes; the history's time axis runs on through them (duration_s counts from the
    first trajectory's start).
    """
    wall0 = time.perf_counter()
    inbound, outbound = ScriptInbound(), MemoryOutbound()
    loop = ControlLoop(settings, hardware, inbound, outbound, clock=clock, truth=truth, logger=QuietLog())
    start = clock.monotonic()
    # on the trajectory, per cycle: t, chi, chi_d, G, omega (from the state telemetry) and the Jacobian
    # error; flat arrays of doubles, which the garbage collector does not scan (see MemoryOutbound)
    rows = {name: array("d") for name in ("t", *_HISTORY_VECTORS, "jacobian_error")}
    script = _Script()

    def after_cycle() -> bool:
        st = outbound.last_state()
        if st is None:
            return clock.monotonic() - start > timeout_s
        if st["lifecycle"] == "inactive" and not script.activated:
            inbound.queue.append(Command(command="activate"))
            script.activated = True
        if st["phase"] == "probing":
            script.probe_cycles += 1
        if st["phase"] == "tracking" and not script.sent:
            inbound.queue.append(setpoint)
            script.sent = True
        if script.approach_s is None:
            for ev in outbound.events:
                d = ev.get("detail") or {}
                if d.get("seq") == setpoint.seq and "approach_s" in d:
                    script.approach_s = float(d["approach_s"])
        t_traj = None
        if script.approach_s is not None and st["setpoint_seq"] == setpoint.seq:
            t_traj = st["traj_t"] - script.approach_s
            script.offset = st["t"] - t_traj
        elif script.offset is not None and any(st["setpoint_seq"] == sp.seq for _, sp in later[: script.later_sent]):
            t_traj = st["t"] - script.offset
        if t_traj is not None:
            if script.later_sent < len(later) and t_traj >= later[script.later_sent][0]:
                inbound.queue.append(later[script.later_sent][1])
                script.later_sent += 1
            jerr = float("nan")
            if true_jacobian is not None:
                J = true_jacobian()
                jerr = float(np.linalg.norm(loop.controller.estimator.J - J)) / max(float(np.linalg.norm(J)), 1e-12)
            rows["t"].append(t_traj)
            for name in _HISTORY_VECTORS:
                rows[name].extend(st[name])
            rows["jacobian_error"].append(jerr)
        if on_cycle is not None:
            on_cycle(loop, t_traj)
        if st["lifecycle"] == "fault":
            return True
        return (t_traj is not None and t_traj >= duration_s) or clock.monotonic() - start > timeout_s

    loop.run(until=after_cycle)
    approach = script.approach_s or 0.0
    hist = RunHistory(
        t=np.array(rows["t"]),
        chi=np.array(rows["chi"]).reshape(-1, 3),
        chi_d=np.array(rows["chi_d"]).reshape(-1, 3),
        G=np.array(rows["G"]).reshape(-1, 3),
        omega=np.array(rows["omega"]).reshape(-1, 8),
        jacobian_error=np.array(rows["jacobian_error"]) if true_jacobian is not None else None,
    )
    return OfflineResult(
        history=hist,
        state_payloads=outbound.payloads,
        events=outbound.events,
        cycles=loop.k,
        probe_cycles=script.probe_cycles,
        approach_s=approach,
        wall_s=time.perf_counter() - wall0,
        loop=loop,
    )
