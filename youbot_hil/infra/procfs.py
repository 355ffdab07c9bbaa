"""CPU and memory of a process, from /proc: what the benchmarks report per process."""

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
