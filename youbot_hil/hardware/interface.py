"""The seam between the manager and the robot: what a hardware component offers, in SI units.

As in ros2_control, a hardware component has lifecycle hooks (``open``, a bring-up that runs
while the loop keeps serving the bus, ``shutdown``) and one ``read`` and one ``write`` per
cycle over SI state and command interfaces: the end-effector position and the joint-space
velocity measured over the last period in, the 8 joint-space velocities (and what the drives
should do) out. Controlwords, increments, COB-IDs and SYNC pairing stay behind it. The CAN
driver (``youbot_can``) is one implementation; the emulator's in-process simulated youBot is
another, under the same manager.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from youbot_hil.protocol.cia402 import State as DriveState
from youbot_hil.protocol.mecanum import Array
from youbot_hil.protocol.youbot import N_DRIVES, NODE_ORDER


class HardwareError(Exception):
    """The hardware failed; ``reason`` is what the supervisor reports, ``transient`` if it may pass."""

    def __init__(self, reason: str, transient: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.transient = transient


class DriveCommand(enum.Enum):
    """What the drives are to do this cycle (the hardware walks each drive's state machine there)."""

    HOLD = "hold"  #: switched on, zero velocity (inactive)
    STOP = "stop"  #: quick stop until every drive has stopped, then hold (estop)
    ENABLE = "enable"  #: operation enabled, following the commanded velocities (active)
    FAULT_STOP = "fault_stop"  #: quick stop, and stay there (fault)


@dataclass(frozen=True)
class Emergency:
    """An emergency message (EMCY) as the master saw it."""

    node_id: int
    code: int
    register: int
    t: float


@dataclass(frozen=True)
class NodeIdentity:
    """What a node said about itself at bring-up (0x1000, 0x1008, 0x1018)."""

    node_id: int
    device_type: int
    name: str
    vendor: int
    product: int
    revision: int
    serial: int


@dataclass(frozen=True)
class BringUp:
    """How a bring-up ended: ok with the nodes' identities, or the reason it failed."""

    ok: bool
    reason: str
    identities: tuple[NodeIdentity, ...] = ()
    #: the arm joints' position limits (rad, lower and upper) the drives hold (0x607D), if they all do
    joint_limits: tuple[tuple[float, ...], tuple[float, ...]] | None = None


@dataclass
class Feedback:
    """One cycle's feedback in SI units; the hardware updates one instance in place at every read."""

    t_sync: float = 0.0  #: monotonic time the cycle's sample was taken (the SYNC) (s)
    complete: bool = False  #: every frame of this cycle arrived by the feedback deadline
    latency_s: float = 0.0  #: sample to the cycle's last feedback frame (0 when incomplete)
    chi: Array = field(default_factory=lambda: np.zeros(3))  #: the last fresh end-effector position, world frame (m)
    pose_fresh: bool = False  #: the pose sample arrived, is valid and is new this cycle
    paired: bool = True  #: a fresh pose that answers the SYNC as the last fresh one did (same counter lag)
    omega: Array = field(default_factory=lambda: np.zeros(8))  #: joint-space velocity over the last period
    q: Array = field(default_factory=lambda: np.zeros(8))  #: base odometry x, y, phi, then arm joints (rad)
    enabled: bool = False  #: every drive in Operation Enabled
    stopped: bool = True  #: no drive enabled or ramping down (a quick stop is over)
    drive_state: list[DriveState | None] = field(default_factory=lambda: [None] * N_DRIVES)
    statusword: list[int] = field(default_factory=lambda: [0] * N_DRIVES)
    received: list[bool] = field(default_factory=lambda: [False] * len(NODE_ORDER))  #: per node, NODE_ORDER
    heartbeat_t: list[float] = field(default_factory=lambda: [-math.inf] * len(NODE_ORDER))  #: last heartbeat
    nmt_state: list[int] = field(default_factory=lambda: [-1] * len(NODE_ORDER))  #: its NMT state (-1: none yet)
    emergencies: list[Emergency] = field(default_factory=list)  #: EMCY since the last read
    tx_error_cycles: int = 0  #: cycles in a row with a send error that may pass (queue full)


class Hardware(Protocol):
    """What the manager needs of a hardware component."""

    feedback: Feedback

    def open(self) -> None:
        """Open (or reopen) the connection to the robot; HardwareError if it cannot be."""

    def begin_bring_up(self) -> None:
        """Start configuring the robot (NMT, SDO, PDO mapping); it runs while ``serve`` is called."""

    def bring_up_result(self) -> BringUp | None:
        """How the bring-up ended, once it has (None while it runs)."""

    def cancel_bring_up(self) -> None:
        """Stop a bring-up that runs, and wait for it."""

    def serve(self, until: float) -> None:
        """Between cycles: what the bus needs until ``until`` (the bring-up's SDO answers); may return at once."""

    def read(self, deadline: float) -> Feedback:
        """Sample the robot and collect this cycle's feedback, until it is complete or ``deadline``."""

    def write(self, command: DriveCommand, omega: Array) -> None:
        """The drives' command for the next sample: what they do, and (ENABLE) the 8 velocities."""

    def shutdown(self) -> None:
        """Leave the robot safe: quick stop (bounded in time), power stage off, network stopped."""

    def close(self) -> None:
        """Release the connection."""

    def frame_counts(self) -> tuple[int, int]:
        """Frames received and sent since start."""

    def missed_frames(self) -> dict[int, int]:
        """Per node: cycles whose feedback missed the deadline."""

    def lost_frames(self) -> dict[int, int]:
        """Per node: feedback frames that never came."""
