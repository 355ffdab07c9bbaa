"""A Zenoh session built from a ZenohConfig: loopback by default, multicast scouting always off.

The daemon listens (peer mode) on its endpoints; tools and the recorder connect to it as
clients with no listener of their own. Optional user/password authentication (the listening
side reads a dictionary file, the connecting side a password file), TLS, and an access-control
block from a JSON5 file. The liveliness lease is short, so a frozen daemon's token goes away
within about a second. Every session caps the size of a message Zenoh reassembles
(``max_message_bytes``), so a sender cannot make it buffer megabytes before the payload is seen.
"""

from __future__ import annotations

import json
import re
import socket
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import Field, field_validator

from youbot_hil.infra.config_files import ConfigPath, Section

LEASE_MS = 1000
#: endpoint protocols of eclipse-zenoh, and those whose address is HOST:PORT
PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "vsock", "serial")
IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_RUST_SOURCE = re.compile(r"\s+at\s+/\S+\.rs:\d+\.?")


def check_endpoint(ep: str) -> str:
    """ep if it is a Zenoh endpoint this project can open; ValueError that says what is wrong."""
    proto, sep, rest = ep.partition("/")
    if not sep or proto not in PROTOCOLS:
        raise ValueError(f"{ep!r} is not PROTOCOL/ADDRESS with PROTOCOL one of {', '.join(PROTOCOLS)}")
    addr = rest.split("?", 1)[0].split("#", 1)[0]
    if proto in IP_PROTOCOLS:
        host, colon, port = addr.rpartition(":")
        if not colon or not host or (host.startswith("[") != host.endswith("]")):
            raise ValueError(f"{ep!r}: expected {proto}/HOST:PORT (IPv6 as [ADDRESS]:PORT)")
        if not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError(f"{ep!r}: port {port!r} is not a number from 1 to 65535")
    elif not addr:
        raise ValueError(f"{ep!r}: no address after {proto}/")
    return ep


def zenoh_reason(err: BaseException) -> str:
    """Zenoh's error message without the Rust source location it carries."""
    return _RUST_SOURCE.sub("", str(err)).strip() or type(err).__name__


