"""Open the CAN bus a config names; the only place that knows which transport it is.

``socketcan:CHANNEL`` (vcan0 on a bench, can0 on a robot), ``socketcand://HOST:PORT`` (the
emulator's hub where the kernel has no CAN) or ``virtual:NAME`` (python-can's in-process bus,
for tests). Everything else in the project sees a can.BusABC.

A socketcand bus is opened with the project's own python-can interface ``youbot_hub``
(infra/hubcan.py, registered through python-can's ``can.interface`` entry point): one TCP write per
batch of frames, one read per burst. ``socketcand://HOST:PORT?client=python-can`` opens python-can's
own ``socketcand`` client instead, ``?nodelay=0`` leaves Nagle's algorithm on (both for the bus-path
bench). :func:`send_batch` sends a cycle's frames in one write where the bus can, one by one elsewhere;
:func:`batch_receiver` takes every frame of one read where the bus can, one frame per call elsewhere.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal
from urllib.parse import parse_qs, urlsplit

import can
from pydantic import Field, field_validator

from youbot_hil.infra.config_files import Section

Kind = Literal["socketcan", "socketcand", "virtual"]
Client = Literal["youbot_hub", "python-can"]


@dataclass(frozen=True)
class BusSpec:
    """A parsed bus specification."""

    kind: Kind
    channel: str = ""
    host: str = ""
    port: int = 0
    client: Client = "youbot_hub"  #: socketcand only: which python-can interface connects
    nodelay: bool = True  #: socketcand only: TCP_NODELAY on the client's socket

    def __str__(self) -> str:
        if self.kind == "socketcand":
            opts = [] if self.client == "youbot_hub" else [f"client={self.client}"]
            opts += [] if self.nodelay else ["nodelay=0"]
            return f"socketcand://{self.host}:{self.port}" + (f"?{'&'.join(opts)}" if opts else "")
        return f"{self.kind}:{self.channel}"


def parse_bus_spec(spec: str) -> BusSpec:
    """``socketcan:vcan0`` / ``socketcand://127.0.0.1:29536`` / ``virtual:name``; ValueError otherwise."""
    if spec.startswith("socketcand://"):
        u = urlsplit(spec)
        if not u.hostname or u.port is None or u.path:
            raise ValueError(f"{spec!r}: expected socketcand://HOST:PORT")
        q = {k: v[-1] for k, v in parse_qs(u.query, keep_blank_values=True, strict_parsing=bool(u.query)).items()}
        client = q.pop("client", "youbot_hub")
        nodelay = q.pop("nodelay", "1")
        if client not in ("youbot_hub", "python-can") or nodelay not in ("0", "1") or q:
            raise ValueError(f"{spec!r}: options are client=youbot_hub|python-can and nodelay=0|1")
        return BusSpec("socketcand", host=u.hostname, port=u.port, client=client, nodelay=nodelay == "1")  # type: ignore[arg-type]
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
        # any channel name joins the hub's one bus
        if s.client == "youbot_hub":
            return can.Bus(
                interface="youbot_hub",
                host=s.host,
                port=s.port,
                channel="can0",
                nodelay=s.nodelay,
                connect_timeout=connect_timeout_s,
            )
        # python-can's client retries a refused connection for 10 s; one probe fails fast instead
        with socket.create_connection((s.host, s.port), timeout=connect_timeout_s):
            pass
        # tcp_tune sets TCP_NODELAY for latency
        return can.Bus(interface="socketcand", host=s.host, port=s.port, channel="can0", tcp_tune=s.nodelay)
    return can.Bus(interface="virtual", channel=s.channel, receive_own_messages=False)


def send_batch(bus: can.BusABC, msgs: Sequence[can.Message]) -> None:
    """Send msgs in order: in one write on a bus that can batch (the hub's), else one by one."""
    batch = getattr(bus, "send_batch", None)
    if batch is not None:
        batch(msgs)
        return
    send = bus.send
    for m in msgs:
        send(m)


BatchReceiver = Callable[[float], "Sequence[can.Message]"]


def batch_receiver(bus: can.BusABC) -> BatchReceiver:
    """A function of a timeout (s) giving the frames received within it, in order (empty: none came).

    On a bus that can hand over a whole read (the hub's ``recv_batch``) every frame of one read; on any
    other (SocketCAN, virtual) what one ``recv`` gives, as one frame at a time always did. Chosen once,
    when the bus is opened, so that the receive loop asks no question per frame.
    """
    batch: BatchReceiver | None = getattr(bus, "recv_batch", None)
    if batch is not None:
        return batch
    recv = bus.recv

    def one(timeout: float) -> Sequence[can.Message]:
        msg = recv(timeout)
        return () if msg is None else (msg,)

    return one
