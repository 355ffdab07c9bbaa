"""A lost feedback frame over the bus: what reaches the estimator and what the control law does.

A drive's lost TPDO leaves its encoder delta at 0 in that cycle and makes the next one span two
periods; neither cycle's omega_measured is the motion over one period, so neither may reach the
estimator as a sample (a double step). The pose of that cycle is fresh, though, so the control
law acts on it as on any other cycle, instead of repeating the last command.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from firmware_sim.evaluation.offline import circle_setpoint, daemon_config
from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.kinematics import YoubotKinematics
from firmware_sim.world.plant import Plant, PlantParams
from youbot_hil.control.controller import ControllerParams, Phase, TaskSpaceController
from youbot_hil.control.probing import ProbeParams
from youbot_hil.control.tracking import LimitsConfig, Note, Tracker
from youbot_hil.control.trajectory import Circle
from youbot_hil.evaluation import offline
from youbot_hil.hardware.interface import Feedback
from youbot_hil.protocol.messages import CircleSetpoint, Setpoint

TS = 0.005


def _world_jacobian() -> np.ndarray:
    rng = np.random.default_rng(3)
    J = rng.normal(0.0, 0.3, (3, 8))
    J[:, 7] = 0.0  # joint 5 turns the tool about its own axis, as on the youBot
    return J


class _Run:
    """A linear world chi(k+1) = chi(k) + J omega(k) Ts, driven by Tracker and controller as the loop does."""

    def __init__(self) -> None:
        self.J = _world_jacobian()
        params = ControllerParams.model_validate({"name": "stkf"})
        params = params.model_copy(
            update={
                "probe": ProbeParams(enabled=False),
                "smc": params.smc.model_copy(update={"mode": "feedforward"}),
            }
        )
        self.ctrl = TaskSpaceController(params, TS)
        self.ctrl.estimator.reset(self.J.copy())
        self.ctrl.has_estimate = True
        self.tracker = Tracker(LimitsConfig(), None)
        self.chi = np.array([0.0, 0.5, 0.55])
        self.applied = np.zeros(8)  # the command the drives applied over the last period
        self.k = 0
        self.fed: list[tuple[int, np.ndarray]] = []  # (cycle, omega) of every estimator update
        self.follows: list[bool] = []  # and whether it followed the update before (STKF D1, D10)
        update = self.ctrl.estimator.update

        def spy(omega: np.ndarray, y: np.ndarray, follows: bool = True, settle_later: bool = False) -> None:
            self.fed.append((self.k, omega.copy()))
            self.follows.append(follows)
            update(omega, y, follows, settle_later)

        self.ctrl.estimator.update = spy  # type: ignore[method-assign]
        self.step(complete=True, measured=self.applied)  # IDLE -> TRACKING, no estimate: no probe
        assert self.ctrl.phase is Phase.TRACKING
        sp = Setpoint(seq=1, target=CircleSetpoint(radius=0.5, height=0.55, laps=1.0, duration=20.0))
        self.tracker.offer(sp, self.now, self.chi, tracking=True)

    @property
    def now(self) -> float:
        return self.k * TS

    def step(self, complete: bool, measured: np.ndarray) -> np.ndarray:
        notes: list[Note] = []
        fb = Feedback(t_sync=self.now, chi=self.chi, omega=measured, pose_fresh=True, complete=complete)
        command = self.tracker.cycle(self.ctrl, fb, False, notes).copy()
        # the next SYNC: the drives applied this command over the period
        self.chi = self.chi + self.J @ command * TS
        self.applied = command
        self.k += 1
        return command


def test_a_lost_drive_frame_never_feeds_the_estimator_a_double_step() -> None:
    run = _Run()
    for _ in range(200):
        run.step(True, run.applied)
    lost_at = run.k
    before = len(run.fed)
    true_then = run.applied.copy()
    # drive feedback of one joint lost at lost_at: its delta is 0 there and spans two periods next cycle
    short = run.applied.copy()
    short[3] = 0.0
    run.step(False, short)
    true_next = run.applied.copy()
    double = true_then + true_next
    double[[0, 1, 2, 4, 5, 6, 7]] = true_next[[0, 1, 2, 4, 5, 6, 7]]
    run.step(True, double)
    for _ in range(5):
        run.step(True, run.applied)
    skipped = {lost_at, lost_at + 1}
    assert {k for k, _ in run.fed[before:]}.isdisjoint(skipped), "a cycle around the lost frame was a sample"
    assert len(run.fed) - before == 5  # and every following cycle is one again
    assert run.follows[before:] == [False, True, True, True, True]  # the first after the gap says so
    assert all(run.follows[1:before])
    assert not any(np.allclose(w, double) or np.allclose(w, short) for _, w in run.fed)


def test_the_law_acts_on_a_fresh_pose_when_a_drive_frame_is_lost() -> None:
    """Not a repeat of the last command: the cycle's chi_d and the law's answer to chi(k)."""
    run = _Run()
    for _ in range(200):
        run.step(True, run.applied)
    last = run.applied.copy()
    t_before = run.tracker.t
    short = last.copy()
    short[3] = 0.0
    command = run.step(False, short)
    assert run.tracker.t > t_before  # chi_d(k) of this cycle, so telemetry pairs chi(k) with chi_d(k)
    assert not np.array_equal(command, last)
    # and it is the command a complete cycle would have given (the law does not use omega_measured)
    twin = _Run()
    for _ in range(200):
        twin.step(True, twin.applied)
    assert np.allclose(command, twin.step(True, twin.applied), atol=1e-9)


def test_a_cycle_without_a_fresh_pose_keeps_the_last_command_and_is_no_sample() -> None:
    run = _Run()
    for _ in range(50):
        run.step(True, run.applied)
    last = run.applied.copy()
    fed = len(run.fed)
    notes: list[Note] = []
    stale = Feedback(t_sync=run.now, chi=run.chi, omega=run.applied, pose_fresh=False, complete=True)
    held = run.tracker.cycle(run.ctrl, stale, False, notes)
    assert np.array_equal(held, last) and len(run.fed) == fed


# ---------------------------------------------------------------- the loop: chi_d at the sample's time


class _LateFeedback(SimulatedYoubot):
    """The simulated youBot whose feedback frames come in a varying time after the SYNC, as over the bus:
    the sample (pose, encoders) is taken at the SYNC, the loop goes on only once the frames are in."""

    def __init__(self, *args: Any, latency_s: tuple[float, float]) -> None:
        super().__init__(*args)
        self.latency_s = latency_s
        self.lat_rng = np.random.default_rng(7)

    def read(self, deadline: float) -> Feedback:
        fb = super().read(deadline)  # sampled at the SYNC: fb.t_sync is now
        self.clock.t += float(self.lat_rng.uniform(*self.latency_s))
        return fb


def _offline_rms(latency_s: tuple[float, float]) -> float:
    """Feedforward STKF on a short circle: RMS of the last half (mm)."""
    controller = ControllerParams.model_validate({"name": "stkf", "smc": {"mode": "feedforward"}})
    cfg = daemon_config(controller, 200.0)
    clock = offline.SimClock()
    plant = Plant(PlantParams(), YoubotKinematics())
    hw = _LateFeedback(plant, clock, cfg.period, latency_s=latency_s)
    circle = Circle(radius=0.3, height=0.55, laps=0.5, duration=8.0)
    res = offline.run(cfg.manager(), hw, clock, circle_setpoint(circle), circle.duration)
    hist = res.history
    keep = hist.t >= circle.duration / 2
    err = np.linalg.norm(hist.e[keep], axis=1)
    return float(np.sqrt(np.mean(err**2)) * 1e3)


def test_the_trajectory_is_sampled_at_the_sync_not_when_the_feedback_came_in() -> None:
    """Feedback 0.5-3 ms after the SYNC (a lost frame makes the read wait for its deadline): chi was
    sampled at the SYNC, so chi_d must be too; sampled at the read's end, chi_d ran up to 0.5 mm ahead."""
    on_time = _offline_rms((0.0, 0.0))
    late = _offline_rms((0.0005, 0.003))
    assert late < 1.15 * on_time + 0.005, (late, on_time)
