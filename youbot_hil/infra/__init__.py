"""What every process of the system stands on: config files, logs, the CAN bus and Zenoh session
openers, the monotonic clock, systemd notification and /proc readings.

Shared by the daemon, the recorder, the tools and the emulator; nothing here knows about
control, CANopen state or the loop.
"""
