"""Admission of inbound setpoints and commands: nothing reaches the loop unvalidated.

A payload passes, in this order: the size cap, the per-key rate limit (a token bucket), the one
decoding path of protocol.inbound (bounded JSON, no duplicate keys, strict types, known fields
only, finite numbers), then the configured limits (every point inside the workspace box, speed
and acceleration). The outcome is the model, or a Rejection with the reason the daemon publishes
as an event. Only an estop is exempt from the rate limit, and only a payload that decodes as
exactly one estop: the command is classified after parsing, never by looking for a word in it.
Pure: no Zenoh, no clock of its own (``now`` is passed in).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import Field

from youbot_hil.control.tracking import LimitsConfig
from youbot_hil.infra.config_files import Section
from youbot_hil.protocol.inbound import Rejection, decode, quoted_key
from youbot_hil.protocol.messages import CircleSetpoint, Command, PoseSetpoint, Setpoint, WaypointsSetpoint

ESTOP_MAX_BYTES = 256  #: a command this small is parsed before the rate limit, to let an estop through


class SetpointsConfig(Section):
    """Admission of inbound setpoints and commands."""

    max_payload_bytes: int = Field(65_536, ge=256, le=16_777_216)
    rate_limit_hz: float = Field(50.0, gt=0.0, description="per key; excess messages are rejected")
    rate_burst: int = Field(10, ge=1, description="messages allowed at once before the rate limit applies")
    max_waypoints: int = Field(1000, ge=1, le=100_000)
    queue_capacity: int = Field(32, ge=1, le=4096, description="ring channel size per key")
    max_per_cycle: int = Field(
        8, ge=1, le=4096, description="messages handled per key and cycle; the rest are dropped and counted"
    )
    stream_timeout_s: float | None = Field(
        None, gt=0.0, description="hold once no setpoint arrived for this long (None: keep the last one)"
    )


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


class Admission:
    """Validates payloads for one robot's setpoint and cmd keys."""

    def __init__(self, setpoints: SetpointsConfig, limits: LimitsConfig) -> None:
        self.cfg = setpoints
        self.limits = limits
        self._buckets: dict[str, TokenBucket] = {}
        self.accepted = 0
        self.rejected = 0
        self.rate_limited = 0

    def _limited(self, key: str, now: float) -> bool:
        b = self._buckets.get(key)
        if b is None:
            if len(self._buckets) >= 64:  # keys are the daemon's own few; never grow with a sender's
                self._buckets.clear()
            b = self._buckets[key] = TokenBucket(self.cfg.rate_limit_hz, self.cfg.rate_burst)
        return not b.take(now)

    def _reject(self, r: Rejection) -> Rejection:
        self.rejected += 1
        self.rate_limited += r.rate_limited
        return r

    def oversized(self, key: str, size: int) -> Rejection:
        """A payload over the size cap (refused before it is copied or parsed)."""
        limit = self.cfg.max_payload_bytes
        return self._reject(Rejection(quoted_key(key), f"payload of {size} bytes exceeds {limit}", size))

    def _too_big(self, key: str, payload: bytes) -> Rejection | None:
        return self.oversized(key, len(payload)) if len(payload) > self.cfg.max_payload_bytes else None

    def _rate(self, key: str, payload: bytes) -> Rejection:
        return self._reject(
            Rejection(quoted_key(key), f"rate limit of {self.cfg.rate_limit_hz:g}/s exceeded", len(payload), True)
        )

    def command(self, key: str, payload: bytes, now: float) -> Command | Rejection:
        """A command, or why not. Only a payload that decodes as one estop skips the rate limit."""
        if (big := self._too_big(key, payload)) is not None:
            return big
        got: Command | Rejection | None = None
        if len(payload) <= ESTOP_MAX_BYTES:
            got = decode(Command, key, payload, self.cfg.max_payload_bytes)
            if isinstance(got, Command) and got.command == "estop":
                self.accepted += 1
                return got
        if self._limited(key, now):
            return self._rate(key, payload)
        if got is None:
            got = decode(Command, key, payload, self.cfg.max_payload_bytes)
        if isinstance(got, Rejection):
            return self._reject(got)
        if (got.command == "controller") != (got.controller is not None):
            return self._reject(
                Rejection(
                    quoted_key(key),
                    "'controller' is given with, and only with, command = controller",
                    len(payload),
                    seq=got.seq,
                )
            )
        self.accepted += 1
        return got

    def setpoint(self, key: str, payload: bytes, now: float) -> Setpoint | Rejection:
        """A setpoint, or why not."""
        if (big := self._too_big(key, payload)) is not None:
            return big
        if self._limited(key, now):
            return self._rate(key, payload)
        sp = decode(Setpoint, key, payload, self.cfg.max_payload_bytes)
        if isinstance(sp, Rejection):
            return self._reject(sp)
        problem = self.check_limits(sp)
        if problem is not None:
            return self._reject(Rejection(quoted_key(key), problem, len(payload), seq=sp.seq))
        self.accepted += 1
        return sp

    def unknown(self, key: str, payload_size: int) -> Rejection:
        """A message on a key below setpoint/ or cmd/: never a setpoint or a command."""
        return self._reject(Rejection(quoted_key(key), "unknown key (expected …/setpoint or …/cmd)", payload_size))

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
