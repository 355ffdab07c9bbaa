"""A real robot's recording read back: every message valid against the schema stored beside it in
the file.

One recording for the module: emulator, daemon and recorder as processes (tests/stack.py), the
robot activated, probing, following a circle and deactivated, so that every kind of message (and
nullable fields' nulls) is in it. Waits are liveness guards on what the daemon reports.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import jsonschema
import pytest

from tests.stack import Stack, wait_until
from youbot_hil.protocol.keys import Keys
from youbot_hil.record.reader import Recording
from youbot_hil.record.schemas import CAN_TOPIC, INVALID_TOPIC, LOG_TOPIC

CIRCLE = {"kind": "circle", "center": [0.15, 0.0], "radius": 0.05, "height": 0.6, "laps": 1.0, "duration": 3.0}
RUN_S = 3.0  #: of the daemon's time, after the circle was accepted, before the robot is deactivated


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    tmp = tmp_path_factory.mktemp("recording")
    stack = Stack(tmp)
    try:
        stack.up()
        out = tmp / "run.mcap"
        recorder = stack.topo.start_recorder(out, ["--chunk-s", "0.5"])
        wait_until(lambda: '"event": "recording"' in recorder.text(), 30, "the recorder up")
        stack.activate_and_track()
        stack.put("setpoint", {"seq": 7, "target": CIRCLE})
        stack.wait_event(lambda e: e["detail"].get("seq") == 7, 10, "the circle's answer")
        state = stack.last_state()
        assert state is not None
        end = state["t"] + RUN_S
        wait_until(lambda: (s := stack.last_state()) is not None and s["t"] >= end, 30, "3 s of the circle")
        stack.cmd("deactivate")
        stack.wait_lifecycle("inactive", 10)
        assert recorder.stop() == 0, recorder.text()
        yield out
    finally:
        stack.close()


@pytest.mark.slow
def test_every_recorded_message_is_valid_against_the_schema_stored_with_it(recording: Path) -> None:
    rec = Recording(recording)
    checks: dict[int, jsonschema.protocols.Validator] = {}
    counts: Counter[str] = Counter()
    nulls: Counter[str] = Counter()
    for m in rec.messages():
        if m.channel_id not in checks:
            schema = rec.schemas[rec.channels[m.channel_id].schema_id]
            assert schema.encoding == "jsonschema"
            checks[m.channel_id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        doc = m.json()
        checks[m.channel_id].validate(doc)  # raises, naming the message and the field, on the first bad one
        counts[m.topic] += 1
        nulls[m.topic] += sum(v is None for v in doc.values()) + sum(v is None for v in doc.get("hk_eig", []))
    keys = Keys("r1")
    assert rec.complete and counts[INVALID_TOPIC] == 0
    for topic in (keys.state, keys.estimator, keys.timing, keys.event, keys.sim_truth, LOG_TOPIC, CAN_TOPIC):
        assert counts[topic] > 0, topic
    assert nulls[keys.event] > 0  # what the stored schemas used to refuse: Event.lifecycle, reason... = null
    assert sum(counts.values()) > 1000
