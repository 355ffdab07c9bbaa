"""From an accepted setpoint to chi_d(t), and the timeline of one activation: probe, track, hold.

``trajectory`` turns a setpoint into a control trajectory that starts where the tool is (a
speed-limited approach first when the trajectory starts elsewhere). ``Tracker`` runs each cycle of
an activation: the controller probes for J_hat(0) with chi_d = chi, then follows the trajectory
(a setpoint offered while probing starts when tracking does; none: hold where the tool is), holds
with zero velocity while the pose is stale, and decides which cycles give the estimator a sample
(the gap rules below). Pure: the manager passes in the feedback and the time its sample was
taken (the SYNC), which is the time chi_d is sampled at.

Gap rules: the control law runs on every cycle with a fresh pose (e(k) needs only chi(k)); the
estimator gets a sample only when this cycle's and the previous cycle's drive feedback are
complete and the pose pairs with the SYNCs as before (otherwise Delta chi and the encoder deltas
do not span the same period: a drive frame lost at k makes its delta 0 at k and two periods at
k + 1). After skipped periods, a stale pose, an unpaired pose or a hold, the first good cycle only
restarts the difference (it gives chi(k-1), and the law's Delta e starts again), the next one is a
sample again. A cycle without a fresh pose keeps the last command.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from youbot_hil.control.controller import Phase, TaskSpaceController
from youbot_hil.control.estimator import M_TASK, N_JOINT, Array
from youbot_hil.control.trajectory import Circle, Hold, PointToPoint, Sequenced, Trajectory, Waypoints, with_approach
from youbot_hil.protocol.messages import CircleSetpoint, HoldSetpoint, PoseSetpoint, Setpoint

Vec3 = tuple[float, float, float]


class LimitsConfig(BaseModel):
    """Where setpoints may go and how fast; checked before any setpoint is used."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    workspace_min: Vec3 = (-5.0, -5.0, 0.05)
    workspace_max: Vec3 = (5.0, 5.0, 0.9)
    max_speed: float = Field(0.5, gt=0.0, le=5.0, description="m/s along any setpoint trajectory")
    max_accel: float = Field(2.0, gt=0.0, le=50.0, description="m/s^2 along any setpoint trajectory")
    approach_speed: float = Field(0.15, gt=0.0, le=5.0, description="m/s of the approach to a trajectory's start")
    approach_accel: float = Field(0.5, gt=0.0, le=50.0)
    approach_tolerance: float = Field(0.01, ge=0.0, description="no approach when the start is this close (m)")

    @model_validator(mode="after")
    def _box(self) -> LimitsConfig:
        if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max, strict=True)):
            raise ValueError("workspace_min must be below workspace_max on every axis")
        return self


def trajectory(sp: Setpoint, chi_now: Array, limits: LimitsConfig) -> Trajectory:
    """The control trajectory of an admitted setpoint, starting where the tool is now."""
    t = sp.target
    traj: Trajectory
    if isinstance(t, HoldSetpoint):
        return Hold(chi_now)
    if isinstance(t, CircleSetpoint):
        traj = Circle(center=t.center, radius=t.radius, height=t.height, laps=t.laps, duration=t.duration)
    elif isinstance(t, PoseSetpoint):
        return PointToPoint(chi_now, np.asarray(t.position), v_max=t.speed, a_max=limits.max_accel)
    else:
        traj = Waypoints([w.t for w in t.points], [w.position for w in t.points])
    return with_approach(traj, chi_now, limits.approach_speed, limits.approach_accel, limits.approach_tolerance)


@dataclass(frozen=True)
class Started:
    """A setpoint's trajectory began: how it is laid out (for the operator's event)."""

    seq: int
    kind: str
    approach_s: float
    duration_s: float


@dataclass(frozen=True)
class StreamStopped:
    """No setpoint came for stream_timeout_s: the trajectory was replaced by a hold."""


@dataclass(frozen=True)
class ProbeDone:
    """The start-up probe fitted J_hat(0): tracking begins (a pending setpoint starts now)."""

    cycles: int


@dataclass(frozen=True)
class Reprobe:
    """The consistency monitor found J_hat inconsistent for windows in a row: probing again, then holding."""

    reason: str


Note = Started | StreamStopped | ProbeDone | Reprobe


class Sensed(Protocol):
    """What the tracker reads of a cycle's feedback (the hardware's Feedback is one)."""

    t_sync: float  #: when chi and the encoders were sampled (the SYNC): the trajectory's clock
    chi: Array  #: the end effector's position, from the last fresh pose
    pose_fresh: bool  #: the pose is new this cycle
    complete: bool  #: every drive's feedback came
    paired: bool  #: the pose answers the SYNC as the last one did
    omega: Array  #: joint velocities over the last period (measured)
    q: Array  #: joint positions (odometry, arm joints), for the controller's limits


