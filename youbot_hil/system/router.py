"""The Zenoh router of a robot PC: ``youbot-hil router --config ROUTER.json5``.

It loads a Zenoh JSON5 config, forces ``mode: router``, turns multicast scouting off unless the
file explicitly turns it on (then it warns), listens on 127.0.0.1 when the file names no
endpoints (Zenoh's own default would be every interface), resolves relative file paths against
the config's folder, opens the router and runs until SIGTERM or SIGINT. Under systemd it is a
``Type=notify`` service: READY=1 once the router listens, STOPPING=1 on the way out. Links that
come and go are logged (structlog), so the journal shows which station connected from where.

The access control and the usrpwd dictionary live in this file: the ACL must be in the session
that the tools' authenticated links end on, which with a router is the router (see
docs/notes/zenoh-recipes.md section 3).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import structlog
import zenoh

from youbot_hil.infra.sdnotify import SdNotifier
from youbot_hil.infra.zenoh_session import zenoh_reason

#: where the router listens when neither the file nor --listen names an endpoint
DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)

#: config keys that name files; relative values are resolved against the config's folder
PATH_KEYS = (
    "transport/auth/usrpwd/dictionary_file",
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
)

#: how often the set of links is compared for the connect/disconnect log (s)
LINK_POLL_S = 1.0


class RouterConfigError(Exception):
    """The router config cannot be used; the message says which file and why."""


@dataclass
class RouterConfig:
    """A router config ready to open, and what the loader did to it."""

    config: zenoh.Config
    listen: list[str]
    connect: list[str]
    multicast_scouting: bool
    access_control: bool
    usrpwd_dictionary: str | None
    notes: list[str] = field(default_factory=list)  # adjustments, logged at info
    warnings: list[str] = field(default_factory=list)  # logged at warning

    def summary(self) -> dict[str, Any]:
        """What an operator wants to see in the journal at start."""
        return {
            "listen": self.listen,
            "connect": self.connect,
            "multicast_scouting": self.multicast_scouting,
            "access_control": self.access_control,
            "usrpwd_dictionary": self.usrpwd_dictionary,
        }


def _get(cfg: zenoh.Config, key: str) -> Any:
    """The value at key, None when the file does not set it."""
    return json.loads(cfg.get_json(key))


def _set(cfg: zenoh.Config, key: str, value: Any) -> None:
    cfg.insert_json5(key, json.dumps(value))


def _endpoints(value: Any) -> list[str] | None:
    """An endpoint list as the file gives it; None when the file leaves Zenoh's per-mode default."""
    if isinstance(value, list):
        return [str(v) for v in value]
    if isinstance(value, dict) and value == _get(zenoh.Config(), "listen/endpoints"):
        return None
    if isinstance(value, dict):  # per-mode form: {router: [...], peer: [...]}
        return [str(v) for v in value.get("router", [])]
    return None


