"""The emulator as an evaluation harness: the daemon's own loop against the simulated youBot, in process.

``sim_hardware`` puts the plant behind youbot_hil's Hardware interface; ``offline`` runs the
paper's circle (and its variants) through youbot_hil.evaluation.offline with it. This is the one
place where the controller and the model meet, and only for evaluation: youbot_hil never imports it.
"""
