"""The bus path's CPU: daemon, emulator and recorder per control cycle over the hub, variant against baseline.

Each variant is the full stack of one robot (``firmware-sim`` serving the socketcand hub, the daemon
tracking the circle, the recorder), started fresh; its processes' CPU comes from /proc over the
measured window, as microseconds per control cycle and percent of a core. Every round runs every
variant once (the order rotated from round to round, so a drift of the machine's load spreads over
all of them); a variant's ratio is the median over rounds of its value divided by the baseline's
of the same round. The ``control`` variant is the baseline doing known extra work (the daemon's
timing telemetry every cycle instead of once a second): its ratio above 1 shows the bench can tell
a slower variant apart on the machine it ran on.

    .venv/bin/python -m benchmarks.bus_path --rounds 3 --seconds 10 [--only baseline after]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from youbot_hil.bench.scale import BASELINE_QUERY, BASELINE_SIM
from youbot_hil.evaluation.topology import Topology, free_port, start_tracking
from youbot_hil.infra import procfs
from youbot_hil.tools.client import ToolClient

PROCS = ("daemon", "sim", "record")


@dataclass(frozen=True)
class Variant:
    """One configuration of the bus path."""

    name: str
    what: str
    query: str = ""  #: the socketcand spec's options, for the daemon and the recorder
    sim: dict[str, Any] = field(default_factory=dict)
    daemon: dict[str, Any] = field(default_factory=dict)


VARIANTS = (
    Variant("baseline", "before: python-can's socketcand client, the old emulator", BASELINE_QUERY, BASELINE_SIM),
    Variant(
        "control",
        "baseline + the daemon's timing telemetry every cycle (known extra work)",
        BASELINE_QUERY,
        BASELINE_SIM,
        {"telemetry": {"timing_decimation": 1}},
    ),
    Variant("pycan_nagle", "baseline with TCP_NODELAY off", BASELINE_QUERY + "&nodelay=0", BASELINE_SIM),
    Variant("youbot_hub", "baseline with the youbot_hub interface (batched RPDOs)", "", BASELINE_SIM),
    Variant("youbot_hub_nagle", "youbot_hub with TCP_NODELAY off", "?nodelay=0", BASELINE_SIM),
    Variant("sender_flush", "youbot_hub + the hub written by the sender", "", {**BASELINE_SIM, "hub_flush": "sender"}),
    Variant(
        "physics_5ms",
        "sender_flush + physics steps of 5 ms (physics_hz 200)",
        "",
        {**BASELINE_SIM, "hub_flush": "sender", "physics_hz": 200.0},
    ),
    Variant(
        "hub_thread", "everything new but the hub's sockets served by its own I/O thread", "", {"hub_io": "thread"}
    ),
    Variant(
        "after",
        "everything new: youbot_hub, sender flush, 5 ms physics, truth decimated, the hub served by the emulator's "
        "loop (the defaults)",
        "",
    ),
)


def run_one(v: Variant, rate: float, seconds: float, workdir: Path) -> dict[str, Any]:
    """One fresh stack in this variant; CPU per process over ``seconds`` of tracking."""
    daemon_cfg: dict[str, dict[str, Any]] = {
        "loop": {"rate_hz": rate, "sched_fifo": False},
        "telemetry": {"timing_decimation": max(1, int(rate))},
        "logging": {"level": "warning", "format": "json"},
    }
    for k, sub in v.daemon.items():
        daemon_cfg[k] = {**daemon_cfg.get(k, {}), **sub}
    topo = Topology(
        workdir,
        "bench",
        f"socketcand://127.0.0.1:{free_port()}{v.query}",
        daemon_cfg,
        {"logging": {"level": "warning", "format": "json"}, **v.sim},
    )
    try:
        topo.start_sim()
        topo.start_daemon()
        topo.start_recorder(workdir / "bench.mcap")
        with ToolClient("bench", [topo.z_daemon], timeout_s=5.0) as tool:
            start_tracking(tool, {"kind": "circle", "radius": 0.5, "height": 0.55, "laps": 1000, "duration": 20_000})
            time.sleep(1.0)  # past the start of tracking
            procs = {p.name: p.pid for p in topo.procs}
            c0 = tool.status()["counters"]
            a = {n: procfs.sample(pid) for n, pid in procs.items()}
            wa = {n: procfs.wakeups(pid) for n, pid in procs.items()}
            t0 = time.monotonic()
            time.sleep(seconds)
            wall = time.monotonic() - t0
            b = {n: procfs.sample(pid) for n, pid in procs.items()}
            wb = {n: procfs.wakeups(pid) for n, pid in procs.items()}
            st = tool.status()
    finally:
        topo.stop_all()
    c1 = st["counters"]
    # per cycle the loop ran (a skipped period costs no cycle's work): overruns under load do not flatter
    cycles = max(1, c1["cycles"] - c0["cycles"])
    out: dict[str, Any] = {
        "tracking_to_the_end": st.get("phase") == "tracking",
        "wall_s": wall,
        "cycles": cycles,
        "skipped_periods": c1["skipped_periods"] - c0["skipped_periods"],
    }
    for n in PROCS:
        sa, sb = a.get(n), b.get(n)
        if sa is None or sb is None:
            out[n] = None
            continue
        cpu = sb.cpu_s - sa.cpu_s
        wake_a, wake_b = wa.get(n), wb.get(n)
        out[n] = {
            "cpu_pct": 100.0 * cpu / wall,
            "us_per_cycle": 1e6 * cpu / cycles,
            "wakeups_per_cycle": (wake_b - wake_a) / cycles if wake_a is not None and wake_b is not None else None,
        }
    return out


def run(
    rounds: int = 3,
    seconds: float = 10.0,
    rate: float = 200.0,
    only: list[str] | None = None,
    echo: bool = True,
) -> dict[str, Any]:
    """Every variant once per round; medians and ratios against the baseline of the same round."""
    variants = [v for v in VARIANTS if v.name == "baseline" or not only or v.name in only]
    load_start = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="bench-bus-path-"))
    per: dict[str, list[dict[str, Any]]] = {v.name: [] for v in variants}
    for r in range(rounds):
        order = variants[r % len(variants) :] + variants[: r % len(variants)]
        for v in order:
            for attempt in range(2):  # a stack that faulted (a heartbeat late on a loaded machine) once more
                try:
                    res = run_one(v, rate, seconds, tmp / f"{v.name}-{r}-{attempt}")
                    if res["tracking_to_the_end"]:
                        break
                    # a daemon that left tracking did less work: its numbers would flatter the variant
                    res = {"failed": "left tracking during the measurement", **dict.fromkeys(PROCS)}
                # a broken stack (no status answer, a process that outlives SIGKILL) costs its run only
                except (RuntimeError, TimeoutError, OSError, subprocess.SubprocessError) as err:
                    res = {"failed": f"{type(err).__name__}: {str(err).splitlines()[0]}", **dict.fromkeys(PROCS)}
            per[v.name].append(res)
            if echo:
                print(f"round {r + 1}/{rounds} {v.name}: " + _line(res), file=sys.stderr, flush=True)
    base = per["baseline"]
    summary: dict[str, Any] = {}
    for v in variants:
        runs = per[v.name]
        row: dict[str, Any] = {"what": v.what, "runs": runs}
        for n in PROCS:
            vals = [x[n]["us_per_cycle"] for x in runs if x[n]]
            pcts = [x[n]["cpu_pct"] for x in runs if x[n]]
            wakes = [x[n]["wakeups_per_cycle"] for x in runs if x[n] and x[n].get("wakeups_per_cycle") is not None]
            ratios = [
                x[n]["us_per_cycle"] / b[n]["us_per_cycle"] for x, b in zip(runs, base, strict=True) if x[n] and b[n]
            ]
            row[n] = {
                "us_per_cycle_median": statistics.median(vals) if vals else None,
                "cpu_pct_median": statistics.median(pcts) if pcts else None,
                "wakeups_per_cycle_median": statistics.median(wakes) if wakes else None,
                "ratio_median": statistics.median(ratios) if ratios else None,
                "ratios": ratios,
            }
        summary[v.name] = row
    out: dict[str, Any] = {
        "benchmark": "bus_path",
        "rate_hz": rate,
        "seconds": seconds,
        "rounds": rounds,
        "baseline": "baseline",
        "variants": summary,
        # what else the machine ran: 1-minute load averages at the start and the end (2 cores here)
        "loadavg_1min": [load_start[0], os.getloadavg()[0]],
    }
    if "control" in summary:
        ratios = summary["control"]["daemon"]["ratios"]
        out["control_detected"] = bool(ratios and min(ratios) > 1.0)
    if echo:
        print(table(out), file=sys.stderr, flush=True)
    return out


def _line(res: dict[str, Any]) -> str:
    if "failed" in res:
        return f"failed: {res['failed']}"
    return "  ".join(
        f"{n} {res[n]['us_per_cycle']:.0f} us/cycle ({res[n]['cpu_pct']:.1f} %)" if res[n] else f"{n} -" for n in PROCS
    )


def table(out: dict[str, Any]) -> str:
    """Medians and ratios, one variant a line."""
    rate = out["rate_hz"]
    lines = [
        f"bus path at {rate:.0f} Hz, {out['rounds']} rounds of {out['seconds']:.0f} s: median us per cycle "
        "(percent of a core), ratio to the baseline of the same round (median), wake-ups per cycle"
    ]
    lines.append(f"{'variant':<18}" + "".join(f"{n:>34}" for n in PROCS))
    for name, row in out["variants"].items():
        cells = []
        for n in PROCS:
            c = row[n]
            if c["us_per_cycle_median"] is None:
                cells.append(f"{'-':>34}")
                continue
            ratio = f"{c['ratio_median']:.2f}x" if c["ratio_median"] is not None else "-"
            w = c.get("wakeups_per_cycle_median")
            wakes = f"{w:.1f}" if w is not None else "-"
            cells.append(f"{c['us_per_cycle_median']:>9.0f} ({c['cpu_pct_median']:>4.1f} %) {ratio:>8} {wakes:>5}")
        lines.append(f"{name:<18}" + "".join(cells))
    if "control_detected" in out:
        lines.append(f"control variant slower than the baseline in every round: {out['control_detected']}")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=200.0)
    p.add_argument("--only", nargs="*", default=None, help="these variants (and the baseline)")
    p.add_argument("--json", action="store_true", help="the result as one JSON line on stdout")
    a = p.parse_args()
    out = run(a.rounds, a.seconds, a.rate, a.only)
    if a.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