class Tracker:
    """One activation's timeline and the controller step of each of its cycles."""

    def __init__(self, limits: LimitsConfig, stream_timeout_s: float | None) -> None:
        self.limits = limits
        self.stream_timeout_s = stream_timeout_s
        self.phase = "idle"  #: idle, probing, tracking or holding (the telemetry's phase)
        self.traj: Trajectory | None = None
        self.seq = 0  #: seq of the setpoint behind the trajectory (0: none, holding)
        self.t0 = 0.0
        self.t = 0.0  #: time along the trajectory (s)
        self.chi_d = np.zeros(M_TASK)
        self.chi_d_dot = np.zeros(M_TASK)
        self.omega = np.zeros(N_JOINT)
        self._pending: Setpoint | None = None
        self._setpoint_at = 0.0
        self._gap = True
        self._was_complete = False  #: the last fresh cycle's drive feedback was complete
        self._probe_cycles = 0

    def stop(self) -> None:
        """The activation ended: nothing pending, nothing to follow, zero velocity."""
        self.traj = None
        self.seq = 0
        self._pending = None
        self.phase = "idle"
        self.omega[...] = 0.0

    def gap(self) -> None:
        """The next cycle does not follow the last one by one period (skipped periods, a new bus)."""
        self._gap = True

    def offer(self, sp: Setpoint, now: float, chi: Array, tracking: bool) -> Started | None:
        """A setpoint: followed from now when tracking, else kept until tracking begins."""
        self._setpoint_at = now
        if tracking:
            return self._start(sp, now, chi)
        self._pending = sp
        return None

    def _start(self, sp: Setpoint | None, now: float, chi: Array) -> Started | None:
        """Follow sp (None: hold here) from now. A hold while holding keeps its point: anchored anew
        at each measured chi, a stream of holds would walk the robot by the pose noise and the hold's
        own error (1.9 mm in 60 s of a hostile sender's accepted holds)."""
        if not (sp and isinstance(sp.target, HoldSetpoint) and isinstance(self.traj, Hold)):
            self.traj = trajectory(sp, chi.copy(), self.limits) if sp else Hold(chi)
        self.t0 = now
        self.seq = sp.seq if sp else 0
        self._pending = None
        if sp is None:
            return None
        approach = self.traj.first.duration if isinstance(self.traj, Sequenced) else 0.0
        return Started(sp.seq, sp.target.kind, approach, self.traj.duration)

    def cycle(self, ctrl: TaskSpaceController, fb: Sensed, hold: bool, notes: list[Note]) -> Array:
        """omega for this cycle of an active robot; notes gets what the operator should hear of.

        ``fb``: the cycle's feedback (see Sensed); ``hold``: the pose is stale, do not move.
        """
        now, chi = fb.t_sync, fb.chi
        if ctrl.phase is Phase.IDLE:
            ctrl.start()
            self._gap = True
        if hold:
            ctrl.hold()
            self._gap = True
            self.phase = "holding"
            self.omega[...] = 0.0
            return self.omega
        if not fb.pose_fresh:
            ctrl.mark_gap()  # keep the last command this cycle; a hold follows if it persists
            self._gap = True
            return self.omega
        if not fb.paired:
            self._gap = True
        if self._gap:  # no difference over a full period yet: the next cycle will have one
            self._gap = False
            ctrl.mark_gap()
        # a drive's lost frame leaves its delta at 0 now and spanning two periods next cycle: fb.omega
        # is not the motion over this period in either, so neither is a sample (the law still acts on chi)
        sample = fb.complete and self._was_complete
        self._was_complete = fb.complete
        if ctrl.phase is Phase.TRACKING:
            if self.phase == "probing":
                notes.append(ProbeDone(self._probe_cycles))
            if self.traj is None and (started := self._start(self._pending, now, chi)) is not None:
                notes.append(started)
            timeout = self.stream_timeout_s
            if (
                timeout is not None
                and self._setpoint_at
                and now - self._setpoint_at > timeout
                and not isinstance(self.traj, Hold)
            ):
                self.traj = Hold(self.chi_d.copy())
                self.seq = 0
                notes.append(StreamStopped())
            self.t = now - self.t0
            assert self.traj is not None
            self.traj.sample(self.t, self.chi_d, self.chi_d_dot)
            self.phase = "tracking"
        else:
            self.chi_d[...] = chi
            self.chi_d_dot[...] = 0.0
            self._probe_cycles = self._probe_cycles + 1 if self.phase == "probing" else 1
            self.phase = "probing"
        self.omega[...] = ctrl.step(chi, fb.omega, self.chi_d, self.chi_d_dot, fb.q, sample)
        if ctrl.reprobe_reason is not None:  # the trajectory is not resumed on a new estimate: hold here
            notes.append(Reprobe(ctrl.reprobe_reason))
            ctrl.reprobe_reason = None
            self.traj, self.seq, self.t0 = Hold(chi.copy()), 0, now
            self.phase = "probing"
        return self.omega
