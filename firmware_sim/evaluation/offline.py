"""The offline closed loop: the daemon's control loop against the youBot model, with no bus.

A run builds the daemon's ManagerSettings from a config, the simulated youBot (sim_hardware.py)
with the requested sensor noise, and runs youbot_hil.evaluation.offline: bring-up, activate, the
start-up probe, then the circle (with its approach, as over the bus). A link change can be
scheduled at a time along the circle. Accuracy is measured over the last lap, as everywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.kinematics import PAPER_HOME, Array, YoubotKinematics
from firmware_sim.world.plant import Plant, PlantParams
from youbot_hil.control.controller import ControllerParams
from youbot_hil.control.trajectory import Circle
from youbot_hil.evaluation import offline
from youbot_hil.evaluation.analysis import RunHistory, TrackingMetrics, last_lap, tracking_metrics
from youbot_hil.manager.loop import ControlLoop
from youbot_hil.protocol.messages import CircleSetpoint, Setpoint
from youbot_hil.system.config import DaemonConfig

CIRCLE_SEQ = 32  #: the seq of the offline run's circle setpoint


@dataclass(frozen=True)
class OfflineSpec:
    """One offline run."""

    controller: ControllerParams = field(default_factory=ControllerParams)
    rate_hz: float = 200.0
    circle: Circle = field(default_factory=lambda: Circle(radius=0.5, height=0.55, laps=2.0, duration=40.0))
    plant: PlantParams = field(default_factory=PlantParams)
    pose_noise_m: float = 0.0  #: standard deviation of the pose sensor, per axis
    pose_resolution_m: float = 1e-5  #: the pose sensor's quantum (10 um)
    link_change: float = 1.0  #: link scale applied at link_change_at_s (1.0: none)
    link_change_at_s: float = math.inf  #: time along the circle of the change
    seed: int = 0


@dataclass
class OfflineReport:
    """What an offline run measured."""

    spec: OfflineSpec
    history: RunHistory
    metrics: TrackingMetrics
    steps: int
    probe_steps: int
    wall_s: float
    home_chi: Array
    faults: list[str]

    def summary(self) -> dict[str, object]:
        """The JSON object ``firmware-sim offline --json`` prints."""
        s = self.spec
        return {
            "controller": s.controller.name,
            "mode": s.controller.smc.mode,
            "rate_hz": s.rate_hz,
            "laps": s.circle.laps,
            "duration_s": s.circle.duration,
            "seed": s.seed,
            "pose_noise_mm": s.pose_noise_m * 1e3,
            "link_change": s.link_change,
            "rms_error_mm": self.metrics.rms_error_mm,
            "max_error_mm": self.metrics.max_error_mm,
            "jacobian_rel_error": self.metrics.jacobian_rel_error,
            "steps": self.steps,
            "probe_steps": self.probe_steps,
            "wall_s": self.wall_s,
            "faults": self.faults,
            "home_chi": [round(float(v), 4) for v in self.home_chi],
            "paper_home_chi": list(PAPER_HOME),
        }


def daemon_config(controller: ControllerParams, rate_hz: float) -> DaemonConfig:
    """The daemon's defaults with this controller and rate (no bus: its budget does not apply)."""
    return DaemonConfig.model_validate(
        {"controller": controller.model_dump(), "loop": {"rate_hz": rate_hz}, "can": {"ignore_bus_budget": True}}
    )


def circle_setpoint(c: Circle) -> Setpoint:
    """The setpoint an operator sends for this circle."""
    target = CircleSetpoint(center=c.center, radius=c.radius, height=c.height, laps=c.laps, duration=c.duration)
    return Setpoint(seq=CIRCLE_SEQ, target=target)


def run_offline(spec: OfflineSpec) -> OfflineReport:
    """Probe, then track spec.circle for its duration; metrics over the last lap."""
    cfg = daemon_config(spec.controller, spec.rate_hz)
    clock = offline.SimClock()
    plant = Plant(spec.plant, YoubotKinematics())
    hw = SimulatedYoubot(plant, clock, cfg.period, spec.pose_noise_m, spec.pose_resolution_m, spec.seed)
    home = plant.chi()
    changed = False

    def scenario(loop: ControlLoop, t_circle: float | None) -> None:
        nonlocal changed
        if not changed and t_circle is not None and t_circle >= spec.link_change_at_s:
            plant.kinematics = YoubotKinematics(plant.kinematics.geometry.scaled(spec.link_change))
            changed = True

    truth = {"oracle_nominal": hw.nominal_jacobian, "oracle_true": hw.true_jacobian}.get(spec.controller.name)
    res = offline.run(
        cfg.manager(),
        hw,
        clock,
        circle_setpoint(spec.circle),
        spec.circle.duration,
        truth=truth,
        true_jacobian=hw.true_jacobian,
        on_cycle=scenario,
    )
    start, end = last_lap(spec.circle.duration, spec.circle.laps)
    return OfflineReport(
        spec=spec,
        history=res.history,
        metrics=tracking_metrics(res.history, start, end),
        steps=res.cycles,
        probe_steps=res.probe_cycles,
        wall_s=res.wall_s,
        home_chi=home,
        faults=[e["reason"] for e in res.events if e["kind"] == "fault"],
    )
