"""Remote tools: what an operator station uses to talk to daemons over Zenoh."""
