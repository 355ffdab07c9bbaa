"""Real-time settings for the loop thread: SCHED_FIFO, mlockall, CPU affinity.

Each is tried when configured and, when the process lacks the right (no CAP_SYS_NICE, no
RLIMIT_MEMLOCK), reported as a warning rather than a failure: the loop still runs, only
with the platform's ordinary scheduling.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

MCL_CURRENT = 1
MCL_FUTURE = 2


def apply(
    sched_fifo: bool, rt_priority: int, mlockall: bool, cpu_affinity: list[int] | None
) -> tuple[list[str], list[str]]:
    """Apply what is asked for to the calling thread; returns (applied, warnings)."""
    applied: list[str] = []
    warnings: list[str] = []
    if sched_fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            applied.append(f"SCHED_FIFO priority {rt_priority}")
        except (PermissionError, OSError) as err:
            warnings.append(f"SCHED_FIFO not permitted ({err.strerror or err}); running SCHED_OTHER")
    if mlockall:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            applied.append("mlockall")
        else:
            warnings.append(f"mlockall failed ({os.strerror(ctypes.get_errno())}); memory may page")
    if cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cpu_affinity))
            applied.append(f"CPU affinity {sorted(cpu_affinity)}")
        except (OSError, ValueError) as err:
            warnings.append(f"CPU affinity {cpu_affinity} not applied ({err})")
    return applied, warnings
