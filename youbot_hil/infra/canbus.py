"""Open the CAN bus a config names; the only place that knows which transport it is.

``socketcan:CHANNEL`` (vcan0 on a bench, can0 on a robot), ``socketcand://HOST:PORT`` (the
emulator's hub where the kernel has no CAN) or ``virtual:NAME`` (python-can's in-process bus,
for tests). Everything else in the project sees a can.BusABC.
"""

from __future__ import annotations

import logging
import socket
from dataclasses import dataclass
from typing import Literal
from urllib.parse import urlsplit

import can
from pydantic import Field, field_validator

from youbot_hil.infra.settings import Section

Kind = Literal["socketcan", "socketcand", "virtual"]


@dataclass(frozen=True)
class BusSpec:
    """A parsed bus specification."""

    kind: Kind
    channel: str = ""
    host: str = ""
    port: int = 0

    def __str__(self) -> str:
        if self.kind == "socketcand":
            return f"socketcand://{self.host}:{self.port}"
        return f"{self.kind}:{self.channel}"


def parse_bus_spec(spec: str) -> BusSpec:
    """``socketcan:vcan0`` / ``socketcand://127.0.0.1:29536`` / ``virtual:name``; ValueError otherwise."""
    if spec.startswith("socketcand://"):
        u = urlsplit(spec)
        if not u.hostname or u.port is None:
            raise ValueError(f"{spec!r}: expected socketcand://HOST:PORT")
        return BusSpec("socketcand", host=u.hostname, port=u.port)
    kind, sep, channel = spec.partition(":")
    if sep and channel and kind in ("socketcan", "virtual"):
        return BusSpec(kind, channel=channel)  # type: ignore[arg-type]
    raise ValueError(f"{spec!r}: expected socketcan:CHANNEL, socketcand://HOST:PORT or virtual:NAME")


class CanConfig(Section):
    """Where the CAN bus is; only this module looks inside ``bus``."""

    bus: str = Field(
        "socketcand://127.0.0.1:29536",
        description="socketcan:CHANNEL | socketcand://HOST:PORT | virtual:NAME",
    )
    bitrate: int = Field(1_000_000, ge=10_000, le=1_000_000, description="classical CAN bitrate, bit/s")
    ignore_bus_budget: bool = Field(
        False,
        description="allow a cycle rate above what the bitrate carries (only for buses without bit timing: "
        "the socketcand hub, vcan)",
    )

    @field_validator("bus")
    @classmethod
    def _bus(cls, v: str) -> str:
        parse_bus_spec(v)  # ValueError with the reason
        return v


def open_bus(spec: str | BusSpec, connect_timeout_s: float = 1.0) -> can.BusABC:
    """A python-can bus for the spec; can.CanError (or OSError) when it cannot be opened."""
    s = parse_bus_spec(spec) if isinstance(spec, str) else spec
    if s.kind == "socketcan":
        return can.Bus(interface="socketcan", channel=s.channel, receive_own_messages=False)
    if s.kind == "socketcand":
        # python-can's client warns whenever a frame spans two of its 1024-byte reads, which on
        # a busy stream is every few cycles: noise that also costs time
        logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)
        # python-can's client retries a refused connection for 10 s; one probe fails fast instead
        with socket.create_connection((s.host, s.port), timeout=connect_timeout_s):
            pass
        # any channel name joins the hub's one bus; tcp_tune sets TCP_NODELAY for latency
        return can.Bus(interface="socketcand", host=s.host, port=s.port, channel="can0", tcp_tune=True)
    return can.Bus(interface="virtual", channel=s.channel, receive_own_messages=False)
