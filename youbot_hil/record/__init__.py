"""MCAP recordings: the recorder process, and the tools that read what it wrote.

``recorder`` (``youbot-hil record``) writes every Zenoh message under a robot's prefix and every
raw CAN frame into chunked MCAP files (``sink``) that survive a crash, through its loop
(``recorder_loop``), the channels a message goes on (``channel_writer``, shared with the live
view) and its options (``record_options``); ``reader`` reads the files back finished or not, for
``recover``, ``inspect``, ``history`` (plot), ``replay`` and ``export``. ``schemas`` says what each
channel carries.
"""
