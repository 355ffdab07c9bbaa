"""Python's garbage collector, managed for a real-time loop.

CPython collects whenever allocations pass a threshold, in whatever code is running: a full
(generation 2) collection of the daemon's heap takes milliseconds, on the hot path. Managed,
everything alive after the bring-up is frozen (``gc.freeze``: never scanned again), automatic
collection is off, and the loop collects in its own slack, before it sleeps: the young
generations when their thresholds say so, and the old one only with enough time to spare.
"""

from __future__ import annotations

import gc

from youbot_hil.manager.attribution import GcTimer

YOUNG_SLACK_S = 0.0005  #: collect generation 0 or 1 only with this much time left before the deadline
OLD_SLACK_S = 0.002  #: and generation 2 with this much


class Collector:
    """Freezes after the bring-up, collects in the slack; ``collections`` counts them by generation."""

    def __init__(self, managed: bool, timer: GcTimer) -> None:
        self.managed = managed
        self.timer = timer
        self.collections = [0, 0, 0]
        self.frozen = False
        self._thresholds = gc.get_threshold()

    def start(self) -> None:
        """The loop runs: automatic collection off."""
        if self.managed:
            gc.disable()

    def freeze(self) -> None:
        """The bring-up is done: what lives now (modules, configs, codecs) is never scanned again.
        Only the young generations are collected first (a full collection of the daemon's heap takes
        longer than a period: the little cyclic garbage of the start-up stays frozen with it)."""
        if self.managed and not self.frozen:
            self.timer.own = True
            try:
                gc.collect(1)
            finally:
                self.timer.own = False
            gc.freeze()
            self.frozen = True

    def in_slack(self, time_left_s: float) -> None:
        """Collect what is due, if there is time for it before the next deadline."""
        if not self.managed or time_left_s < YOUNG_SLACK_S:
            return
        counts, limits = gc.get_count(), self._thresholds
        if counts[0] < limits[0]:
            return
        gen = 1 if counts[1] >= limits[1] else 0
        if gen == 1 and counts[2] >= limits[2] and time_left_s >= OLD_SLACK_S:
            gen = 2
        self.timer.own = True  # this collection was planned: it is not a cause of lateness
        try:
            gc.collect(gen)
        finally:
            self.timer.own = False
        self.collections[gen] += 1

    def close(self) -> None:
        """Back to CPython's own collection (of everything: several loops may run in one process)."""
        if self.managed:
            if self.frozen:
                gc.unfreeze()
                self.frozen = False
            gc.enable()
