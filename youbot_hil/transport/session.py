"""A Zenoh session built from a ZenohConfig: loopback by default, multicast scouting always off.

The daemon listens (peer mode) on its endpoints; tools and the recorder connect to it as
clients with no listener of their own. Optional user/password authentication (the listening
side reads a dictionary file, the connecting side a password file), TLS, and an access-control
block from a JSON5 file. The liveliness lease is short, so a frozen daemon's token goes away
within about a second.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import zenoh

from youbot_hil.config import ZenohConfig

LEASE_MS = 1000


class SessionError(RuntimeError):
    """The session could not be opened; the message says which endpoint and why."""


def build_config(cfg: ZenohConfig, *, listen: bool = True) -> zenoh.Config:
    """The zenoh.Config for cfg (listen=False: a tool that only connects)."""
    doc: dict[str, Any] = {
        "mode": cfg.mode,
        "scouting": {"multicast": {"enabled": bool(cfg.multicast_scouting)}, "delay": 0},
        "listen": {"endpoints": list(cfg.listen) if listen else []},
        "connect": {"endpoints": list(cfg.connect)},
        "transport": {"link": {"tx": {"lease": LEASE_MS}}},
    }
    auth: dict[str, Any] = {}
    if cfg.usrpwd_dictionary_file is not None:
        auth["dictionary_file"] = str(cfg.usrpwd_dictionary_file)
    if cfg.user is not None:
        if cfg.password_file is None:
            raise SessionError("zenoh.user needs zenoh.password_file")
        auth["user"] = cfg.user
        auth["password"] = Path(cfg.password_file).read_text(encoding="utf-8").strip()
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
    zc = zenoh.Config.from_json5(json.dumps(doc))
    if cfg.access_control_file is not None:
        zc.insert_json5("access_control", Path(cfg.access_control_file).read_text(encoding="utf-8"))
    return zc


def open_session(cfg: ZenohConfig, *, listen: bool = True) -> zenoh.Session:
    """Open a session; SessionError with the endpoints and zenoh's reason on failure."""
    try:
        return zenoh.open(build_config(cfg, listen=listen))
    except (zenoh.ZError, OSError, ValueError) as err:
        where = ", ".join([*(cfg.listen if listen else []), *cfg.connect]) or "(no endpoints)"
        raise SessionError(f"zenoh session on {where} failed: {err}") from err


def tool_config(connect: list[str], *, user: str | None = None, password_file: Path | None = None) -> ZenohConfig:
    """A client session for a tool: connects, never listens, never scouts."""
    return ZenohConfig(mode="client", listen=[], connect=connect, user=user, password_file=password_file)
