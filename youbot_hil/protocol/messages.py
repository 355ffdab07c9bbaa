"""Every message on the wire, defined once as a pydantic model.

A model's JSON schema is the Zenoh payload schema (the encoding names the model) and the MCAP
channel schema. Inbound models (setpoints, commands, fault injections) reject unknown fields
and non-finite numbers; range checks that depend on the configuration (workspace, speed)
happen in youbot_hil.transport.admission. Outbound telemetry is encoded on the hot path by a
fast writer whose output the tests validate against these models.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Vec8 = tuple[float, float, float, float, float, float, float, float]


class Wire(BaseModel):
    """Base of every wire message: strict about unknown fields and non-finite numbers."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# ---------------------------------------------------------------- inbound: setpoints and commands


class CircleSetpoint(Wire):
    """The paper's circle (eq. 32): centre, radius, height, laps, duration."""

    kind: Literal["circle"] = "circle"
    center: Vec2 = (0.0, 0.0)
    radius: float = Field(0.5, gt=0.0, le=10.0)
    height: float = Field(0.55, ge=-10.0, le=10.0)
    laps: float = Field(2.0, gt=0.0, le=10_000.0)
    duration: float = Field(40.0, gt=0.0, le=86_400.0)


class PoseSetpoint(Wire):
    """Go to a position in a straight line, no faster than speed."""

    kind: Literal["pose"] = "pose"
    position: Vec3
    speed: float = Field(0.1, gt=0.0, le=10.0, description="m/s")


class Waypoint(Wire):
    """A position to be at, t seconds after the setpoint starts."""

    t: float = Field(ge=0.0, le=86_400.0)
    position: Vec3


class WaypointsSetpoint(Wire):
    """Time-stamped waypoints, linearly interpolated."""

    kind: Literal["waypoints"] = "waypoints"
    points: list[Waypoint] = Field(min_length=1, max_length=100_000)


class HoldSetpoint(Wire):
    """Stay where the end effector is now."""

    kind: Literal["hold"] = "hold"


SetpointBody = Annotated[CircleSetpoint | PoseSetpoint | WaypointsSetpoint | HoldSetpoint, Field(discriminator="kind")]


class Setpoint(Wire):
    """What ``…/setpoint`` carries."""

    seq: int = Field(0, ge=0, description="sender's sequence number: the daemon's event about it names it")
    stamp: float = Field(0.0, ge=0.0, description="sender's wall-clock time (s)")
    target: SetpointBody
    queue: bool = Field(
        False,
        description="also take it while inactive: it starts when tracking begins after the next activate "
        "(leaving active drops it)",
    )


CommandName = Literal["activate", "deactivate", "estop", "reset", "controller"]
ControllerChoice = Literal["stkf", "broyden", "fixed_gains", "frozen"]


class Command(Wire):
    """What ``…/cmd`` carries."""

    command: CommandName
    controller: ControllerChoice | None = Field(None, description="with command = controller")
    seq: int = Field(0, ge=0, description="sender's sequence number: the daemon's event about it names it")
    stamp: float = Field(0.0, ge=0.0, description="sender's wall-clock time (s)")


# ---------------------------------------------------------------- outbound: telemetry, events, status

Lifecycle = Literal["unconfigured", "configuring", "inactive", "active", "fault", "finalized"]
Phase = Literal["idle", "probing", "tracking", "holding"]
#: why a cycle overran or woke a period late (youbot_hil/manager/attribution.py)
LateCause = Literal["cpu_wait", "gc", "feedback_late", "own_work", "platform"]


class StateTelemetry(Wire):
    """``…/telemetry/state``, every cycle."""

    k: int
    t: float = Field(description="daemon monotonic time (s) the cycle woke at")
    stamp: float = Field(description="wall-clock time (s) of the cycle")
    lifecycle: Lifecycle
    phase: Phase
    controller: str
    setpoint_seq: int = Field(description="seq of the setpoint behind the trajectory (0: none, holding)")
    traj_t: float = Field(description="time along the current trajectory (s)")
    chi: Vec3
    chi_d: Vec3
    e: Vec3
    s: Vec3
    G: Vec3
    omega: Vec8
    q: Vec8 = Field(description="odometry x, y, phi, then arm joints 1-5 (rad)")
    late_us: float = Field(description="how late the cycle woke after its deadline")
    compute_us: float = Field(description="feedback in to commands out")
    latency_us: float = Field(description="SYNC to the cycle's last feedback frame (0: incomplete)")
    late_cause: LateCause | None = Field(
        None, description="the cause, if the previous cycle overran or this one woke whole periods late"
    )


#: the consistency monitor's verdict (youbot_hil.control.consistency)
Consistency = Literal["pending", "ok", "unexcited", "nis_high", "nis_low", "fading", "misaligned"]


