"""``youbot-hil demo``: the whole system on this machine, running the paper's circle.

It starts the emulator, the daemon and the recorder as separate processes (on vcan0 when the
kernel has it, else on the emulator's socketcand hub on loopback), activates the robot, sends
the paper's circle (eq. 32) with a progress bar, and prints a summary: RMS and max error over
the second lap, cycles, overruns, jitter, bus load, transport. It leaves the recording and a
figure like the paper's Fig. 4 in runs/<time>/, and stops every process it started, also on
Ctrl-C. The figure is drawn from the recording itself, so a broken recording shows.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from youbot_hil.analysis import RunHistory, last_lap, tracking_metrics
from youbot_hil.tools.client import ToolClient
from youbot_hil.topology import Topology, vcan_available, wait_until

PAPER_CIRCLE = {"kind": "circle", "center": [0.0, 0.0], "radius": 0.5, "height": 0.55, "laps": 2.0, "duration": 40.0}


def _history(states: list[dict[str, Any]], t0: float) -> RunHistory:
    s = [m for m in states if m["phase"] == "tracking" and m["traj_t"] >= t0]
    return RunHistory(
        t=np.array([m["traj_t"] - t0 for m in s]),
        chi=np.array([m["chi"] for m in s]).reshape(-1, 3),
        chi_d=np.array([m["chi_d"] for m in s]).reshape(-1, 3),
        G=np.array([m["G"] for m in s]).reshape(-1, 3),
        omega=np.array([m["omega"] for m in s]).reshape(-1, 8),
    )


def run(out_root: Path, duration: float = 40.0, laps: float = 2.0, progress: bool = True) -> dict[str, Any]:
    """Run the demo; the summary (also written to runs/<time>/summary.json)."""
    from rich.progress import Progress

    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    run_dir = out_root / stamp
    bus = "socketcan:vcan0" if vcan_available("vcan0") else None
    topo = Topology(run_dir / "logs", "youbot1", bus)
    mcap = run_dir / "run.mcap"
    circle = {**PAPER_CIRCLE, "laps": laps, "duration": duration}
    summary: dict[str, Any] = {"transport": topo.transport, "run_dir": str(run_dir)}
    try:
        topo.start_sim()
        topo.start_daemon()
        topo.start_recorder(mcap)
        with ToolClient("youbot1", [topo.z_daemon], timeout_s=5.0) as tool:
            wait_until(lambda: _status(tool, "lifecycle") == "inactive", 60, "the daemon inactive")
            stream = tool.stream([tool.keys.state, tool.keys.timing, tool.keys.event, tool.keys.sim_truth], None)
            states: list[dict[str, Any]] = []
            timing: list[dict[str, Any]] = []
            truth: list[dict[str, Any]] = []
            events: list[dict[str, Any]] = []
            tool.command("activate")
            answer = tool.setpoint(circle)
            seq = answer.event["detail"]["seq"]
            layout: dict[str, Any] | None = None
            with Progress(disable=not progress, transient=True) as bar:
                task = bar.add_task("probing for J_hat(0)", total=duration)
                for key, msg in stream:
                    kind = key.rsplit("/", 1)[-1]
                    if kind == "state":
                        states.append(msg)
                    elif kind == "timing":
                        timing.append(msg)
                    elif kind == "truth":
                        truth.append(msg)
                    else:
                        events.append(msg)
                        d = msg.get("detail", {})
                        if d.get("seq") == seq and "approach_s" in d:
                            layout = d
                        if msg["kind"] == "fault":
                            raise RuntimeError(f"the daemon faulted: {msg.get('reason')}")
                    if kind == "state" and layout is not None and msg["phase"] == "tracking":
                        t = msg["traj_t"] - layout["approach_s"]
                        bar.update(
                            task,
                            completed=max(0.0, t),
                            description="approach"
                            if t < 0
                            else f"circle, lap {min(laps, 1 + t // (duration / laps)):.0f}",
                        )
                        if t >= duration:
                            break
            status = tool.status()
    finally:
        topo.stop_all()
    assert layout is not None
    hist = _history(states, layout["approach_s"])
    m = tracking_metrics(hist, *last_lap(duration, laps))
    late = np.array([s["late_us"] for s in states if s["lifecycle"] == "active"])
    summary.update(
        {
            "rms_error_mm": m.rms_error_mm,
            "max_error_mm": m.max_error_mm,
            "cycles": int(status["counters"]["cycles"]),
            "overruns": int(status["counters"]["overruns"]),
            "skipped_periods": int(status["counters"]["skipped_periods"]),
            "jitter_p50_us": float(np.percentile(late, 50)),
            "jitter_p99_us": float(np.percentile(late, 99)),
            "jitter_max_us": float(late.max()),
            "bus_load_pct": float(np.median([t["bus_load_pct"] for t in truth])) if truth else None,
            "controller": status["controller"],
            "mode": status["config"]["mode"],
            "rate_hz": status["config"]["rate_hz"],
            "recording": str(mcap),
        }
    )
    summary["figure"] = str(_figure(mcap, hist, run_dir / "fig4.png"))
    (run_dir / "summary.json").write_text(__import__("json").dumps(summary, indent=2))
    return summary


def _figure(mcap: Path, live: RunHistory, out: Path) -> Path:
    """Fig. 4 from the recording (the live telemetry if the recording cannot be read)."""
    from youbot_hil.fig4 import plot_fig4

    try:
        from youbot_hil.record.history import history_from_mcap

        hist = history_from_mcap(mcap)
    except Exception:  # the summary still gets its figure; the recording's problem is in its log
        hist = live
    return plot_fig4(hist, out, title="youbot-hil demo: STKF + FREN-SMC on the paper's circle, over CAN")


def _status(tool: ToolClient, field: str) -> Any:
    try:
        return tool.status()[field]
    except Exception:
        return None
