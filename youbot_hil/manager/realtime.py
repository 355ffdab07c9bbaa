"""Real-time settings for the loop thread: SCHED_FIFO, mlockall, CPU affinity.

Each is tried when configured and, when the process lacks the right (no CAP_SYS_NICE, no
RLIMIT_MEMLOCK), reported as a warning rather than a failure: the loop still runs, only
with the platform's ordinary scheduling.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

from youbot_hil.config import LoopConfig

MCL_CURRENT = 1
MCL_FUTURE = 2


def apply(cfg: LoopConfig) -> tuple[list[str], list[str]]:
    """Apply what cfg asks for to the calling thread; returns (applied, warnings)."""
    applied: list[str] = []
    warnings: list[str] = []
    if cfg.sched_fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.rt_priority))
            applied.append(f"SCHED_FIFO priority {cfg.rt_priority}")
        except (PermissionError, OSError) as err:
            warnings.append(f"SCHED_FIFO not permitted ({err.strerror or err}); running SCHED_OTHER")
    if cfg.mlockall:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            applied.append("mlockall")
        else:
            warnings.append(f"mlockall failed ({os.strerror(ctypes.get_errno())}); memory may page")
    if cfg.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cfg.cpu_affinity))
            applied.append(f"CPU affinity {sorted(cfg.cpu_affinity)}")
        except (OSError, ValueError) as err:
            warnings.append(f"CPU affinity {cfg.cpu_affinity} not applied ({err})")
    return applied, warnings


def current_policy() -> str:
    """Scheduling policy of the calling thread, by name."""
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    return names.get(os.sched_getscheduler(0), str(os.sched_getscheduler(0)))
