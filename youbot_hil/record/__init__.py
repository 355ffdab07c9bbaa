"""MCAP recordings: the recorder process, and the tools that read what it wrote.

``recorder`` (``youbot-hil record``) writes every Zenoh message under a robot's prefix and every
raw CAN frame into chunked MCAP files (``sink``) that survive a crash; ``reader`` reads them back
finished or not, for ``recover``, ``inspect``, ``history`` (plot), ``replay`` and ``export``.
``schemas`` says what each channel carries.
"""
