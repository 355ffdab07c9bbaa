"""The plant's exact integration between events, against a fine independent integration, and its scenario knobs."""

from __future__ import annotations

import math
import uuid

import can
import numpy as np
import pytest

from firmware_sim.config import EmulatorConfig
from firmware_sim.emulator import Emulator
from firmware_sim.world.kinematics import YoubotKinematics
from firmware_sim.world.plant import ARM, Plant, PlantParams
from youbot_hil.protocol.canopen import SYNC_COB
from youbot_hil.protocol.joint_space import JointSpace
from youbot_hil.protocol.mecanum import wheels_to_twist_matrix

#: wheels from rest to a turning, translating twist (ramp at amax, then the lag), arm joints both ways
TARGET = np.array([9.0, -3.0, 7.0, -1.0, 0.6, -0.4, 0.5, -0.3, 0.2])


def fine_reference(plant: Plant, target: np.ndarray, duration: float, h: float = 2e-6) -> tuple[np.ndarray, ...]:
    """dv/dt = clip((u - v) / tau, +-amax), q' = v, base pose' = R(phi) F v: midpoint steps of h."""
    p = plant.params
    vmax = np.array([p.wheel_vmax] * 4 + [p.arm_vmax] * 5)
    amax = np.array([p.wheel_amax] * 4 + [p.arm_amax] * 5)
    u = np.clip(target, -vmax, vmax)
    F = wheels_to_twist_matrix() * plant.mecanum_effectiveness
    v, q, b = plant.state.velocity.copy(), plant.state.angle.copy(), plant.state.base.copy()

    def f(v: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        vx, vy, wz = F @ v[:4]
        c, s = math.cos(b[2]), math.sin(b[2])
        return np.clip((u - v) / p.tau, -amax, amax), np.array([c * vx - s * vy, s * vx + c * vy, wz])

    for _ in range(round(duration / h)):
        dv, db = f(v, b)
        vm, bm = v + 0.5 * h * dv, b + 0.5 * h * db
        dvm, dbm = f(vm, bm)
        q = q + h * vm
        v, b = v + h * dvm, b + h * dbm
    return v, q, b


@pytest.mark.parametrize("effectiveness", [1.0, 0.9])
def test_one_exact_step_matches_a_fine_integration(effectiveness: float) -> None:
    plant = Plant(PlantParams(mecanum_effectiveness=effectiveness))
    plant.target[...] = TARGET
    v, q, b = fine_reference(plant, TARGET, 0.15)  # the wheels ramp for about 0.1 s, then the lag
    plant.advance(0.15)
    assert np.abs(plant.state.velocity - v).max() < 1e-6
    assert np.abs(plant.state.angle - q).max() < 1e-8
    assert np.abs(plant.state.base - b).max() < 1e-9
    assert abs(plant.state.base[2]) > 0.015 and abs(plant.state.base[0]) > 0.015  # the base really moved and turned


def test_many_short_steps_give_the_one_long_step() -> None:
    one, many = Plant(), Plant()
    for p in (one, many):
        p.target[...] = TARGET
    one.advance(0.2)
    for _ in range(200):
        many.step(0.001)  # the emulator's physics step
    assert np.abs(one.state.angle - many.state.angle).max() < 1e-12
    assert np.abs(one.state.base - many.state.base).max() < 1e-12
    assert np.abs(one.state.velocity - many.state.velocity).max() < 1e-12


def test_a_joint_stops_at_its_limit() -> None:
    plant = Plant(PlantParams(initial_theta=(0.0, math.radians(85.0), 0.0, 0.0, 0.0)))
    plant.target[5] = 1.0
    plant.advance(0.5)
    assert plant.state.angle[5] == pytest.approx(plant.kinematics.geometry.upper[1])
    assert plant.at_limit[1] and plant.state.velocity[5] == 0.0


def _finite_difference_jacobian_check(plant: Plant) -> float:
    """Relative mismatch between chi's change over a short move and the plant's J times measured omega."""
    js = JointSpace()
    plant.target[...] = [1.0, -0.5, 0.8, -1.2, 0.2, 0.1, -0.15, 0.1, 0.0]
    plant.advance(0.5)  # at steady velocity
    chi0, a0 = plant.chi(), plant.state.angle.copy()
    J = plant.jacobian()
    plant.advance(1e-4)
    js.omega_from_deltas(plant.state.angle - a0, 1e-4)
    predicted = J @ js.omega_measured
    return float(np.linalg.norm((plant.chi() - chi0) / 1e-4 - predicted) / np.linalg.norm(predicted))


def test_the_true_jacobian_includes_wheel_slip_and_payload() -> None:
    assert _finite_difference_jacobian_check(Plant()) < 1e-3
    slip = Plant(PlantParams(mecanum_effectiveness=0.9))
    assert _finite_difference_jacobian_check(slip) < 1e-3
    nominal_J = YoubotKinematics().jacobian(slip.state.base, slip.state.angle[ARM])
    assert np.allclose(slip.jacobian()[:, :3], 0.9 * nominal_J[:, :3])
    forward = (0.0, 0.6, 0.8, 0.5, 0.0)  # the arm leaning forward, as along the circle
    loaded = Plant(PlantParams(payload_droop=0.05, payload_length=0.05, initial_theta=forward))
    chi_before = loaded.chi()
    loaded.set_payload(1.0)
    assert loaded.chi()[2] < chi_before[2] - 0.02  # the arm droops: the tool point goes down
    assert _finite_difference_jacobian_check(loaded) < 1e-3


def test_the_emulator_steps_physics_only_while_something_moves(monkeypatch: pytest.MonkeyPatch) -> None:
    """At rest a catch-up of any length is one exact no-op piece; a moving joint is stepped at physics_hz."""
    now = [100.0]
    bus = can.Bus(interface="virtual", channel=f"plant-{uuid.uuid4().hex}")
    try:
        emu = Emulator(EmulatorConfig(physics_hz=1000.0), bus, clock=lambda: now[0])
        emu.start()
        steps: list[float] = []
        real_step = emu.plant.step
        monkeypatch.setattr(emu.plant, "step", lambda dt: (steps.append(dt), real_step(dt)))
        angle0 = emu.plant.state.angle.copy()
        now[0] += 2.0
        emu.poll(0.0)
        assert steps == []  # two seconds at rest: no step of 1 ms
        assert np.array_equal(emu.plant.state.angle, angle0)
        assert emu.plant.state.t == pytest.approx(2.0)  # the world's time still went on
        emu.plant.state.velocity[5] = 0.3  # a joint still turning (a drive switched off mid-motion)
        now[0] += 0.05
        emu.poll(0.0)
        assert 49 <= len(steps) <= 50 and emu.plant.state.angle[5] > angle0[5]  # 1 ms steps while it moves
    finally:
        bus.shutdown()


def test_a_sync_samples_the_world_at_its_own_time_not_at_the_last_physics_step() -> None:
    """Encoders and pose are latched at the SYNC: the world is brought to its time, off the 1 ms grid."""
    now = [100.0]
    channel = f"plant-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    master = can.Bus(interface="virtual", channel=channel)
    try:
        emu = Emulator(EmulatorConfig(physics_hz=1000.0), bus, clock=lambda: now[0])
        emu.start()
        emu.plant.state.velocity[5] = 0.3  # a joint turning: the world is stepped at 1 ms
        now[0] += 0.0127  # 12.7 ms: between two physics steps
        master.send(can.Message(arbitration_id=SYNC_COB, data=b"", is_extended_id=False))
        emu.poll(0.01)
        assert emu.stats.syncs == 1
        assert emu.plant.state.t == pytest.approx(0.0127, abs=1e-9)  # not 0.012
    finally:
        master.shutdown()
        bus.shutdown()
