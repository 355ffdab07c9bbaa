"""firmware_sim: a simulated KUKA youBot that serves a CAN bus.

It is the world the controller acts on: youBot kinematics and drive physics, nine CiA 402 drive
nodes and an end-effector pose sensor as CANopen slaves, a socketcand hub, fault injection.
"""

__version__ = "0.1.0"
