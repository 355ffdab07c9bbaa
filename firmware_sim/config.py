"""The emulator's configuration: the simulated robot, its sensor, and where it serves the bus.

Loaded from TOML like the daemon's (``deploy/etc/firmware-sim.toml`` on a bench), with the same
``file: field: reason`` errors; the bus, Zenoh and logging sections are the daemon's own.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from firmware_sim.world.plant import PlantParams
from youbot_hil.infra.canbus import CanConfig
from youbot_hil.infra.config_files import ConfigPath, Section, data_file, load_config
from youbot_hil.infra.eds_paths import DriveEds, PoseEds
from youbot_hil.infra.logs import LoggingConfig
from youbot_hil.infra.zenoh_session import ZenohConfig


class PoseSensorConfig(Section):
    """The end-effector pose sensor."""

    noise_m: float = Field(2e-5, ge=0.0, le=0.1, description="standard deviation per axis (m)")
    latency_s: float = Field(0.0, ge=0.0, le=1.0, description="age of the reported sample (s)")


class EmulatorConfig(Section):
    """Everything ``firmware-sim`` reads."""

    robot: str = Field("youbot1", pattern=r"^[A-Za-z0-9_-]{1,64}$")
    can: CanConfig = CanConfig()
    drive_eds: DriveEds = data_file("youbot_drive.eds")
    pose_eds: PoseEds = data_file("youbot_pose_sensor.eds")
    physics_hz: float = Field(
        200.0,
        ge=10.0,
        le=20_000.0,
        description="longest physics step: the drives look at their joints (limit, end of a ramp-down, stuck "
        "encoder) at least this often and at every SYNC; the plant itself is exact over any step with held "
        "targets, and targets change only at a SYNC (1 kHz cost the emulator 14 % more CPU at 200 Hz)",
    )
    space_replies: bool = Field(False, description="release replies one frame time apart, as a real bus would")
    handshake_quiet_s: float = Field(0.1, ge=0.0, le=5.0, description="socketcand hub: quiet time after rawmode")
    hub_flush: Literal["sender", "io_thread"] = Field(
        "sender",
        description="socketcand hub: the emulator's frames written to the clients by the emulator's thread "
        "(one write per burst) or handed to the hub's I/O thread (a wake-up per burst; the old way)",
    )
    hub_io: Literal["emulator", "thread"] = Field(
        "emulator",
        description="socketcand hub: its sockets served by the emulator's own loop, while it waits for frames "
        "(one thread), or by an I/O thread of the hub's (a thread wake-up and a GIL hand-over per burst; the old way)",
    )
    encoder_fault_delay_s: float = Field(0.05, gt=0.0, description="a stuck encoder under motion faults after this")
    truth_decimation: int = Field(
        5,
        ge=1,
        le=100_000,
        description="ground truth every N SYNCs (5: 40 Hz at 200 Hz; 1 for a sample per cycle)",
    )
    plant: PlantParams = PlantParams()
    pose: PoseSensorConfig = PoseSensorConfig()
    zenoh: ZenohConfig = ZenohConfig(listen=["tcp/127.0.0.1:7448"])
    scenario: ConfigPath | None = Field(None, description="time-scripted fault scenario (TOML)")
    seed: int = 0
    sched_fifo: bool = Field(
        False,
        description="run the emulator SCHED_FIFO (all its threads): on a loaded bench it stands for drives "
        "that a busy host never starves",
    )
    rt_priority: int = Field(70, ge=1, le=99, description="below the daemon's loop (80)")
    logging: LoggingConfig = LoggingConfig()


def load_emulator_config(path: Path | None, robot: str | None = None, bus: str | None = None) -> EmulatorConfig:
    """The emulator's config; command-line overrides for the robot name and the bus."""
    overrides: dict[str, object] = {}
    if robot:
        overrides["robot"] = robot
    cfg = load_config(EmulatorConfig, path, overrides or None)
    if bus:
        cfg = cfg.model_copy(update={"can": CanConfig(bus=bus, bitrate=cfg.can.bitrate)})
    return cfg
