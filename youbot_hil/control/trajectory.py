"""Desired end-effector trajectories chi_d(t) and their velocities chi_d_dot(t).

The paper's circle (eq. 32), a hold, a point-to-point move with a speed limit, and
time-stamped waypoints. All are pure functions of t (seconds since the trajectory started),
written into caller-owned arrays so a cycle allocates nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from youbot_hil.control.estimator import M_TASK, Array


class Trajectory(Protocol):
    """chi_d(t) and chi_d_dot(t); ``duration`` is how long it moves (inf: never ends)."""

    duration: float

    def sample(self, t: float, chi_d: Array, chi_d_dot: Array) -> None:
        """Write chi_d(t) and chi_d_dot(t) into the given (3,) arrays."""


class Hold:
    """Stay at one point: what the robot does with no setpoint."""

    def __init__(self, point: Array) -> None:
        self.point = np.array(point, dtype=float)
        self.duration = 0.0

    def sample(self, t: float, chi_d: Array, chi_d_dot: Array) -> None:
        """chi_d = point, chi_d_dot = 0."""
        chi_d[...] = self.point
        chi_d_dot[...] = 0.0


class Circle:
    """Eq. 32 generalised: chi_d = c + r (sin theta, cos theta, 0), z = height, theta = 2 pi laps t / T.

    The paper's circle is centre (0, 0), radius 0.5, height 0.55, two laps in kmax steps:
    4 pi k / kmax = 2 pi * 2 * t / T with T = kmax Ts. After T the circle keeps going.
    """

    def __init__(
        self,
        center: Sequence[float] = (0.0, 0.0),
        radius: float = 0.5,
        height: float = 0.55,
        laps: float = 2.0,
        duration: float = 40.0,
    ) -> None:
        if radius <= 0.0 or laps <= 0.0 or duration <= 0.0:
            raise ValueError("radius, laps and duration must be > 0")
        self.center = (float(center[0]), float(center[1]))
        self.radius = float(radius)
        self.height = float(height)
        self.laps = float(laps)
        self.duration = float(duration)
        self._w = 2.0 * math.pi * self.laps / self.duration

    @classmethod
    def from_kmax(cls, kmax: int, ts: float) -> Circle:
        """The circle of eq. 32 exactly as printed: radius 0.5, z 0.55, two laps over kmax samples."""
        return cls(center=(0.0, 0.0), radius=0.5, height=0.55, laps=2.0, duration=kmax * ts)

    def sample(self, t: float, chi_d: Array, chi_d_dot: Array) -> None:
        """Eq. 32."""
        th = self._w * t
        s, c = math.sin(th), math.cos(th)
        r = self.radius
        chi_d[0] = self.center[0] + r * s
        chi_d[1] = self.center[1] + r * c
        chi_d[2] = self.height
        chi_d_dot[0] = r * self._w * c
        chi_d_dot[1] = -r * self._w * s
        chi_d_dot[2] = 0.0


class PointToPoint:
    """Straight line from start to goal with a trapezoidal speed profile (v_max, a_max)."""

    def __init__(self, start: Array, goal: Array, v_max: float, a_max: float) -> None:
        if v_max <= 0.0 or a_max <= 0.0:
            raise ValueError("v_max and a_max must be > 0")
        self.start = np.array(start, dtype=float)
        self.goal = np.array(goal, dtype=float)
        delta = self.goal - self.start
        self.length = dist = float(np.linalg.norm(delta))
        self._u = delta / dist if dist > 0.0 else np.zeros(M_TASK)
        t_acc = v_max / a_max
        if a_max * t_acc * t_acc >= dist:  # triangular profile: never reaches v_max
            t_acc = math.sqrt(dist / a_max)
            v_max = a_max * t_acc
        self._t_acc, self._v, self._a = t_acc, v_max, a_max
        self._t_cruise = (dist - a_max * t_acc * t_acc) / v_max if v_max > 0.0 else 0.0
        self.duration = 2.0 * t_acc + self._t_cruise

    def _progress(self, t: float) -> tuple[float, float]:
        """Distance travelled and speed at time t."""
        ta, tc, v, a = self._t_acc, self._t_cruise, self._v, self._a
        if t <= 0.0:
            return 0.0, 0.0
        if t < ta:
            return 0.5 * a * t * t, a * t
        if t < ta + tc:
            return 0.5 * a * ta * ta + v * (t - ta), v
        if t < 2.0 * ta + tc:
            tr = 2.0 * ta + tc - t
            return self.length - 0.5 * a * tr * tr, a * tr
        return self.length, 0.0

    def sample(self, t: float, chi_d: Array, chi_d_dot: Array) -> None:
        """Position and velocity along the line."""
        d, v = self._progress(t)
        np.multiply(self._u, d, out=chi_d)
        chi_d += self.start
        np.multiply(self._u, v, out=chi_d_dot)


class Waypoints:
    """Time-stamped points, linearly interpolated; holds the last point afterwards."""

    def __init__(self, times: Sequence[float], points: Sequence[Sequence[float]]) -> None:
        t = np.asarray(times, dtype=float)
        p = np.asarray(points, dtype=float)
        if t.ndim != 1 or len(t) < 1 or p.shape != (len(t), M_TASK):
            raise ValueError("need N times and N points of 3 coordinates")
        if len(t) > 1 and not np.all(np.diff(t) > 0.0):
            raise ValueError("waypoint times must increase strictly")
        if t[0] < 0.0:
            raise ValueError("waypoint times start at >= 0")
        self.times, self.points = t, p
        self.duration = float(t[-1])

    def sample(self, t: float, chi_d: Array, chi_d_dot: Array) -> None:
        """Piecewise-linear chi_d; chi_d_dot is the segment's slope (0 outside)."""
        ts, ps = self.times, self.points
        if t <= ts[0] or len(ts) == 1:
            chi_d[...] = ps[0] if t <= ts[0] else ps[-1]
            chi_d_dot[...] = 0.0
            return
        if t >= ts[-1]:
            chi_d[...] = ps[-1]
            chi_d_dot[...] = 0.0
            return
        i = int(np.searchsorted(ts, t, side="right")) - 1
        dt = ts[i + 1] - ts[i]
        np.subtract(ps[i + 1], ps[i], out=chi_d_dot)
        chi_d_dot *= 1.0 / dt
        np.multiply(chi_d_dot, t - ts[i], out=chi_d)
        chi_d += ps[i]


class Sequenced:
    """One trajectory after another, e.g. an approach to a circle's start, then the circle."""

    def __init__(self, first: Trajectory, then: Trajectory) -> None:
        self.first, self.then = first, then
        self.duration = first.duration + then.duration

    def sample(self, t: float, chi_d: Array, chi_d_dot: Array) -> None:
        """first until its duration, then the second on its own clock."""
        if t < self.first.duration:
            self.first.sample(t, chi_d, chi_d_dot)
        else:
            self.then.sample(t - self.first.duration, chi_d, chi_d_dot)


def start_of(traj: Trajectory) -> Array:
    """chi_d(0) of a trajectory."""
    chi_d, chi_d_dot = np.zeros(M_TASK), np.zeros(M_TASK)
    traj.sample(0.0, chi_d, chi_d_dot)
    return chi_d


def with_approach(traj: Trajectory, chi_now: Array, v_max: float, a_max: float, tolerance: float) -> Trajectory:
    """Prefix a speed-limited approach when traj starts farther than tolerance from chi_now."""
    start = start_of(traj)
    if float(np.linalg.norm(start - chi_now)) <= tolerance:
        return traj
    return Sequenced(PointToPoint(chi_now, start, v_max, a_max), traj)
