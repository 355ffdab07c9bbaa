"""Limits in actuator space, the null-space task, dropped columns, and the finite-value guard."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_sim.evaluation.offline import circle_setpoint, daemon_config
from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.kinematics import YoubotKinematics
from firmware_sim.world.plant import Plant
from youbot_hil.control.controller import ControllerParams, TaskSpaceController
from youbot_hil.control.limits import ActuatorLimiter, ActuatorParams
from youbot_hil.control.smc import SlidingModeLaw, SMCParams
from youbot_hil.control.trajectory import Circle
from youbot_hil.evaluation import offline
from youbot_hil.hardware.interface import BringUp, DriveCommand, Feedback
from youbot_hil.manager.loop import ControlLoop
from youbot_hil.protocol.joint_space import JointSpace
from youbot_hil.protocol.youbot import ARM_JOINT_UPPER

TS = 0.005
OMEGA_MAX = np.asarray(ControllerParams().omega_max)
DEFAULT = ActuatorParams()
SPEED = np.asarray(DEFAULT.speed_max)
T = JointSpace().to_drives
#: limits far away: the law's omega is exactly J^+ nu + (I - J^+ J) z, never scaled
WIDE = ActuatorParams(speed_max=(1e6,) * 9, accel_max=(1e9,) * 9)  # type: ignore[arg-type]
WIDE_OMEGA = np.full(8, 1e6)

omegas = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=8, max_size=8)


@given(omegas)
@settings(max_examples=300, deadline=None)
def test_no_drive_ever_exceeds_its_speed_limit_and_omega_keeps_its_direction(w: list[float]) -> None:
    lim = ActuatorLimiter(OMEGA_MAX, SPEED, None, TS)
    omega = np.array(w)
    out = lim.apply(omega.copy())
    assert np.all(np.abs(T @ out) <= SPEED * (1 + 1e-12))  # the 4 wheels and the 5 arm joints
    assert np.all(np.abs(out) <= OMEGA_MAX * (1 + 1e-12))
    if np.linalg.norm(omega) > 0:
        assert 0.0 < lim.scale <= 1.0
        assert np.allclose(out, lim.scale * omega)  # the same direction, scaled as a whole


def test_a_wheel_binds_where_every_component_is_within_its_own_limit() -> None:
    """vx = vy = 0.8 m/s is within omega_max, but asks 33.7 rad/s of two wheels (limit 20)."""
    lim = ActuatorLimiter(OMEGA_MAX, SPEED, None, TS)
    omega = np.array([0.8, 0.8, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0])
    assert np.all(np.abs(omega) <= OMEGA_MAX)
    assert np.max(np.abs(T @ omega)) == pytest.approx(1.6 / 0.0475)
    out = lim.apply(omega.copy())
    assert np.max(np.abs(T[:4] @ out)) == pytest.approx(20.0)
    assert lim.scale == pytest.approx(20.0 / (1.6 / 0.0475))


def test_acceleration_limit_per_drive_keeps_the_direction_of_the_change() -> None:
    accel = np.array([60.0] * 4 + [12.0] * 5)
    lim = ActuatorLimiter(OMEGA_MAX, SPEED, accel, TS)
    target = np.array([0.3, -0.2, 0.5, 1.0, -0.5, 0.2, 0.0, 0.1])
    prev = np.zeros(8)
    steps = 0
    while not np.allclose(prev, target):
        out = lim.apply(target.copy())
        change = T @ (out - prev)
        assert np.all(np.abs(change) <= accel * TS * (1 + 1e-9))
        assert np.allclose(out - prev, lim.accel_scale * (target - prev))  # along the requested change
        prev = out.copy()
        steps += 1
        assert steps < 1000
    # the slowest drive sets the pace: arm 1 needs 1.0 rad/s at 12 rad/s^2
    worst = float(np.max(np.abs(T @ target) / (accel * TS)))
    assert steps == math.ceil(worst - 1e-9)
    assert lim.accel_scale == 1.0


def _J(seed: int) -> np.ndarray:
    J = np.random.default_rng(seed).normal(size=(3, 8)) * 0.3
    J[:, 7] = 0.0  # joint 5 never moves the tool point
    return J


def _q(**arm: float) -> np.ndarray:
    q = np.zeros(8)
    for k, v in arm.items():
        q[int(k[1:])] = v
    return q


def test_the_null_space_task_leaves_the_task_velocity_unchanged_and_moves_the_joint_off_its_limit() -> None:
    smc = SMCParams(damping=1e-4, damping_max=1e-4)
    J = _J(3)
    e = np.array([0.004, -0.002, 0.001])
    plain = SlidingModeLaw(smc, WIDE_OMEGA, WIDE)
    ns = SlidingModeLaw(smc, WIDE_OMEGA, WIDE)
    # arm joint 2 (omega index 4) 0.15 rad inside the 0.35 rad band of its upper limit; heading off by 0.1
    q = _q(j4=ARM_JOINT_UPPER[1] - 0.15)
    ns.step(e, np.ones(3), J, np.zeros(3), q)  # takes phi_0 = 0
    q[2] = 0.1
    plain.step(e, np.ones(3), J, np.zeros(3))
    w0 = plain.step(e, np.ones(3), J, np.zeros(3)).copy()
    w = ns.step(e, np.ones(3), J, np.zeros(3), q).copy()
    assert not ns.dropped.any()
    z = ns.joints.z if ns.joints else None
    assert z is not None and z[4] < 0.0
    assert np.linalg.norm(J @ (w - w0)) < 1e-6 * np.linalg.norm(w - w0)  # in the null space of J_hat
    assert np.linalg.norm(w - w0) > 0.05
    assert np.allclose(J @ w, ns.nu, atol=1e-6)
    assert w[4] < w0[4]  # joint 2 moves down, away from its upper limit
    # the base turns back towards phi_0 at the heading hold's rate, -k (phi - phi_0) = -0.1 rad/s
    # (about: N_22 / (N_22 + heading_damping) of the way from the task's own wz)
    assert w[2] < w0[2] and abs(w[2] - (-0.1)) < 0.1 * abs(w0[2] - (-0.1))


def test_a_joint_at_its_limit_moving_further_in_is_dropped_from_the_pseudo_inverse() -> None:
    smc = SMCParams(damping=1e-3, damping_max=1e-3)
    J = _J(5)
    e = np.array([0.01, 0.01, -0.01])
    free = SlidingModeLaw(smc, WIDE_OMEGA, WIDE).step(e, np.ones(3), J, np.zeros(3)).copy()
    k = 3 + int(np.argmax(np.abs(free[3:7])))  # the arm joint the free solution moves most
    i = k - 3
    act = WIDE
    q = np.zeros(8)
    q[k] = act.joint_max[i] - 0.01 if free[k] > 0 else act.joint_min[i] + 0.01  # at the limit it moves into
    law = SlidingModeLaw(smc, WIDE_OMEGA, act)
    w = law.step(e, np.ones(3), J, np.zeros(3), q).copy()
    assert law.dropped[k] and law.dropped.sum() >= 1
    assert w[k] * free[k] < 0.0  # the joint only follows z, out of the limit
    assert np.allclose(J @ w, law.nu, atol=1e-4)  # the other joints do the task, and take up z's motion
    # the same joint moving out of its limit is not dropped
    q[k] = act.joint_min[i] + 0.01 if free[k] > 0 else act.joint_max[i] - 0.01
    law2 = SlidingModeLaw(smc, WIDE_OMEGA, act)
    law2.step(e, np.ones(3), J, np.zeros(3), q)
    assert not law2.dropped[k]


def test_the_law_never_returns_a_non_finite_omega() -> None:
    law = SlidingModeLaw(SMCParams(), OMEGA_MAX, DEFAULT)
    w = law.step(np.array([np.nan, 0.0, 0.0]), np.ones(3), _J(1), np.zeros(3), np.zeros(8))
    assert not law.finite and np.all(w == 0.0)
    law = SlidingModeLaw(SMCParams(), OMEGA_MAX, DEFAULT)
    w = law.step(np.zeros(3), np.ones(3), _J(1), np.zeros(3), np.array([0, 0, 0, np.inf, 0, 0, 0, 0.0]))
    assert not law.finite and np.all(w == 0.0)


def test_the_controller_refuses_a_non_finite_estimate_with_a_reason() -> None:
    c = TaskSpaceController(ControllerParams(), TS)
    c.has_estimate = True
    c.start()
    c.estimator.reset(_J(2))
    c.step(np.zeros(3), np.zeros(8), np.full(3, 0.01), np.zeros(3), np.zeros(8))
    assert c.fault is None and np.all(np.isfinite(c.omega)) and np.any(c.omega != 0.0)
    c.estimator.J[1, 2] = np.nan
    w = c.step(np.zeros(3), np.zeros(8), np.full(3, 0.01), np.zeros(3), np.zeros(8))
    assert c.fault == "J_hat or P not finite" and np.all(w == 0.0)


# ---------------------------------------------------------------- the daemon's loop, offline


class Watched(SimulatedYoubot):
    """The simulated youBot behind a wrapper that corrupts one feedback and records every write."""

    def __init__(self, *args: object, nan_at_read: int | None = None) -> None:
        super().__init__(*args)  # type: ignore[arg-type]
        self.nan_at_read = nan_at_read
        self.written: list[tuple[DriveCommand, np.ndarray]] = []

    def read(self, deadline: float) -> Feedback:
        fb = super().read(deadline)
        if self.reads == self.nan_at_read:
            fb.chi[1] = math.nan
        return fb

    def write(self, command: DriveCommand, omega: np.ndarray) -> None:
        self.written.append((command, omega.copy()))
        super().write(command, omega)


def _run(
    hook: offline.CycleHook | None = None,
    nan_at_read: int | None = None,
    params: ControllerParams | None = None,
    circle: Circle | None = None,
) -> tuple[Watched, list[str]]:
    cfg = daemon_config(params or ControllerParams(), 200.0)
    clock = offline.SimClock()
    plant = Plant(kinematics=YoubotKinematics())
    hw = Watched(plant, clock, cfg.period, nan_at_read=nan_at_read)
    circle = circle or Circle(radius=0.3, height=0.55, laps=0.5, duration=6.0)
    res = offline.run(cfg.manager(), hw, clock, circle_setpoint(circle), circle.duration, on_cycle=hook)
    return hw, [e["reason"] for e in res.events if e["kind"] == "fault"]


@pytest.mark.parametrize("enabled", [True, False])
def test_the_base_heading_is_held_over_a_lap_only_with_the_null_space_task(enabled: bool) -> None:
    p = ControllerParams()
    ns = p.actuators.null_space.model_copy(update={"enabled": enabled})
    p = p.model_copy(update={"actuators": p.actuators.model_copy(update={"null_space": ns})})
    worst = {"phi": 0.0}

    def watch(loop: ControlLoop, t: float | None) -> None:
        worst["phi"] = max(worst["phi"], abs(float(loop.hw.feedback.q[2])))  # odometry, from phi = 0

    hw, faults = _run(watch, params=p, circle=Circle(laps=1.0, duration=20.0))
    assert faults == []
    assert max(float(np.max(np.abs(T[:4] @ w))) for _, w in hw.written) <= 20.0 * (1 + 1e-9)  # wheels
    if enabled:
        assert math.degrees(worst["phi"]) < 3.0
    else:
        assert math.degrees(worst["phi"]) > 5.0  # the minimum-norm solution turns the base as it likes


def _fault_stop_at_once(hw: Watched) -> None:
    assert all(np.all(np.isfinite(w)) for _, w in hw.written)  # nothing non-finite ever reached write()
    moving = [i for i, (c, w) in enumerate(hw.written) if c is DriveCommand.ENABLE and np.any(w != 0.0)]
    stops = [i for i, (c, _) in enumerate(hw.written) if c is DriveCommand.FAULT_STOP]
    assert moving and stops and stops[0] == moving[-1] + 1  # the cycle of the bad value quick-stops
    assert all(c is DriveCommand.FAULT_STOP for c, _ in hw.written[stops[0] :])
    assert np.all(hw.written[stops[0]][1] == 0.0)


def test_a_nan_in_the_feedback_faults_with_the_reason_and_quick_stops() -> None:
    hw, faults = _run(nan_at_read=1500)  # well into tracking
    assert faults == ["non-finite feedback: pose chi[1] = nan"]
    _fault_stop_at_once(hw)


@pytest.mark.parametrize("where", ["J", "P"])
def test_a_nan_in_the_estimate_faults_with_the_reason_and_quick_stops(where: str) -> None:
    def corrupt(loop: ControlLoop, t: float | None) -> None:
        if t is not None and t > 2.0 and loop.controller.fault is None:
            est = loop.controller.estimator
            if where == "J":
                est.J[0, 3] = math.nan
            else:
                est.P[5, 5] = math.nan  # type: ignore[attr-defined]

    hw, faults = _run(hook=corrupt)
    assert len(faults) == 1 and faults[0].startswith("controller: "), faults
    assert "not finite" in faults[0]
    _fault_stop_at_once(hw)


def test_a_joint_still_moving_into_its_limit_is_dropped_and_stopped_at_its_full_deceleration() -> None:
    """Turned round with the others' change scaled as a whole, it would keep going in for longer."""
    act = ActuatorParams()
    law = SlidingModeLaw(SMCParams(), OMEGA_MAX, act)
    J = _J(7)
    q = np.zeros(8)
    q[4] = act.joint_min[1] + 0.08  # arm joint 2, inside margin + v^2 / (2 a) = 0.05 + 1 / 24
    law.limiter.prev[...] = [0.5, -0.5, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0]  # moving down at 1 rad/s
    w = law.step(np.array([-0.05, 0.05, 0.02]), np.ones(3), J, np.zeros(3), q).copy()
    assert law.dropped[4]
    assert w[4] - (-1.0) == pytest.approx(12.0 * TS)  # the full deceleration of its drive
    assert law.limiter.accel_scale < 0.5  # while the rest of the change was scaled down
    change = T @ (w - np.array([0.5, -0.5, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0]))
    assert np.all(np.abs(change) <= np.asarray(act.accel_max) * TS * (1 + 1e-9))


def test_the_drives_position_limits_read_at_bring_up_replace_the_configured_ones() -> None:
    lower = (-2.0, -1.0, -2.0, -1.5, -2.5)
    upper = (2.0, 0.3, 2.0, 1.5, 2.5)  # arm joint 2 stops at 0.3 rad on these drives

    class Commissioned(Watched):
        def bring_up_result(self) -> BringUp | None:
            return BringUp(True, "simulated", (), (lower, upper))

    cfg = daemon_config(ControllerParams(), 200.0)
    clock = offline.SimClock()
    hw = Commissioned(Plant(kinematics=YoubotKinematics()), clock, cfg.period)
    circle = Circle(radius=0.3, height=0.55, laps=0.25, duration=3.0)
    res = offline.run(cfg.manager(), hw, clock, circle_setpoint(circle), circle.duration)
    act = res.loop.controller.params.actuators
    assert (act.joint_min, act.joint_max) == (lower, upper)
    assert res.loop.controller.smc.joints is not None and res.loop.controller.smc.joints.hi[1] == 0.3
    said = [e for e in res.events if e["message"] == "arm joint limits read from the drives (0x607D)"]
    assert len(said) == 1 and said[0]["detail"]["max_deg"][1] == round(math.degrees(0.3), 1)
