"""The manager: the fixed-rate loop, the lifecycle, supervision, and the daemon process around them."""
