"""Every overrun gets a cause, and the daemon's own causes are told apart from the platform's.

Unit checks of the measurements (the GC timer, the kernel's run-queue delay) and of the rule,
then the daemon's own loop on real time with faults of each kind injected into its cycle: a
late feedback, a garbage collection, own work over budget. Each must be named as what it is.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest

from firmware_sim.evaluation.offline import circle_setpoint, daemon_config
from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.kinematics import YoubotKinematics
from firmware_sim.world.plant import Plant, PlantParams
from youbot_hil.control.trajectory import Circle
from youbot_hil.evaluation.offline import MemoryOutbound, QuietLog, ScriptInbound, SimClock
from youbot_hil.hardware.interface import DriveCommand, Feedback
from youbot_hil.infra.clock import SystemClock
from youbot_hil.manager.attribution import Attribution, GcTimer, SchedStat
from youbot_hil.manager.collector import Collector
from youbot_hil.manager.loop import ControlLoop
from youbot_hil.manager.settings import LoopConfig
from youbot_hil.protocol.messages import Command

PERIOD = 0.005


def test_the_rule_names_the_largest_share() -> None:
    a = Attribution(LoopConfig(), PERIOD)  # feedback budget 1.5 ms, work budget 2.5 ms at 200 Hz
    # 9 ms of work after a 1 ms feedback: own work, 6.5 ms past its budget
    assert a.explain(0.005, wake=0.0, t_feedback=0.001, end=0.010) == "own_work"
    # the feedback came 4 ms after the SYNC: 2.5 ms past its budget, the work was short
    assert a.explain(0.001, wake=0.0, t_feedback=0.004, end=0.0045) == "feedback_late"
    # woke 50 ms late with nothing of ours in the window: the platform
    assert a.explain(0.050, wake=0.0, t_feedback=0.0, end=0.0) == "platform"
    sched = _SchedAt()
    a.sched = sched  # type: ignore[assignment]
    a.ended()
    a.woke()
    a.fed()
    sched.at = (0.0, 0.010, 1)  # 10 ms waiting for the CPU within 29 ms of work: the work alone was 16.5 ms too long
    assert a.explain(0.015, wake=0.0, t_feedback=0.001, end=0.030) == "own_work"
    sched.at = (0.0, 0.020, 1)  # 20 ms waiting: the work alone (6.5 ms over) would not have made it 15 ms late
    assert a.explain(0.015, wake=0.0, t_feedback=0.001, end=0.030) == "cpu_wait"


def test_time_a_vm_host_takes_while_the_loop_works_is_not_its_own_work() -> None:
    a = Attribution(LoopConfig(), PERIOD)
    sched = _SchedAt()
    a.sched = sched  # type: ignore[assignment]
    a.ended()
    a.woke()
    a.fed()
    # 9 ms of wall time after the feedback, 1 ms of it on the CPU, never off it (no new timeslice): the
    # vCPU was taken away (steal time is not the thread's CPU time): the platform's
    sched.at = (0.001, 0.0, 0)
    assert a.explain(0.005, wake=0.0, t_feedback=0.001, end=0.010) == "platform"
    # the same, but the thread blocked and came back (a new timeslice): another of its threads held the
    # GIL, say; the time stays its own work
    sched.at = (0.001, 0.0, 1)
    assert a.explain(0.005, wake=0.0, t_feedback=0.001, end=0.010) == "own_work"
    # 8 ms on the CPU without leaving it: its own work
    sched.at = (0.008, 0.0, 0)
    assert a.explain(0.005, wake=0.0, t_feedback=0.001, end=0.010) == "own_work"


class _SchedAt:
    """A SchedStat that reports what the test sets: (on the CPU s, in the run queue s, timeslices)."""

    available = True
    at: tuple[float, float, int] = (0.0, 0.0, 0)

    def sample(self) -> tuple[float, float, int]:
        return self.at


def test_gc_time_is_counted_unless_the_loop_collects_in_its_own_slack() -> None:
    timer = GcTimer()
    timer.start()
    try:
        junk = [[i] for i in range(200_000)]
        for x in junk:
            x.append(x)  # reference cycles: only the collector frees them
        del junk
        gc.collect()
        assert timer.total_s > 0.0
        before = timer.total_s
        timer.own = True
        gc.collect()
        timer.own = False
        assert timer.total_s == before
    finally:
        timer.close()
    a = Attribution(LoopConfig(), PERIOD)
    a.gc.total_s = 0.0
    a.ended()
    a.gc.total_s = 0.008  # 8 ms of collection since the last cycle ended
    assert a.explain(0.006, wake=0.0, t_feedback=0.001, end=0.002) == "gc"


@pytest.mark.skipif(not os.path.exists("/proc/thread-self/schedstat"), reason="no schedstat in this kernel")
def test_the_scheduler_counters_are_the_calling_threads() -> None:
    """Pinned to one CPU with a busy process beside it, this thread waits in the run queue and is put back
    on the CPU again and again; asleep, it is off the CPU and comes back once."""
    sched = SchedStat()
    mask = os.sched_getaffinity(0)
    cpu = min(mask)
    busy = subprocess.Popen(
        [sys.executable, "-c", f"import os, time\nos.sched_setaffinity(0, {{{cpu}}})\nt = time.time() + 1.5\n"
         "while time.time() < t: pass"]
    )  # fmt: skip
    try:
        os.sched_setaffinity(0, {cpu})
        time.sleep(0.2)  # the busy process is spinning
        on0, wait0, slices0 = sched.sample()
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            pass
        on1, wait1, slices1 = sched.sample()
    finally:
        os.sched_setaffinity(0, mask)
        busy.wait(10)
    try:
        asleep0 = sched.sample()
        time.sleep(0.1)
        asleep1 = sched.sample()
    finally:
        sched.close()
    # sharing one CPU with a spinning process for 0.5 s: about half of it waiting, half of it running
    assert wait1 - wait0 > 0.05, wait1 - wait0
    assert 0.05 < on1 - on0 < 0.5, on1 - on0
    assert slices1 > slices0
    assert asleep1[0] - asleep0[0] < 0.01 and asleep1[2] > asleep0[2]  # 0.1 s asleep: off the CPU, then back


class Faulty(SimulatedYoubot):
    """The simulated youBot, with one late feedback, one collection and one slow write on cue."""

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self.cues: dict[int, str] = {}
        self.garbage: list[list[Any]] = []

    def read(self, deadline: float) -> Feedback:
        fb = super().read(deadline)
        if self.cues.get(self.reads) == "feedback_late":
            time.sleep(2 * PERIOD)
        return fb

    def write(self, command: DriveCommand, omega: np.ndarray) -> None:
        cue = self.cues.get(self.reads)
        if cue == "garbage":  # cyclic garbage made in an earlier cycle, so the gc cycle only collects
            self.garbage = [[i] for i in range(300_000)]
            for x in self.garbage:
                x.append(x)
        elif cue == "gc":
            self.garbage = []
            gc.collect()  # a collection in the cycle, not planned by the loop
        elif cue == "own_work":  # two periods of CPU time, however long the machine's load makes them
            end = time.thread_time() + 2 * PERIOD
            while time.thread_time() < end:
                pass
        super().write(command, omega)


def test_wake_ups_count_every_thread_s_sleeps() -> None:
    """What the loop and bus-path benches report per cycle: each sleep of any thread alive is one more."""
    import threading

    from youbot_hil.infra import procfs

    before = procfs.wakeups(os.getpid())
    slept, done = threading.Event(), threading.Event()

    def sleeper() -> None:
        for _ in range(30):
            time.sleep(0.001)
        slept.set()
        done.wait(10.0)

    t = threading.Thread(target=sleeper)
    t.start()
    assert slept.wait(10.0)
    during = procfs.wakeups(os.getpid())
    done.set()
    t.join()
    assert before is not None and during is not None
    assert during - before >= 30  # the other thread's sleeps (and this thread's waits)
    assert procfs.wakeups(2**22 + 1) is None  # no such process


def test_the_loop_names_each_injected_cause() -> None:
    cfg = daemon_config(daemon_config_default_controller(), 1 / PERIOD)
    clock = SystemClock()
    hw = Faulty(Plant(PlantParams(), YoubotKinematics()), clock, PERIOD)
    inbound, outbound = ScriptInbound(), MemoryOutbound()
    loop = ControlLoop(cfg.manager(), hw, inbound, outbound, clock=clock, logger=QuietLog())
    start = {"k": 0}

    def script() -> bool:
        st = outbound.last_state()
        if st is not None and st["lifecycle"] == "inactive" and not start["k"]:
            inbound.queue.append(Command(command="activate"))
            inbound.queue.append(circle_setpoint(Circle(radius=0.3, height=0.55, laps=1, duration=20)).model_copy(
                update={"queue": True}))  # fmt: skip
            start["k"] = hw.reads
            hw.cues = {hw.reads + 100: "feedback_late", hw.reads + 150: "garbage", hw.reads + 200: "gc",
                       hw.reads + 300: "own_work"}  # fmt: skip
        return bool(start["k"]) and hw.reads > start["k"] + 400

    loop.run(until=script)
    assert isinstance(loop.attribution.sched, SchedStat)  # on real time the kernel's counters are read
    by_cause = loop.stats.overruns_by_cause
    assert by_cause["feedback_late"] >= 1 and by_cause["gc"] >= 1 and by_cause["own_work"] >= 1, by_cause
    assert loop.stats.overruns == sum(by_cause.values())  # every overrun has a cause
    causes = {s.get("late_cause") for s in outbound.states} - {None}
    assert {"feedback_late", "gc", "own_work"} <= causes  # and the state telemetry says it


def test_on_simulated_time_no_scheduler_counters_are_read_and_the_rule_still_names_causes(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    cfg = daemon_config(daemon_config_default_controller(), 1 / PERIOD)
    clock = SimClock()
    hw = SimulatedYoubot(Plant(PlantParams(), YoubotKinematics()), clock, PERIOD)
    loop = ControlLoop(cfg.manager(), hw, ScriptInbound(), MemoryOutbound(), clock=clock, logger=QuietLog())
    reads = os.pread
    counted = {"n": 0}

    def pread(fd: int, n: int, offset: int) -> bytes:
        counted["n"] += 1
        return reads(fd, n, offset)

    monkeypatch.setattr(os, "pread", pread)
    loop.run(until=lambda: loop.k >= 50)
    monkeypatch.undo()
    assert loop.k == 50 and loop.attribution.sched is None and counted["n"] == 0
    a = Attribution(LoopConfig(), PERIOD)
    a.start(kernel=False)
    try:
        a.ended()
        a.woke()
        a.fed()
        assert a.explain(0.001, wake=0.0, t_feedback=0.004, end=0.0045) == "feedback_late"
        assert a.explain(0.005, wake=0.0, t_feedback=0.001, end=0.010) == "own_work"
    finally:
        a.close()


def daemon_config_default_controller() -> Any:
    from youbot_hil.control.controller import ControllerParams

    return ControllerParams()


def test_the_collector_freezes_and_collects_only_with_time_to_spare() -> None:
    timer = GcTimer()
    c = Collector(True, timer)
    assert gc.isenabled()  # until the loop runs
    c.start()
    try:
        assert not gc.isenabled()
        c.freeze()
        assert c.frozen and gc.get_freeze_count() > 0
        junk = [[i] for i in range(5000)]  # past generation 0's threshold
        c.in_slack(0.0001)  # no time to spare
        assert c.collections == [0, 0, 0]
        c.in_slack(0.004)
        assert sum(c.collections) == 1
        del junk
    finally:
        c.close()
    assert gc.isenabled() and gc.get_freeze_count() == 0
