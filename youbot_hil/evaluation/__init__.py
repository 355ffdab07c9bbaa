"""The harness around the product: evaluation and benchmarks, not part of the daemon.

``offline`` runs the daemon's own control loop on simulated time against a hardware component
it is given; ``analysis`` holds the metrics every report quotes; ``topology`` starts the system's
processes on one machine (the demo, the benchmarks, the tests); ``demo`` is ``youbot-hil demo``;
``fig4`` draws a figure like the paper's. The daemon imports none of it.
"""
