"""The youBot's public drive-level numbers, as KUKA's youbot_driver configures them.

Only what a driver needs to talk to the drives in SI units: gear ratios, encoder resolution,
wheel geometry, speed limits, node IDs. The kinematic model of the arm is deliberately absent:
the controller is model-free, and the model lives in the emulator (firmware_sim.world.kinematics).
"""

from __future__ import annotations

import math

TICKS_PER_MOTOR_REV = 4000
ARM_GEAR_RATIOS = (156.0, 156.0, 100.0, 71.0, 71.0)  #: motor revolutions per joint revolution
WHEEL_GEAR_RATIO = 364.0 / 9405.0  #: wheel revolutions per motor revolution (youbot_driver's gearRatio)
WHEEL_RADIUS = 0.0475  #: m
LENGTH_FRONT_TO_REAR = 0.47  #: m, youbot_driver lengthBetweenFrontAndRearWheels
LENGTH_LEFT_TO_RIGHT = 0.30  #: m, youbot_driver lengthBetweenFrontWheels
ARM_SPEED_LIMIT = math.pi / 2.0  #: rad/s per arm joint
WHEEL_SPEED_LIMIT = 20.0  #: rad/s at a wheel (about 0.95 m/s rolling), the drives' velocity limit
#: arm joint position limits around the candle pose (rad): youbot_driver's joint limits, the drives'
#: software position limits (a drive raises EMCY 0x8612 past them), not a kinematic model
_D = math.pi / 180.0
ARM_JOINT_LOWER = (-169.0 * _D, -65.0 * _D, -151.0 * _D, -102.5 * _D, -167.5 * _D)
ARM_JOINT_UPPER = (169.0 * _D, 90.0 * _D, 146.0 * _D, 102.5 * _D, 167.5 * _D)
ARM_MOUNT = (0.143, 0.0, 0.046)  #: m, arm base in the base frame (youbot_description)

ARM_NAMES = ("arm_1", "arm_2", "arm_3", "arm_4", "arm_5")
WHEEL_NODE_IDS = (1, 2, 3, 4)  #: front-left, front-right, rear-left, rear-right (youbot_driver's order)
ARM_NODE_IDS = (5, 6, 7, 8, 9)
DRIVE_NODE_IDS = WHEEL_NODE_IDS + ARM_NODE_IDS
N_DRIVES = len(DRIVE_NODE_IDS)
POSE_NODE_ID = 0x20
NODE_ORDER = (*DRIVE_NODE_IDS, POSE_NODE_ID)  #: every node the master supervises, in one fixed order
MASTER_NODE_ID = 0x7F
OMEGA_NAMES = ("vx", "vy", "wz", *ARM_NAMES)  #: the controller's 8 inputs, in order


def arm_ticks_per_rad(gear: float) -> float:
    """Encoder increments per radian of an arm joint."""
    return TICKS_PER_MOTOR_REV * gear / (2.0 * math.pi)


def wheel_ticks_per_rad() -> float:
    """Encoder increments per radian of a wheel."""
    return TICKS_PER_MOTOR_REV / WHEEL_GEAR_RATIO / (2.0 * math.pi)


_W = wheel_ticks_per_rad()
_A = [arm_ticks_per_rad(g) for g in ARM_GEAR_RATIOS]
#: increments per rad of the 9 drives, wheels FL, FR, RL, RR then arm 1-5
DRIVE_TICKS_PER_RAD: tuple[float, float, float, float, float, float, float, float, float] = (
    _W,
    _W,
    _W,
    _W,
    _A[0],
    _A[1],
    _A[2],
    _A[3],
    _A[4],
)
