"""Zenoh transport: sessions from config, the key space, inbound admission, outbound telemetry."""
