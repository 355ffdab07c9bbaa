"""``youbot-hil router`` end to end: the shipped router config on a free loopback port with the
credentials deploy/install.sh generated. The operator's setpoints reach the daemon's subscriber
through it, a viewer's never do, telemetry stays readable, and a client without valid credentials
cannot connect; and the control: without access control the viewer's put does arrive.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.deploy_helpers import cli_exe, user_passwords, write
from youbot_hil.evaluation.topology import free_port, wait_until

LIVENESS_S = 20.0  # how long a condition may take to become true before the test fails


class LogReader:
    """Collects a child's stderr lines in a thread."""

    def __init__(self, stream: Any) -> None:
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._t.start()

    def _read(self, stream: Any) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def events(self) -> list[dict[str, Any]]:
        out = []
        for line in list(self.lines):
            with contextlib.suppress(ValueError):
                out.append(json.loads(line))
        return out

    def has(self, event: str) -> bool:
        return any(e.get("event") == event for e in self.events())


@contextlib.contextmanager
def router_process(
    root: Path, port: int, notify_socket: str = "", config: Path | None = None
) -> Iterator[tuple[subprocess.Popen[str], LogReader]]:
    env = {**os.environ, "NOTIFY_SOCKET": notify_socket}
    env.pop("WATCHDOG_USEC", None)
    proc = subprocess.Popen(
        [
            cli_exe("youbot-hil"),
            "router",
            "--config",
            str(config or root / "etc/youbot-hil/zenoh-router.json5"),
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--usrpwd-dictionary",
            str(root / "etc/youbot-hil/zenoh-users.txt"),
            "--log-format",
            "json",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    log = LogReader(proc.stderr)
    try:
        yield proc, log
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def client(port: int, user: str | None = None, password: str | None = None) -> Any:
    import zenoh

    doc: dict[str, Any] = {
        "mode": "client",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0},
        "listen": {"endpoints": []},
        "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
    }
    if user is not None:
        doc["transport"] = {"auth": {"usrpwd": {"user": user, "password": password}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))


@contextlib.contextmanager
def clients(port: int) -> Iterator[Callable[..., Any]]:
    """Opens Zenoh clients of the router on port (user, password): each is closed on the way out,
    whatever happened."""
    import zenoh

    opened: list[Any] = []

    def open_client(user: str | None, password: str | None = None) -> Any:
        s = client(port, user, password)
        opened.append(s)
        return s

    try:
        yield open_client
    finally:
        for s in opened:
            with contextlib.suppress(zenoh.ZError):
                s.close()


def drain(sub: Any) -> list[tuple[str, bytes]]:
    out = []
    while (s := sub.try_recv()) is not None:
        out.append((str(s.key_expr), s.payload.to_bytes()))
    return out


def test_router_enforces_credentials_and_access_control(installed: Path, tmp_path: Path) -> None:
    import zenoh

    pw = user_passwords(installed)
    port = free_port()
    notify_path = str(tmp_path / "notify.sock")
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(notify_path)
    notify.settimeout(LIVENESS_S)
    ring = zenoh.handlers.RingChannel
    with contextlib.ExitStack() as stack:
        stack.callback(notify.close)
        proc, log = stack.enter_context(router_process(installed, port, notify_path))
        assert b"READY=1" in notify.recv(4096), "no READY=1 from the router"
        wait_until(lambda: log.has("router started"), LIVENESS_S, "router started in the log")
        started = next(e for e in log.events() if e.get("event") == "router started")
        assert started["multicast_scouting"] is False and started["access_control"] is True

        with clients(port) as session:
            # --- authentication: no credentials, a wrong password, an unknown user: open() fails
            for user, password in [(None, None), ("operator", "wrong"), ("intruder", pw["operator"])]:
                with pytest.raises(zenoh.ZError):
                    session(user, password)

            daemon = session("daemon", (installed / "etc/youbot-hil/daemon.password").read_text().strip())
            operator = session("operator", pw["operator"])
            viewer = session("viewer", pw["viewer"])  # tries to command
            watcher = session("viewer", pw["viewer"])  # only watches (a put is delivered in its own session)
            recorder = session("recorder", (installed / "etc/youbot-hil/recorder.password").read_text().strip())

            inbox = daemon.declare_subscriber("youbot/r1/setpoint", ring(256))
            cmd_inbox = daemon.declare_subscriber("youbot/r1/cmd", ring(256))
            tel_pub = daemon.declare_publisher("youbot/r1/telemetry/state")
            ev_pub = daemon.declare_publisher("youbot/r1/event")
            watch = watcher.declare_subscriber("youbot/r1/telemetry/**", ring(256))
            watch_ev = watcher.declare_subscriber("youbot/r1/event", ring(256))
            rec = recorder.declare_subscriber("youbot/r1/**", ring(1024))

            op_pub = operator.declare_publisher("youbot/r1/setpoint")
            op_cmd = operator.declare_publisher("youbot/r1/cmd")
            wait_until(
                lambda: op_pub.matching_status.matching, LIVENESS_S, "operator's setpoint publisher matches the daemon"
            )
            wait_until(
                lambda: op_cmd.matching_status.matching, LIVENESS_S, "operator's cmd publisher matches the daemon"
            )
            wait_until(lambda: tel_pub.matching_status.matching, LIVENESS_S, "daemon's telemetry matches the viewer")

            # --- the viewer: every way of putting a setpoint or a command; none may arrive
            v_pub = viewer.declare_publisher("youbot/r1/setpoint")
            v_pub.put(b"viewer-publisher")
            viewer.put("youbot/r1/setpoint", b"viewer-session-put")
            viewer.put("youbot/r1/cmd", b"viewer-cmd")
            viewer.put("youbot/*/setpoint", b"viewer-wildcard")
            viewer.put("youbot/**", b"viewer-everything")
            viewer.delete("youbot/r1/setpoint")

            # --- the operator's setpoint and command, and the daemon's telemetry and event
            op_pub.put(b"operator-setpoint")
            op_cmd.put(b'{"cmd": "estop"}')
            tel_pub.put(b"telemetry-1")
            ev_pub.put(b"event-1")

            got: list[tuple[str, bytes]] = []
            got_cmd: list[tuple[str, bytes]] = []
            seen: list[tuple[str, bytes]] = []
            seen_ev: list[tuple[str, bytes]] = []
            recorded: list[tuple[str, bytes]] = []

            def collect() -> bool:
                got.extend(drain(inbox))
                got_cmd.extend(drain(cmd_inbox))
                seen.extend(drain(watch))
                seen_ev.extend(drain(watch_ev))
                recorded.extend(drain(rec))
                return (
                    (("youbot/r1/setpoint", b"operator-setpoint") in got)
                    and bool(got_cmd)
                    and bool(seen)
                    and bool(seen_ev)
                    and {b"operator-setpoint", b"telemetry-1"} <= {p for _, p in recorded}
                )

            wait_until(collect, LIVENESS_S, "operator setpoint at the daemon, telemetry at the viewer and the recorder")
            # the viewer's puts went out before the operator's; give them as long again to (not) arrive
            time.sleep(1.0)
            collect()
            assert got == [("youbot/r1/setpoint", b"operator-setpoint")], got
            assert got_cmd == [("youbot/r1/cmd", b'{"cmd": "estop"}')], got_cmd
            assert seen == [("youbot/r1/telemetry/state", b"telemetry-1")]
            assert seen_ev == [("youbot/r1/event", b"event-1")]
            assert not v_pub.matching_status.matching  # the daemon's subscriber is hidden from the viewer
            assert not any(p.startswith(b"viewer") for _, p in recorded), recorded

            # the recorder may only listen: its put never reaches the daemon
            recorder.put("youbot/r1/setpoint", b"recorder-put")
            op_pub.put(b"operator-2")

            def second() -> bool:
                got.extend(drain(inbox))
                return len(got) >= 2

            wait_until(second, LIVENESS_S, "the operator's second setpoint")
            time.sleep(0.5)
            got.extend(drain(inbox))
            assert [p for _, p in got] == [b"operator-setpoint", b"operator-2"], got
            wait_until(lambda: log.has("link up"), LIVENESS_S, "the router logs the links")

        # --- SIGTERM: STOPPING=1, exit 0
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=LIVENESS_S) == 0
        msgs = []
        with contextlib.suppress(TimeoutError):
            notify.settimeout(1.0)
            while True:
                msgs.append(notify.recv(4096))
        assert any(b"STOPPING=1" in m for m in msgs), msgs
        wait_until(lambda: log.has("router stopped"), LIVENESS_S, "router stopped in the log")


