"""The timing floor: a minimal process that only sleeps to absolute deadlines.

Run beside the daemon in the same benchmark, it shows what the platform itself does to a
periodic process (these VMs stall tens of ms every second or two): the daemon's jitter is
quoted as a ratio against it. Same clock, same absolute sleep (manager.clock.sleep_until),
same skip-whole-periods rule as the loop.

    python -m youbot_hil.bench.floor --rate 200 --seconds 60 --out floor.json [--fifo]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from youbot_hil.infra.clock import sleep_until
from youbot_hil.infra.stats import percentiles

STALL_PERIODS = 0.2  #: a wake-up this late (in periods) is recorded with its time: the platform stalled


def run(rate: float, seconds: float, fifo: bool) -> dict[str, Any]:
    """Sleep to rate Hz deadlines for seconds; lateness statistics in microseconds."""
    policy = "SCHED_OTHER"
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
            policy = "SCHED_FIFO"
        except PermissionError:
            policy = "SCHED_OTHER (SCHED_FIFO not permitted)"
    period = 1.0 / rate
    n = int(seconds * rate)
    late = np.zeros(n)
    overruns = skipped = 0
    stalls: list[float] = []  # when it woke a fifth of a period late or more: the platform stalled
    deadline = time.monotonic() + period
    for i in range(n):
        sleep_until(deadline)
        lateness = time.monotonic() - deadline
        late[i] = lateness * 1e6
        if lateness >= STALL_PERIODS * period:
            stalls.append(deadline + lateness)
        if lateness >= period:
            missed = int(lateness // period)
            skipped += missed
            overruns += 1
            deadline += missed * period
        deadline += period
    return {
        **percentiles(late, "jitter", "_us", (50, 99, 99.9)),
        "overruns": overruns,
        "skipped_periods": skipped,
        "cycles": n,
        "policy": policy,
        "stalls_at": stalls,
    }


class Beside:
    """The floor as a process of its own, started now, its result read when it is done."""

    def __init__(self, rate: float, seconds: float, out: Path, fifo: bool = False) -> None:
        self.out = out
        argv = [
            sys.executable,
            "-m",
            "youbot_hil.bench.floor",
            "--rate",
            str(rate),
            "--seconds",
            str(seconds),
            "--out",
            str(out),
        ]
        self.proc = subprocess.Popen(argv + (["--fifo"] if fifo else []))
        self.seconds = seconds

    def result(self) -> dict[str, Any]:
        """Wait for it; its statistics."""
        self.proc.wait(self.seconds + 30)
        doc: dict[str, Any] = json.loads(self.out.read_text())
        return doc


def main() -> None:
    """Command-line entry (the loop benchmark starts it as a process)."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--rate", type=float, default=200.0)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--fifo", action="store_true")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    a.out.write_text(json.dumps(run(a.rate, a.seconds, a.fifo)))


if __name__ == "__main__":
    main()
