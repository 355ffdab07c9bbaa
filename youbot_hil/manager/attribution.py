"""Why a cycle was late: every overrun and every skipped period gets a cause.

The loop knows when it woke and when it finished; what took the time is measured cheaply over
each cycle: the loop thread's run-queue delay (the kernel's schedstat: runnable, but another
thread had the CPU), garbage collection (``gc.callbacks``, in any thread: a collection holds the
GIL), the wait for the cycle's feedback past its budget (the drives answered late), and the
cycle's own work past its budget (control, telemetry, status). When a cycle overruns or wakes a
period late, the cause is the first of the process's own (a collection, its work, the wait for
its feedback) that alone accounts for the whole lateness, else the CPU wait if it does, else
the largest share; what none of them explains went where the process cannot see: the platform
(a stall of the VM or the host), which a benchmark confirms with its floor process late in the
same window.

Own work is the work's wall time less its run-queue delay, unless the thread never left its CPU
during it (schedstat's timeslice count did not move): then it is the thread's time on the CPU,
which with the kernel's steal-time accounting leaves out what a VM's host took from the vCPU
(the rest goes to the platform). A thread that blocked (on the GIL held by another of the
process's threads, say) keeps that time as its own work.
"""

from __future__ import annotations

import gc
import os
import time
from typing import TYPE_CHECKING, Any, get_args

from youbot_hil.protocol.messages import LateCause as Cause

if TYPE_CHECKING:
    from youbot_hil.manager.settings import LoopConfig

CAUSES: tuple[Cause, ...] = get_args(Cause)
#: the order in which a cause that alone accounts for the lateness is named: ours first
SUFFICIENT: tuple[Cause, ...] = ("gc", "own_work", "feedback_late", "cpu_wait")


class GcTimer:
    """Seconds spent in garbage collection since start, in any thread (not counting ``own``'s)."""

    def __init__(self) -> None:
        self.total_s = 0.0
        self.own = False  #: set while the loop collects in its own slack: that time is not a cause
        self._t0: float | None = None

    def start(self) -> None:
        """Listen to the collector."""
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)

    def _callback(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = None if self.own else time.perf_counter()
        elif self._t0 is not None:
            self.total_s += time.perf_counter() - self._t0
            self._t0 = None

    def close(self) -> None:
        """Stop listening."""
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)


class SchedStat:
    """The calling thread's scheduler counters, from /proc/thread-self/schedstat: seconds on the CPU,
    seconds runnable in the run queue, and timeslices (times it was put on a CPU: after it blocked
    or was preempted). ``available`` is False where the kernel has no schedstat (then zeros).
    Opened once, read with one pread per sample (a few microseconds)."""

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = None

    @property
    def available(self) -> bool:
        """Whether the kernel gives the counters (and the file is open)."""
        return self._fd is not None

    def sample(self) -> tuple[float, float, int]:
        """(on the CPU s, in the run queue s, timeslices) of the thread that opened it, so far."""
        if self._fd is None:
            return 0.0, 0.0, 0
        on, wait, slices = os.pread(self._fd, 96, 0).split()[:3]
        return int(on) * 1e-9, int(wait) * 1e-9, int(slices)

    def close(self) -> None:
        """Close the file."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class Attribution:
    """Samples at each wake-up and cycle end; ``explain`` names the cause of a late cycle."""

    def __init__(self, cfg: LoopConfig, period: float) -> None:
        # the feedback may take half its window before it makes a cycle late; the work its budget
        self.feedback_budget_s = 0.5 * cfg.feedback_timeout * period
        self.work_budget_s = cfg.work_budget * period
        self.gc = GcTimer()
        self.sched: SchedStat | None = None
        self._gc_end = self._gc_wake = 0.0
        self._end = self._fed = (0.0, 0.0, 0)

    def start(self, kernel: bool = True) -> None:
        """In the loop's thread, before its first cycle; ``kernel``: read the thread's scheduler counters
        (not on simulated time, where no cycle is ever late and the offline runner would pay two reads
        of /proc a cycle, 6 % of a run, for nothing)."""
        self.gc.start()
        self.sched = SchedStat() if kernel else None
        self.ended()

    def _sample(self) -> tuple[float, float, int]:
        return self.sched.sample() if self.sched else (0.0, 0.0, 0)

    def woke(self) -> None:
        """The cycle woke."""
        self._gc_wake = self.gc.total_s

    def fed(self) -> None:
        """The cycle's feedback is in: its own work starts (without a read, it counts from the last end)."""
        self._fed = self._sample()

    def ended(self) -> None:
        """The cycle is done (what comes next is the slack)."""
        self._end = self._fed = self._sample()
        self._gc_end = self.gc.total_s

    def explain(self, excess_s: float, wake: float, t_feedback: float, end: float) -> Cause:
        """The cause of excess_s past a deadline in the cycle that woke at wake, had its feedback at
        t_feedback (= wake without a read; ``fed`` called then) and ended at end; call before ``ended``."""
        on, rq_now, slices = self._sample()
        on_fed, rq_fed, slices_fed = self._fed
        gc_work = self.gc.total_s - self._gc_wake
        work = end - t_feedback - (rq_now - rq_fed)  # the work's wall time but its run-queue delay
        if slices == slices_fed and self.sched is not None and self.sched.available:
            work = on - on_fed  # it never left the CPU: its CPU time (a host's steal is not in it)
        share: dict[Cause, float] = {
            "cpu_wait": rq_now - self._end[1],  # since the last cycle ended: late wake-up and work
            "gc": self.gc.total_s - self._gc_end,
            "feedback_late": max(0.0, t_feedback - wake - self.feedback_budget_s),
            "own_work": max(0.0, work - gc_work - self.work_budget_s),
        }
        share["platform"] = excess_s - sum(share.values())
        for cause in SUFFICIENT:
            if share[cause] >= excess_s:
                return cause
        return max(CAUSES, key=lambda c: share[c])

    def close(self) -> None:
        """Stop measuring."""
        self.gc.close()
        if self.sched is not None:
            self.sched.close()