def test_router_without_acl_lets_the_viewer_command(installed: Path, tmp_path: Path) -> None:
    """The control for the test above: the same viewer put, through a router whose config has no
    access control, does arrive within the same grace period. So its absence above is the ACL's doing."""
    import zenoh

    pw = user_passwords(installed)
    port = free_port()
    users = installed / "etc/youbot-hil/zenoh-users.txt"
    open_cfg = write(
        tmp_path / "open.json5", f'{{ transport: {{ auth: {{ usrpwd: {{ dictionary_file: "{users}" }} }} }} }}'
    )
    with router_process(installed, port, config=open_cfg) as (proc, log):
        with clients(port) as session:
            wait_until(lambda: log.has("router started"), LIVENESS_S, "router started in the log")
            assert any("access control is off" in e.get("detail", "") for e in log.events())
            daemon = session("daemon", pw["daemon"])
            viewer = session("viewer", pw["viewer"])
            inbox = daemon.declare_subscriber("youbot/r1/setpoint", zenoh.handlers.RingChannel(16))
            v_pub = viewer.declare_publisher("youbot/r1/setpoint")
            wait_until(lambda: v_pub.matching_status.matching, LIVENESS_S, "the viewer sees the daemon's subscriber")
            v_pub.put(b"viewer-publisher")
            got: list[tuple[str, bytes]] = []

            def arrived() -> bool:
                got.extend(drain(inbox))
                return bool(got)

            wait_until(arrived, LIVENESS_S, "the viewer's put at the daemon, with no ACL")
            assert got == [("youbot/r1/setpoint", b"viewer-publisher")]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=LIVENESS_S) == 0
