"""The manager's configuration: the [loop] section, and the parts of the others the loop uses.

``ManagerSettings`` is what the loop is given (system.config builds it from the daemon's file), so
the manager depends on the sections it reads and on nothing of the transport or the processes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from pydantic import Field

from youbot_hil.control.controller import ControllerParams
from youbot_hil.control.tracking import LimitsConfig
from youbot_hil.infra.config_files import Section
from youbot_hil.manager.reporter import TelemetryConfig
from youbot_hil.manager.supervisor import SupervisionConfig


class LoopConfig(Section):
    """The fixed-rate loop."""

    rate_hz: float = Field(200.0, gt=0.0, le=1000.0, description="cycle rate; the bus ceiling is about 290 Hz")
    feedback_timeout: float = Field(
        0.6, gt=0.0, lt=1.0, description="fraction of the period to wait for the cycle's feedback frames"
    )
    sched_fifo: bool = Field(True, description="try SCHED_FIFO for the loop thread (warning if not permitted)")
    rt_priority: int = Field(80, ge=1, le=99)
    cpu_affinity: list[int] | None = Field(None, description="CPUs for the loop thread; None: leave as is")
    mlockall: bool = Field(True, description="try mlockall(MCL_CURRENT | MCL_FUTURE)")
    overrun_log_interval_s: float = Field(5.0, gt=0.0, description="throttle for overrun warnings")
    stats_window: int = Field(2000, ge=10, le=1_000_000, description="cycles in the rolling timing statistics")
    work_budget: float = Field(
        0.5, gt=0.0, le=1.0, description="fraction of the period the cycle's own work may take; past it, an "
        "overrun is put down to own work"
    )  # fmt: skip
    gc_managed: bool = Field(True, description="freeze after bring-up, collect only in the cycle's slack")


class Clock(Protocol):
    """Where the loop gets its time (SystemClock, or the offline runner's simulated clock)."""

    real_time: bool  #: a thread's scheduler counters mean something on it (not on simulated time)

    def monotonic(self) -> float: ...
    def wall(self) -> float: ...
    def sleep_until(self, deadline: float) -> None: ...


@dataclass(frozen=True)
class ManagerSettings:
    """The parts of the configuration the manager uses (system.config builds it from the file)."""

    robot: str
    loop: LoopConfig
    supervision: SupervisionConfig
    telemetry: TelemetryConfig
    controller: ControllerParams
    limits: LimitsConfig
    stream_timeout_s: float | None
    heartbeat_timeout_s: float  #: the master's consumer time for each node's heartbeat
    arm_grace_s: float  #: after a bring-up, how long until the first heartbeat is due
    enable_timeout_s: float  #: how long the drives may take to reach Operation Enabled
    summary: dict[str, Any] = field(default_factory=dict)  #: the config as the status reports it
