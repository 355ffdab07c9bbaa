"""How the emulator gets its bus: SocketCAN and virtual buses are opened like the daemon's;
for ``socketcand://HOST:PORT`` the emulator *is* the bus, so it serves the hub and attaches
its nodes to it in-process. Either way the nodes see one can.BusABC.
"""

from __future__ import annotations

from collections.abc import Callable

import can

from firmware_sim.bus.hub import SocketcandHub
from firmware_sim.config import EmulatorConfig
from youbot_hil.infra.canbus import open_bus, parse_bus_spec


def serve_bus(
    spec: str, handshake_quiet_s: float = 0.1, flush_in_sender: bool = True, io_thread: bool = True
) -> tuple[can.BusABC, Callable[[], None], SocketcandHub | None]:
    """(bus for the nodes, a function that closes everything, the hub if one was started).

    ``io_thread`` False: the hub's I/O runs in the nodes' bus's ``recv`` (SocketcandHub), so the
    caller must keep receiving from it, and clients can connect only once it does."""
    s = parse_bus_spec(spec)
    if s.kind != "socketcand":
        bus = open_bus(s)
        return bus, bus.shutdown, None
    hub = SocketcandHub(
        s.host, s.port, handshake_quiet_s=handshake_quiet_s, flush_in_sender=flush_in_sender, io_thread=io_thread
    )
    hub.start()
    bus = hub.attach("emulator")

    def close() -> None:
        bus.shutdown()
        hub.stop()

    return bus, close, hub


def serve_emulator_bus(cfg: EmulatorConfig) -> tuple[can.BusABC, Callable[[], None], SocketcandHub | None]:
    """serve_bus as the emulator's config says (``firmware-sim`` and its bench child)."""
    return serve_bus(cfg.can.bus, cfg.handshake_quiet_s, cfg.hub_flush == "sender", cfg.hub_io == "thread")
