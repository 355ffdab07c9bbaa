"""The daemon's configuration file: every part's section, and the checks across them.

``configs/youbot.toml`` is the shipped default and every field has an embedded default, so the
daemon also runs with no file at all. Each section is defined by the part that reads it; this
module only puts them together and checks what no single section can: the sliding-mode boundary
layer against the rate, the cycle's frames against the bus's bitrate (from the EDS files and the
PDO plan), Zenoh's message cap against the payload limit. An invalid file fails at start with one
line per problem, ``file: field: reason``, exit 2, and nothing is opened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field, model_validator

from youbot_hil.control.controller import ControllerParams
from youbot_hil.control.tracking import LimitsConfig
from youbot_hil.hardware.canopen_master import CanopenConfig
from youbot_hil.hardware.youbot_can import DrivesConfig
from youbot_hil.infra.canbus import CanConfig
from youbot_hil.infra.config_files import ConfigError, Section, load_config
from youbot_hil.infra.logs import LoggingConfig
from youbot_hil.infra.zenoh_session import ZenohConfig
from youbot_hil.manager.reporter import TelemetryConfig
from youbot_hil.manager.settings import LoopConfig, ManagerSettings
from youbot_hil.manager.supervisor import SupervisionConfig
from youbot_hil.protocol.bus_time import BusBudget
from youbot_hil.protocol.pdo import cycle_frame_sizes
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, NODE_ORDER, POSE_NODE_ID
from youbot_hil.transport.admission import SetpointsConfig

__all__ = ["ConfigError", "DaemonConfig", "bus_budget", "load_daemon_config"]

ZENOH_OVERHEAD_BYTES = 1024  #: key expression, encoding and attachments on top of a payload


def bus_budget(canopen: CanopenConfig, can: CanConfig) -> BusBudget:
    """What one cycle of the PDO plan costs on this bus (from the EDS files), heartbeats included."""
    ods = canopen.object_dictionaries()
    sizes = cycle_frame_sizes(ods[DRIVE_NODE_IDS[0]], ods[POSE_NODE_ID])
    heartbeats = len(NODE_ORDER) * 1000.0 / canopen.node_heartbeat_ms + 1000.0 / canopen.master_heartbeat_ms
    return BusBudget.of(sizes, heartbeats, can.bitrate)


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
                f"controller.smc.epsilon: {self.controller.smc.epsilon:g} m is unstable at {self.loop.rate_hz:g} Hz "
                f"(Ts / eps = {ratio:.2f} > 0.5): use epsilon >= {2 * self.period:g}"
            )
        return self

    @model_validator(mode="after")
    def _bus_carries_the_rate(self) -> DaemonConfig:
        if self.can.ignore_bus_budget:
            return self
        budget = bus_budget(self.canopen, self.can)
        load = budget.load_pct(self.loop.rate_hz)
        if load > 100.0:
            raise ValueError(
                f"loop.rate_hz: {self.loop.rate_hz:g} Hz needs {load:.0f} % of the {self.can.bitrate / 1e3:g} kbit/s "
                f"bus ({budget.bits_per_cycle} bits per cycle with worst-case stuffing, plus heartbeats): the "
                f"ceiling is {budget.ceiling_hz():.0f} Hz (80 % load at {budget.ceiling_hz(80.0):.0f} Hz); "
                "set can.ignore_bus_budget = true only on a bus without bit timing (the socketcand hub, vcan)"
            )
        return self

    @model_validator(mode="after")
    def _zenoh_takes_a_payload(self) -> DaemonConfig:
        need = self.setpoints.max_payload_bytes + ZENOH_OVERHEAD_BYTES
        if self.zenoh.max_message_bytes < need:
            raise ValueError(
                f"zenoh.max_message_bytes: {self.zenoh.max_message_bytes} is below setpoints.max_payload_bytes "
                f"+ {ZENOH_OVERHEAD_BYTES} ({need})"
            )
        return self

    def manager(self) -> ManagerSettings:
        """What the control loop is given."""
        c = self.canopen
        return ManagerSettings(
            robot=self.robot,
            loop=self.loop,
            supervision=self.supervision,
            telemetry=self.telemetry,
            controller=self.controller,
            limits=self.limits,
            stream_timeout_s=self.setpoints.stream_timeout_s,
            heartbeat_timeout_s=c.node_heartbeat_timeout_ms / 1000.0,
            arm_grace_s=2.0 * c.node_heartbeat_ms / 1000.0,
            enable_timeout_s=c.enable_timeout_s,
            summary=self.summary(),
        )

    def summary(self) -> dict[str, Any]:
        """The configuration as the status reports it."""
        return {
            "rate_hz": self.loop.rate_hz,
            "bus": self.can.bus,
            "controller": self.controller.name,
            "mode": self.controller.smc.mode,
            "nodes": list(NODE_ORDER),
            "node_heartbeat_timeout_ms": self.canopen.node_heartbeat_timeout_ms,
            "drive_master_timeout_ms": self.canopen.drive_master_timeout_ms,
        }


def load_daemon_config(path: Path | None, robot: str | None = None) -> DaemonConfig:
    """The daemon's config (None: embedded defaults); ``robot`` overrides the file's robot name."""
    return load_config(DaemonConfig, path, {"robot": robot} if robot else None)
