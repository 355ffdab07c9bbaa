"""The daemon's own loop on the simulated youBot, on simulated time, along the paper's circle.

Tests that look inside a running loop (its controller, its hardware) pass a hook that the offline
runner calls after every cycle.
"""

from __future__ import annotations

from collections.abc import Callable

from firmware_sim.evaluation import offline as sim_offline
from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.kinematics import YoubotKinematics
from firmware_sim.world.plant import Plant
from youbot_hil.control.controller import ControllerParams
from youbot_hil.evaluation import offline


def offline_circle(
    on_cycle: offline.CycleHook,
    mode: str = "feedforward",
    duration: float = 20.0,
    noise: float = 0.0,
    hardware: Callable[[Plant, offline.SimClock, float, float], SimulatedYoubot] = SimulatedYoubot,
) -> offline.OfflineResult:
    """``duration`` s of the circle in ``mode`` with pose noise ``noise`` (m); ``hardware`` makes the
    simulated youBot (plant, clock, period, noise): SimulatedYoubot or a subclass that watches it."""
    p = ControllerParams()
    p = p.model_copy(update={"smc": p.smc.model_copy(update={"mode": mode})})
    spec = sim_offline.OfflineSpec(controller=p)
    cfg = sim_offline.daemon_config(p, spec.rate_hz)
    clock = offline.SimClock()
    hw = hardware(Plant(spec.plant, YoubotKinematics()), clock, cfg.period, noise)
    circle = sim_offline.circle_setpoint(spec.circle)
    return offline.run(cfg.manager(), hw, clock, circle, duration, on_cycle=on_cycle)
