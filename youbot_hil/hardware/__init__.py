"""The hardware interface: the youBot as 8 joint-space velocities and SI feedback.

``youbot`` holds the drive-level numbers (gears, encoders, wheel geometry) a driver needs;
``base_kinematics`` and ``joint_space`` convert between the controller's 8 inputs and the 9
drives; ``bus`` opens the CAN bus from configuration; ``canopen_master`` and ``driver``
speak CANopen to the drives and the pose sensor.
"""
