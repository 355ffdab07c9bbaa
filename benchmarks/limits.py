"""The robot's limits over long runs: 10 laps, and approaches in a row, with and without the null-space task.

Offline (the daemon's loop against the model, youbot_hil.evaluation.offline with the emulator's
simulated youBot, whose drives fault with EMCY 0x8612 at an arm position limit as the bus
emulator's do). Three variants of the same controller (STKF + FREN, paper mode), all limited in
speed and acceleration over the 9 drives: ``null_space`` (the default), ``no_null_space`` (the
secondary task off: omega = J^+ nu, joints at a limit still dropped from J^+) and ``none`` (no
secondary task, no dropped joints: the law as it was, with the drive limits).

- ``laps_10``: the paper's circle for 10 laps (200 s). Per variant: the base heading's largest
  deviation from its start (deg), the closest any arm joint came to a position limit (deg), the
  largest wheel command (rad/s, the drives clip at 20), whether a limit was reached, the RMS of
  the last lap, faults. Goal: no limit reached and heading drift < 5 deg.
- ``approaches``: N approaches in a row, each from an arm pose of its own (uniform within 85 % of
  every joint's range) to a circle of its own (centre, radius, height from the seed), then half
  a lap; the seed also sets the 0.1 mm pose noise. Goal: N in a row without a limit fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_sim.evaluation.offline import circle_setpoint, daemon_config
from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.kinematics import YoubotKinematics
from firmware_sim.world.plant import Plant, PlantParams
from youbot_hil.control.controller import ControllerParams
from youbot_hil.control.trajectory import Circle
from youbot_hil.evaluation import offline
from youbot_hil.evaluation.analysis import last_lap, tracking_metrics
from youbot_hil.protocol.youbot import ARM_JOINT_LOWER, ARM_JOINT_UPPER

VARIANTS = ("null_space", "no_null_space", "none")
DRIFT_GOAL_DEG = 5.0


def params(variant: str) -> ControllerParams:
    """The controller of a variant."""
    p = ControllerParams()
    ns = p.actuators.null_space.model_copy(update={"enabled": variant == "null_space"})
    act = p.actuators.model_copy(update={"null_space": ns, "drop_at_limit": variant != "none"})
    return p.model_copy(update={"actuators": act})


@dataclass
class LimitRun:
    """What one run did to the robot's limits."""

    heading_drift_deg: float  #: largest |phi - phi(start)| over the run
    heading_end_deg: float  #: phi(end) - phi(start)
    closest_limit_deg: float  #: smallest distance of any arm joint to its limit over the run
    limit_reached: bool  #: a joint touched a limit (its drive faulted)
    wheel_max: float  #: largest wheel command sent (rad/s)
    rms_mm: float  #: last lap
    faults: list[str]
    end_theta: tuple[float, float, float, float, float]
    end_base: tuple[float, float, float]
    trace: list[tuple[float, float, float]]  #: every 0.5 s: time (s), heading from start (deg), closest limit (deg)


def run(
    variant: str,
    circle: Circle,
    initial_theta: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0),
    initial_base: tuple[float, float, float] = (0.0, 0.0, 0.0),
    pose_noise_m: float = 0.0,
    seed: int = 0,
) -> LimitRun:
    """One offline run of ``circle`` from the given pose; what it did to the limits."""
    cfg = daemon_config(params(variant), 200.0)
    clock = offline.SimClock()
    plant = Plant(PlantParams(initial_theta=initial_theta, initial_base=initial_base), YoubotKinematics())
    hw = SimulatedYoubot(plant, clock, cfg.period, pose_noise_m, 1e-5, seed)
    g = plant.kinematics.geometry
    lo, hi = np.array(g.lower), np.array(g.upper)
    phi0 = float(plant.state.base[2])
    seen = {"drift": 0.0, "closest": math.inf, "wheel": 0.0}
    trace: list[tuple[float, float, float]] = []
    t0 = clock.monotonic()

    def watch(loop: Any, t: float | None) -> None:
        a = plant.state.angle[4:]
        closest = float(np.min(np.minimum(a - lo, hi - a)))
        dphi = float(plant.state.base[2]) - phi0
        seen["closest"] = min(seen["closest"], closest)
        seen["drift"] = max(seen["drift"], abs(dphi))
        seen["wheel"] = max(seen["wheel"], float(np.max(np.abs(hw._pending[:4]))))
        if loop.k % 100 == 0:
            t_run = round(clock.monotonic() - t0, 2)
            trace.append((t_run, round(math.degrees(dphi), 3), round(math.degrees(closest), 2)))

    res = offline.run(cfg.manager(), hw, clock, circle_setpoint(circle), circle.duration, on_cycle=watch)
    start, end = last_lap(circle.duration, circle.laps)
    faults = [e["reason"] for e in res.events if e["kind"] == "fault"]
    rms = tracking_metrics(res.history, start, end).rms_error_mm if not faults else math.nan
    st = plant.state
    return LimitRun(
        heading_drift_deg=math.degrees(seen["drift"]),
        heading_end_deg=math.degrees(float(st.base[2]) - phi0),
        closest_limit_deg=math.degrees(seen["closest"]),
        limit_reached=bool(hw.limit_faults) or seen["closest"] <= 0.0,
        wheel_max=seen["wheel"],
        rms_mm=rms,
        faults=faults,
        end_theta=tuple(float(x) for x in st.angle[4:]),  # type: ignore[arg-type]
        end_base=(float(st.base[0]), float(st.base[1]), float(st.base[2])),
        trace=trace,
    )


