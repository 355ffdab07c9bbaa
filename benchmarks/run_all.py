"""``make bench`` / ``make bench-quick``: every benchmark, results as JSON, docs/results.md regenerated.

    python -m benchmarks.run_all [--quick] [--only NAME ...]

Each job writes benchmarks/results/<name>.json with the machine it ran on and the date; the
report (benchmarks/report.py) is rebuilt from whatever results exist, so jobs can be re-run
one at a time. ``--quick`` finishes in under 3 minutes on the project's 2-core machines (it
leaves out the evaluation, ``firmware-sim evaluate``, unless ``--only evaluation`` names it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from benchmarks import accuracy, alloc, bus_path, emulator_cycle, limits, report
from firmware_sim.evaluation import evaluate
from youbot_hil.bench import hostile, loop_timing, scale, step, zenoh_latency
from youbot_hil.bench import record as record_bench

RESULTS = Path(__file__).resolve().parent / "results"
BIN = Path(sys.executable).parent


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "host": platform.node(),
        "kernel": platform.release(),
        "python": platform.python_version(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
    }


def _firmware_sim_bench(seconds: float) -> dict[str, Any]:
    out = subprocess.run(
        [str(BIN / "firmware-sim"), "bench", "--rate", "200", "--seconds", str(seconds), "--json"],
        capture_output=True,
        text=True,
        check=True,
        timeout=seconds + 120,
    )
    doc: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return doc


def _loop_matrix(quick: bool) -> dict[str, Any]:
    if quick:
        return {"runs": [loop_timing.run(rate=200.0, seconds=15.0, recorder=True)]}
    runs = []
    for rate in (100.0, 200.0):
        for fifo in (False, True):
            for rec in (True, False):
                runs.append(loop_timing.run(rate=rate, seconds=60.0, fifo=fifo, recorder=rec))
    # the drives have processors of their own: with the emulator SCHED_FIFO too, a feedback_late overrun is
    # the bus path's, not the emulator's starvation on the bench's shared cores
    runs.append(loop_timing.run(rate=200.0, seconds=60.0, fifo=True, recorder=True, sim_fifo=True))
    highest = None
    for rate in (250.0, 300.0, 333.0):  # the software's ceiling: the hub has no bit timing, so past the bus's
        r = loop_timing.run(rate=rate, seconds=30.0, recorder=True, ignore_bus_budget=True)
        runs.append(r)
        if r["jitter_ratio_p50"] <= 1.5 and r["jitter_ratio_p99"] <= 1.5 and r["lost_pdos"] == 0:
            highest = rate
    long = loop_timing.run(rate=200.0, seconds=600.0, recorder=True)  # memory over 10 minutes
    return {"runs": runs, "highest_rate_that_holds": highest, "ten_minutes": long}


def _scale(quick: bool) -> dict[str, Any]:
    """The most robots that hold the jitter goal, searched upwards at each rate (scale.search)."""
    if quick:
        runs = [scale.run(1, 200.0, 10.0), scale.run(2, 200.0, 10.0)]
        return {"runs": runs, "fits": {"200.0": max((r["robots"] for r in runs if r["goal_holds"]), default=0)}}
    # from the goal (6 at 200 Hz, 8 at 100 Hz), up while it holds or down until it does
    searches = [scale.search(rate, 30.0, start=n, most=10) for rate, n in ((200.0, 6), (100.0, 8))]
    return {
        "runs": [r for s in searches for r in s["runs"]],
        "fits": {str(s["rate_hz"]): s["highest_robots_that_hold"] for s in searches},
        "goal": {"200.0": 6, "100.0": 8},
    }


def jobs(quick: bool) -> list[tuple[str, Callable[[], Any]]]:
    """(name, job) in the order they run."""
    return [
        ("step", lambda: step.run(steps=5_000 if quick else 20_000, asleep_steps=300 if quick else 1000)),
        ("alloc", lambda: alloc.run(cycles=2000 if quick else 6000)),
        ("accuracy_offline", lambda: {"rows": accuracy.offline(quick)}),
        ("evaluation", lambda: evaluate.evaluate(seeds=2 if quick else 5, quick=quick)),
        ("accuracy_bus", lambda: {"rows": accuracy.over_the_bus(quick)}),
        ("limits", lambda: limits.run_all(quick)),
        ("loop", lambda: _loop_matrix(quick)),
        ("zenoh", lambda: zenoh_latency.run(n=60 if quick else 300, interval_s=0.05)),
        ("record", lambda: record_bench.run(seconds=14.0 if quick else 60.0)),
        ("firmware_sim", lambda: _firmware_sim_bench(8.0 if quick else 30.0)),
        ("bus_path", lambda: bus_path.run(rounds=2 if quick else 3, seconds=6.0 if quick else 12.0)),
        ("emulator_cycle", lambda: emulator_cycle.run(cycles=600 if quick else 3000)),
        ("scale", lambda: _scale(quick)),
        ("hostile", lambda: hostile.run(seconds=10.0 if quick else 60.0)),
    ]


def main() -> int:
    """Run the jobs, write their results, regenerate docs/results.md."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true", help="the short variant (under 3 minutes)")
    p.add_argument("--only", nargs="*", default=None, help="only these jobs")
    a = p.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    console = Console()
    # the evaluation alone takes about 5 minutes even quick: in --quick only when named in --only
    todo = [(n, f) for n, f in jobs(a.quick) if (n in a.only if a.only else not (a.quick and n == "evaluation"))]
    failed = []
    t_all = time.monotonic()
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        task = bar.add_task("benchmarks", total=len(todo))
        for name, job in todo:
            bar.update(task, description=f"{name}{' (quick)' if a.quick else ''}")
            t0 = time.monotonic()
            try:
                result = job()
                doc = {
                    "name": name,
                    "quick": a.quick,
                    "machine": machine(),
                    "wall_s": time.monotonic() - t0,
                    "result": result,
                }
                suffix = "-quick" if a.quick else ""
                (RESULTS / f"{name}{suffix}.json").write_text(json.dumps(doc, indent=2, default=str))
            except Exception as err:  # one failing benchmark must not lose the others' results
                failed.append(f"{name}: {type(err).__name__}: {err}")
                console.print(f"[red]{name} failed: {err}")
            bar.advance(task)
    report.generate(RESULTS, Path(__file__).resolve().parent.parent / "docs")
    console.print(f"benchmarks done in {time.monotonic() - t_all:.0f} s; docs/results.md regenerated")
    for f in failed:
        console.print(f"[red]failed: {f}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
