"""The emulator's CAN bus: a socketcand-protocol hub where the kernel has no CAN, and the bus's time.

``hub`` serves the bus on loopback TCP (``socketcand`` is the protocol's codec, ``hub_bus`` the
in-process participant the emulator's nodes use), ``attach`` gives the nodes their bus whatever
the configuration names, ``load`` counts the bits of every frame for the reported bus load.
"""
