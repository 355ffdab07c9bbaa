"""Admission of inbound setpoints and commands: nothing reaches the loop unvalidated.

A payload passes, in this order: the per-key rate limit (a token bucket; estop is exempt),
the size limit, JSON and the pydantic model (known fields only, right types, finite numbers),
then the configured limits (every point inside the workspace box, speed and acceleration).
The outcome is the model, or a Rejection with the reason the daemon publishes as an event.
Admitted setpoints become control trajectories here (with a speed-limited approach).
Pure: no Zenoh, no clock of its own (``now`` is passed in).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import ValidationError

from youbot_hil.config import LimitsConfig, SetpointsConfig
from youbot_hil.control.trajectory import Circle, Hold, PointToPoint, Trajectory, Waypoints, with_approach
from youbot_hil.messages import (
    CircleSetpoint,
    Command,
    HoldSetpoint,
    PoseSetpoint,
    Setpoint,
    WaypointsSetpoint,
)


@dataclass(frozen=True)
class Rejection:
    """Why an inbound message was not used."""

    key: str
    reason: str
    size: int
    rate_limited: bool = False
    seq: int | None = None  # the sender's sequence number, when the payload still had one


@dataclass
class TokenBucket:
    """rate tokens per second, at most burst; one token per message."""

    rate: float
    burst: int
    tokens: float = field(init=False)
    last: float | None = None

    def __post_init__(self) -> None:
        self.tokens = float(self.burst)

    def take(self, now: float) -> bool:
        """Spend a token if there is one."""
        if self.last is not None:
            self.tokens = min(float(self.burst), self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def _seq_of(payload: bytes) -> int | None:
    """Best effort: the ``seq`` of a payload that failed validation, so the sender learns why."""
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        return None
    seq = doc.get("seq") if isinstance(doc, dict) else None
    return seq if isinstance(seq, int) and not isinstance(seq, bool) else None


def _first_errors(err: ValidationError, n: int = 3) -> str:
    parts = []
    for e in err.errors()[:n]:
        loc = ".".join(str(p) for p in e["loc"]) or "(message)"
        parts.append(f"{loc}: {e['msg']}")
    more = len(err.errors()) - n
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


class Admission:
    """Validates payloads for one robot's setpoint and cmd keys."""

    def __init__(self, setpoints: SetpointsConfig, limits: LimitsConfig) -> None:
        self.cfg = setpoints
        self.limits = limits
        self._buckets: dict[str, TokenBucket] = {}
        self.accepted = 0
        self.rejected = 0
        self.rate_limited = 0

    def _bucket(self, key: str) -> TokenBucket:
        b = self._buckets.get(key)
        if b is None:
            b = self._buckets[key] = TokenBucket(self.cfg.rate_limit_hz, self.cfg.rate_burst)
        return b

    def _reject(self, key: str, reason: str, payload: bytes, rate_limited: bool = False) -> Rejection:
        self.rejected += 1
        if rate_limited:
            self.rate_limited += 1
            return Rejection(key, reason, len(payload), rate_limited)
        return Rejection(key, reason, len(payload), rate_limited, _seq_of(payload[: self.cfg.max_payload_bytes]))

    def _pre(self, key: str, payload: bytes, now: float, exempt: bool) -> Rejection | None:
        size = len(payload)
        if not exempt and not self._bucket(key).take(now):
            return self._reject(key, f"rate limit of {self.cfg.rate_limit_hz:g}/s exceeded", payload, rate_limited=True)
        if size > self.cfg.max_payload_bytes:
            return self._reject(key, f"payload of {size} bytes exceeds {self.cfg.max_payload_bytes}", payload[:0])
        return None

    def command(self, key: str, payload: bytes, now: float) -> Command | Rejection:
        """A command, or why not. estop is never rate-limited."""
        exempt = b'"estop"' in payload[:256]
        pre = self._pre(key, payload, now, exempt)
        if pre is not None:
            return pre
        try:
            cmd = Command.model_validate_json(payload)
        except ValidationError as err:
            return self._reject(key, f"invalid command: {_first_errors(err)}", payload)
        if (cmd.command == "controller") != (cmd.controller is not None):
            return self._reject(key, "'controller' is given with, and only with, command = controller", payload)
        self.accepted += 1
        return cmd

    def setpoint(self, key: str, payload: bytes, now: float) -> Setpoint | Rejection:
        """A setpoint, or why not."""
        pre = self._pre(key, payload, now, exempt=False)
        if pre is not None:
            return pre
        try:
            sp = Setpoint.model_validate_json(payload)
        except ValidationError as err:
            return self._reject(key, f"invalid setpoint: {_first_errors(err)}", payload)
        problem = self.check_limits(sp)
        if problem is not None:
            return self._reject(key, problem, payload)
        self.accepted += 1
        return sp

    def _inside(self, p: tuple[float, float, float] | np.ndarray, what: str) -> str | None:
        lo, hi = self.limits.workspace_min, self.limits.workspace_max
        for axis, v, a, b in zip("xyz", p, lo, hi, strict=True):
            if not a <= float(v) <= b:
                return f"{what}: {axis} = {float(v):g} m is outside the workspace [{a:g}, {b:g}]"
        return None

    def check_limits(self, sp: Setpoint) -> str | None:
        """Workspace, speed and acceleration limits of the configuration; the reason or None."""
        t = sp.target
        lim = self.limits
        if isinstance(t, CircleSetpoint):
            cx, cy = t.center
            for name, p in (
                ("circle +x", (cx + t.radius, cy, t.height)),
                ("circle -x", (cx - t.radius, cy, t.height)),
                ("circle +y", (cx, cy + t.radius, t.height)),
                ("circle -y", (cx, cy - t.radius, t.height)),
            ):
                if (why := self._inside(p, name)) is not None:
                    return why
            speed = 2.0 * math.pi * t.radius * t.laps / t.duration
            if speed > lim.max_speed:
                return f"circle speed {speed:.3g} m/s exceeds {lim.max_speed:g} m/s"
            if speed * speed / t.radius > lim.max_accel:
                return f"circle acceleration {speed * speed / t.radius:.3g} m/s^2 exceeds {lim.max_accel:g} m/s^2"
        elif isinstance(t, PoseSetpoint):
            if (why := self._inside(t.position, "pose")) is not None:
                return why
            if t.speed > lim.max_speed:
                return f"pose speed {t.speed:g} m/s exceeds {lim.max_speed:g} m/s"
        elif isinstance(t, WaypointsSetpoint):
            if len(t.points) > self.cfg.max_waypoints:
                return f"{len(t.points)} waypoints exceed {self.cfg.max_waypoints}"
            times = [w.t for w in t.points]
            if any(b <= a for a, b in itertools.pairwise(times)):
                return "waypoint times must increase strictly"
            pts = np.array([w.position for w in t.points])
            for i, p in enumerate(pts):
                if (why := self._inside(p, f"waypoint {i}")) is not None:
                    return why
            if len(pts) > 1:
                dt = np.diff(times)
                v = np.diff(pts, axis=0) / dt[:, None]
                speed = np.linalg.norm(v, axis=1)
                if speed.max() > lim.max_speed:
                    i = int(speed.argmax())
                    return f"waypoints {i}-{i + 1}: speed {speed[i]:.3g} m/s exceeds {lim.max_speed:g} m/s"
                if len(pts) > 2:
                    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / (0.5 * (dt[1:] + dt[:-1]))
                    if acc.max() > lim.max_accel:
                        i = int(acc.argmax()) + 1
                        return f"waypoint {i}: acceleration {acc[i - 1]:.3g} m/s^2 exceeds {lim.max_accel:g} m/s^2"
        return None

    def trajectory(self, sp: Setpoint, chi_now: np.ndarray) -> Trajectory:
        """The control trajectory for an admitted setpoint, starting where the tool is now."""
        t = sp.target
        lim = self.limits
        traj: Trajectory
        if isinstance(t, HoldSetpoint):
            return Hold(chi_now)
        if isinstance(t, CircleSetpoint):
            traj = Circle(center=t.center, radius=t.radius, height=t.height, laps=t.laps, duration=t.duration)
        elif isinstance(t, PoseSetpoint):
            return PointToPoint(chi_now, np.asarray(t.position), v_max=t.speed, a_max=lim.max_accel)
        else:
            traj = Waypoints([w.t for w in t.points], [w.position for w in t.points])
        return with_approach(traj, chi_now, lim.approach_speed, lim.approach_accel, lim.approach_tolerance)
