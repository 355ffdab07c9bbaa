"""What both sides of the robot's bus and Zenoh network share, as pure definitions.

The standards' numbers (CiA 301 in ``canopen``, CiA 402 in ``cia402``), the PDO plan and its
codecs (``pdo``), the youBot's drive-level numbers and mecanum kinematics (``youbot``,
``mecanum``, ``joint_space``), the wire messages and their key space (``messages``, ``keys``),
the fast telemetry encoders (``telemetry``), the one decoding path for inbound payloads
(``inbound``) and the bus time of CAN frames (``bus_time``). No I/O, no state machines of the
master: the only part of youbot_hil the emulator (firmware_sim) may import.
"""
