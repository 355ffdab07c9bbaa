"""The offline closed loop: the deployed controller against the youBot model, with no bus.

It plays the hardware interface the way the CAN driver does: encoders quantised to
increments, the pose sampled at each cycle (optionally noisy), and every command applied one
period late, as an RPDO received before SYNC k is applied at SYNC k. So its accuracy figures
are the ones to expect over the bus. It runs far faster than real time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from firmware_sim.model import PAPER_HOME, Array, YoubotKinematics
from firmware_sim.plant import Plant, PlantParams
from youbot_hil.analysis import RunHistory, TrackingMetrics, jacobian_rel_error, last_lap, tracking_metrics
from youbot_hil.control.controller import ControllerParams, Phase, TaskSpaceController
from youbot_hil.control.trajectory import Circle
from youbot_hil.hardware.joint_space import JointSpace
from youbot_hil.hardware.youbot import DRIVE_TICKS_PER_RAD


@dataclass(frozen=True)
class OfflineSpec:
    """One offline run."""

    controller: ControllerParams = field(default_factory=ControllerParams)
    rate_hz: float = 200.0
    physics_hz: float = 1000.0
    circle: Circle = field(default_factory=lambda: Circle(radius=0.5, height=0.55, laps=2.0, duration=40.0))
    plant: PlantParams = field(default_factory=PlantParams)
    pose_noise_m: float = 0.0  #: standard deviation of the pose sensor, per axis
    pose_resolution_m: float = 1e-5  #: the pose sensor's quantum (10 um)
    link_change: float = 1.0  #: link scale applied at link_change_at_s (1.0: none)
    link_change_at_s: float = math.inf  #: trajectory time of the change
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
            "home_chi": [round(float(v), 4) for v in self.home_chi],
            "paper_home_chi": list(PAPER_HOME),
        }


def run_offline(spec: OfflineSpec) -> OfflineReport:
    """Probe, then track spec.circle for its duration; metrics over the last lap."""
    wall0 = time.perf_counter()
    ts = 1.0 / spec.rate_hz
    substeps = max(1, round(spec.physics_hz * ts))
    dt = ts / substeps
    rng = np.random.default_rng(spec.seed)
    world = Plant(spec.plant, YoubotKinematics())
    nominal = YoubotKinematics()  # what the oracle believes, even after a link change
    J_true = np.zeros((3, 8))
    J_nominal = np.zeros((3, 8))

    def truth() -> Array:
        return nominal.jacobian(world.state.base, world.state.angle[4:], J_nominal)

    oracle_truth: Callable[[], Array] | None = truth if spec.controller.name == "oracle" else None
    ctrl = TaskSpaceController(spec.controller, ts, truth=oracle_truth)
    js = JointSpace()
    tpr = np.asarray(DRIVE_TICKS_PER_RAD)
    circle = spec.circle

    def read_encoders() -> Array:
        angles: Array = np.round(world.state.angle * tpr) / tpr
        return angles

    def read_pose() -> Array:
        chi = world.chi()
        if spec.pose_noise_m > 0.0:
            chi = chi + rng.normal(0.0, spec.pose_noise_m, 3)
        q = spec.pose_resolution_m
        out: Array = np.round(chi / q) * q
        return out

    home = world.chi()
    n_track = round(circle.duration / ts) + 1
    hist = RunHistory(
        t=np.zeros(n_track),
        chi=np.zeros((n_track, 3)),
        chi_d=np.zeros((n_track, 3)),
        G=np.zeros((n_track, 3)),
        omega=np.zeros((n_track, 8)),
        jacobian_error=np.zeros(n_track),
    )
    chi_d, chi_d_dot = np.zeros(3), np.zeros(3)
    pending = np.zeros(9)  # the command sent in the last cycle, applied at this SYNC
    prev_angles = read_encoders()
    ctrl.start()
    k_track = 0
    steps = 0
    probe_steps = 0
    changed = False
    while k_track < n_track:
        # SYNC k: the drives apply the last command and sample; the sensor samples chi.
        world.target[...] = pending
        angles = read_encoders()
        omega_meas = js.omega_from_deltas(angles - prev_angles, ts)
        prev_angles = angles
        chi = read_pose()
        tracking = ctrl.phase is Phase.TRACKING
        t_traj = k_track * ts
        if tracking:
            if not changed and t_traj >= spec.link_change_at_s:
                world.kinematics = YoubotKinematics(world.kinematics.geometry.scaled(spec.link_change))
                changed = True
            circle.sample(t_traj, chi_d, chi_d_dot)
        else:
            chi_d[...] = chi
            chi_d_dot[...] = 0.0
        omega = ctrl.step(chi, omega_meas, chi_d, chi_d_dot)
        if tracking:
            hist.t[k_track] = t_traj
            hist.chi[k_track] = chi
            hist.chi_d[k_track] = chi_d
            hist.G[k_track] = ctrl.gains.G
            hist.omega[k_track] = omega
            assert hist.jacobian_error is not None
            hist.jacobian_error[k_track] = jacobian_rel_error(ctrl.estimator.J, world.jacobian(J_true))
            k_track += 1
        else:
            probe_steps += 1
        pending = js.drives_from_omega(omega).copy()
        for _ in range(substeps):
            world.step(dt)
        steps += 1
    start, end = last_lap(circle.duration, circle.laps)
    return OfflineReport(
        spec=spec,
        history=hist,
        metrics=tracking_metrics(hist, start, end),
        steps=steps,
        probe_steps=probe_steps,
        wall_s=time.perf_counter() - wall0,
        home_chi=home,
    )