class ZenohConfig(Section):
    """The Zenoh session. Nothing leaves loopback unless a deployment config says so."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = Field(False, description="must stay false on benches and in CI")
    user: str | None = Field(None, description="usrpwd authentication: this session's user")
    password_file: ConfigPath | None = Field(None, description="file holding this session's password")
    usrpwd_dictionary_file: ConfigPath | None = Field(None, description="listening side: user:password lines")
    tls_root_ca: ConfigPath | None = None
    tls_certificate: ConfigPath | None = None
    tls_private_key: ConfigPath | None = None
    access_control_file: ConfigPath | None = Field(None, description="JSON5 access_control block for this session")
    open_timeout_s: float = Field(10.0, gt=0.0)
    drop_wait_us: int = Field(
        50,
        ge=0,
        le=1_000_000,
        description="how long a best-effort put (telemetry) may wait for room in a full queue before it is "
        "dropped; eclipse-zenoh's default of 1000 us let a congested link take 1 ms of every cycle",
    )
    max_message_bytes: int = Field(
        131_072,
        ge=4096,
        le=1 << 30,
        description="largest message Zenoh reassembles for this session (transport/link/rx/max_message_size)",
    )

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        return [check_endpoint(ep) for ep in v]


class SessionError(RuntimeError):
    """The session could not be opened; the message says which endpoint and why."""


def build_config(cfg: ZenohConfig, *, listen: bool = True) -> zenoh.Config:
    """The zenoh.Config for cfg (listen=False: a tool that only connects)."""
    doc: dict[str, Any] = {
        "mode": cfg.mode,
        "scouting": {"multicast": {"enabled": bool(cfg.multicast_scouting)}, "delay": 0},
        "listen": {"endpoints": list(cfg.listen) if listen else []},
        "connect": {"endpoints": list(cfg.connect)},
        "transport": {
            "link": {
                "tx": {
                    "lease": LEASE_MS,
                    "queue": {"congestion_control": {"drop": {"wait_before_drop": cfg.drop_wait_us}}},
                },
                "rx": {"max_message_size": cfg.max_message_bytes},
            },
            # shared memory is for large payloads between processes of one host, which this system does
            # not send; enabled, a flood of 100 KB payloads left 20 MB resident in a plain subscriber, 3 MB off
            "shared_memory": {"enabled": False},
        },
    }
    auth: dict[str, Any] = {}
    if cfg.usrpwd_dictionary_file is not None:
        auth["dictionary_file"] = str(cfg.usrpwd_dictionary_file)
    if cfg.user is not None:
        if cfg.password_file is None:
            raise SessionError("zenoh.user needs zenoh.password_file")
        auth["user"] = cfg.user
        try:
            auth["password"] = Path(cfg.password_file).read_text(encoding="utf-8").strip()
        except OSError as err:
            raise SessionError(f"zenoh.password_file {cfg.password_file}: {err.strerror or err}") from None
    if auth:
        doc["transport"]["auth"] = {"usrpwd": auth}
    if cfg.tls_root_ca is not None:
        tls: dict[str, Any] = {"root_ca_certificate": str(cfg.tls_root_ca)}
        if cfg.tls_certificate is not None and cfg.tls_private_key is not None:
            tls["listen_certificate"] = str(cfg.tls_certificate)
            tls["listen_private_key"] = str(cfg.tls_private_key)
            tls["connect_certificate"] = str(cfg.tls_certificate)
            tls["connect_private_key"] = str(cfg.tls_private_key)
        doc["transport"]["link"]["tls"] = tls
    try:
        zc = zenoh.Config.from_json5(json.dumps(doc))
        if cfg.access_control_file is not None:
            zc.insert_json5("access_control", Path(cfg.access_control_file).read_text(encoding="utf-8"))
    except (zenoh.ZError, OSError, ValueError) as err:
        raise SessionError(f"zenoh config: {zenoh_reason(err)}") from None
    return zc


def listening(ep: str, timeout_s: float = 0.5) -> bool | None:
    """Whether something accepts a TCP connection at a tcp/ endpoint (None: not a TCP endpoint)."""
    proto, _, rest = ep.partition("/")
    if proto != "tcp":
        return None
    host, _, port = rest.split("?", 1)[0].split("#", 1)[0].rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return True
    except (OSError, ValueError):
        return False


def unreachable(connect: list[str], user: str | None) -> str:
    """Why a session to these endpoints did not open, for the operator: Zenoh says "unable to connect"
    both when nothing listens and when the router refused the login, so a TCP connection tells them apart."""
    up = [ep for ep in connect if listening(ep)]
    where = ", ".join(connect)
    if not up:
        return f"cannot reach {where}: no daemon or router is listening there"
    if user is not None:
        return (
            f"authentication failed at {', '.join(up)}: the router refused user {user!r} "
            "(wrong user or password in --password-file?)"
        )
    return f"authentication failed at {', '.join(up)}: the router wants a login (--user and --password-file)"


#: the fields of ZenohConfig that name files
FILE_FIELDS = (
    "password_file",
    "usrpwd_dictionary_file",
    "tls_root_ca",
    "tls_certificate",
    "tls_private_key",
    "access_control_file",
)


def file_problems(cfg: ZenohConfig, section: str = "zenoh") -> list[str]:
    """``section.field: reason`` for every file the section names that cannot be read, and for the
    session config they make that zenoh refuses (a password file, an access-control block that does not
    parse): what ``config check`` adds to the validation, since a session reads them only when it opens."""
    problems = []
    for name in FILE_FIELDS:
        path = getattr(cfg, name)
        if path is None:
            continue
        try:
            Path(path).read_bytes()
        except OSError as err:
            problems.append(f"{section}.{name}: cannot read {path}: {err.strerror or err}")
    if not problems:
        try:
            build_config(cfg)
        except SessionError as err:
            if cfg.access_control_file is not None and "Json5" in str(err):
                problems.append(f"{section}.access_control_file: {cfg.access_control_file}: not valid JSON5")
            else:
                problems.append(f"{section}: {str(err).splitlines()[0]}")
    return problems


def json_encoding(model: str) -> zenoh.Encoding:
    """application/json with the wire model's name as schema."""
    return zenoh.Encoding.APPLICATION_JSON.with_schema(model)


def open_session(cfg: ZenohConfig, *, listen: bool = True) -> zenoh.Session:
    """Open a session; SessionError with the endpoints and zenoh's reason on failure."""
    zc = build_config(cfg, listen=listen)
    try:
        return zenoh.open(zc)
    except (zenoh.ZError, OSError, ValueError) as err:
        if cfg.connect and not (listen and cfg.listen):  # only connecting: nothing there, or a refused login
            raise SessionError(unreachable(list(cfg.connect), cfg.user)) from None
        where = ", ".join([*(cfg.listen if listen else []), *cfg.connect]) or "(no endpoints)"
        raise SessionError(f"zenoh session on {where} failed: {zenoh_reason(err)}") from None


def tool_config(connect: list[str], *, user: str | None = None, password_file: Path | None = None) -> ZenohConfig:
    """A client session for a tool: connects, never listens, never scouts."""
    return ZenohConfig(mode="client", listen=[], connect=connect, user=user, password_file=password_file)
