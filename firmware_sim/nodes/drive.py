"""One simulated youBot joint drive: a CiA 402 slave in cyclic synchronous velocity (mode 9).

It couples the CANopen side (controlword, target velocity in increments/s, statusword,
position and velocity actual in increments) to one joint of the plant. In Operation Enabled
and mode 9 it commands the plant to the target velocity (clamped to its limit, which raises
the statusword's internal-limit bit); on quick stop or a fault it ramps down at its
quick-stop deceleration; otherwise it holds the joint. It raises emergencies as a real drive
does: arm joint at a position limit (its software position limits, 0x607D, are the joint's, as
commissioned), encoder fault (a stuck encoder under motion), injected
following error or over-current, and heartbeat loss of its master (reaction set by 0x6007).
"""

from __future__ import annotations

import math
from pathlib import Path

from canopen import SdoAbortedError

from firmware_sim.nodes.power_drive import PowerDriveSystem
from firmware_sim.nodes.slave import SlaveNode
from firmware_sim.world.plant import Plant
from youbot_hil.protocol.canopen import SDO_ABORT_RANGE, EmcyCode, SendOnlyNetwork
from youbot_hil.protocol.cia402 import State
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, DRIVE_TICKS_PER_RAD, WHEEL_NODE_IDS

MODE_CSV = 9
INT32 = 1 << 32
ERR_REG_GENERIC = 0x01
ERR_REG_CURRENT = 0x02
ERR_REG_COMMUNICATION = 0x10
ERR_REG_MANUFACTURER = 0x80


def error_register_for(code: int) -> int:
    """The error register bit (0x1001, CiA 301) that an emergency error code's class sets."""
    if 0x2000 <= code < 0x3000:
        return ERR_REG_CURRENT
    if 0x3000 <= code < 0x4000:
        return 0x04  # voltage
    if 0x4000 <= code < 0x5000:
        return 0x08  # temperature
    if 0x8100 <= code < 0x8300:
        return ERR_REG_COMMUNICATION
    return ERR_REG_MANUFACTURER


def _wrap32(x: int) -> int:
    """An encoder count as the int32 the drive reports (wraps around)."""
    return (x + (1 << 31)) % INT32 - (1 << 31)