def laps_10(variant: str) -> dict[str, Any]:
    """The paper's circle, 10 laps."""
    r = run(variant, Circle(radius=0.5, height=0.55, laps=10.0, duration=200.0))
    return {
        "variant": variant,
        "heading_drift_deg": r.heading_drift_deg,
        "heading_end_deg": r.heading_end_deg,
        "closest_limit_deg": r.closest_limit_deg,
        "limit_reached": r.limit_reached,
        "wheel_max_rad_s": r.wheel_max,
        "rms_last_lap_mm": r.rms_mm,
        "faults": r.faults,
        "goal": not r.limit_reached and not r.faults and r.heading_drift_deg < DRIFT_GOAL_DEG,
        "trace": r.trace,
    }


def demo_circle(seed: int) -> Circle:
    """The circle of demo ``seed``: its own centre, radius and height, two laps in 40 s."""
    rng = np.random.default_rng(1000 + seed)
    cx, cy = rng.uniform(-0.3, 0.3, 2)
    return Circle(
        center=(float(cx), float(cy)),
        radius=float(rng.uniform(0.3, 0.5)),
        height=float(rng.uniform(0.4, 0.6)),
        laps=2.0,
        duration=40.0,
    )


def initial_pose(seed: int) -> tuple[float, float, float, float, float]:
    """Arm joints of approach ``seed``: uniform within 85 % of each joint's range around the candle."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array(ARM_JOINT_LOWER), np.array(ARM_JOINT_UPPER)
    a = rng.uniform(0.85 * lo, 0.85 * hi)
    return (float(a[0]), float(a[1]), float(a[2]), float(a[3]), float(a[4]))


def approaches(variant: str, n: int) -> dict[str, Any]:
    """n approaches in a row: each from its own arm pose to its own circle, then half a lap (10 s)."""
    rows = []
    for seed in range(n):
        c = demo_circle(seed)
        circle = Circle(center=c.center, radius=c.radius, height=c.height, laps=0.5, duration=10.0)
        r = run(variant, circle, initial_pose(seed), pose_noise_m=1e-4, seed=seed)
        rows.append(
            {
                "seed": seed,
                "initial_deg": [round(math.degrees(a), 1) for a in initial_pose(seed)],
                "closest_limit_deg": r.closest_limit_deg,
                "limit_fault": r.limit_reached,
                "heading_drift_deg": r.heading_drift_deg,
                "rms_last_lap_mm": r.rms_mm,
                "faults": r.faults,
            }
        )
    faulted = [row["seed"] for row in rows if row["faults"] or row["limit_fault"]]
    in_a_row = faulted[0] if faulted else n
    return {
        "variant": variant,
        "approaches": n,
        "in_a_row": in_a_row,
        "limit_faults": len(faulted),
        "goal": not faulted,
        "runs": rows,
    }


def run_all(quick: bool) -> dict[str, Any]:
    """Both goals for every variant (quick: 5 approaches, else 20)."""
    n = 5 if quick else 20
    return {
        "laps_10": [laps_10(v) for v in VARIANTS],
        "approaches": [approaches(v, n) for v in VARIANTS],
    }
