"""Trajectories: eq. 32 as printed, velocities as derivatives, limits respected."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from youbot_hil.control.tracking import LimitsConfig, Tracker, trajectory
from youbot_hil.control.trajectory import Circle, Hold, PointToPoint, Sequenced, Waypoints, start_of, with_approach
from youbot_hil.protocol.messages import Setpoint


def _sample(traj, t):
    p, v = np.zeros(3), np.zeros(3)
    traj.sample(t, p, v)
    return p, v


def test_circle_is_eq32_for_kmax() -> None:
    kmax, ts = 8000, 0.005
    c = Circle.from_kmax(kmax, ts)
    for k in [0, 1, 123, 4000, 7999]:
        p, _ = _sample(c, k * ts)
        expect = [0.5 * math.sin(4 * math.pi * k / kmax), 0.5 * math.cos(4 * math.pi * k / kmax), 0.55]
        assert np.allclose(p, expect, atol=1e-12)


@pytest.mark.parametrize(
    "traj",
    [
        Circle(center=(0.3, -0.2), radius=0.4, height=0.5, laps=3, duration=30),
        PointToPoint(np.zeros(3), np.array([0.3, 0.4, 0.1]), v_max=0.2, a_max=0.5),
        Waypoints([0.0, 1.0, 3.0], [[0, 0, 0.5], [0.1, 0, 0.5], [0.1, 0.2, 0.6]]),
    ],
)
def test_velocity_is_the_derivative(traj) -> None:
    h = 1e-6
    for t in np.linspace(0.01, traj.duration * 0.99, 37):
        _, v = _sample(traj, t)
        p2, _ = _sample(traj, t + h)
        p0, _ = _sample(traj, t - h)
        assert np.allclose((p2 - p0) / (2 * h), v, atol=1e-4)


def test_point_to_point_respects_limits_and_arrives() -> None:
    goal = np.array([0.5, -0.2, 0.1])
    m = PointToPoint(np.zeros(3), goal, v_max=0.1, a_max=0.3)
    speeds = [np.linalg.norm(_sample(m, t)[1]) for t in np.linspace(0, m.duration, 500)]
    assert max(speeds) <= 0.1 + 1e-12
    assert np.allclose(_sample(m, m.duration + 1.0)[0], goal)
    assert np.linalg.norm(_sample(m, m.duration + 1.0)[1]) == 0.0
    short = PointToPoint(np.zeros(3), np.array([0.001, 0, 0]), v_max=1.0, a_max=1.0)  # triangular profile
    assert np.allclose(_sample(short, short.duration)[0], [0.001, 0, 0])


def test_waypoints_hold_outside_and_reject_bad_times() -> None:
    w = Waypoints([1.0, 2.0], [[0, 0, 0], [1, 0, 0]])
    assert np.allclose(_sample(w, 0.0)[0], [0, 0, 0])
    assert np.allclose(_sample(w, 1.5)[0], [0.5, 0, 0])
    assert np.allclose(_sample(w, 9.0)[0], [1, 0, 0])
    with pytest.raises(ValueError):
        Waypoints([1.0, 1.0], [[0, 0, 0], [1, 0, 0]])


def test_approach_prefix_only_when_far() -> None:
    c = Circle()
    near = with_approach(c, start_of(c) + 0.001, 0.1, 0.5, tolerance=0.01)
    assert near is c
    far = with_approach(c, np.array([0.2, 0.0, 0.65]), 0.1, 0.5, tolerance=0.01)
    assert isinstance(far, Sequenced)
    assert np.allclose(_sample(far, 0.0)[0], [0.2, 0.0, 0.65])
    assert np.allclose(_sample(far, far.first.duration)[0], start_of(c))


def test_admitted_setpoints_become_trajectories_with_an_approach() -> None:
    here = np.array([0.2, 0.0, 0.65])
    sp = Setpoint.model_validate_json(json.dumps({"seq": 7, "target": {"kind": "circle"}}))
    traj = trajectory(sp, here, LimitsConfig())
    assert isinstance(traj, Sequenced) and isinstance(traj.first, PointToPoint)
    p, v = np.zeros(3), np.zeros(3)
    traj.sample(0.0, p, v)
    assert np.allclose(p, here)
    hold = Setpoint.model_validate_json(b'{"target": {"kind": "hold"}}')
    assert isinstance(trajectory(hold, here, LimitsConfig()), Hold)


def test_a_stream_of_holds_keeps_the_first_hold_point() -> None:
    """Each hold re-anchored at the measured chi would walk the robot by the pose noise: a hold while
    holding keeps its point, a hold while moving stops where the tool is."""
    tracker = Tracker(LimitsConfig(), None)
    here = np.array([0.2, 0.0, 0.65])
    rng = np.random.default_rng(0)
    hold = Setpoint.model_validate_json(b'{"seq": 3, "target": {"kind": "hold"}}')
    tracker.offer(hold, 0.0, here, tracking=True)
    for k in range(1, 500):
        tracker.offer(hold, k * 0.02, here + rng.normal(scale=2e-5, size=3), tracking=True)
    assert isinstance(tracker.traj, Hold) and np.array_equal(tracker.traj.point, here)
    circle = Setpoint.model_validate_json(b'{"seq": 4, "target": {"kind": "circle"}}')
    tracker.offer(circle, 10.0, here, tracking=True)
    moved = here + 0.01
    tracker.offer(hold, 11.0, moved, tracking=True)
    assert isinstance(tracker.traj, Hold) and np.array_equal(tracker.traj.point, moved) and tracker.seq == 3
