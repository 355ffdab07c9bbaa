"""youbot-hil: model-free control of a KUKA youBot end effector over CANopen.

The controller (``youbot_hil.control``) learns the robot's 3x8 Jacobian online with a Strong
Tracking Kalman Filter and drives the end effector with a FREN-adapted sliding-mode controller.
The rest of the package deploys it: CAN driver, loop manager, Zenoh, MCAP, tools.
"""

__version__ = "0.1.0"
