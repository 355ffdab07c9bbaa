"""Access control end to end: the shipped router config, the real daemon behind it, the CLI.

The router runs deploy/etc/zenoh-router.json5 (usrpwd + the allow-list ACL) on loopback; the
emulator and the daemon are its clients (as user daemon), as deployed. Only the operator's
commands and setpoints reach the daemon (a viewer's are refused by the tool as "permission denied");
the viewer still reads telemetry and status; a wrong password or no credentials cannot connect at
all, and the tool says "authentication failed", not that nothing listens.
"""

from __future__ import annotations

import socket
import subprocess
import time
from pathlib import Path

import pytest

from tests.stack import BIN, Stack, wait_until
from youbot_hil.evaluation.topology import free_port

REPO = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow
USERS = {"operator": "op-secret", "viewer": "view-secret", "daemon": "daemon-secret", "recorder": "rec-secret"}


def test_only_the_authenticated_operator_commands_the_real_daemon(stack_factory: type[Stack], tmp_path: Path) -> None:
    (tmp_path / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    pw = {}
    for u, p in USERS.items():
        pw[u] = tmp_path / f"{u}.password"
        pw[u].write_text(p + "\n")
    (tmp_path / "wrong.password").write_text("not-it\n")
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = (tmp_path / "router.log").open("wb")
    router = subprocess.Popen(
        [
            str(BIN / "youbot-hil"),
            "router",
            "--config",
            str(REPO / "deploy/etc/zenoh-router.json5"),
            "--listen",
            ep,
            "--usrpwd-dictionary",
            str(tmp_path / "users.txt"),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        host, port = ep.removeprefix("tcp/").rsplit(":", 1)

        def listening() -> bool:
            try:
                with socket.create_connection((host, int(port)), timeout=0.2):
                    return True
            except OSError:
                return False

        wait_until(listening, 20, "the router")
        st = stack_factory(router=ep, user="daemon", password_file=pw["daemon"], login=("recorder", pw["recorder"]))
        st.start_sim()
        st.connect()
        st.start_daemon()
        st.wait_lifecycle("inactive", 30)

        def cli(user: str | None, *args: str, password: Path | None = None) -> subprocess.CompletedProcess[str]:
            login = ["--user", user, "--password-file", str(password or pw[user])] if user else []
            return subprocess.run(
                [str(BIN / "youbot-hil"), *args, "--robot", st.robot, "--connect", ep, "--timeout", "2", *login],
                capture_output=True,
                text=True,
                check=False,
            )

        anonymous = cli(None, "status")  # no credentials: no connection
        assert anonymous.returncode == 1 and "authentication failed" in anonymous.stderr, anonymous.stderr
        assert "--user" in anonymous.stderr and len(anonymous.stderr.splitlines()) == 1
        bad = cli("viewer", "status", password=tmp_path / "wrong.password")
        assert bad.returncode == 1 and "authentication failed" in bad.stderr and "'viewer'" in bad.stderr, bad.stderr
        assert len(bad.stderr.splitlines()) == 1
        viewer = cli("viewer", "cmd", "activate")  # connected, but the router would drop the put
        assert viewer.returncode == 1 and "permission denied" in viewer.stderr, viewer.stderr
        assert len(viewer.stderr.splitlines()) == 1
        viewer_sp = cli("viewer", "setpoint", "hold")
        assert viewer_sp.returncode == 1 and "permission denied" in viewer_sp.stderr, viewer_sp.stderr
        time.sleep(0.3)
        counters = st.status()["counters"]
        assert counters["commands_accepted"] == 0 and counters["setpoints_accepted"] == 0
        assert st.status()["lifecycle"] == "inactive"
        assert cli("viewer", "status").returncode == 0  # telemetry and status stay readable
        assert cli("viewer", "watch", "--count", "20").returncode == 0
        op = cli("operator", "cmd", "activate")
        assert op.returncode == 0, op.stderr
        st.wait_lifecycle("active", 5)
        assert cli("operator", "setpoint", "hold").returncode == 0
        assert st.status()["counters"]["commands_accepted"] == 1
    finally:
        router.terminate()
        router.wait(10)
        log.close()
