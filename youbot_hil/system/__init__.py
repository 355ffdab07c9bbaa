"""The processes of a robot PC: the controller daemon (``youbot-hil run``) and the Zenoh router.

``config`` is the daemon's whole configuration file (the sections of every part, and the checks
across them), ``daemon`` puts hardware, manager and transport together into one process.
"""
