"""The fixed-rate loop: one thread that owns the bus, the lifecycle and the controller.

Every period, on an absolute CLOCK_MONOTONIC deadline: SYNC, feedback until every expected
frame is in or the feedback deadline passes, inbound commands and setpoints (polled this late
so that an estop or a setpoint acts in this cycle's commands), supervision, the control law,
one RPDO per drive, the master's
heartbeat when due, telemetry handed to Zenoh (non-blocking puts), status queries, and the
systemd watchdog while healthy. Between cycles it serves the bus (heartbeats, EMCY, SDO for
the bring-up, which runs in a worker thread). Overruns are counted and whole periods are
skipped, never caught up in a burst.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import structlog

from youbot_hil import __version__
from youbot_hil.config import DaemonConfig
from youbot_hil.control.controller import Phase, TaskSpaceController
from youbot_hil.control.trajectory import Hold, Sequenced, Trajectory
from youbot_hil.hardware.base_kinematics import Odometry
from youbot_hil.hardware.canopen_ids import NmtCommand
from youbot_hil.hardware.canopen_master import BringUpError, NodeIdentity
from youbot_hil.hardware.cia402 import (
    CMD_DISABLE_VOLTAGE,
    CMD_ENABLE_OPERATION,
    CMD_QUICK_STOP,
    CMD_SHUTDOWN,
    controlword_towards,
    state_from_statusword,
)
from youbot_hil.hardware.cia402 import State as DriveState
from youbot_hil.hardware.driver import BusError, YoubotCanDriver
from youbot_hil.hardware.joint_space import JointSpace
from youbot_hil.hardware.youbot import DRIVE_NODE_IDS
from youbot_hil.manager import realtime
from youbot_hil.manager.clock import sleep_until
from youbot_hil.manager.lifecycle import Lifecycle, State
from youbot_hil.manager.sdnotify import SdNotifier
from youbot_hil.manager.supervisor import Supervisor, Verdict
from youbot_hil.manager.timing import LoopStats
from youbot_hil.messages import Command, Event, EventKind, Setpoint, Status, TimingTelemetry
from youbot_hil.telemetry import estimator_json, state_json
from youbot_hil.transport.admission import Admission, Rejection

log = structlog.get_logger("youbot_hil.loop")
N = len(DRIVE_NODE_IDS)
SYNC_STATES = (State.INACTIVE, State.ACTIVE, State.FAULT)
SERVE_GUARD_S = 0.0003  # stop serving the bus this long before the deadline, then sleep to it exactly
MAX_INBOUND_PER_CYCLE = 16


class Inbound(Protocol):
    """Where setpoints and commands come from (ZenohInbound)."""

    def drain(self, max_per_key: int) -> Iterable[tuple[str, str, bytes]]:
        """(kind, key, payload) that arrived since the last call."""


class Outbound(Protocol):
    """Where telemetry, events and status go (ZenohOutbound)."""

    def state(self, payload: bytes) -> None: ...
    def estimator(self, payload: bytes) -> None: ...
    def timing(self, payload: bytes) -> None: ...
    def event(self, payload: bytes) -> None: ...
    def answer_status(self, payload_for: object) -> int: ...


@dataclass
class Counters:
    """What the status reports besides the lifecycle."""

    cycles: int = 0
    faults: int = 0
    estops: int = 0
    setpoints_accepted: int = 0
    commands_accepted: int = 0
    rejected: int = 0
    bringups: int = 0
    status_queries: int = 0
    watchdog_pings: int = 0


class ControlLoop:
    """Runs in the thread that calls ``run`` (the main thread of ``youbot-hil run``)."""

    def __init__(
        self,
        cfg: DaemonConfig,
        driver: YoubotCanDriver,
        inbound: Inbound,
        outbound: Outbound,
        notifier: SdNotifier | None = None,
    ) -> None:
        self.cfg = cfg
        self.period = cfg.period
        self.driver = driver
        self.inbound = inbound
        self.out = outbound
        self.notifier = notifier or SdNotifier({})
        self.admission = Admission(cfg.setpoints, cfg.limits)
        self.lifecycle = Lifecycle(self._on_transition)
        self.supervisor = Supervisor(cfg.supervision, cfg.canopen)
        self.stats = LoopStats(cfg.loop.stats_window)
        self.counters = Counters()
        self.js = JointSpace()
        self.odometry = Odometry()
        self.controller = TaskSpaceController(cfg.controller, self.period)
        self.identities: list[NodeIdentity] = []
        self.k = 0
        self._event_seq = 0
        self._stop = threading.Event()
        self._cancel = threading.Event()
        self._worker: threading.Thread | None = None
        self._bringup: tuple[bool, str, list[NodeIdentity]] | None = None
        self._bus_ok = False
        self._estop = False
        self._ready_sent = False
        self._activated_at = 0.0
        self._tx_error_cycles = 0
        self._cycle_tx_error = False
        self._hb_next = 0.0
        self._wd_last = 0.0
        self._last_overrun_log = -math.inf
        self._overruns_unlogged = 0
        self._gap = True
        self._pose_lag = -1  # (SYNCs sent - pose counter) mod 256 of the last sample used
        self._pending: Setpoint | None = None
        self._setpoint_at = 0.0
        self.traj: Trajectory | None = None
        self._traj_seq = 0
        self.traj_t0 = 0.0
        self.traj_t = 0.0
        self.phase = "idle"
        self._cw = [CMD_SHUTDOWN] * N
        self._zero = [0] * N
        self._target = [0] * N
        self._omega = np.zeros(8)
        self._chi_d = np.zeros(3)
        self._chi_d_dot = np.zeros(3)
        self._q = np.zeros(8)
        self._rate_limited_since = 0
        self._rate_event_at = 0.0
        self.last_wake = 0.0
        self._cmd_seq = 0

    # ================================================================= running

    def request_stop(self) -> None:
        """Ask the loop to shut down (signal handlers call this)."""
        self._stop.set()

    def run(self) -> int:
        """Run until stopped; returns the process exit code."""
        applied, warnings = realtime.apply(self.cfg.loop)
        for w in warnings:
            log.warning("realtime", detail=w)
        if applied:
            log.info("realtime", applied=applied)
        self._begin_configuring("start")
        period = self.period
        deadline = time.monotonic() + period
        while not self._stop.is_set():
            self._wait(deadline)
            wake = time.monotonic()
            late = wake - deadline  # reported as is: a stall shows in the jitter, as in the floor's
            if late >= period:  # whole periods missed: skip them, never burst
                missed = int(late // period)
                self.stats.skipped += missed
                deadline += missed * period
                self.controller.mark_gap()
                self._gap = True
            self._cycle(deadline, wake, late)
            deadline += period
            if time.monotonic() > deadline:
                self.stats.overruns += 1
                self._log_overrun(wake)
        self._shutdown()
        return 0

    def _wait(self, deadline: float) -> None:
        """Serve the bus until just before the deadline, then sleep to it exactly."""
        if self._bus_ok or self.lifecycle.state is State.CONFIGURING:
            try:
                self.driver.poll_until(deadline - SERVE_GUARD_S)
            except BusError as f:
                self._bus_fault(f, time.monotonic())
        sleep_until(deadline)

    def _log_overrun(self, now: float) -> None:
        self._overruns_unlogged += 1
        if now - self._last_overrun_log >= self.cfg.loop.overrun_log_interval_s:
            log.warning(
                "loop overrun",
                overruns=self.stats.overruns,
                since_last_log=self._overruns_unlogged,
                skipped_periods=self.stats.skipped,
            )
            self._last_overrun_log = now
            self._overruns_unlogged = 0

    # ================================================================= one cycle

    def _cycle(self, deadline: float, wake: float, late: float) -> None:
        self.k += 1
        self.counters.cycles += 1
        self.last_wake = wake
        self._cycle_tx_error = False
        if self.lifecycle.state is State.CONFIGURING:
            self._check_bringup(wake)
        st = self.lifecycle.state
        latency_us = 0.0
        compute_us = 0.0
        if st in SYNC_STATES and self._bus_ok:
            drv = self.driver
            try:
                drv.sync()
                complete = drv.collect(drv.t_sync + self.cfg.loop.feedback_timeout * self.period)
                if complete:
                    latency_us = (drv.t_last_frame - drv.t_sync) * 1e6
            except BusError as f:
                complete = False
                self._bus_fault(f, wake)
            now = t_feedback = time.monotonic()
            # commands and setpoints as late as possible, yet before this cycle's RPDOs: an estop
            # or a new setpoint acts in the very next commands that leave
            self._inbound(now)
            if self.lifecycle.state in SYNC_STATES and self._bus_ok:
                verdict = Verdict()
                if self.lifecycle.state in (State.INACTIVE, State.ACTIVE):
                    verdict = self.supervisor.check(drv, now)
                    if verdict.fault is not None:
                        self._fault(verdict.fault)
                self._odometry()
                cw, target = self._commands(verdict, complete, now)
                if self._bus_ok:
                    try:
                        drv.command(cw, target)
                    except BusError as f:
                        self._bus_fault(f, now)
            compute_us = (time.monotonic() - t_feedback) * 1e6  # feedback in -> commands out
        else:
            self._inbound(wake)
        now = time.monotonic()
        self._heartbeat(now)
        self._tx_health()
        self.stats.add(late * 1e6, compute_us, latency_us)
        self._telemetry(wake)
        self.counters.status_queries += self.out.answer_status(self._status_json)
        self._watchdog(wake, deadline, now)

    # ----------------------------------------------------------------- inbound

    def _inbound(self, now: float) -> None:
        for kind, key, payload in self.inbound.drain(MAX_INBOUND_PER_CYCLE):
            got: Command | Setpoint | Rejection
            if kind == "cmd":
                got = self.admission.command(key, payload, now)
            elif kind == "setpoint":
                got = self.admission.setpoint(key, payload, now)
            else:
                got = Rejection(key, "unknown key (expected …/setpoint or …/cmd)", len(payload))
            if isinstance(got, Rejection):
                self._rejected(got, now)
            elif isinstance(got, Command):
                self.counters.commands_accepted += 1
                self._command(got, now)
            else:
                self.counters.setpoints_accepted += 1
                self._setpoint(got, now)
        if self._rate_limited_since and now - self._rate_event_at >= 1.0:
            self._event(
                "rejected",
                f"{self._rate_limited_since} messages rejected by the rate limit",
                reason="rate limit",
                detail={"count": self._rate_limited_since},
            )
            self._rate_limited_since = 0
            self._rate_event_at = now

    def _rejected(self, r: Rejection, now: float) -> None:
        self.counters.rejected += 1
        if r.rate_limited:  # a flood: one event per second, not one per message
            if self._rate_limited_since == 0 and now - self._rate_event_at >= 1.0:
                self._rate_event_at = now - 1.0
            self._rate_limited_since += 1
            return
        self._event(
            "rejected",
            f"rejected input on {r.key}",
            reason=r.reason,
            detail={"key": r.key, "bytes": r.size, "seq": r.seq},
        )

    def _command(self, cmd: Command, now: float) -> None:
        st = self.lifecycle.state
        c = cmd.command
        self._cmd_seq = cmd.seq
        if self._command_refusal(cmd, st) is None:
            self._event("info", f"command {c} accepted", detail={"command": c, "seq": cmd.seq, "state": st.value})
        if c == "estop":
            self.counters.estops += 1
            self._estop = True
            if st is State.ACTIVE:
                self._leave_active()
                self.lifecycle.to(State.INACTIVE, "estop")
            else:
                self._event("info", "estop", reason="estop", detail={"state": st.value})
        elif (why := self._command_refusal(cmd, st)) is not None:
            self._refuse(c, why)
        elif c == "activate":
            self._activated_at = now
            self._estop = False
            self.lifecycle.to(State.ACTIVE, "activate")
        elif c == "deactivate":
            self._leave_active()
            self.lifecycle.to(State.INACTIVE, "deactivate")
        elif c == "reset":
            self._begin_configuring("reset")
        elif c == "controller":
            assert cmd.controller is not None
            params = self.cfg.controller.model_copy(update={"name": cmd.controller})
            self.controller = TaskSpaceController(params, self.period)
            self._event("info", f"controller {cmd.controller} selected", detail={"controller": cmd.controller})

    @staticmethod
    def _command_refusal(cmd: Command, st: State) -> str | None:
        """Why a command cannot be carried out in this state (None: it can). estop always can."""
        c = cmd.command
        if c == "activate" and st is not State.INACTIVE:
            return f"activate needs inactive, not {st.value}"
        if c == "deactivate" and st is not State.ACTIVE:
            return f"deactivate needs active, not {st.value}"
        if c == "reset" and st not in (State.FAULT, State.INACTIVE):
            return f"reset needs fault or inactive, not {st.value}"
        if c == "controller" and st is State.ACTIVE:
            return "deactivate before selecting a controller"
        return None

    def _refuse(self, command: str, reason: str) -> None:
        self.counters.rejected += 1
        self._event(
            "rejected", f"command {command} refused", reason=reason, detail={"command": command, "seq": self._cmd_seq}
        )

    def _setpoint(self, sp: Setpoint, now: float) -> None:
        self._setpoint_at = now
        if self.lifecycle.state is State.ACTIVE and self.controller.phase is Phase.TRACKING:
            self._start_trajectory(sp, now)
        else:
            self._pending = sp
            self._event(
                "info",
                f"setpoint {sp.target.kind} accepted (starts when tracking)",
                detail={"seq": sp.seq, "kind": sp.target.kind},
            )

    def _start_trajectory(self, sp: Setpoint | None, now: float) -> None:
        """Follow sp (None: hold here) from now; the event says how the trajectory is laid out."""
        self.traj = self.admission.trajectory(sp, self.driver.chi.copy()) if sp else Hold(self.driver.chi)
        self.traj_t0 = now
        self._traj_seq = sp.seq if sp else 0
        self._pending = None
        if sp is not None:
            approach = self.traj.first.duration if isinstance(self.traj, Sequenced) else 0.0
            self._event(
                "info",
                f"setpoint {sp.target.kind} accepted",
                detail={
                    "seq": sp.seq,
                    "kind": sp.target.kind,
                    "approach_s": approach,
                    "duration_s": self.traj.duration,
                },
            )

    # ----------------------------------------------------------------- lifecycle actions

    def _begin_configuring(self, reason: str) -> None:
        self._cancel.set()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        self._cancel = threading.Event()
        self._leave_active()
        self.controller.forget()
        self.lifecycle.to(State.CONFIGURING, reason)
        self.counters.bringups += 1
        self._bringup = None
        try:
            self.driver.open()
            self._bus_ok = True
        except BusError as f:
            self._bus_ok = False
            self.lifecycle.to(State.FAULT, f.reason)
            return
        cancel = self._cancel

        def work() -> None:
            try:
                ids = self.driver.master.configure(cancel, lambda s: log.debug("bring-up", step=s))
                self._bringup = (True, "configured", ids)
            except BringUpError as err:
                self._bringup = (False, str(err), [])
            except BusError as f:
                self._bringup = (False, f.reason, [])

        self._worker = threading.Thread(target=work, name="bring-up", daemon=True)
        self._worker.start()

    def _check_bringup(self, now: float) -> None:
        res = self._bringup
        if res is None:
            return
        ok, why, ids = res
        self._bringup = None
        if not ok:
            self.lifecycle.to(State.FAULT, f"bring-up failed: {why}")
            return
        self.identities = ids
        self.supervisor.arm(now + 2.0 * self.cfg.canopen.node_heartbeat_ms / 1000.0)
        self.odometry.reset()
        self._gap = True
        self.lifecycle.to(State.INACTIVE, "configured")
        if not self._ready_sent:
            self.notifier.ready("inactive")
            self._ready_sent = True

    def _leave_active(self) -> None:
        self.controller.stop()
        self.traj = None
        self._traj_seq = 0
        self._pending = None
        self.phase = "idle"
        self._omega[...] = 0.0

    def _fault(self, reason: str) -> None:
        if self.lifecycle.state is State.FAULT:
            return
        self._leave_active()
        self.counters.faults += 1
        self.lifecycle.to(State.FAULT, reason)

    def _bus_fault(self, f: BusError, now: float) -> None:
        self._cycle_tx_error = True
        if f.transient:
            return  # counted by _tx_health; a fault once it persists
        self._bus_ok = False
        if self.lifecycle.state is State.CONFIGURING:
            self._cancel.set()
            self.lifecycle.to(State.FAULT, f.reason)
        else:
            self._fault(f.reason)

    def _tx_health(self) -> None:
        if not self._cycle_tx_error:
            self._tx_error_cycles = 0
            return
        self._tx_error_cycles += 1
        if self._tx_error_cycles >= self.cfg.supervision.tx_error_cycles and self.lifecycle.state is not State.FAULT:
            self._fault(f"send errors for {self._tx_error_cycles} cycles in a row: transmit queue full (ENOBUFS)")

    # ----------------------------------------------------------------- commands of this cycle

    def _commands(self, verdict: Verdict, complete: bool, now: float) -> tuple[list[int], list[int]]:
        st = self.lifecycle.state
        drv = self.driver
        if st is State.FAULT:
            self.phase = "idle"
            return [CMD_QUICK_STOP] * N, self._zero
        states = []
        for sw in drv.statusword:
            try:
                states.append(state_from_statusword(sw))
            except ValueError:
                states.append(DriveState.NOT_READY_TO_SWITCH_ON)
        if st is State.INACTIVE:
            self.phase = "idle"
            if self._estop and not any(
                s in (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE) for s in states
            ):
                self._estop = False  # the quick stop is done; walk the drives back to Switched On
            estop = self._estop
            return [controlword_towards(s, DriveState.SWITCHED_ON, estop) for s in states], self._zero
        # ACTIVE
        if not all(s is DriveState.OPERATION_ENABLED for s in states):
            if now - self._activated_at > self.cfg.canopen.enable_timeout_s:
                late = [
                    nid for nid, s in zip(DRIVE_NODE_IDS, states, strict=True) if s is not DriveState.OPERATION_ENABLED
                ]
                self._fault(
                    f"drive(s) {late} did not reach Operation Enabled within {self.cfg.canopen.enable_timeout_s:g} s"
                )
                return [CMD_QUICK_STOP] * N, self._zero
            self.phase = "idle"
            return [controlword_towards(s, DriveState.OPERATION_ENABLED) for s in states], self._zero
        omega = self._control(verdict, complete, now)
        self._target = drv.ticks(self.js.drives_from_omega(omega))
        return [CMD_ENABLE_OPERATION] * N, self._target

    def _control(self, verdict: Verdict, complete: bool, now: float) -> np.ndarray:
        ctrl = self.controller
        drv = self.driver
        if ctrl.phase is Phase.IDLE:
            ctrl.start()
            self._gap = True
        if verdict.hold:
            ctrl.mark_gap()
            self._gap = True
            self.phase = "holding"
            self._omega[...] = 0.0
            return self._omega
        if not (verdict.pose_fresh and complete):
            ctrl.mark_gap()  # keep the last command this cycle; hold follows if it persists
            self._gap = True
            return self._omega
        lag = (drv.syncs - drv.pose_counter) & 0xFF  # SYNCs the pose counter trails ours by
        if lag != self._pose_lag:  # feedback and SYNCs paired up differently: not one period
            self._pose_lag = lag
            self._gap = True
        if self._gap:  # no delta over a full period yet: the next one will have it
            self._gap = False
            ctrl.mark_gap()
        omega_meas = self.js.omega_from_deltas(drv.delta, self.period)
        if ctrl.phase is Phase.TRACKING:
            if self.traj is None:
                self._start_trajectory(self._pending, now)
            timeout = self.cfg.setpoints.stream_timeout_s
            if (
                timeout is not None
                and self._setpoint_at
                and now - self._setpoint_at > timeout
                and not isinstance(self.traj, Hold)
            ):
                self.traj = Hold(self._chi_d.copy())
                self._traj_seq = 0
                self._event("warning", "setpoint stream stopped: holding", reason="setpoint timeout")
            self.traj_t = now - self.traj_t0
            assert self.traj is not None
            self.traj.sample(self.traj_t, self._chi_d, self._chi_d_dot)
            self.phase = "tracking"
        else:
            self._chi_d[...] = drv.chi
            self._chi_d_dot[...] = 0.0
            self.phase = "probing"
        self._omega[...] = ctrl.step(drv.chi, omega_meas, self._chi_d, self._chi_d_dot)
        return self._omega

    def _odometry(self) -> None:
        # every cycle, complete or not: a lost frame's motion shows up in the next delta
        self.odometry.update(self.driver.delta[:4])
        self._q[:3] = self.odometry.pose
        self._q[3:] = self.driver.angle[4:]

    # ----------------------------------------------------------------- heartbeat, watchdog

    def _heartbeat(self, now: float) -> None:
        if not self._bus_ok or now < self._hb_next:
            return
        self._hb_next = now + self.cfg.canopen.master_heartbeat_ms / 1000.0
        try:
            self.driver.heartbeat()
        except BusError as f:
            self._bus_fault(f, now)

    def _watchdog(self, wake: float, deadline: float, now: float) -> None:
        interval = self.notifier.watchdog_interval_s
        if interval is None or now - self._wd_last < interval:
            return
        if wake - deadline > self.cfg.supervision.watchdog_late_periods * self.period:
            return  # the loop is not keeping time: let systemd see it
        self._wd_last = now
        self.counters.watchdog_pings += 1
        self.notifier.watchdog()

    # ----------------------------------------------------------------- telemetry, events, status

    def _telemetry(self, now: float) -> None:
        tel = self.cfg.telemetry
        k = self.k
        st = self.lifecycle.state
        if st is State.UNCONFIGURED:
            return
        stamp = time.time()
        ctrl = self.controller
        if k % tel.state_decimation == 0:
            stats = self.stats
            self.out.state(
                state_json(
                    k,
                    now,
                    stamp,
                    st.value,
                    self.phase,
                    ctrl.name,
                    self._traj_seq,
                    self.traj_t,
                    self.driver.chi,
                    self._chi_d,
                    ctrl.e,
                    ctrl.smc.s,
                    ctrl.gains.G,
                    self._omega,
                    self._q,
                    stats.last_jitter_us,
                    stats.last_compute_us,
                    stats.last_latency_us,
                )
            )
        if k % tel.estimator_decimation == 0:
            est = ctrl.estimator
            self.out.estimator(
                estimator_json(
                    k,
                    now,
                    stamp,
                    est.name,
                    est.J,
                    est.lam,
                    est.trace_p,
                    est.innovation,
                    est.hk_eig,
                    est.frozen,
                    est.rejected,
                )
            )
        if k % tel.timing_decimation == 0:
            s = self.stats.summary()
            self.out.timing(
                TimingTelemetry(
                    k=k,
                    t=now,
                    stamp=stamp,
                    rate_hz=self.cfg.loop.rate_hz,
                    period_us=self.period * 1e6,
                    jitter_p50_us=s.jitter_p50_us,
                    jitter_p99_us=s.jitter_p99_us,
                    jitter_max_us=s.jitter_max_us,
                    compute_us=self.stats.last_compute_us,
                    compute_p99_us=s.compute_p99_us,
                    feedback_latency_us=s.latency_p50_us,
                    overruns=self.stats.overruns,
                    skipped_periods=self.stats.skipped,
                    missed_frames={str(n): c for n, c in self.supervisor.missed_frames.items()},
                    lost_frames={str(n): c for n, c in self.supervisor.lost_frames().items()},
                    tx_errors=self._tx_error_cycles,
                )
                .model_dump_json()
                .encode()
            )

    def _event(
        self,
        kind: EventKind,
        message: str,
        reason: str | None = None,
        detail: dict[str, object] | None = None,
        lifecycle: State | None = None,
        previous: State | None = None,
    ) -> None:
        self._event_seq += 1
        ev = Event(
            stamp=time.time(),
            seq=self._event_seq,
            kind=kind,
            message=message,
            reason=reason,
            lifecycle=lifecycle.value if lifecycle else None,
            previous=previous.value if previous else None,
            detail=detail or {},
        )
        level = {"fault": "error", "rejected": "warning", "warning": "warning"}.get(kind, "info")
        getattr(log, level)(message, event_kind=kind, reason=reason, detail=detail or None)
        self.out.event(ev.model_dump_json().encode())

    def _on_transition(self, old: State, new: State, reason: str) -> None:
        kind: EventKind = "fault" if new is State.FAULT else "lifecycle"
        self._event(kind, f"{old.value} -> {new.value}", reason=reason, lifecycle=new, previous=old)
        self.notifier.status(new.value if new is not State.FAULT else f"fault: {reason}")

    def status(self) -> Status:
        """What the status queryable answers."""
        c = self.cfg
        return Status(
            robot=c.robot,
            stamp=time.time(),
            lifecycle=self.lifecycle.state.value,
            phase=self.phase,
            controller=self.controller.name,
            faults=list(self.lifecycle.faults),
            counters={
                **self.counters.__dict__,
                "overruns": self.stats.overruns,
                "skipped_periods": self.stats.skipped,
                "frames_rx": self.driver.frames_rx,
                "frames_tx": self.driver.frames_tx,
            },
            config={
                "rate_hz": c.loop.rate_hz,
                "bus": c.can.bus,
                "controller": c.controller.name,
                "mode": c.controller.smc.mode,
                "nodes": [*DRIVE_NODE_IDS, 0x20],
                "node_heartbeat_timeout_ms": c.canopen.node_heartbeat_timeout_ms,
                "drive_master_timeout_ms": c.canopen.drive_master_timeout_ms,
                "identities": [
                    {
                        "node": n.node_id,
                        "name": n.name,
                        "vendor": f"0x{n.vendor:08X}",
                        "product": f"0x{n.product:08X}",
                        "revision": f"0x{n.revision:08X}",
                        "serial": f"0x{n.serial:08X}",
                    }
                    for n in self.identities
                ],
            },
            version=__version__,
        )

    def _status_json(self) -> bytes:
        return self.status().model_dump_json().encode()

    # ----------------------------------------------------------------- shutdown

    def _shutdown(self) -> None:
        """SIGTERM: quick stop, wait for the drives to stop (bounded), disable, NMT stop."""
        self.notifier.stopping()
        self._cancel.set()
        drv = self.driver
        if self._bus_ok and self.lifecycle.state in SYNC_STATES:
            end = time.monotonic() + 0.5
            try:
                while time.monotonic() < end:
                    drv.sync()
                    drv.collect(time.monotonic() + 0.6 * self.period)
                    drv.command([CMD_QUICK_STOP] * N, self._zero)
                    states = [state_from_statusword(sw) for sw in drv.statusword if sw]
                    if not any(s in (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE) for s in states):
                        break
                    sleep_until(time.monotonic() + self.period)
                drv.sync()
                drv.command([CMD_DISABLE_VOLTAGE] * N, self._zero)
                drv.master.nmt(NmtCommand.STOP)
            except (BusError, ValueError) as err:
                log.error("shutdown on a failing bus", error=str(err))
        if self.lifecycle.can(State.FINALIZED):
            self.lifecycle.to(State.FINALIZED, "shutdown")
        drv.close()
