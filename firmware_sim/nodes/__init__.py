"""The youBot's CANopen devices as the emulator implements them: nine CiA 402 drives and a pose sensor.

``slave`` is what every CANopen device does (NMT, heartbeat producer and consumer, SDO server,
PDOs on SYNC, EMCY) over an ``object_store`` built from the node's EDS and PDO codecs compiled by
``pdo_map``; ``drive`` and ``pose_sensor`` add the application, ``power_drive`` is the drive's
CiA 402 state machine.
"""
