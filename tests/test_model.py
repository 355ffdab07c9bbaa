"""The youBot model (firmware_sim) and the mecanum kinematics shared with the driver."""

from __future__ import annotations

import numpy as np

from firmware_sim.world.kinematics import PAPER_HOME, YoubotKinematics
from firmware_sim.world.plant import Plant, PlantParams
from youbot_hil.hardware.odometry import Odometry
from youbot_hil.protocol.joint_space import JointSpace
from youbot_hil.protocol.mecanum import twist_to_wheels_matrix, wheels_to_twist_matrix


def _numeric_jacobian(k: YoubotKinematics, base: np.ndarray, th: np.ndarray) -> np.ndarray:
    eps = 1e-6
    J = np.zeros((3, 8))
    c, s = np.cos(base[2]), np.sin(base[2])
    moves = [np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0])]
    for i, d in enumerate(moves):
        J[:, i] = (k.position(base + eps * d, th) - k.position(base - eps * d, th)) / (2 * eps)
    for i in range(5):
        d = np.zeros(5)
        d[i] = eps
        J[:, 3 + i] = (k.position(base, th + d) - k.position(base, th - d)) / (2 * eps)
    return J


def test_analytic_jacobian_matches_finite_differences() -> None:
    k = YoubotKinematics()
    rng = np.random.default_rng(0)
    for _ in range(100):
        base, th = rng.normal(size=3), rng.uniform(-1.5, 1.5, 5)
        assert np.allclose(k.jacobian(base, th), _numeric_jacobian(k, base, th), atol=1e-7)


def test_home_is_the_candle_pose_at_the_papers_height() -> None:
    chi = YoubotKinematics().position(np.zeros(3), np.zeros(5))
    assert np.allclose(chi, [0.198, 0.0, 0.648], atol=1e-9)
    assert chi[2] == PAPER_HOME[2]  # x differs by the URDF's link offsets the paper omits


def test_link_scale_changes_the_world() -> None:
    k = YoubotKinematics()
    k2 = YoubotKinematics(k.geometry.scaled(1.1))
    th = np.array([0.2, 0.4, 0.6, 0.3, 0.0])
    assert not np.allclose(k.jacobian(np.zeros(3), th), k2.jacobian(np.zeros(3), th))


def test_mecanum_matrices_are_inverse_and_match_youbot_driver() -> None:
    A, B = twist_to_wheels_matrix(), wheels_to_twist_matrix()
    assert np.allclose(B @ A, np.eye(3))
    w = A @ np.array([0.1, 0.0, 0.0])  # forward: youbot_driver -x, +x, -x, +x over the radius
    assert np.allclose(w, np.array([-1, 1, -1, 1]) * 0.1 / 0.0475)
    w = A @ np.array([0.0, 0.0, 1.0])  # rotation: all wheels (0.47 + 0.30) / (2 r)
    assert np.allclose(w, np.full(4, 0.77 / (2 * 0.0475)))


def test_odometry_integrates_a_circle_arc() -> None:
    odo = Odometry()
    A = twist_to_wheels_matrix()
    twist = np.array([0.2, 0.0, 0.5])
    dt = 0.001
    for _ in range(int(np.pi / 0.5 / dt)):  # half a turn
        odo.update(A @ twist * dt)
    r = 0.2 / 0.5
    assert np.allclose(odo.pose, [0.0, 2 * r, np.pi], atol=1e-4)


def test_plant_tracks_velocity_with_lag_and_limits() -> None:
    p = Plant(PlantParams(tau=0.02))
    js = JointSpace()
    p.target[...] = js.drives_from_omega(np.array([0.2, 0, 0, 0.5, 0, 0, 0, 0]))
    for _ in range(1000):
        p.step(0.001)
    v_wheel = 0.2 / 0.0475
    ramp = v_wheel / p.params.wheel_amax  # time the acceleration limit adds at most
    assert 0.2 * (1.0 - 0.02 - ramp) < p.state.base[0] < 0.2 * (1.0 - 0.02)  # 1 s minus lag and ramp
    assert abs(p.state.base[1]) < 1e-12
    assert np.allclose(js.omega_from_deltas(p.state.velocity, 1.0)[[0, 3]], [0.2, 0.5])  # at speed
    assert 0.5 * (1.0 - 0.02 - 0.5 / p.params.arm_amax) < p.state.angle[4] < 0.5 * (1.0 - 0.02)
    p.target[4] = 100.0  # far beyond the speed limit: saturates, then the joint limit holds
    for _ in range(3000):
        p.step(0.001)
    assert abs(p.state.velocity[4]) <= p.params.arm_vmax + 1e-9
    assert p.state.angle[4] <= p.kinematics.geometry.upper[0] + 1e-12
    assert p.at_limit[0]
