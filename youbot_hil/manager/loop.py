"""The fixed-rate loop: read, update, write on absolute deadlines, and the lifecycle around it.

Every period, on an absolute deadline of its clock: the hardware's feedback (read), inbound
commands and setpoints (inputs.py, polled this late so that an estop or a setpoint acts in this
cycle's commands), supervision, the controller (update: tracking.py and the control law), the
drives' command (write), what of the estimator's update only the next cycle needs (settle), then
telemetry (sent as the cycle ends), status queries and the systemd watchdog. Between cycles the
hardware serves its bus (what a bring-up needs of it). Whole missed periods are skipped and
counted, never caught up in a burst. The same loop runs the daemon on real time and the offline
runner on simulated time.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import structlog

from youbot_hil.control.controller import Phase
from youbot_hil.control.estimator import Array
from youbot_hil.control.linalg import all_finite
from youbot_hil.control.tracking import Note, Tracker
from youbot_hil.hardware.interface import DriveCommand, Hardware, HardwareError, NodeIdentity
from youbot_hil.infra.clock import SystemClock
from youbot_hil.infra.sdnotify import SdNotifier
from youbot_hil.manager.attribution import Attribution
from youbot_hil.manager.collector import Collector
from youbot_hil.manager.controller_setup import ControllerSetup, Truth
from youbot_hil.manager.inputs import (
    Activate,
    Deactivate,
    Estop,
    Follow,
    Inbound,
    Inputs,
    Intent,
    Reset,
    SelectController,
)
from youbot_hil.manager.lifecycle import SYNC_STATES, Lifecycle, State
from youbot_hil.manager.reporter import Outbound, Reporter
from youbot_hil.manager.settings import Clock, ManagerSettings
from youbot_hil.manager.status import Counters, publish_telemetry, status_json
from youbot_hil.manager.supervisor import Supervisor
from youbot_hil.manager.timing import LoopStats

log = structlog.get_logger("youbot_hil.loop")
SERVE_GUARD_S = 0.0003  #: stop serving the bus this long before the deadline, then sleep to it exactly


class ControlLoop:
    """Runs in the thread that calls ``run`` (the main thread of ``youbot-hil run``)."""

    def __init__(
        self,
        settings: ManagerSettings,
        hardware: Hardware,
        inbound: Inbound,
        outbound: Outbound,
        notifier: SdNotifier | None = None,
        clock: Clock | None = None,
        truth: Truth | None = None,
        logger: Any = None,
    ) -> None:
        self.s = settings
        self.period = 1.0 / settings.loop.rate_hz
        self.hw = hardware
        self.clock: Clock = clock or SystemClock()
        self.notifier = notifier or SdNotifier({})
        self.out = outbound
        self.log = logger if logger is not None else log
        self.reporter = Reporter(outbound, self.log, self.clock.wall)
        self.inputs = Inputs(inbound, self.reporter)
        self.lifecycle = Lifecycle(self._on_transition)
        self.supervisor = Supervisor(settings.supervision, settings.heartbeat_timeout_s)
        self.stats = LoopStats(settings.loop.stats_window)
        self.attribution = Attribution(settings.loop, self.period)
        self.collector = Collector(settings.loop.gc_managed, self.attribution.gc)
        self.counters = Counters()
        self.tracker = Tracker(settings.limits, settings.stream_timeout_s)
        self.setup = ControllerSetup(settings.controller, self.period, truth)
        self.controller = self.setup.build()
        self.identities: tuple[NodeIdentity, ...] = ()
        self.k = 0
        self.last_wake = 0.0
        self._stop = threading.Event()
        self._bus_ok = False
        self._ready_sent = False
        self._activated_at = 0.0
        self._estop = False

    # ================================================================= running

    def request_stop(self) -> None:
        """Ask the loop to shut down (signal handlers call this)."""
        self._stop.set()

    def run(self, until: Callable[[], bool] | None = None) -> int:
        """Run until stopped (or until ``until()`` is true after a cycle); returns the exit code."""
        self._begin_configuring("start")
        period, clock = self.period, self.clock
        deadline = clock.monotonic() + period
        why = self.attribution
        why.start(clock.real_time)
        self.collector.start()
        while not self._stop.is_set():
            self._wait(deadline)
            wake = self._t_feedback = clock.monotonic()
            why.woke()
            late = wake - deadline  # reported as is: a stall shows in the jitter, as in the floor's
            missed = int(late // period) if late >= period else 0  # whole periods: skip them, never burst
            if missed:
                deadline += missed * period
                self.controller.mark_gap()
                self.tracker.gap()
            self._cycle(deadline, wake, late)
            deadline += period
            end = clock.monotonic()
            if missed or end > deadline:
                cause = why.explain(max(late, end - deadline), wake, self._t_feedback, end)
                self.stats.late(cause, missed, end > deadline, wake, self.log, self.s.loop.overrun_log_interval_s)
            why.ended()
            if until is not None and until():
                break
        self._shutdown()
        why.close()
        self.collector.close()
        return 0

    def _wait(self, deadline: float) -> None:
        """Collect garbage if due, let the hardware serve its bus (if it must) until just before the
        deadline, sleep to it."""
        self.collector.in_slack(deadline - self.clock.monotonic())
        if self._bus_ok or self.lifecycle.state is State.CONFIGURING:
            try:
                self.hw.serve(deadline - SERVE_GUARD_S)
            except HardwareError as f:
                self._bus_fault(f)
        self.clock.sleep_until(deadline)

    # ================================================================= one cycle

    def _cycle(self, deadline: float, wake: float, late: float) -> None:
        self.k += 1
        self.counters.cycles += 1
        self.last_wake = wake
        clock = self.clock
        if self.lifecycle.state is State.CONFIGURING:
            self._check_bring_up(wake)
        latency_us = compute_us = 0.0
        if self.lifecycle.state in SYNC_STATES and self._bus_ok:
            try:
                self.hw.read(deadline + self.s.loop.feedback_timeout * self.period)
            except HardwareError as f:
                self._bus_fault(f)
            now = t_feedback = self._t_feedback = clock.monotonic()
            self.attribution.fed()
            latency_us = self.hw.feedback.latency_s * 1e6
            self._apply(self.inputs.poll(now, self.lifecycle.state, self.tracker.phase == "tracking"), now)
            if self.lifecycle.state in SYNC_STATES and self._bus_ok:
                command, omega = self._update(now)
                try:
                    self.hw.write(command, omega)
                except HardwareError as f:
                    self._bus_fault(f)
            compute_us = (clock.monotonic() - t_feedback) * 1e6  # feedback in -> commands out
            self.controller.settle()  # the estimator's covariance step, off the path to the drives
        else:
            self._apply(self.inputs.poll(wake, self.lifecycle.state, False), wake)
        self.stats.add(late * 1e6, compute_us, latency_us)
        publish_telemetry(self, wake)
        self.counters.status_queries += self.out.answer_status(lambda: status_json(self))
        on_time = wake - deadline <= self.s.supervision.watchdog_late_periods * self.period
        self.notifier.watchdog(clock.monotonic(), on_time)
        self.out.flush()

    def _update(self, now: float) -> tuple[DriveCommand, Array]:
        """Supervision and the controller: what the drives do this cycle."""
        st, fb, tr = self.lifecycle.state, self.hw.feedback, self.tracker
        if st is State.FAULT:
            return DriveCommand.FAULT_STOP, tr.omega
        verdict = self.supervisor.check(fb, now)
        if verdict.fault is not None:
            self._fault(verdict.fault)
            return DriveCommand.FAULT_STOP, tr.omega
        if st is State.INACTIVE:
            command = DriveCommand.STOP if self._estop else DriveCommand.HOLD
            self._estop = False
            return command, tr.omega
        if not fb.enabled:
            if now - self._activated_at > self.s.enable_timeout_s:
                self._fault(f"drive(s) did not reach Operation Enabled within {self.s.enable_timeout_s:g} s")
                return DriveCommand.FAULT_STOP, tr.omega
            return DriveCommand.ENABLE, tr.omega
        notes: list[Note] = []
        # chi_d at fb.t_sync, when chi was sampled: the frames' latency varies (+2.5 ms when one is lost
        # and the read waits for its deadline), and chi_d(now) would lead chi by up to 0.4 mm
        omega = tr.cycle(self.controller, fb, verdict.hold, notes)
        for note in notes:
            self.reporter.note(note, self.controller.estimator.name)
        if self.controller.fault is not None or not all_finite(omega):  # never a non-finite command
            omega[...] = 0.0
            self._fault(f"controller: {self.controller.fault or 'omega not finite'}")
            return DriveCommand.FAULT_STOP, omega
        return DriveCommand.ENABLE, omega

    # ================================================================= intents

    def _apply(self, intents: list[Intent], now: float) -> None:
        for it in intents:
            if isinstance(it, Estop):
                self._estop = True
                self.tracker.stop()  # a queued setpoint goes too: nothing moves without a new one
                if self.lifecycle.state is State.ACTIVE:
                    self._leave_active()
                    self.lifecycle.to(State.INACTIVE, "estop")
            elif isinstance(it, Activate) and self.lifecycle.state is State.INACTIVE:
                self._activated_at = now
                self._estop = False
                self.lifecycle.to(State.ACTIVE, "activate")
            elif isinstance(it, Deactivate) and self.lifecycle.state is State.ACTIVE:
                self._leave_active()
                self.lifecycle.to(State.INACTIVE, "deactivate")
            elif isinstance(it, Reset) and self.lifecycle.state in (State.FAULT, State.INACTIVE):
                self._begin_configuring("reset")
            elif isinstance(it, SelectController) and self.lifecycle.state is not State.ACTIVE:
                self.controller = self.setup.select(it.name, self.reporter.events)
            elif isinstance(it, Follow) and self.lifecycle.state in (State.ACTIVE, State.INACTIVE):
                tracking = self.controller.phase is Phase.TRACKING and self.lifecycle.state is State.ACTIVE
                t_sample = self.hw.feedback.t_sync if self._bus_ok else now  # the tracker's clock (see _update)
                started = self.tracker.offer(it.setpoint, t_sample, self.hw.feedback.chi, tracking)
                if started is not None:
                    self.reporter.note(started, self.controller.estimator.name)

    # ================================================================= lifecycle actions

    def _begin_configuring(self, reason: str) -> None:
        self.hw.cancel_bring_up()
        self._leave_active()
        self.controller.forget()
        self.lifecycle.to(State.CONFIGURING, reason)
        self.counters.bringups += 1
        try:
            self.hw.open()
            self._bus_ok = True
        except HardwareError as f:
            self._bus_ok = False
            self.lifecycle.to(State.FAULT, f.reason)
            return
        self.hw.begin_bring_up()

    def _check_bring_up(self, now: float) -> None:
        res = self.hw.bring_up_result()
        if res is None:
            return
        if not res.ok:
            self.lifecycle.to(State.FAULT, f"bring-up failed: {res.reason}")
            return
        self.identities = res.identities
        self.controller = self.setup.take_joint_limits(res.joint_limits, self.reporter.events) or self.controller
        self.supervisor.arm(now + self.s.arm_grace_s)
        self.tracker.gap()
        self.lifecycle.to(State.INACTIVE, "configured")
        self.collector.freeze()  # what the bring-up built lives as long as the process
        if not self._ready_sent:
            self.notifier.ready("inactive")
            self._ready_sent = True

    def _leave_active(self) -> None:
        self.controller.stop()
        self.tracker.stop()

    def _fault(self, reason: str) -> None:
        if self.lifecycle.state is State.FAULT:
            return
        self._leave_active()
        self.counters.faults += 1
        self.lifecycle.to(State.FAULT, reason)

    def _bus_fault(self, f: HardwareError) -> None:
        if f.transient:
            return  # counted by the hardware per cycle; the supervisor faults once it persists
        self._bus_ok = False
        if self.lifecycle.state is State.CONFIGURING:
            self.hw.cancel_bring_up()
            self.lifecycle.to(State.FAULT, f.reason)
        else:
            self._fault(f.reason)

    def _on_transition(self, old: State, new: State, reason: str) -> None:
        self.reporter.transition(old.value, new.value, reason, new is State.FAULT)
        self.notifier.status(new.value if new is not State.FAULT else f"fault: {reason}")

    def _shutdown(self) -> None:
        """SIGTERM: quick stop, wait for the drives to stop (bounded), disable, NMT stop."""
        self.notifier.stopping()
        self.hw.cancel_bring_up()
        if self._bus_ok and self.lifecycle.state in SYNC_STATES:
            self.hw.shutdown()
        if self.lifecycle.can(State.FINALIZED):
            self.lifecycle.to(State.FINALIZED, "shutdown")
        self.hw.close()
