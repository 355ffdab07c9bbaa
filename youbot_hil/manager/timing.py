"""Rolling timing statistics of the loop: period jitter, compute time, feedback latency, overruns.

Each cycle writes three numbers into preallocated rings (no allocation on the hot path);
percentiles are computed only when the timing telemetry goes out (decimated). Overruns and
skipped periods are counted by their cause (attribution.py) and logged at most once per
interval, with the number since the last line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from youbot_hil.infra.stats import percentiles
from youbot_hil.manager.attribution import CAUSES
from youbot_hil.protocol.messages import LateCause as Cause


@dataclass
class TimingSummary:
    """Percentiles over the window, in microseconds, and the counters."""

    jitter_p50_us: float
    jitter_p99_us: float
    jitter_p999_us: float
    jitter_max_us: float
    compute_p50_us: float
    compute_p99_us: float
    latency_p50_us: float
    latency_p99_us: float
    samples: int


class LoopStats:
    """Rings of the last ``window`` cycles, and counters since start."""

    def __init__(self, window: int) -> None:
        self.window = window
        self.jitter = np.zeros(window)
        self.compute = np.zeros(window)
        self.latency = np.zeros(window)
        self.n = 0
        self.overruns = 0
        self.skipped = 0
        self.overruns_by_cause: dict[Cause, int] = dict.fromkeys(CAUSES, 0)
        self.skipped_by_cause: dict[Cause, int] = dict.fromkeys(CAUSES, 0)
        self.late_cause: Cause | None = None  #: of the last late cycle, until the next state telemetry
        self.last_jitter_us = 0.0
        self.last_compute_us = 0.0
        self.last_latency_us = 0.0
        self._last_log = -math.inf
        self._unlogged = 0

    def late(self, cause: Cause, skipped: int, overran: bool, now: float, log: Any, interval_s: float) -> None:
        """A cycle that woke skipped periods late or ended after the next deadline: counted by cause,
        and a warning now and then."""
        self.late_cause = cause
        self.skipped += skipped
        self.skipped_by_cause[cause] += skipped
        if not overran:
            return
        self.overruns += 1
        self.overruns_by_cause[cause] += 1
        self._unlogged += 1
        if now - self._last_log >= interval_s:
            log.warning(
                "loop overrun", overruns=self.overruns, since_last_log=self._unlogged, skipped_periods=self.skipped,
                by_cause={c: n for c, n in self.overruns_by_cause.items() if n},
            )  # fmt: skip
            self._last_log = now
            self._unlogged = 0

    def add(self, jitter_us: float, compute_us: float, latency_us: float) -> None:
        """One cycle's figures."""
        i = self.n % self.window
        self.jitter[i] = jitter_us
        self.compute[i] = compute_us
        self.latency[i] = latency_us
        self.n += 1
        self.last_jitter_us, self.last_compute_us, self.last_latency_us = jitter_us, compute_us, latency_us

    def summary(self) -> TimingSummary:
        """Percentiles over what the window holds."""
        m = min(self.n, self.window)
        if m == 0:
            return TimingSummary(0, 0, 0, 0, 0, 0, 0, 0, 0)
        return TimingSummary(
            **percentiles(np.abs(self.jitter[:m]), "jitter", "_us", (50, 99, 99.9)),
            **percentiles(self.compute[:m], "compute", "_us", with_max=False),
            **percentiles(self.latency[:m], "latency", "_us", with_max=False),
            samples=m,
        )
