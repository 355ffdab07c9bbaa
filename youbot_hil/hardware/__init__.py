"""The hardware interface: the youBot as SI feedback in and 8 joint-space velocities out.

``interface`` is the seam the manager sees (Feedback, DriveCommand, the Hardware protocol);
``youbot_can`` implements it over CANopen: ``frames`` (SYNC, TPDOs, RPDOs, EMCY, heartbeats on a
python-can bus), ``drive_states`` (the master's side of CiA 402), ``canopen_master`` (bring-up by
NMT and SDO), ``odometry`` (the base pose from the wheel encoders). Above it nothing sees a
controlword, an increment or a COB-ID.
"""
