"""One example message of each key for docs/api.md, built from its model (so valid by construction).

Apart from the rendering because it is data, not layout: a test validates every example against
its key's model and channel schema, and a new key's example is added here.
"""

from __future__ import annotations

from typing import Final

from pydantic import BaseModel

from youbot_hil.protocol.messages import (
    CircleSetpoint,
    Command,
    EstimatorTelemetry,
    Event,
    HoldSetpoint,
    PoseSetpoint,
    Setpoint,
    SimFault,
    SimTruth,
    StateTelemetry,
    Status,
    TimingTelemetry,
    Waypoint,
    WaypointsSetpoint,
)
from youbot_hil.record.schemas import RecorderStatus

STAMP: Final = 1_767_225_600.0  #: the examples' wall-clock time (2026-01-01 00:00 UTC)

_V8 = (0.1, 0.0, 0.0, 0.2, -0.1, 0.05, 0.0, 0.0)
_J = (
    (1.0, 0.0, -0.02, -0.01, 0.21, 0.12, 0.05, 0.0),
    (0.0, 1.0, 0.31, 0.31, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 0.0, -0.31, -0.19, -0.07, 0.0),
)


def examples() -> dict[str, list[tuple[str, BaseModel]]]:
    """(caption, message) examples by key suffix; each is a model instance, so valid by construction."""
    state = StateTelemetry(
        k=12_000,
        t=6012.345,
        stamp=STAMP,
        lifecycle="active",
        phase="tracking",
        controller="stkf",
        setpoint_seq=18,
        traj_t=4.205,
        chi=(0.3021, 0.2113, 0.5497),
        chi_d=(0.3025, 0.2110, 0.55),
        e=(0.0004, -0.0003, 0.0003),
        s=(0.0009, -0.0006, 0.0007),
        G=(1.21, 1.18, 1.3),
        omega=_V8,
        q=(0.02, 0.15, 0.1, 0.31, 0.42, 0.51, 0.63, 0.0),
        late_us=42.0,
        compute_us=180.0,
        latency_us=1450.0,
    )
    estimator = EstimatorTelemetry(
        k=12_000,
        t=6012.345,
        stamp=STAMP,
        estimator="stkf",
        J=_J,
        lam=1.02,
        trace_p=0.84,
        innovation=(0.0001, -0.0002, 0.0),
        frozen=False,
        rejected=0,
        nis=2.4,
        consistency="ok",
        nis_window=2.9,
        alignment=0.998,
        excitation=(1.2e-9, 0.031),
        failing_windows=0,
    )
    timing = TimingTelemetry(
        k=12_000,
        t=6012.345,
        stamp=STAMP,
        rate_hz=200.0,
        period_us=5000.0,
        jitter_p50_us=35.0,
        jitter_p99_us=240.0,
        jitter_max_us=900.0,
        compute_us=180.0,
        compute_p99_us=420.0,
        feedback_latency_us=1450.0,
        overruns=0,
        skipped_periods=0,
        missed_frames={},
        lost_frames={},
        tx_errors=0,
    )
    ev = {"stamp": STAMP, "source": "daemon"}
    return {
        "cmd": [
            ("activate (the answer: an info event whose detail.seq is 17)", Command(command="activate", seq=17)),
            ("choose the estimator", Command(command="controller", controller="broyden", seq=19, stamp=STAMP)),
        ],
        "setpoint": [
            ("the paper's circle, while active", Setpoint(seq=18, stamp=STAMP, target=CircleSetpoint())),
            (
                "a pose, queued while inactive: it starts when tracking begins after the next activate",
                Setpoint(seq=20, stamp=STAMP, queue=True, target=PoseSetpoint(position=(0.3, 0.1, 0.5), speed=0.1)),
            ),
            (
                "waypoints",
                Setpoint(
                    seq=21,
                    stamp=STAMP,
                    target=WaypointsSetpoint(
                        points=[Waypoint(t=0.0, position=(0.3, 0.0, 0.5)), Waypoint(t=5.0, position=(0.3, 0.2, 0.5))]
                    ),
                ),
            ),
            ("hold where the tool is", Setpoint(seq=22, stamp=STAMP, target=HoldSetpoint())),
        ],
        "telemetry/state": [("tracking", state)],
        "telemetry/estimator": [("after the probe", estimator)],
        "telemetry/timing": [("a quiet loop", timing)],
        "event": [
            (
                "the answer to a command (detail.seq: the command's seq)",
                Event(
                    **ev,
                    seq=41,
                    kind="info",
                    message="command activate accepted",
                    detail={"command": "activate", "seq": 17, "state": "inactive"},
                ),
            ),
            (
                "a transition",
                Event(
                    **ev,
                    seq=42,
                    kind="lifecycle",
                    message="inactive -> active",
                    lifecycle="active",
                    previous="inactive",
                ),
            ),
            (
                "the probe is over: tracking starts",
                Event(
                    **ev,
                    seq=43,
                    kind="info",
                    message="probe done: J_hat(0) fitted, tracking",
                    reason="probe done",
                    detail={"cycles": 400, "estimator": "stkf"},
                ),
            ),
            (
                "a setpoint refused (sent while inactive without queue)",
                Event(
                    **ev,
                    seq=44,
                    kind="rejected",
                    message="setpoint circle refused",
                    reason="setpoints are taken while active, not inactive (activate first, or send it with queue: "
                    "true)",
                    detail={"seq": 23, "kind": "circle"},
                ),
            ),
        ],
        "status": [
            (
                "inactive, after a clean bring-up",
                Status(
                    robot="youbot1",
                    stamp=STAMP,
                    lifecycle="inactive",
                    phase="idle",
                    controller="stkf",
                    faults=[],
                    counters={"cycles": 12_000, "faults": 0, "setpoints_accepted": 0, "commands_accepted": 1},
                    config={"rate_hz": 200.0, "bus": "socketcan:can0", "controller": "stkf"},
                    version="0.1.0",
                ),
            )
        ],
        "sim/truth": [
            (
                "the true tool position and Jacobian",
                SimTruth(
                    t=61.2,
                    stamp=STAMP,
                    chi=(0.3019, 0.2114, 0.5496),
                    J=_J,
                    base=(0.02, 0.15, 0.1),
                    theta=(0.31, 0.42, 0.51, 0.63, 0.0),
                    bus_load_pct=68.2,
                    frames=2_400_000,
                ),
            )
        ],
        "sim/fault": [("drive 3 silent for 2 s", SimFault(fault="kill_node", node=3, duration_s=2.0))],
        "sim/event": [
            (
                "a fault injected",
                Event(
                    stamp=STAMP,
                    seq=3,
                    kind="warning",
                    message="fault kill_node injected",
                    source="sim",
                    reason="fault_injected",
                    detail={"fault": "kill_node", "node": 3, "duration_s": 2.0},
                ),
            )
        ],
        "recorder/status": [
            (
                "recording",
                RecorderStatus(
                    robot="youbot1",
                    stamp=STAMP,
                    file="runs/youbot1-20260101T000000Z.mcap",
                    files=["runs/youbot1-20260101T000000Z.mcap"],
                    samples=40_100,
                    can_frames=640_000,
                    invalid=0,
                    messages=680_100,
                    flushed=679_000,
                    by_topic={"/can": 640_000, "youbot/youbot1/telemetry/state": 20_000},
                    can_lag_max_s=0.004,
                ),
            )
        ],
    }
