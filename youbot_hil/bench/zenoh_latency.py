"""``youbot-hil bench zenoh``: from a setpoint's put to the first RPDO that uses it, and telemetry loss.

The daemon tracks while the benchmark puts pose setpoints with known sequence numbers. The
first state message that names a setpoint's seq is the cycle that used it; that cycle's RPDOs
are the first drive commands on the bus after the cycle woke (a bus observer timestamps every
frame on the same monotonic clock). Telemetry loss: state messages received against the
cycle counter's range.

A setpoint waits for the next cycle's poll, so its latency has a part uniform over the period;
put at random phases, the median of n setpoints would carry a sampling error of period / (2 sqrt n)
by that alone (0.18 ms for 200 at 200 Hz, the size of the differences it is asked to tell apart).
So the puts are placed at stratified phases of the daemon's cycle, (i + 1/2) / n of a period in a
shuffled order, against its deadline grid (the loop sleeps to absolute deadlines; the first state
message's wake time places the grid): the same distribution, without that error.
"""

from __future__ import annotations

import json
import math
import random
import tempfile
import time
from bisect import bisect_left
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from youbot_hil.bench.bus_observer import BusObserver
from youbot_hil.evaluation.topology import Topology, start_tracking
from youbot_hil.infra.stats import percentiles
from youbot_hil.tools.client import ToolClient


def stratified_phases(n: int, rng: random.Random) -> list[float]:
    """(i + 1/2) / n for i < n, shuffled: n phases of a period, one in each n-th of it."""
    phases = [(i + 0.5) / n for i in range(n)]
    rng.shuffle(phases)
    return phases


def at_phase(t_grid: float, period: float, not_before: float, phase: float) -> float:
    """The first time from not_before at ``phase`` (0-1) of a period on the grid t_grid + k period."""
    k = math.ceil((not_before - t_grid) / period - phase)
    return t_grid + (k + phase) * period


def run(rate: float = 200.0, n: int = 200, interval_s: float = 0.1, workdir: Path | None = None) -> dict[str, Any]:
    """n setpoints, interval_s apart; the JSON fields of the report."""
    tmp = Path(workdir or tempfile.mkdtemp(prefix="bench-zenoh-"))
    quiet = {"logging": {"level": "warning", "format": "json"}}
    topo = Topology(tmp, "bench", None, {"loop": {"rate_hz": rate, "sched_fifo": False}, **quiet}, quiet)
    period = 1.0 / rate
    lat: list[float] = []
    out: dict[str, Any] = {"benchmark": "zenoh", "rate_hz": rate, "setpoints": n, "transport": topo.transport}
    try:
        topo.start_sim()
        topo.start_daemon()
        assert topo.bus is not None
        rpdos = BusObserver(topo.bus)
        try:
            with ToolClient("bench", [topo.z_daemon], timeout_s=5.0) as tool:
                start_tracking(tool)
                states = tool.session.declare_subscriber(tool.keys.state, zenoh.handlers.RingChannel(1_000_000))
                pub = tool.session.declare_publisher(
                    tool.keys.setpoint,
                    priority=zenoh.Priority.INTERACTIVE_HIGH,
                    express=True,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                puts: dict[int, float] = {}
                msgs: list[dict[str, Any]] = []
                try:
                    give_up = time.monotonic() + 5.0
                    while not msgs:  # the grid of the loop's deadlines, from a wake time
                        if (first := states.try_recv()) is not None:
                            msgs.append(json.loads(first.payload.to_bytes()))
                        elif time.monotonic() > give_up:
                            raise RuntimeError("bench zenoh: no state telemetry from the daemon within 5 s")
                        else:
                            time.sleep(period)
                    t_grid = msgs[0]["t"]
                    for i, phase in enumerate(stratified_phases(n, random.Random())):
                        seq = 1000 + i
                        x = 0.19 + 0.01 * random.random()
                        doc = {"seq": seq, "target": {"kind": "pose", "position": [x, 0.0, 0.64], "speed": 0.05}}
                        payload = json.dumps(doc)
                        soon = time.monotonic() + interval_s * (0.5 + random.random())
                        time.sleep(max(0.0, at_phase(t_grid, period, soon, phase) - time.monotonic()))
                        puts[seq] = time.monotonic()
                        pub.put(payload)
                    time.sleep(0.5)
                    while (s := states.try_recv()) is not None:
                        msgs.append(json.loads(s.payload.to_bytes()))
                finally:
                    pub.undeclare()
                    states.undeclare()
        finally:
            rpdos.close()
    finally:
        topo.stop_all()
    first_cycle: dict[int, float] = {}
    for m in msgs:
        first_cycle.setdefault(m["setpoint_seq"], m["t"])
    rp = [f.t for f in rpdos.frames if f.id == 0x201]  # drive 1: the first RPDO of a cycle
    for seq, t_put in puts.items():
        t_cycle = first_cycle.get(seq)
        if t_cycle is None:
            continue
        i = bisect_left(rp, t_cycle)
        if i < len(rp):
            lat.append((rp[i] - t_put) * 1e3)
    ks = [m["k"] for m in msgs]
    expected = max(ks) - min(ks) + 1 if ks else 0
    a = np.asarray(lat)
    out.update(
        {
            **percentiles(a, "setpoint_to_bus", "_ms", (50, 95, 99)),
            "matched": len(lat),
            "period_ms": period * 1e3,
            "telemetry_drop_pct": 100.0 * (1 - len(ks) / expected) if expected else None,
            "goal": {"p50_max_ms": period * 1e3 / 2 + 1.0, "p95_max_ms": period * 1e3 + 2.0, "drop_pct": 0.0},
        }
    )
    out["pass"] = bool(
        len(a)
        and out["setpoint_to_bus_p50_ms"] <= period * 1e3 / 2 + 1.0
        and out["setpoint_to_bus_p95_ms"] <= period * 1e3 + 2.0
        and out["telemetry_drop_pct"] == 0.0
    )
    return out
