"""Accuracy on the paper's circle: offline (the model, no bus) and over the bus (all processes).

Offline: every controller (STKF-FREN-SMC, the oracles of the nominal and of the true model with the same SMC, Broyden,
fixed gains, frozen J0), both modes, nominal, with 0.1 mm pose noise (feedforward also with the emulator's
0.02 mm, the bus rows' comparison), and with a 10 % link-length change
in the middle of the first lap (oracle_nominal keeps the old model). Over the bus: the selectable
controllers and both modes, and the emulator's faults (1 % frame loss, pose dropouts) during
the circle. Metrics over the second lap; Jacobian error against the emulator's ground truth.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from firmware_sim.config import PoseSensorConfig
from firmware_sim.evaluation.offline import OfflineSpec, run_offline
from youbot_hil.control.controller import ControllerParams
from youbot_hil.control.trajectory import Circle
from youbot_hil.evaluation.circle_run import CircleRun
from youbot_hil.evaluation.circle_run import run as run_circle

CONTROLLERS = ("stkf", "oracle_nominal", "oracle_true", "broyden", "fixed_gains", "frozen")
EMULATOR_NOISE = "noise 0.02 mm (the emulator's)"  #: the offline scenario issue 13's bus goal compares with
EMULATOR_POSE_NOISE_M = PoseSensorConfig().noise_m  #: the emulator's pose sensor, as it runs over the bus


def _params(name: str, mode: str) -> ControllerParams:
    p = ControllerParams.model_validate({"name": name})
    return p.model_copy(update={"smc": p.smc.model_copy(update={"mode": mode})})


def offline(quick: bool) -> list[dict[str, Any]]:
    """The offline matrix."""
    scenarios: list[tuple[str, dict[str, Any]]] = [
        ("nominal", {}),
        ("noise 0.1 mm", {"pose_noise_m": 1e-4}),
        ("links +10 % at t = 10 s", {"link_change": 1.1, "link_change_at_s": 10.0}),
    ]
    # the emulator's pose sensor (0.02 mm, 10 um quantum): what the bus rows are to be held against; in
    # paper mode the law's own lag (5 mm) hides it, so feedforward only
    emulator_noise = (EMULATOR_NOISE, {"pose_noise_m": EMULATOR_POSE_NOISE_M})
    rows = []
    for mode in ("paper",) if quick else ("paper", "feedforward"):
        mode_scenarios = scenarios if mode == "paper" else [scenarios[0], emulator_noise, *scenarios[1:]]
        for scenario, kw in mode_scenarios:
            for name in CONTROLLERS if not quick or scenario == "nominal" else ("stkf", "oracle_nominal"):
                r = run_offline(OfflineSpec(controller=_params(name, mode), circle=Circle(), **kw))
                s = r.summary()
                rows.append(
                    {
                        "where": "offline",
                        "controller": name,
                        "mode": mode,
                        "scenario": scenario,
                        "rms_error_mm": s["rms_error_mm"],
                        "max_error_mm": s["max_error_mm"],
                        "jacobian_rel_error": s["jacobian_rel_error"],
                        "wall_s": s["wall_s"],
                    }
                )
    return rows


def over_the_bus(quick: bool, workdir: Path | None = None) -> list[dict[str, Any]]:
    """Circle runs of the whole system (the oracle is not selectable: the daemon is model-free)."""
    root = Path(workdir or tempfile.mkdtemp(prefix="bench-accuracy-"))
    duration = 20.0 if quick else 40.0
    runs: list[tuple[str, str, str, list[dict[str, Any]]]] = [("stkf", "paper", "nominal", [])]
    if not quick:
        runs += [
            ("stkf", "feedforward", "nominal", []),
            ("broyden", "paper", "nominal", []),
            ("fixed_gains", "paper", "nominal", []),
            ("stkf", "paper", "frame loss 1 %", [{"fault": "frame_loss", "value": 0.01}]),
            ("stkf", "feedforward", "frame loss 1 %", [{"fault": "frame_loss", "value": 0.01}]),
            ("stkf", "paper", "pose dropout 0.2 s", [{"fault": "pose_dropout", "duration_s": 0.2, "at_s": 0.0}]),
        ]
    rows: list[dict[str, Any]] = []
    for i, (name, mode, scenario, faults) in enumerate(runs):
        # the emulator SCHED_FIFO: it stands for drives and a sensor that a loaded host never starves (on a
        # shared bench at nice 19 its stalls faulted the daemon, "PDOs missing", or showed as error)
        spec = CircleRun(
            root / f"run{i}",
            controller=name,
            mode=mode,
            laps=2.0,
            duration=duration,
            faults=faults,
            sim_cfg={"sched_fifo": True},
        )
        try:
            r = run_circle(spec)
        except (RuntimeError, TimeoutError) as err:
            rows.append({"where": "bus", "controller": name, "mode": mode, "scenario": scenario, "error": str(err)})
            continue
        rows.append(
            {
                "where": "bus",
                "controller": name,
                "mode": mode,
                "scenario": scenario,
                "duration_s": duration,
                **{
                    k: r[k]
                    for k in (
                        "rms_error_mm",
                        "max_error_mm",
                        "jacobian_rel_error",
                        "cycles",
                        "overruns",
                        "skipped_periods",
                        "jitter_p99_us",
                        "bus_load_pct",
                        "transport",
                    )
                },
            }
        )
    return rows
