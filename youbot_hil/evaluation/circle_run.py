"""One run of the paper's circle over the bus: the demo's run, and the accuracy benchmark's.

Starts emulator, recorder and daemon, in that order (youbot_hil.evaluation.topology: the recorder has
subscribed and opened the bus before the daemon starts, and has recorded the daemon before it is
activated, so the recording holds the whole run), activates, sends the circle,
optionally injects emulator faults during it, and measures the last lap from the recording
(so the Jacobian error against the emulator's ground truth comes with it) together with the
loop's timing from the daemon's telemetry and status.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from youbot_hil.evaluation.analysis import last_lap, tracking_metrics
from youbot_hil.evaluation.history import recorded_run
from youbot_hil.evaluation.topology import Topology, wait_until
from youbot_hil.infra.stats import percentiles
from youbot_hil.protocol.messages import CircleSetpoint
from youbot_hil.record.reader import Recording
from youbot_hil.tools.client import ToolClient, ToolError

Progress = Callable[[str, float], None]  # (what, seconds along the circle)


@dataclass(frozen=True)
class CircleRun:
    """What to run."""

    workdir: Path
    controller: str = "stkf"
    mode: str = "paper"
    laps: float = 2.0
    duration: float = 40.0
    radius: float = 0.5
    height: float = 0.55
    rate_hz: float = 200.0
    bus: str | None = None
    faults: list[dict[str, Any]] = field(default_factory=list)  # SimFault dicts, injected when the circle starts
    daemon_cfg: dict[str, Any] = field(default_factory=dict)
    sim_cfg: dict[str, Any] = field(default_factory=dict)
    robot: str = "youbot1"


def run(spec: CircleRun, progress: Progress | None = None) -> dict[str, Any]:
    """Run it; the summary."""
    cfg = {
        "loop": {"rate_hz": spec.rate_hz},
        "controller": {"name": spec.controller},
        "controller.smc": {"mode": spec.mode},
        **spec.daemon_cfg,
    }
    topo = Topology(spec.workdir / "logs", spec.robot, spec.bus, cfg, spec.sim_cfg)
    mcap = spec.workdir / "run.mcap"
    # not validated here: the daemon validates every setpoint, and its refusal is what the run reports
    circle = CircleSetpoint.model_construct(
        radius=spec.radius, height=spec.height, laps=spec.laps, duration=spec.duration
    ).model_dump(mode="json")
    late: list[float] = []
    truth_load: list[float] = []
    layout: dict[str, Any] | None = None
    try:
        # the recorder first, so that the recording holds the whole run: it has subscribed and opened the
        # bus before the daemon starts (the bring-up's frames), and it records the daemon before activate
        topo.start_sim()
        topo.start_recorder(mcap)
        topo.wait_recorder()
        topo.start_daemon()
        with ToolClient(spec.robot, [topo.z_daemon], timeout_s=5.0) as tool:
            wait_until(lambda: tool.status_field("lifecycle") == "inactive", 60, "the daemon inactive")
            topo.wait_recorder(topic=tool.keys.state)
            stream = tool.stream([tool.keys.state, tool.keys.event, tool.keys.sim_truth], None)
            tool.command("activate")
            answer = tool.setpoint(circle)
            if not answer.accepted:
                raise ToolError(f"the circle was refused: {answer.reason}")
            seq = answer.event["detail"]["seq"]
            injected = False
            for key, msg in stream:
                kind = key.rsplit("/", 1)[-1]
                if kind == "event":
                    d = msg.get("detail", {})
                    if d.get("seq") == seq and "approach_s" in d:
                        layout = d
                    if msg["kind"] == "fault":
                        raise RuntimeError(f"the daemon faulted: {msg.get('reason')}")
                elif kind == "truth":
                    truth_load.append(msg["bus_load_pct"])
                elif msg["lifecycle"] == "active":
                    late.append(msg["late_us"])
                    if layout is not None and msg["phase"] in ("tracking", "holding"):
                        t = msg["traj_t"] - layout["approach_s"]
                        if t >= 0.0 and not injected:
                            for f in spec.faults:
                                tool.session.put(f"{tool.keys.sim_fault}", json.dumps(f))
                            injected = True
                        if progress is not None:
                            progress("approach" if t < 0 else "circle", max(0.0, t))
                        if t >= spec.duration:
                            break
            status = tool.status()
    finally:
        topo.stop_all()
    assert layout is not None
    rec = recorded_run(mcap)
    hist = rec.history
    hist.t = hist.t - layout["approach_s"]
    m = tracking_metrics(hist, *last_lap(spec.duration, spec.laps))
    lat = np.asarray(late)
    return {
        "controller": spec.controller,
        "mode": spec.mode,
        "laps": spec.laps,
        "duration_s": spec.duration,
        "rate_hz": status["config"]["rate_hz"],
        "transport": topo.transport,
        "faults": spec.faults,
        "rms_error_mm": m.rms_error_mm,
        "max_error_mm": m.max_error_mm,
        "jacobian_rel_error": m.jacobian_rel_error,
        "samples": m.samples,
        "cycles": int(status["counters"]["cycles"]),
        "overruns": int(status["counters"]["overruns"]),
        "skipped_periods": int(status["counters"]["skipped_periods"]),
        **percentiles(lat, "jitter", "_us"),
        "bus_load_pct": float(np.median(truth_load)) if truth_load else None,
        "recording": str(mcap),
        "frames_recorded": _can_frames(mcap),
    }


def _can_frames(path: Path) -> int:
    return sum(1 for m in Recording(path).messages() if m.topic == "/can")
