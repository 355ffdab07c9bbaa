"""``youbot-hil bench scale``: several robots on one machine through one Zenoh router, a fleet monitor watching all.

N robots (an emulator and a daemon each, their own socketcand hub) join one
``youbot-hil router``; a fleet monitor lists them by liveliness and streams every robot's state
telemetry. Each daemon runs the circle; every daemon's loop jitter is compared with a floor process
measured in the same run: per robot the ratios of p50 and p99, and ``goal_holds`` when every robot
is within 1.5x of the floor on both and all N were seen. Per process kind the CPU (percent of a
core, median over the robots) comes from /proc. ``make bench`` runs it at increasing N
(:func:`search`) until the goal breaks.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from youbot_hil.bench.floor import Beside
from youbot_hil.evaluation.topology import YOUBOT_HIL, Topology, free_port, wait_until
from youbot_hil.infra import procfs
from youbot_hil.infra.stats import percentiles
from youbot_hil.tools.client import ToolClient


def _router(tmp: Path) -> tuple[subprocess.Popen[bytes], str]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = tmp / "router.json5"
    cfg.write_text(
        json.dumps(
            {"mode": "router", "listen": {"endpoints": [ep]}, "scouting": {"multicast": {"enabled": False}, "delay": 0}}
        )
    )
    p = subprocess.Popen(
        [*YOUBOT_HIL, "router", "--config", str(cfg)],
        stdout=subprocess.DEVNULL,
        stderr=(tmp / "router.log").open("wb"),
    )
    return p, ep


GOAL_RATIO = 1.5  #: per robot, p50 and p99 jitter against the floor's
#: ``--baseline``: the bus path as it was before issue 15 (python-can's socketcand client; the emulator's
#: truth every SYNC, the hub's sockets served and its frames written by the hub's I/O thread and its
#: physics stepped at 1 kHz), to compare in the same session; benchmarks/bus_path.py starts from the same
BASELINE_QUERY = "?client=python-can"
BASELINE_SIM: dict[str, Any] = {
    "truth_decimation": 1,
    "hub_io": "thread",
    "hub_flush": "io_thread",
    "physics_hz": 1000.0,
}


def _inactive(c: ToolClient) -> bool:
    """Inactive; a robot that faulted before it was activated (a heartbeat late on a loaded machine) is reset."""
    state = c.status_field("lifecycle")
    if state == "fault":
        c.command("reset")
    return bool(state == "inactive")


def run(n: int, rate: float, seconds: float, query: str = "", sim: dict[str, Any] | None = None) -> dict[str, Any]:
    """n robots at rate for seconds; per robot jitter, against one floor. ``query``: the socketcand spec's
    options for the daemons (``?client=python-can``: python-can's client); ``sim``: emulator settings."""
    tmp = Path(tempfile.mkdtemp(prefix=f"bench-scale-{n}-"))
    router, ep = _router(tmp)
    topos = []
    states: dict[str, list[float]] = {}
    try:
        time.sleep(1.0)
        for i in range(n):
            robot = f"r{i + 1}"
            t = Topology(
                tmp / robot,
                robot,
                f"socketcand://127.0.0.1:{free_port()}{query}",
                {
                    "loop": {"rate_hz": rate, "sched_fifo": False},
                    "zenoh": {"connect": [ep]},
                    "logging": {"level": "warning"},
                },
                {"zenoh": {"connect": [ep]}, "logging": {"level": "warning"}, **(sim or {})},
            )
            t.start_sim()
            t.start_daemon()
            topos.append(t)
        with ToolClient("r1", [ep], timeout_s=5.0) as monitor:
            wait_until(lambda: len(monitor.robots()) == n, 60, f"{n} robots alive via the router")
            for i in range(n):
                robot = f"r{i + 1}"
                with ToolClient(robot, [ep], timeout_s=5.0) as c:
                    wait_until(lambda: _inactive(c), 60, f"{robot} inactive")
                    c.command("activate")
                    c.setpoint({"kind": "circle", "laps": 100, "duration": 4000})
            time.sleep(5.0)  # the probes
            floor = Beside(rate, seconds, tmp / "floor.json")
            keys = [f"youbot/r{i + 1}/telemetry/state" for i in range(n)]
            procs = [(p.name, p.pid) for t in topos for p in t.procs] + [("router", router.pid)]
            cpu0 = [procfs.sample(pid) for _, pid in procs]
            t0 = time.monotonic()
            for key, msg in monitor.stream(keys, seconds):
                if msg["lifecycle"] == "active":
                    states.setdefault(key.split("/")[1], []).append(msg["late_us"])
            wall = time.monotonic() - t0
            cpu1 = [procfs.sample(pid) for _, pid in procs]
            fl = floor.result()
            fleet = monitor.robots()
    finally:
        for t in topos:
            t.stop_all()
        router.terminate()
        router.wait(10)
    per = {}
    for robot, late in states.items():
        a = np.asarray(late)
        p = percentiles(a, "jitter", "_us", with_max=False)
        per[robot] = {
            **p,
            "ratio_p50": p["jitter_p50_us"] / max(fl["jitter_p50_us"], 1e-9),
            "ratio_p99": p["jitter_p99_us"] / max(fl["jitter_p99_us"], 1e-9),
        }
        per[robot]["holds"] = bool(per[robot]["ratio_p50"] <= GOAL_RATIO and per[robot]["ratio_p99"] <= GOAL_RATIO)
    cpu: dict[str, list[float]] = {}
    for (name, _), s0, s1 in zip(procs, cpu0, cpu1, strict=True):
        if s0 is not None and s1 is not None:
            cpu.setdefault(name, []).append(procfs.cpu_pct(s0, s1, wall))
    worst50 = max((v["ratio_p50"] for v in per.values()), default=float("inf"))
    worst99 = max((v["ratio_p99"] for v in per.values()), default=float("inf"))
    holds = bool(len(per) == n and len(fleet) >= n and worst50 <= GOAL_RATIO and worst99 <= GOAL_RATIO)
    return {
        "benchmark": "scale",
        "robots": n,
        "rate_hz": rate,
        "seconds": seconds,
        "bus_options": query,
        "sim_settings": sim or {},
        "fleet_seen": fleet,
        "per_robot": per,
        "floor_jitter_p50_us": fl["jitter_p50_us"],
        "floor_jitter_p99_us": fl["jitter_p99_us"],
        "floor_overruns": int(fl["overruns"]),
        "worst_ratio_p50": worst50,
        "worst_ratio_p99": worst99,
        "cpu_pct_median": {k: float(np.median(v)) for k, v in cpu.items()},
        "cpu_pct_total": float(sum(sum(v) for v in cpu.values())),
        "goal_holds": holds,
        "holds": holds,
        "pass": holds,
    }


def search(rate: float, seconds: float, start: int = 1, most: int = 10, retries: int = 1) -> dict[str, Any]:
    """The most robots at ``rate`` that hold the goal: from ``start`` one more each run while it holds,
    or one fewer each run until it holds. A count that fails is run again up to ``retries`` times (one
    VM stall can break a single run's p99). The highest N that held, and every run."""
    runs: list[dict[str, Any]] = []

    def holds(n: int) -> bool:
        for _ in range(1 + retries):
            r = run(n, rate, seconds)
            runs.append(r)
            if r["goal_holds"]:
                return True
        return False

    n = max(1, min(start, most))
    if holds(n):
        highest = n
        while highest < most and holds(highest + 1):
            highest += 1
    else:
        highest = n - 1
        while highest > 0 and not holds(highest):
            highest -= 1
    return {"rate_hz": rate, "highest_robots_that_hold": highest, "runs": runs}
