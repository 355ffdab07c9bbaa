"""Several robots on one machine through one Zenoh router, with a fleet monitor watching all.

N robots (an emulator and a daemon each, their own socketcand hub) join one
``youbot-hil router``; a fleet monitor lists them by liveliness. Each daemon runs the circle;
every daemon's loop jitter is compared with a floor process measured in the same run, at
increasing N, until the jitter goal (p50 and p99 within 1.5x of the floor) breaks.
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


def run(n: int, rate: float, seconds: float) -> dict[str, Any]:
    """n robots at rate for seconds; per robot jitter, against one floor."""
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
                None,
                {
                    "loop": {"rate_hz": rate, "sched_fifo": False},
                    "zenoh": {"connect": [ep]},
                    "logging": {"level": "warning"},
                },
                {"zenoh": {"connect": [ep]}, "logging": {"level": "warning"}},
            )
            t.start_sim()
            t.start_daemon()
            topos.append(t)
        with ToolClient("r1", [ep], timeout_s=5.0) as monitor:
            wait_until(lambda: len(monitor.robots()) == n, 60, f"{n} robots alive via the router")
            for i in range(n):
                robot = f"r{i + 1}"
                with ToolClient(robot, [ep], timeout_s=5.0) as c:
                    wait_until(lambda: c.status_field("lifecycle") == "inactive", 60, f"{robot} inactive")
                    c.command("activate")
                    c.setpoint({"kind": "circle", "laps": 100, "duration": 4000})
            time.sleep(5.0)  # the probes
            floor = Beside(rate, seconds, tmp / "floor.json")
            keys = [f"youbot/r{i + 1}/telemetry/state" for i in range(n)]
            for key, msg in monitor.stream(keys, seconds):
                if msg["lifecycle"] == "active":
                    states.setdefault(key.split("/")[1], []).append(msg["late_us"])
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
    worst50 = max((v["ratio_p50"] for v in per.values()), default=float("inf"))
    worst99 = max((v["ratio_p99"] for v in per.values()), default=float("inf"))
    return {
        "robots": n,
        "rate_hz": rate,
        "seconds": seconds,
        "fleet_seen": fleet,
        "per_robot": per,
        "floor_jitter_p50_us": fl["jitter_p50_us"],
        "floor_jitter_p99_us": fl["jitter_p99_us"],
        "worst_ratio_p50": worst50,
        "worst_ratio_p99": worst99,
        "holds": bool(len(per) == n and worst50 <= 1.5 and worst99 <= 1.5),
    }
