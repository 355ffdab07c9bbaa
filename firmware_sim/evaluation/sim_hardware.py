"""The simulated youBot as a hardware component, in process: what the CAN hardware would report.

It implements youbot_hil's Hardware interface over the emulator's plant, the way the bus would
deliver it: at each read (a SYNC) the drives apply the velocities written in the last cycle (an
RPDO received before SYNC k is applied at SYNC k), the encoders are sampled and quantised to
increments, the pose sensor's sample gets its noise and its 10 um resolution; drives reach
Operation Enabled one cycle after they are asked to, and a quick stop takes effect at once.
Heartbeats are always fresh and no frame is ever lost: the bus itself is what the emulator
process adds. An arm joint driven into its position limit faults its drive with EMCY 0x8612, as
the emulator's drive node does (nodes/drive.py). Used by the offline runner, so its figures are
the daemon's cycle against the model.
"""

from __future__ import annotations

import numpy as np

from firmware_sim.world.kinematics import Array, YoubotKinematics
from firmware_sim.world.plant import Plant
from youbot_hil.evaluation.offline import SimClock
from youbot_hil.hardware.interface import BringUp, DriveCommand, Emergency, Feedback
from youbot_hil.protocol.canopen import EmcyCode, NmtState
from youbot_hil.protocol.cia402 import STATE_BITS, State
from youbot_hil.protocol.joint_space import JointSpace
from youbot_hil.protocol.youbot import ARM_NODE_IDS, DRIVE_TICKS_PER_RAD, N_DRIVES, NODE_ORDER


class SimulatedYoubot:
    """The plant behind the Hardware interface; physics integrated exactly from one read to the next."""

    def __init__(
        self,
        plant: Plant,
        clock: SimClock,
        period: float,
        pose_noise_m: float = 0.0,
        pose_resolution_m: float = 1e-5,
        seed: int = 0,
    ) -> None:
        self.plant = plant
        self.nominal = YoubotKinematics()  #: what an oracle of the nominal model believes
        self.clock = clock
        self.period = period
        self.pose_noise_m = pose_noise_m
        self.pose_resolution_m = pose_resolution_m
        self.rng = np.random.default_rng(seed)
        self.feedback = Feedback()
        self.js = JointSpace()
        self._tpr = np.asarray(DRIVE_TICKS_PER_RAD)
        self._pending = np.zeros(N_DRIVES)  # written this cycle, applied at the next SYNC
        self._enabled = False
        self._enable_asked = False
        self._t = clock.monotonic()
        self._angles = self._encoders()
        self._J_true = np.zeros((3, 8))
        self._J_nominal = np.zeros((3, 8))
        self.reads = 0
        self.limit_faults: list[int] = []  #: node IDs whose drive faulted at a position limit (EMCY 0x8612)

    # ------------------------------------------------------------------ evaluation only

    def true_jacobian(self) -> Array:
        """The world's Jacobian now (it changes with a link change)."""
        return self.plant.jacobian(self._J_true)

    def nominal_jacobian(self) -> Array:
        """The nominal model's Jacobian at the current state (what an oracle that keeps the model knows)."""
        st = self.plant.state
        return self.nominal.jacobian(st.base, st.angle[4:], self._J_nominal)

    # ------------------------------------------------------------------ Hardware

    def open(self) -> None:
        """Nothing to open."""

    def begin_bring_up(self) -> None:
        """Nothing to configure: every node is there."""

    def bring_up_result(self) -> BringUp | None:
        """Configured at once."""
        g = self.plant.kinematics.geometry  # what the drives' 0x607D hold, as the emulator commissions them
        return BringUp(True, "simulated", (), (tuple(g.lower), tuple(g.upper)))

    def cancel_bring_up(self) -> None:
        """Nothing runs."""

    def serve(self, until: float) -> None:
        """No bus to serve."""

    def read(self, deadline: float) -> Feedback:
        """SYNC: advance the world to now, apply the last command, sample encoders and pose."""
        now = self.clock.monotonic()
        fb = self.feedback
        fb.emergencies = []
        self.plant.advance(now - self._t)  # the targets were held since the last SYNC: exact (plant.py)
        if self._enabled and self.plant.at_limit.any():  # the drive's EMCY, as the bus emulator sends it
            for i in np.flatnonzero(self.plant.at_limit).tolist():
                nid = ARM_NODE_IDS[i]
                if nid not in self.limit_faults:
                    self.limit_faults.append(nid)
                    fb.emergencies.append(Emergency(nid, EmcyCode.POSITION_LIMIT, 0x81, now))
        self._t = now
        self.plant.target[...] = self._pending if self._enabled else 0.0
        self._enabled = self._enable_asked
        angles = self._encoders()
        np.subtract(angles, self._angles, out=self.js.drive_velocity)
        self._angles = angles
        self.js.omega_from_deltas(self.js.drive_velocity, self.period)
        fb.omega[...] = self.js.omega_measured
        fb.chi[...] = self._pose()
        fb.t_sync = now
        fb.complete = fb.pose_fresh = fb.paired = True
        fb.latency_s = 0.0
        st = self.plant.state
        fb.q[:3] = st.base
        fb.q[3:] = angles[4:]
        state = State.OPERATION_ENABLED if self._enabled else State.SWITCHED_ON
        fb.drive_state[:] = [state] * N_DRIVES
        for nid in self.limit_faults:
            fb.drive_state[4 + ARM_NODE_IDS.index(nid)] = State.FAULT
        fb.statusword[:] = [STATE_BITS[s] for s in fb.drive_state if s is not None]
        fb.enabled, fb.stopped = self._enabled, not self._enabled
        fb.received[:] = [True] * len(NODE_ORDER)
        fb.heartbeat_t[:] = [now] * len(NODE_ORDER)
        fb.nmt_state[:] = [NmtState.OPERATIONAL] * len(NODE_ORDER)
        self.reads += 1
        return fb

    def write(self, command: DriveCommand, omega: Array) -> None:
        """The next SYNC's velocities: omega's while enabled, else zero; ENABLE takes one cycle."""
        self._enable_asked = command is DriveCommand.ENABLE
        if command is not DriveCommand.ENABLE:
            self._enabled = False  # a quick stop or a disable acts at once
        if command is DriveCommand.ENABLE and self._enabled and np.all(np.isfinite(omega)):
            self._pending[...] = self.js.drives_from_omega(omega)
        else:
            self._pending[...] = 0.0

    def shutdown(self) -> None:
        """Stop the drives."""
        self._enabled = self._enable_asked = False
        self.plant.target[...] = 0.0

    def close(self) -> None:
        """Nothing to close."""

    def frame_counts(self) -> tuple[int, int]:
        """No frames: 20 per read in, 10 out, as the bus would carry them."""
        return 20 * self.reads, 10 * self.reads

    def missed_frames(self) -> dict[int, int]:
        """None missed."""
        return dict.fromkeys(NODE_ORDER, 0)

    def lost_frames(self) -> dict[int, int]:
        """None lost."""
        return dict.fromkeys(NODE_ORDER, 0)

    # ------------------------------------------------------------------ sensors

    def _encoders(self) -> Array:
        angles: Array = np.round(self.plant.state.angle * self._tpr) / self._tpr
        return angles

    def _pose(self) -> Array:
        chi = self.plant.chi()
        if self.pose_noise_m > 0.0:
            chi = chi + self.rng.normal(0.0, self.pose_noise_m, 3)
        q = self.pose_resolution_m
        out: Array = np.round(chi / q) * q
        return out