class DriveNode(SlaveNode):
    """The CiA 402 drive of joint ``joint`` of the plant: its node id and encoder are the youBot's for that joint."""

    def __init__(
        self, joint: int, eds: Path, network: SendOnlyNetwork, plant: Plant, encoder_fault_delay_s: float
    ) -> None:
        super().__init__(DRIVE_NODE_IDS[joint], eds, network)
        self.plant = plant
        self.joint = joint
        self.tpr = DRIVE_TICKS_PER_RAD[joint]
        self.is_arm = joint >= len(WHEEL_NODE_IDS)
        self.vmax = plant.params.arm_vmax if self.is_arm else plant.params.wheel_vmax
        self.encoder_fault_delay_s = encoder_fault_delay_s
        self.pds = PowerDriveSystem()
        self.target_ticks = 0
        self.stuck_encoder = False
        self._stuck_count: int | None = None
        self._stuck_moving_since: float | None = None
        self._pos = 0
        self._vel = 0
        self._cur = 0
        self.faults_raised: list[int] = []
        readers = self.store.readers
        readers[(0x6041, 0)] = self._statusword
        readers[(0x6064, 0)] = lambda: self._pos
        readers[(0x606C, 0)] = lambda: self._vel
        readers[(0x6078, 0)] = lambda: self._cur
        readers[(0x6061, 0)] = lambda: self.mode
        readers[(0x603F, 0)] = lambda: self.pds.error_code
        readers[(0x1001, 0)] = self._error_register
        self.mode = 0
        self._err_reg = 0

    # ------------------------------------------------------------------ CANopen application

    def reset_application(self) -> None:
        """Reset node: power-on state of the drive."""
        self.pds = PowerDriveSystem()
        self.target_ticks = 0
        self.mode = 0
        self._err_reg = 0

    def boot(self, now: float, communication_only: bool = False) -> None:
        """Boot, then the drive's self-test passes: Switch On Disabled (transition 1)."""
        super().boot(now, communication_only)
        self._commission_position_limits()
        self.pds.quick_stop_option = self.store.get(0x605A)
        self.pds.initialised()
        self.sample(now)

    def _commission_position_limits(self) -> None:
        """An arm drive's software position limits (0x607D), as commissioned: the joint's limits."""
        if not self.is_arm or 0x607D not in self.store.object_dictionary:
            return
        g = self.plant.kinematics.geometry
        i = self.joint - 4
        for sub, limit in ((1, g.lower[i]), (2, g.upper[i])):
            var = self.store.variable(0x607D, sub)
            self.store.values[(0x607D, sub)] = bytes(var.encode_raw(round(limit * self.tpr)))

    def check_parameter(self, index: int, subindex: int, value: int) -> None:
        """Only mode 9 (and 0, no mode) is supported."""
        if index == 0x6060 and value not in (0, MODE_CSV):
            raise SdoAbortedError(SDO_ABORT_RANGE)

    def on_parameter(self, index: int, subindex: int) -> None:
        """SDO writes of process objects act like their RPDO counterparts."""
        if index == 0x6060:
            self.mode = self.store.get(0x6060)
        elif index == 0x605A:
            self.pds.quick_stop_option = self.store.get(0x605A)
        elif index in (0x6040, 0x60FF):
            self.on_mapped_write((index, 0), self.store.get(index))

    def on_mapped_write(self, key: tuple[int, int], value: int) -> None:
        """Controlword and target velocity, from an RPDO or an SDO."""
        if key == (0x6040, 0):
            was_fault = self.pds.state is State.FAULT
            self.pds.controlword(value)
            if was_fault and self.pds.state is not State.FAULT:
                self._err_reg = 0
                self.emcy(EmcyCode.ERROR_RESET, register=0)
        elif key == (0x60FF, 0):
            self.target_ticks = value
        elif key == (0x6060, 0):
            # 0x6060 is PDO-mappable in the EDS, so an RPDO may carry it as well as an SDO write; an
            # unsupported mode by RPDO (no abort possible) is ignored, the object keeps the mode.
            if value in (0, MODE_CSV):
                self.mode = value
            else:
                self.store.values[key] = self.store.variable(*key).encode_raw(self.mode)

    def sample(self, now: float) -> None:
        """Latch position, velocity and current at SYNC (what TPDOs and SDO reads report)."""
        angle = float(self.plant.state.angle[self.joint])
        vel = float(self.plant.state.velocity[self.joint])
        count = round(angle * self.tpr)
        if self.stuck_encoder:
            if self._stuck_count is None:
                self._stuck_count = count
            count = self._stuck_count
        self._pos = _wrap32(count)
        self._vel = 0 if self.stuck_encoder else _wrap32(round(vel * self.tpr))
        load = 1.0 + self.plant.payload_kg if self.is_arm else 1.0
        self._cur = min(32767, round(100 + 600 * load * abs(vel) / self.vmax))

    def _statusword(self) -> int:
        """The statusword of the power drive system of now (a reset of the node makes a new one)."""
        return self.pds.statusword()

    def _error_register(self) -> int:
        return self._err_reg

    def on_consumer_timeout(self, now: float) -> None:
        """The master's heartbeat stopped: react as 0x6007 (abort connection option code) says."""
        option = self.store.get(0x6007)
        if option == 1:
            self.raise_fault(EmcyCode.HEARTBEAT, ERR_REG_COMMUNICATION, now, emit=False)
        elif option == 2:
            self.pds.controlword(0)  # disable voltage
        elif option == 3:
            self.pds.quick_stop()
        self._err_reg |= ERR_REG_COMMUNICATION

    def raise_fault(self, code: int, register: int, now: float, emit: bool = True) -> None:
        """A drive fault: emergency message, fault reaction, then Fault."""
        if self.pds.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        self._err_reg |= register | ERR_REG_GENERIC
        if emit:
            self.emcy(code, register=self._err_reg)
        self.faults_raised.append(code)
        self.pds.fault(code)

    # ------------------------------------------------------------------ physics coupling

    def update(self, now: float) -> None:
        """Set this joint's plant target from the drive state; detect drive-side faults."""
        st = self.pds.state
        j = self.joint
        v = float(self.plant.state.velocity[j])
        if not self.alive:
            self.plant.target[j] = 0.0  # power lost: the brake holds the joint
            return
        if st is State.OPERATION_ENABLED and self.mode == MODE_CSV:
            target = self.target_ticks / self.tpr
            limited = abs(target) > self.vmax
            self.pds.internal_limit = limited
            self.plant.target[j] = math.copysign(self.vmax, target) if limited else target
            if self.is_arm and self.plant.at_limit[j - 4]:
                self.raise_fault(EmcyCode.POSITION_LIMIT, ERR_REG_MANUFACTURER, now)
            self._watch_encoder(now, v)
        elif self.pds.ramping_down:
            self.plant.target[j] = 0.0  # the plant's acceleration limit is the quick-stop ramp
            if abs(v) < 1e-3:
                self.pds.stopped()
        else:
            self.pds.internal_limit = False
            self.plant.target[j] = 0.0

    def _watch_encoder(self, now: float, v: float) -> None:
        """A stuck encoder under motion is detected by the drive after a short delay."""
        if not self.stuck_encoder or abs(v) < 0.01:
            self._stuck_moving_since = None
            return
        if self._stuck_moving_since is None:
            self._stuck_moving_since = now
        elif now - self._stuck_moving_since >= self.encoder_fault_delay_s:
            self.raise_fault(EmcyCode.ENCODER, ERR_REG_MANUFACTURER, now)

    def set_stuck_encoder(self, stuck: bool) -> None:
        """Fault injection: the encoder stops counting."""
        self.stuck_encoder = stuck
        if not stuck:
            self._stuck_count = None
            self._stuck_moving_since = None