class EstimatorTelemetry(Wire):
    """``…/telemetry/estimator``, decimated."""

    k: int
    t: float
    stamp: float
    estimator: str
    J: tuple[Vec8, Vec8, Vec8]
    lam: float
    trace_p: float
    innovation: Vec3
    frozen: bool
    rejected: int = Field(0, description="samples the estimator refused as outliers (STKF D9) since its reset")
    nis: float | None = Field(None, description="v^T S^-1 v of the last sample (null: an estimator without S)")
    consistency: Consistency = Field("pending", description="the consistency monitor's verdict on its last window")
    nis_window: float | None = Field(None, description="mean NIS of the last window (chi-square(3): near 3)")
    alignment: float | None = Field(
        None, description="gain of the motion measured on the motion J_hat predicted, last window (1: right)"
    )
    excitation: tuple[float | None, float | None] = Field(
        (None, None), description="min, max eigenvalue of the last window's mean omega omega^T"
    )
    failing_windows: int = Field(0, description="failing windows in a row (a re-probe at fail_windows)")


class TimingTelemetry(Wire):
    """``…/telemetry/timing``, decimated; jitter over the rolling window."""

    k: int
    t: float
    stamp: float
    rate_hz: float
    period_us: float
    jitter_p50_us: float
    jitter_p99_us: float
    jitter_max_us: float
    compute_us: float
    compute_p99_us: float
    feedback_latency_us: float
    overruns: int
    skipped_periods: int
    missed_frames: dict[str, int] = Field(description="node -> cycles its TPDOs missed the feedback deadline")
    lost_frames: dict[str, int] = Field(
        default_factory=dict, description="node -> TPDOs that never came (2 per SYNC less those received)"
    )
    tx_errors: int
    inbound_dropped: int = Field(0, description="inbound messages over the per-cycle budget, dropped unread")
    inbound_ring_full: int = Field(
        0, description="drains that found an inbound ring full (Zenoh may have dropped samples before them)"
    )
    overruns_by_cause: dict[LateCause, int] = Field(default_factory=dict, description="overruns, by their cause")
    skipped_by_cause: dict[LateCause, int] = Field(
        default_factory=dict, description="skipped periods, by the cause of the late wake-up"
    )
    gc_collections: tuple[int, int, int] = Field(
        (0, 0, 0), description="collections the loop ran in its slack, by generation (0 where not managed)"
    )


EventKind = Literal["lifecycle", "fault", "rejected", "warning", "info", "recovered"]


class Event(Wire):
    """``…/event``: lifecycle transitions, faults, rejected inputs with the reason."""

    stamp: float
    seq: int
    kind: EventKind
    message: str
    source: str = "daemon"
    lifecycle: Lifecycle | None = None
    previous: Lifecycle | None = None
    reason: str | None = None
    detail: dict[str, Any] = Field(default_factory=dict)


class Status(Wire):
    """``…/status`` queryable answer."""

    robot: str
    stamp: float
    lifecycle: Lifecycle
    phase: Phase
    controller: str
    faults: list[str]
    counters: dict[str, int]
    config: dict[str, Any]
    version: str


# ---------------------------------------------------------------- emulator: ground truth and faults


class SimTruth(Wire):
    """``…/sim/truth``: the emulator's ground truth, decimated."""

    t: float
    stamp: float
    chi: Vec3
    J: tuple[Vec8, Vec8, Vec8]
    base: Vec3
    theta: tuple[float, float, float, float, float]
    bus_load_pct: float
    frames: int


FaultName = Literal[
    "kill_node",
    "revive_node",
    "emcy",
    "stuck_encoder",
    "pose_dropout",
    "pose_noise_spike",
    "frame_loss",
    "extra_latency",
    "link_change",
    "payload",
    "clear",
]


class SimFault(Wire):
    """``…/sim/fault``: one fault injection (also the rows of a scenario file)."""

    fault: FaultName
    node: int | None = Field(None, ge=1, le=127, description="node ID for node faults")
    code: int | None = Field(None, ge=0, le=0xFFFF, description="EMCY error code")
    duration_s: float | None = Field(None, gt=0.0, le=86_400.0, description="how long it lasts (None: until cleared)")
    value: float | None = Field(None, description="probability, seconds, metres, scale or kg, by fault")
    at_s: float | None = Field(None, ge=0.0, description="scenario files: seconds after start")


class SimFaultScenario(Wire):
    """A time-scripted list of fault injections."""

    faults: list[SimFault]


def schemas() -> dict[str, dict[str, Any]]:
    """JSON schemas of every wire message, by model name."""
    models: list[type[BaseModel]] = [
        Setpoint,
        Command,
        StateTelemetry,
        EstimatorTelemetry,
        TimingTelemetry,
        Event,
        Status,
        SimTruth,
        SimFault,
        SimFaultScenario,
    ]
    return {m.__name__: m.model_json_schema() for m in models}