def load_router_config(
    path: Path,
    *,
    listen: Sequence[str] | None = None,
    usrpwd_dictionary: Path | None = None,
) -> RouterConfig:
    """Read ROUTER.json5 and apply the router rules; RouterConfigError when it cannot be used.

    ``listen`` replaces the file's listen endpoints; ``usrpwd_dictionary`` replaces its
    ``transport/auth/usrpwd/dictionary_file`` (systemd passes the credential's path this way).
    """
    try:
        cfg = zenoh.Config.from_file(str(path))
    except (zenoh.ZError, OSError, ValueError) as err:
        raise RouterConfigError(f"{path}: {zenoh_reason(err).removeprefix(f'{path}: ')}") from None
    notes: list[str] = []
    warnings: list[str] = []
    base = path.resolve().parent

    mode = _get(cfg, "mode")
    if mode not in (None, "router"):
        warnings.append(f"mode {mode!r} in the file replaced by 'router'")
    _set(cfg, "mode", "router")

    multicast = _get(cfg, "scouting/multicast/enabled")
    if multicast is True:
        warnings.append(
            "multicast scouting is ENABLED by the config: the router announces itself on 224.0.0.224:7446, "
            "off this machine; benches and CI must never do this"
        )
    else:
        if multicast is None:
            notes.append("multicast scouting forced off (the file does not set scouting/multicast/enabled)")
        _set(cfg, "scouting/multicast/enabled", False)
    if _get(cfg, "transport/shared_memory/enabled") is None:
        _set(cfg, "transport/shared_memory/enabled", False)  # as every session of the system (infra.zenoh_session)
    if _get(cfg, "scouting/delay") is None:
        _set(cfg, "scouting/delay", 0)  # otherwise open() waits 500 ms for scouting answers

    if listen:
        eps = list(listen)
        notes.append(f"listen endpoints from the command line: {eps}")
    else:
        from_file = _endpoints(_get(cfg, "listen/endpoints"))
        if from_file:
            eps = from_file
        else:
            eps = list(DEFAULT_LISTEN)
            notes.append(f"the file names no listen endpoint: listening on {eps} only")
    _set(cfg, "listen/endpoints", eps)
    connect = _endpoints(_get(cfg, "connect/endpoints")) or []

    if usrpwd_dictionary is not None:
        # a path on the command line is the caller's: relative to the working folder, not the file's
        _set(cfg, "transport/auth/usrpwd/dictionary_file", str(Path(usrpwd_dictionary).resolve()))
    for key in PATH_KEYS:
        value = _get(cfg, key)
        if isinstance(value, str) and value and not Path(value).is_absolute():
            _set(cfg, key, str(base / value))
    dictionary = _get(cfg, "transport/auth/usrpwd/dictionary_file")
    if dictionary is not None and not Path(dictionary).is_file():
        raise RouterConfigError(f"{path}: transport.auth.usrpwd.dictionary_file: no such file {dictionary}")

    acl = _get(cfg, "access_control")
    acl_on = isinstance(acl, dict) and bool(acl.get("enabled"))
    if not acl_on:
        warnings.append("access control is off: every connected session may put setpoints and commands")
    if dictionary is None:
        warnings.append("no usrpwd dictionary: sessions connect without authentication")
    return RouterConfig(
        config=cfg,
        listen=eps,
        connect=connect,
        multicast_scouting=multicast is True,
        access_control=acl_on,
        usrpwd_dictionary=dictionary,
        notes=notes,
        warnings=warnings,
    )


#: the users of the shipped ACL (deploy/etc/zenoh-router.json5), as deploy/install.sh makes them
USERS = ("operator", "viewer", "daemon", "recorder")


def new_users(dictionary: Path, users: Sequence[str] = USERS) -> list[Path]:
    """Write a usrpwd dictionary with a random password per user (mode 0600) and, beside it, one
    ``USER.password`` file each (0600) for the tools' ``--password-file``; the files written.

    FileExistsError if any of them exists: passwords are made once, never replaced.
    """
    import secrets

    folder = dictionary.parent
    pw = {u: secrets.token_urlsafe(18) for u in users}
    targets = [dictionary, *(folder / f"{u}.password" for u in users)]
    for t in targets:
        if t.exists():
            raise FileExistsError(17, "exists, not replaced (passwords are made once)", str(t))
    folder.mkdir(parents=True, exist_ok=True)
    texts = ["".join(f"{u}:{p}\n" for u, p in pw.items()), *(f"{p}\n" for p in pw.values())]
    for t, text in zip(targets, texts, strict=True):
        fd = os.open(t, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
    return targets


def _links(session: zenoh.Session) -> set[tuple[str, str]]:
    try:
        return {(str(link.zid), str(link.dst)) for link in session.info.links()}
    except zenoh.ZError:
        return set()


def serve(rc: RouterConfig, stop: threading.Event | None = None) -> int:
    """Open the router and run it until ``stop`` is set or SIGTERM/SIGINT arrives; the exit code."""
    log = structlog.get_logger("youbot_hil.router")
    for note in rc.notes:
        log.info("router config", detail=note)
    for warning in rc.warnings:
        log.warning("router config", detail=warning)
    stop = stop or threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
    notifier = SdNotifier()
    try:
        session = zenoh.open(rc.config)
    except zenoh.ZError as err:
        log.error("router failed to open", error=str(err), **rc.summary())
        notifier.close()
        return 1
    try:
        log.info("router started", zid=str(session.zid()), **rc.summary())
        notifier.ready(f"router on {', '.join(rc.listen)}")
        known: set[tuple[str, str]] = set()
        wd = notifier.watchdog_interval_s
        tick = min(LINK_POLL_S, wd) if wd else LINK_POLL_S
        while not stop.wait(tick):
            now = _links(session)
            for zid, dst in sorted(now - known):
                log.info("link up", remote=dst, zid=zid)
            for zid, dst in sorted(known - now):
                log.info("link down", remote=dst, zid=zid)
            known = now
            notifier.watchdog(time.monotonic(), on_time=True)
        notifier.stopping()
        log.info("router stopping")
    finally:
        try:
            session.close()
        except zenoh.ZError as err:
            log.warning("router close", error=str(err))
        notifier.close()
    log.info("router stopped")
    return 0
