"""Configuration: pydantic models loaded from TOML, one section per part of the daemon.

``configs/youbot.toml`` is the shipped default and every field has an embedded default, so
the daemon also runs with no file at all. An invalid file fails at start with one line per
problem, ``file: field: reason``, and nothing starts. The emulator's own config
(firmware_sim.config) reuses the bus, Zenoh and logging sections defined here.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from youbot_hil.control.controller import ControllerParams
from youbot_hil.hardware.bus import parse_bus_spec
from youbot_hil.hardware.youbot import DRIVE_TICKS_PER_RAD


def _config_dir() -> Path:
    """configs/ of the source tree (development and editable installs), else where pip put the
    data files of a regular install ({sys.prefix}/share/youbot-hil, see pyproject's data-files)."""
    tree = Path(__file__).resolve().parent.parent / "configs"
    return tree if tree.is_dir() else Path(sys.prefix) / "share" / "youbot-hil"


CONFIG_DIR = _config_dir()  #: the shipped EDS files and default configs

Vec3 = tuple[float, float, float]


def _relative_to_file(v: Path, info: ValidationInfo) -> Path:
    """A relative path in a config file means: relative to that file's folder."""
    base = (info.context or {}).get("base")
    return v if v.is_absolute() or base is None else (Path(base) / v).resolve()


ConfigPath = Annotated[Path, AfterValidator(_relative_to_file)]


class Section(BaseModel):
    """Base of every config section: unknown keys and non-finite numbers are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class ConfigError(Exception):
    """A config file that cannot be used; str() is one ``file: field: reason`` line per problem."""


class LoopConfig(Section):
    """The fixed-rate loop."""

    rate_hz: float = Field(200.0, gt=0.0, le=1000.0, description="cycle rate; the bus ceiling is about 300 Hz")
    feedback_timeout: float = Field(
        0.6, gt=0.0, lt=1.0, description="fraction of the period to wait for the cycle's feedback frames"
    )
    sched_fifo: bool = Field(True, description="try SCHED_FIFO for the loop thread (warning if not permitted)")
    rt_priority: int = Field(80, ge=1, le=99)
    cpu_affinity: list[int] | None = Field(None, description="CPUs for the loop thread; None: leave as is")
    mlockall: bool = Field(True, description="try mlockall(MCL_CURRENT | MCL_FUTURE)")
    overrun_log_interval_s: float = Field(5.0, gt=0.0, description="throttle for overrun warnings")
    stats_window: int = Field(2000, ge=10, le=1_000_000, description="cycles in the rolling timing statistics")


class CanConfig(Section):
    """Where the CAN bus is; only youbot_hil.hardware.bus looks inside ``bus``."""

    bus: str = Field(
        "socketcand://127.0.0.1:29536",
        description="socketcan:CHANNEL | socketcand://HOST:PORT | virtual:NAME",
    )
    bitrate: int = Field(1_000_000, ge=10_000, le=1_000_000, description="classical CAN bitrate, bit/s")

    @field_validator("bus")
    @classmethod
    def _bus(cls, v: str) -> str:
        parse_bus_spec(v)  # ValueError with the reason
        return v


class CanopenConfig(Section):
    """CANopen network management: EDS files, heartbeats, boot-up, SDO."""

    drive_eds: ConfigPath = Field(CONFIG_DIR / "youbot_drive.eds", description="EDS of the 9 drives")
    pose_eds: ConfigPath = Field(CONFIG_DIR / "youbot_pose_sensor.eds", description="EDS of the pose sensor")
    master_heartbeat_ms: int = Field(50, ge=10, le=10_000, description="the master's own heartbeat (node 0x7F)")
    node_heartbeat_ms: int = Field(50, ge=10, le=10_000, description="0x1017 written to every node")
    node_heartbeat_timeout_ms: int = Field(
        400, ge=20, le=60_000, description="master's consumer time for each node's heartbeat"
    )
    drive_master_timeout_ms: int = Field(
        400, ge=20, le=60_000, description="0x1016 written to the drives: their consumer time for the master"
    )
    boot_timeout_s: float = Field(5.0, gt=0.0, le=120.0, description="wait for each node's boot-up after NMT reset")
    sdo_timeout_s: float = Field(0.5, gt=0.0, le=10.0)
    enable_timeout_s: float = Field(1.0, gt=0.0, le=30.0, description="wait for the CiA 402 state to follow")

    @model_validator(mode="after")
    def _times(self) -> CanopenConfig:
        if self.node_heartbeat_timeout_ms <= self.node_heartbeat_ms:
            raise ValueError("node_heartbeat_timeout_ms must exceed node_heartbeat_ms")
        if self.drive_master_timeout_ms <= self.master_heartbeat_ms:
            raise ValueError("drive_master_timeout_ms must exceed master_heartbeat_ms")
        return self


class DrivesConfig(Section):
    """Unit conversion of the 9 drives (wheels FL, FR, RL, RR, then arm 1-5)."""

    ticks_per_rad: tuple[float, float, float, float, float, float, float, float, float] = Field(
        DRIVE_TICKS_PER_RAD,
        description="encoder increments per rad; velocity is in increments/s; negative inverts a joint",
    )

    @field_validator("ticks_per_rad")
    @classmethod
    def _nonzero(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(t == 0.0 for t in v):
            raise ValueError("a conversion factor of 0 cannot be inverted")
        return v


class SupervisionConfig(Section):
    """Limits of every supervision path; tests on noisy VMs need about 300 ms or more."""

    pdo_missing_cycles: int = Field(
        60,
        ge=1,
        le=100_000,
        description="a node's TPDOs missing this many cycles in a row: fault (60: 300 ms at 200 Hz)",
    )
    pose_hold_s: float = Field(0.05, ge=0.0, description="stale pose: hold (zero velocity) after this long")
    pose_fault_s: float = Field(0.5, gt=0.0, description="stale pose: fault after this long")
    tx_error_cycles: int = Field(5, ge=1, le=100_000, description="consecutive cycles with send errors: fault")
    watchdog_late_periods: float = Field(
        20.0, gt=1.0, description="no WATCHDOG=1 once the loop is this many periods late"
    )

    @model_validator(mode="after")
    def _pose(self) -> SupervisionConfig:
        if self.pose_fault_s <= self.pose_hold_s:
            raise ValueError("pose_fault_s must exceed pose_hold_s")
        return self


class LimitsConfig(Section):
    """Where setpoints may go and how fast; checked before any setpoint is used."""

    workspace_min: Vec3 = (-5.0, -5.0, 0.05)
    workspace_max: Vec3 = (5.0, 5.0, 0.9)
    max_speed: float = Field(0.5, gt=0.0, le=5.0, description="m/s along any setpoint trajectory")
    max_accel: float = Field(2.0, gt=0.0, le=50.0, description="m/s^2 along any setpoint trajectory")
    approach_speed: float = Field(0.15, gt=0.0, le=5.0, description="m/s of the approach to a trajectory's start")
    approach_accel: float = Field(0.5, gt=0.0, le=50.0)
    approach_tolerance: float = Field(0.01, ge=0.0, description="no approach when the start is this close (m)")

    @model_validator(mode="after")
    def _box(self) -> LimitsConfig:
        if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max, strict=True)):
            raise ValueError("workspace_min must be below workspace_max on every axis")
        return self


class ZenohConfig(Section):
    """The Zenoh session. Nothing leaves loopback unless a deployment config says so."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = Field(False, description="must stay false on benches and in CI")
    user: str | None = Field(None, description="usrpwd authentication: this session's user")
    password_file: ConfigPath | None = Field(None, description="file holding this session's password")
    usrpwd_dictionary_file: ConfigPath | None = Field(None, description="listening side: user:password lines")
    tls_root_ca: ConfigPath | None = None
    tls_certificate: ConfigPath | None = None
    tls_private_key: ConfigPath | None = None
    access_control_file: ConfigPath | None = Field(None, description="JSON5 access_control block for this session")
    open_timeout_s: float = Field(10.0, gt=0.0)


class TelemetryConfig(Section):
    """Which telemetry goes out how often (1 = every cycle)."""

    state_decimation: int = Field(1, ge=1, le=100_000)
    estimator_decimation: int = Field(10, ge=1, le=100_000)
    timing_decimation: int = Field(20, ge=1, le=100_000)
    status_publish_s: float = Field(1.0, gt=0.0, description="period of the published status summary")


class SetpointsConfig(Section):
    """Admission of inbound setpoints and commands."""

    max_payload_bytes: int = Field(65_536, ge=256, le=16_777_216)
    rate_limit_hz: float = Field(50.0, gt=0.0, description="per key; excess messages are rejected")
    rate_burst: int = Field(10, ge=1, description="messages allowed at once before the rate limit applies")
    max_waypoints: int = Field(1000, ge=1, le=100_000)
    queue_capacity: int = Field(64, ge=1, le=100_000, description="ring channel size per key")
    stream_timeout_s: float | None = Field(
        None, gt=0.0, description="hold once no setpoint arrived for this long (None: keep the last one)"
    )


class LoggingConfig(Section):
    """structlog output."""

    level: Literal["debug", "info", "warning", "error"] = "info"
    format: Literal["auto", "json", "console"] = Field("auto", description="auto: console on a TTY, else JSON lines")


class DaemonConfig(Section):
    """Everything ``youbot-hil run`` reads."""

    robot: str = Field("youbot1", pattern=r"^[A-Za-z0-9_-]{1,64}$", description="name under youbot/<robot>")
    loop: LoopConfig = LoopConfig()
    can: CanConfig = CanConfig()
    canopen: CanopenConfig = CanopenConfig()
    drives: DrivesConfig = DrivesConfig()
    supervision: SupervisionConfig = SupervisionConfig()
    limits: LimitsConfig = LimitsConfig()
    controller: ControllerParams = ControllerParams()
    zenoh: ZenohConfig = ZenohConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    setpoints: SetpointsConfig = SetpointsConfig()
    logging: LoggingConfig = LoggingConfig()

    @property
    def period(self) -> float:
        """Ts, the cycle period in s."""
        return 1.0 / self.loop.rate_hz

    @model_validator(mode="after")
    def _stable_sliding_mode(self) -> DaemonConfig:
        # With one cycle of command delay the linearised law of eqs. 27-28 is unstable once the
        # per-step derivative gain Ts (1 m/s) / eps exceeds 0.55 at Table 1's largest gain
        # (docs/control.md); 0.5 is the hard limit here, 0.25 the default's margin.
        ratio = self.period / self.controller.smc.epsilon
        if ratio > 0.5:
            raise ValueError(
                f"controller.smc.epsilon = {self.controller.smc.epsilon:g} m is unstable at {self.loop.rate_hz:g} Hz "
                f"(Ts / eps = {ratio:.2f} > 0.5): use epsilon >= {2 * self.period:g}"
            )
        return self


M = TypeVar("M", bound=BaseModel)


def format_errors(source: str, err: ValidationError) -> str:
    """One ``file: field: reason`` line per pydantic error."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        lines.append(f"{source}: {loc}: {e['msg']}")
    return "\n".join(lines)


def parse_config(
    model: type[M],
    data: dict[str, Any],
    source: str,
    overrides: dict[str, Any] | None = None,
    base: Path | None = None,
) -> M:
    """Validate a dict (from TOML) into model; ConfigError with ``file: field: reason`` lines.

    Relative paths are resolved against ``base`` (the config file's folder).
    """
    if overrides:
        data = {**data, **overrides}
    try:
        return model.model_validate(data, context={"base": base})
    except ValidationError as err:
        raise ConfigError(format_errors(source, err)) from None


def load_config(model: type[M], path: Path | None, overrides: dict[str, Any] | None = None) -> M:
    """Load and validate a TOML file (None: embedded defaults)."""
    if path is None:
        return parse_config(model, {}, "(defaults)", overrides)
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{source}: (file): {err.strerror or err}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: (syntax): {err}") from None
    return parse_config(model, data, source, overrides, base=Path(path).resolve().parent)


def load_daemon_config(path: Path | None, robot: str | None = None) -> DaemonConfig:
    """The daemon's config; ``robot`` overrides the file's robot name."""
    return load_config(DaemonConfig, path, {"robot": robot} if robot else None)
