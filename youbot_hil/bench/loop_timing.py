"""``youbot-hil bench loop``: the whole stack's loop timing, as a ratio against the platform floor.

Emulator, daemon and (optionally) recorder run as separate processes, and beside them, in the
same run, the floor process (bench.floor) sleeps to the same absolute deadlines. The daemon
runs the paper's circle; every cycle's lateness, compute time and feedback latency come from
its state telemetry. Reported: jitter percentiles of both, their ratios, overruns, missed and lost PDOs,
feedback latency, CPU and memory (start and end) per process, and the transport.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from youbot_hil.bench.floor import Beside
from youbot_hil.evaluation.topology import Topology, start_tracking
from youbot_hil.infra import procfs
from youbot_hil.infra.stats import percentiles
from youbot_hil.manager.attribution import CAUSES
from youbot_hil.tools.client import ToolClient


def run(
    rate: float = 200.0,
    seconds: float = 60.0,
    fifo: bool = False,
    recorder: bool = True,
    bus: str | None = None,
    workdir: Path | None = None,
    ignore_bus_budget: bool = False,
    sim_fifo: bool = False,
) -> dict[str, Any]:
    """One run; the JSON fields of the report. ``ignore_bus_budget``: let the daemon run above what a
    1 Mbit/s bus carries (only on a bus without bit timing, as the socketcand hub is). ``sim_fifo``: the
    emulator SCHED_FIFO, below the daemon's priority, as drives with their own processors are never
    starved by the host (its feedback then is late only when the bus path is)."""
    tmp = Path(workdir or tempfile.mkdtemp(prefix="bench-loop-"))
    daemon_cfg: dict[str, Any] = {
        "can": {"ignore_bus_budget": ignore_bus_budget},
        "loop": {"rate_hz": rate, "sched_fifo": fifo, "mlockall": fifo},
        "telemetry": {"timing_decimation": max(1, int(rate))},
        "logging": {"level": "warning", "format": "json"},
    }
    sim_cfg = {"logging": {"level": "warning", "format": "json"}, "sched_fifo": sim_fifo}
    topo = Topology(tmp, "bench", bus, daemon_cfg, sim_cfg)
    out: dict[str, Any] = {
        "benchmark": "loop",
        "rate_hz": rate,
        "seconds": seconds,
        "sched_fifo": fifo,
        "sim_fifo": sim_fifo,
        "recorder": recorder,
        "transport": topo.transport,
    }
    try:
        topo.start_sim()
        topo.start_daemon()
        if recorder:
            topo.start_recorder(tmp / "bench.mcap")
        with ToolClient("bench", [topo.z_daemon], timeout_s=5.0) as tool:
            states: list[dict[str, Any]] = []
            timing: list[dict[str, Any]] = []
            start_tracking(tool, {"kind": "circle", "radius": 0.5, "height": 0.55, "laps": 1000, "duration": 20_000})
            # the counters of the bring-up (activate, probe, the setpoint taken): the window starts here,
            # with the floor's, so that both count the same stretch of time
            bring_up = tool.status()["counters"]
            procs = {p.name: p for p in topo.procs}
            start = {n: procfs.sample(p.pid) for n, p in procs.items()}
            wakes0 = {n: procfs.wakeups(p.pid) for n, p in procs.items()}
            rss_series: dict[str, list[tuple[float, float]]] = {n: [] for n in procs}
            floor = Beside(rate, seconds, tmp / "floor.json", fifo)
            t0 = time.monotonic()
            next_rss = t0
            keys = [tool.keys.state, tool.keys.timing]
            for key, msg in tool.stream(keys, seconds):
                (states if key == tool.keys.state else timing).append(msg)
                now = time.monotonic()
                if now >= next_rss:
                    next_rss = now + 1.0
                    for n, p in procs.items():
                        if (s := procfs.sample(p.pid)) is not None:
                            rss_series[n].append((now - t0, s.rss_mb))
            wall = time.monotonic() - t0
            end = {n: procfs.sample(p.pid) for n, p in procs.items()}
            wakes1 = {n: procfs.wakeups(p.pid) for n, p in procs.items()}
            fl = floor.result()
            status = tool.status()
    finally:
        topo.stop_all()
    window = {k: int(v) - int(bring_up.get(k, 0)) for k, v in status["counters"].items()}  # since tracking began
    tracked = [s for s in states if s["lifecycle"] == "active"]
    late = np.array([s["late_us"] for s in tracked])
    j = percentiles(late, "", qs=(50, 99, 99.9), empty=0.0)
    ks = [s["k"] for s in tracked]
    received = len(ks)
    expected = (max(ks) - min(ks) + 1) if ks else 0
    last_timing = timing[-1] if timing else {}
    out.update(
        {
            "period_jitter_p50_us": j["p50"],
            "period_jitter_p99_us": j["p99"],
            "period_jitter_p999_us": j["p999"],
            "period_jitter_max_us": j["max"],
            "floor_jitter_p50_us": fl["jitter_p50_us"],
            "floor_jitter_p99_us": fl["jitter_p99_us"],
            "floor_jitter_max_us": fl["jitter_max_us"],
            "floor_policy": fl["policy"],
            "jitter_ratio_p50": j["p50"] / max(fl["jitter_p50_us"], 1e-9),
            "jitter_ratio_p99": j["p99"] / max(fl["jitter_p99_us"], 1e-9),
            "overruns": window["overruns"],
            "skipped_periods": window["skipped_periods"],
            "floor_overruns": int(fl["overruns"]),
            "floor_skipped_periods": int(fl["skipped_periods"]),
            "missed_pdos": int(sum(last_timing.get("missed_frames", {}).values())),  # node-cycles past the deadline
            "lost_pdos": int(sum(last_timing.get("lost_frames", {}).values())),  # TPDOs that never came
            "feedback_latency_p50_us": float(np.median([s["latency_us"] for s in tracked if s["latency_us"] > 0]))
            if tracked
            else 0.0,
            "compute_p50_us": float(np.median([s["compute_us"] for s in tracked])) if tracked else 0.0,
            **percentiles([s["compute_us"] for s in tracked], "compute", "_us", (99,), with_max=False, empty=0.0),
            "telemetry_received": received,
            "telemetry_expected": expected,
            "telemetry_drop_pct": 100.0 * (1 - received / expected) if expected else 0.0,
            "processes": {
                n: _process_report(start[n], end[n], wall, rss_series[n], wakes0[n], wakes1[n], window["cycles"])
                for n in start
            },
            "workdir": str(tmp),
        }
    )
    out.update(attribution(tracked, window, fl, 1.0 / rate))
    # reported apart: the lifecycle's transitions (activation, the probe's fit, the setpoint's trajectory)
    # run in the loop once each (in the runs of 2026-12-20, every own-work overrun was one of them)
    out["bring_up_overruns_by_cause"] = {c: n for c, n in _by_cause(bring_up, "overruns").items() if n}
    out["pass"] = bool(out["jitter_ratio_p50"] <= 1.5 and out["jitter_ratio_p99"] <= 1.5 and out["lost_pdos"] == 0)
    return out


def _by_cause(counters: dict[str, int], kind: str) -> dict[str, int]:
    """``overruns`` or ``skipped`` by cause, from the status counters (``overruns_gc``, ...)."""
    return {c: int(counters.get(f"{kind}_{c}", 0)) for c in CAUSES}


def attribution(
    states: list[dict[str, Any]], counters: dict[str, int], floor: dict[str, Any], period: float
) -> dict[str, Any]:
    """Overruns and skipped periods by the daemon's cause, and its late cycles put down to the platform
    checked against the floor: a platform stall delays the floor, which only sleeps, in the same window."""
    by_cause, skipped = _by_cause(counters, "overruns"), _by_cause(counters, "skipped")
    stalls = np.asarray(floor.get("stalls_at", []))
    confirmed = unconfirmed = 0
    for s in states:
        if s.get("late_cause") != "platform":
            continue
        t = s["t"]  # the cycle that woke late, or the one after the cycle that overran
        near = stalls[(stalls >= t - 3 * period) & (stalls <= t + period)] if stalls.size else stalls
        confirmed += bool(near.size)
        unconfirmed += not near.size
    return {
        "overruns_by_cause": by_cause,
        "skipped_by_cause": skipped,
        "platform_late_cycles_floor_late_too": confirmed,
        "platform_late_cycles_floor_on_time": unconfirmed,
        "floor_stalls": int(stalls.size),
    }


def _process_report(
    a: procfs.Sample | None,
    b: procfs.Sample | None,
    wall: float,
    rss: list[tuple[float, float]],
    wakes_a: int | None,
    wakes_b: int | None,
    cycles: int,
) -> dict[str, float | None]:
    woken = wakes_b - wakes_a if wakes_a is not None and wakes_b is not None and cycles > 0 else None
    return {
        "cpu_pct": procfs.cpu_pct(a, b, wall) if a and b else None,
        "wakeups_per_cycle": woken / cycles if woken is not None else None,  # every thread's, per loop cycle
        "rss_mb_start": a.rss_mb if a else None,
        "rss_mb_end": b.rss_mb if b else None,
        "rss_growth_pct": _growth(rss),
    }


def _growth(series: list[tuple[float, float]]) -> float | None:
    """RSS growth between the first and the last 10 s of the run, percent."""
    if len(series) < 4:
        return None
    t_end = series[-1][0]
    first = [r for t, r in series if t <= 10.0]
    last = [r for t, r in series if t >= t_end - 10.0]
    return float(100.0 * (np.mean(last) - np.mean(first)) / np.mean(first))
