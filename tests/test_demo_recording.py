"""The demo's recording holds the whole run: the recorder was first, so the file has the bring-up's
CAN traffic, the daemon's states from before ``activate``, the ``activate`` command itself, and every
message in it is valid against the JSON schema stored with its channel.

One short demo (one lap in 8 s), read back with mcap's own reader and jsonschema.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader

from tests.stack import BIN
from youbot_hil.protocol.keys import Keys
from youbot_hil.record.schemas import CAN_TOPIC, INVALID_TOPIC

KEYS = Keys("youbot1")


@pytest.fixture(scope="module")
def messages(demo_summary: dict[str, Any]) -> Iterator[list[tuple[str, Any, Any]]]:
    """(topic, decoded message, the channel's validator) for every message, in log-time order."""
    summary = demo_summary
    out: list[tuple[str, Any, Any]] = []
    validators: dict[int, Any] = {}
    with open(summary["recording"], "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            assert schema is not None and schema.encoding == "jsonschema" and channel.message_encoding == "json"
            if channel.id not in validators:
                validators[channel.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            out.append((channel.topic, json.loads(message.data), validators[channel.id]))
    yield out


@pytest.mark.slow
def test_the_demo_recording_starts_before_activate(messages: list[tuple[str, Any, Any]]) -> None:
    topics = [t for t, _, _ in messages]
    first_state = topics.index(KEYS.state)
    activate = next(i for i, (t, m, _) in enumerate(messages) if t == KEYS.cmd and m["command"] == "activate")
    # the bus was recorded from before the daemon said anything: its bring-up (NMT reset, SDOs) is in it
    assert CAN_TOPIC in topics[:first_state]
    nmt = next(m for t, m, _ in messages if t == CAN_TOPIC)
    assert nmt["id"] == 0 and nmt["data"][:2] == "81", "the first frame is the daemon's NMT reset of the bus"
    # the daemon's first recorded state is from before it could move: configuring or inactive
    assert messages[first_state][1]["lifecycle"] in ("configuring", "inactive")
    before = [m for t, m, _ in messages[:activate] if t == KEYS.state]
    assert before and before[-1]["lifecycle"] == "inactive" and before[-1]["phase"] == "idle"
    transitions = [(m.get("previous"), m.get("lifecycle")) for t, m, _ in messages if t == KEYS.event]
    assert ("inactive", "active") in transitions
    assert any(t == KEYS.setpoint and m["target"]["kind"] == "circle" for t, m, _ in messages[activate:])


@pytest.mark.slow
def test_every_message_of_the_demo_recording_is_valid_against_its_stored_schema(
    messages: list[tuple[str, Any, Any]],
) -> None:
    counts: Counter[str] = Counter()
    # 95 % of the messages are CAN frames, all written by one formatter, and a frame takes jsonschema
    # 0.3 ms: every other message is checked, and of the frames the first of each identifier, length and
    # flags (tests/test_recordings.py checks every frame of a shorter recording)
    seen: set[tuple[Any, ...]] = set()
    for topic, doc, validator in messages:
        counts[topic] += 1
        if topic == CAN_TOPIC:
            shape = (doc["id"], doc["dlc"], doc["rtr"], doc["error"], doc["extended"], len(doc["data"]))
            if shape in seen:
                continue
            seen.add(shape)
        errors = [e.message for e in validator.iter_errors(doc)]
        assert not errors, f"{topic}: {errors[:3]}"
    assert counts[INVALID_TOPIC] == 0
    for topic in (KEYS.state, KEYS.estimator, KEYS.timing, KEYS.event, KEYS.cmd, KEYS.setpoint, CAN_TOPIC):
        assert counts[topic] > 0, topic


@pytest.mark.slow
def test_plot_and_inspect_say_when_a_recording_is_truncated(demo_summary: dict[str, Any], tmp_path: Path) -> None:
    whole = Path(demo_summary["recording"])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size * 2 // 3])  # a recorder killed mid-run
    env = {**os.environ, "COLUMNS": "80"}
    for argv in (["plot", str(cut), "-o", str(tmp_path / "f.png")], ["inspect", str(cut)]):
        r = subprocess.run([str(BIN / "youbot-hil"), *argv], capture_output=True, text=True, env=env, check=False)
        assert r.returncode == 0, r.stderr
        (line,) = r.stderr.splitlines()
        assert "warning" in line and "is truncated" in line and "mcap recover" in line, line
        if argv[0] == "inspect":  # at 80 columns the topics read whole, the robot's prefix in the title
            assert "channels of youbot/youbot1/" in r.stdout and " telemetry/state " in r.stdout, r.stdout
    ok = subprocess.run([str(BIN / "youbot-hil"), "inspect", str(whole)], capture_output=True, text=True, check=False)
    assert ok.returncode == 0 and ok.stderr == "", ok.stderr


def test_a_reader_reports_its_progress_through_the_file(demo_summary: dict[str, Any]) -> None:
    """What the recording tools' progress bars show: bytes read, rising to the file's size."""
    from youbot_hil.record.reader import Recording

    path = Path(demo_summary["recording"])
    seen: list[tuple[int, int]] = []
    n = sum(1 for _ in Recording(path, lambda done, total: seen.append((done, total))).messages())
    size = path.stat().st_size
    assert n > 10_000 and len(seen) > 5
    assert all(total == size for _, total in seen) and seen[-1][0] == size
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)
