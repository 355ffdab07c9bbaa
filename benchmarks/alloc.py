"""Memory per cycle of the daemon's own loop: what a steady cycle allocates, and whether it keeps any.

The daemon's ControlLoop runs on the emulator's simulated youBot (the offline runner's pieces, on
simulated time) while it tracks a circle; after the probe, for ``cycles`` cycles, each cycle is
measured with tracemalloc: blocks still allocated after it (``sys.getallocatedblocks``: a leak
shows here), and the transient peak above its start (what it allocates and frees: numpy
temporaries, the telemetry's strings). A variant whose outbound keeps every payload is measured
in the same run: the benchmark must tell a leak of one block a cycle apart from none.

    python -m benchmarks.alloc [--cycles 2000] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np

from firmware_sim.evaluation.offline import circle_setpoint, daemon_config
from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.kinematics import YoubotKinematics
from firmware_sim.world.plant import Plant, PlantParams
from youbot_hil.control.controller import ControllerParams
from youbot_hil.control.trajectory import Circle
from youbot_hil.evaluation.offline import QuietLog, ScriptInbound, SimClock
from youbot_hil.manager.loop import ControlLoop
from youbot_hil.protocol.messages import Command


class Discard:
    """An outbound that keeps nothing, as the daemon's Zenoh outbound keeps nothing once sent."""

    events_dropped = telemetry_dropped = 0

    def __init__(self) -> None:
        self.last_state = b""

    def state(self, payload: bytes) -> None:
        """The newest state only (the script reads the phase from it)."""
        self.last_state = payload

    def estimator(self, payload: bytes) -> None:
        """Dropped."""

    def timing(self, payload: bytes) -> None:
        """Dropped."""

    def event(self, payload: bytes) -> None:
        """Dropped."""

    def answer_status(self, payload: Callable[[], bytes]) -> int:
        """Nobody asks."""
        return 0

    def flush(self) -> None:
        """Nothing waits to be sent."""


class Keep(Discard):
    """The broken variant: it keeps every state payload (a leak of at least one block a cycle)."""

    def __init__(self) -> None:
        super().__init__()
        self.kept: list[bytes] = []

    def state(self, payload: bytes) -> None:
        """Kept."""
        super().state(payload)
        self.kept.append(payload)


def measure(out: Discard, cycles: int) -> dict[str, float]:
    """Per-cycle figures of the steady cycle (tracking, after the probe)."""
    cfg = daemon_config(ControllerParams(), 200.0)
    clock = SimClock()
    hw = SimulatedYoubot(Plant(PlantParams(), YoubotKinematics()), clock, cfg.period)
    inbound = ScriptInbound()
    loop = ControlLoop(cfg.manager(), hw, inbound, out, clock=clock, logger=QuietLog())
    blocks = np.zeros(cycles + 1)  # preallocated: recording a figure must not allocate a block
    peaks = np.zeros(cycles + 1)
    state = {"activated": False, "tracking_at": 0, "n": 0}

    def after_cycle() -> bool:
        doc = json.loads(out.last_state) if out.last_state else {}
        if doc.get("lifecycle") == "inactive" and not state["activated"]:
            inbound.queue.append(Command(command="activate"))
            inbound.queue.append(circle_setpoint(Circle(radius=0.3, height=0.55, laps=100, duration=2000)))
            state["activated"] = True
        if doc.get("phase") == "tracking" and not state["tracking_at"]:
            state["tracking_at"] = loop.k
        if state["tracking_at"] and loop.k > state["tracking_at"] + 200:  # past the approach's start
            cur, peak = tracemalloc.get_traced_memory()
            blocks[state["n"]] = sys.getallocatedblocks()
            peaks[state["n"]] = peak - cur
            state["n"] += 1
            tracemalloc.reset_peak()
        return state["n"] > cycles

    tracemalloc.start()
    try:
        loop.run(until=after_cycle)
    finally:
        tracemalloc.stop()
    net = np.diff(blocks)
    return {
        "cycles": len(net),
        "net_blocks_per_cycle": float(net.mean()),  # > 0 on average: something is kept each cycle
        "transient_kib_per_cycle_p50": float(np.median(peaks)) / 1024,
        "transient_kib_per_cycle_p99": float(np.percentile(peaks, 99)) / 1024,
    }


def full_collection_ms(repeats: int = 5) -> dict[str, float]:
    """What a generation-2 collection costs with the daemon's modules loaded: as CPython would run
    it on the hot path, and after gc.freeze (what the managed loop leaves to collect in its slack)."""
    import youbot_hil.system.daemon  # noqa: F401 - the daemon's heap: every module it loads

    def median_ms() -> float:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            gc.collect()
            times.append(time.perf_counter() - t0)
        return 1e3 * float(np.median(times))

    gc.unfreeze()
    unfrozen = median_ms()
    gc.freeze()
    try:
        frozen = median_ms()
    finally:
        gc.unfreeze()
    return {"gc_full_ms_unfrozen": unfrozen, "gc_full_ms_frozen": frozen, "gc_full_ratio": unfrozen / frozen}


def run(cycles: int = 2000) -> dict[str, Any]:
    """The daemon's cycle, and the leaking variant in the same run."""
    # a warm-up run first: the first loop in a process fills one-time caches (numpy's, the interned
    # strings of first code paths), about 500 blocks over 6000 cycles that a second run no longer keeps
    measure(Discard(), min(cycles, 2000))
    steady = measure(Discard(), cycles)
    leaky = measure(Keep(), cycles)
    return {
        "benchmark": "alloc",
        "steady": steady,
        "leaky_variant": leaky,
        **full_collection_ms(),
        # the goal: no block kept per cycle; and the benchmark sees a leak of one block a cycle
        "pass": abs(steady["net_blocks_per_cycle"]) < 0.1 and leaky["net_blocks_per_cycle"] >= 0.9,
    }


def main() -> None:
    """Command-line entry."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--cycles", type=int, default=2000)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    r = run(a.cycles)
    print(json.dumps(r, indent=None if a.json else 2))


if __name__ == "__main__":
    main()
