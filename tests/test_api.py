"""docs/api.md against the system it describes, and the plain-Zenoh example client against a real robot.

The document is regenerated and compared with the committed one; its examples are checked against
the models and the channel schemas; the quality of service it states is read off the samples a
running daemon and emulator send (and the example client). The example runs as a real process
against a real stack, as does ``youbot-hil watch``. One stack for the module; every test leaves the
robot inactive (and each starts from inactive).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import jsonschema
import pytest
import zenoh

from tests.stack import BIN, Stack, wait_until
from youbot_hil.protocol.keys import Keys
from youbot_hil.record.schemas import model_schema, models_by_key
from youbot_hil.tools import api_doc, api_examples, api_keys

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "zenoh_circle.py"


def test_the_committed_api_doc_is_the_generated_one() -> None:
    committed = (ROOT / "docs" / "api.md").read_text()
    assert committed == api_doc.render(), "docs/api.md is stale: python -m youbot_hil.tools.api_doc > docs/api.md"
    readme = (ROOT / "README.md").read_text()
    assert "(docs/api.md)" in readme


def test_every_example_is_valid_for_its_model_and_its_channel_schema() -> None:
    docs = {d.suffix: d for d in api_keys.key_docs()}
    examples = api_examples.examples()
    models = models_by_key(Keys(api_keys.ROBOT))
    assert {d.suffix for d in docs.values() if d.model is not None} == set(examples)
    for suffix, shown in examples.items():
        model = docs[suffix].model
        assert model is not None and shown
        schema = json.loads(model_schema(model))
        for caption, msg in shown:
            assert type(msg) is model  # an instance of the key's model...
            doc = json.loads(msg.model_dump_json())
            assert model.model_validate(doc) == msg, caption  # ...that reads back as itself
            jsonschema.validate(doc, schema)  # and is valid on the key's channel
        if docs[suffix].key in models:
            assert models[docs[suffix].key] is model


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    st = Stack(tmp_path_factory.mktemp("api"))
    try:
        yield st.up()
    finally:
        st.close()


@pytest.fixture
def stack(robot: Stack) -> Stack:
    """The module's robot, inactive: a fault the VM caused in an earlier test (a stall past a heartbeat
    timeout) stays that test's."""
    lifecycle = robot.status()["lifecycle"]
    if lifecycle != "inactive":
        robot.cmd("reset" if lifecycle == "fault" else "deactivate")
        robot.wait_lifecycle("inactive", 30)
    return robot


class Tap:
    """Every sample under the robot's prefix, with the QoS it arrived with."""

    def __init__(self, stack: Stack) -> None:
        assert stack.session is not None
        self.root = stack.keys.root
        self._sub = stack.session.declare_subscriber(f"{self.root}/**", zenoh.handlers.RingChannel(100_000))
        self.seen: dict[str, set[api_keys.Qos]] = {}

    def drain(self) -> dict[str, set[api_keys.Qos]]:
        while (s := self._sub.try_recv()) is not None:
            name = str(s.priority).rsplit(".", 1)[-1], str(s.congestion_control).rsplit(".", 1)[-1]  # Priority.DATA
            qos = api_keys.Qos(*name, bool(s.express))
            self.seen.setdefault(str(s.key_expr).removeprefix(f"{self.root}/"), set()).add(qos)
        return self.seen

    def close(self) -> None:
        self._sub.undeclare()


def example(stack: Stack, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(EXAMPLE), "--connect", stack.z_daemon, "--robot", stack.robot, *args],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )


@pytest.mark.slow
def test_the_example_client_drives_the_robot_with_the_documented_qos(stack: Stack) -> None:
    tree = ast.parse(EXAMPLE.read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert "zenoh" in imported and not imported - {"zenoh", "__future__"} - set(sys.stdlib_module_names)

    tap = Tap(stack)
    try:
        r = example(stack, "--laps", "0.25", "--duration", "8", "--watch-s", "3", "--timeout", "30")
        assert r.returncode == 0, r.stdout + r.stderr
        out = r.stdout
        assert f"youbot/{stack.robot}: the daemon is alive" in out
        assert "command activate accepted" in out and "probe done" in out
        assert "answer to setpoint" in out and "setpoint circle accepted" in out
        assert "command deactivate accepted" in out
        states = [line for line in out.splitlines() if line.startswith("state t=")]
        assert len(states) >= 5 and any(" tracking " in line for line in states)
        stack.wait_lifecycle("inactive", 10)
        wait_until(lambda: {"telemetry/estimator", "telemetry/timing", "event"} <= set(tap.drain()), 30, "telemetry")
        seen = tap.drain()
    finally:
        tap.close()
    for suffix, qos in api_keys.QOS.items():
        if suffix in seen:  # sim/event only when a fault is injected
            assert seen[suffix] == {qos}, (suffix, seen[suffix], qos)
    assert {"cmd", "setpoint", "telemetry/state", "telemetry/estimator", "telemetry/timing", "event"} <= set(seen)


@pytest.mark.slow
def test_the_example_client_says_why_it_cannot_go_on(stack: Stack) -> None:
    r = example(stack, "--robot", "nobody", "--timeout", "2")
    assert r.returncode == 1 and r.stderr.strip() == (
        "zenoh_circle: no daemon: no liveliness token youbot/nobody/alive within 2 s"
    )
    r = example(stack, "--radius", "-1", "--timeout", "10")  # refused by the daemon: deactivated again
    assert r.returncode == 1 and "setpoint refused" in r.stderr and "command deactivate accepted" in r.stdout
    stack.wait_lifecycle("inactive", 10)


@pytest.mark.slow
def test_watch_shows_the_target_and_the_error_only_while_active(stack: Stack) -> None:
    def watch() -> str:
        r = subprocess.run(
            [str(BIN / "youbot-hil"), "watch", "--count", "30", "--robot", stack.robot, "--connect", stack.z_daemon],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert r.returncode == 0, r.stderr
        return r.stdout

    inactive = watch()
    assert "no target while inactive" in inactive and "chi_d (m)" not in inactive and "|e| (mm)" not in inactive
    stack.activate_and_track()
    active = watch()
    assert "chi_d (m)" in active and "|e| (mm)" in active and "no target" not in active
    stack.cmd("deactivate")
    stack.wait_lifecycle("inactive", 10)
