"""CPU, memory and wake-ups of a process, from /proc: what the benchmarks report per process."""

from __future__ import annotations

import os
from dataclasses import dataclass

CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")


@dataclass(frozen=True)
class Sample:
    """CPU seconds used so far and resident memory, at a moment."""

    cpu_s: float
    rss_mb: float


def sample(pid: int) -> Sample | None:
    """The process's CPU time (user + system) and RSS now; None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/statm") as f:
            rss_pages = int(f.read().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    utime, stime = int(fields[11]), int(fields[12])
    return Sample((utime + stime) / CLK_TCK, rss_pages * PAGE / 2**20)


def cpu_pct(a: Sample, b: Sample, wall_s: float) -> float:
    """Share of one core used between two samples."""
    return 100.0 * (b.cpu_s - a.cpu_s) / wall_s if wall_s > 0 else 0.0


def wakeups(pid: int) -> int | None:
    """Times the process's threads have gone to sleep and been woken so far (voluntary context switches,
    summed over the threads alive now); None if it is gone.

    A thread of a 200 Hz process that sleeps finds its caches cold when it wakes, so each wake-up
    costs more than its code: the count per cycle shows that cost where the CPU figures drift with the host.
    """
    total = 0
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return None
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/status") as f:
                for line in f:
                    if line.startswith("voluntary_ctxt_switches:"):
                        total += int(line.split()[1])
                        break
        except (OSError, ValueError):
            continue  # a thread that ended meanwhile
    return total
