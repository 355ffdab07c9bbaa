"""A real robot's recording read back: every message valid against the schema stored beside it in
the file, and its CAN frames exported in every format and read back with python-can's readers.

One recording for the module: emulator, daemon and recorder as processes (tests/stack.py), the
robot activated, probing, following a circle and deactivated, so that every kind of message (and
nullable fields' nulls) is in it. Waits are liveness guards on what the daemon reports.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import can
import jsonschema
import pytest

from tests.stack import Stack, wait_until
from tests.test_record_units import FRAMES
from youbot_hil.cli.main import main as cli_main
from youbot_hil.protocol.keys import Keys
from youbot_hil.record.channel_writer import Recorder
from youbot_hil.record.export import FORMATS, SUFFIXES, export_can
from youbot_hil.record.reader import Recording
from youbot_hil.record.schemas import CAN_TOPIC, INVALID_TOPIC, LOG_TOPIC
from youbot_hil.record.sink import McapSink

CIRCLE = {"kind": "circle", "center": [0.15, 0.0], "radius": 0.05, "height": 0.6, "laps": 1.0, "duration": 3.0}
RUN_S = 3.0  #: of the daemon's time, after the circle was accepted, before the robot is deactivated
SUFFIX = {fmt: suffix for suffix, fmt in SUFFIXES.items()}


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
        nulls[m.topic] += sum(v is None for v in doc.values()) + sum(v is None for v in doc.get("excitation", []))
    keys = Keys("r1")
    assert rec.complete and counts[INVALID_TOPIC] == 0
    for topic in (keys.state, keys.estimator, keys.timing, keys.event, keys.sim_truth, LOG_TOPIC, CAN_TOPIC):
        assert counts[topic] > 0, topic
    assert nulls[keys.event] > 0  # what the stored schemas used to refuse: Event.lifecycle, reason... = null
    assert sum(counts.values()) > 1000


def _frames(path: Path) -> list[can.Message]:
    from youbot_hil.record.schemas import can_message

    return [can_message(m.json()) for m in Recording(path).messages([CAN_TOPIC])]


def _same(a: can.Message, b: can.Message) -> bool:
    return (a.arbitration_id, a.is_extended_id, a.is_remote_frame, a.dlc, bytes(a.data)) == (
        b.arbitration_id,
        b.is_extended_id,
        b.is_remote_frame,
        b.dlc,
        bytes(b.data),
    )


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_reads_back_frame_for_frame(recording: Path, tmp_path: Path, fmt: str) -> None:
    out = tmp_path / f"run{SUFFIX[fmt]}"
    assert cli_main(["export", str(recording), "--format", fmt, "-o", str(out)]) == 0
    sent = _frames(recording)
    back = list(can.LogReader(out, **({"relative_timestamp": False} if fmt == "asc" else {})))
    assert len(back) == len(sent) > 1000
    for i, (a, b) in enumerate(zip(sent, back, strict=True)):
        assert _same(a, b), (i, a, b)
    times = [(a.timestamp, b.timestamp) for a, b in zip(sent, back, strict=True)]
    t0, b0 = times[0]
    assert all(abs((b - b0) - (a - t0)) < 2e-6 for a, b in times)  # the bus's times, to the microsecond
    assert abs(b0 - t0) < (1e-3 if fmt == "asc" else 2e-6)  # ASC gives its start in milliseconds


@pytest.mark.slow
def test_candump_is_an_alias_and_bad_usage_is_one_line(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    one, two = tmp_path / "a.log", tmp_path / "b.log"
    assert cli_main(["export", str(recording), "--candump", str(one)]) == 0
    assert cli_main(["export", str(recording), "-o", str(two)]) == 0  # candump, by the suffix
    assert one.read_bytes() == two.read_bytes() and one.stat().st_size > 0
    capsys.readouterr()
    for argv in (
        ["--candump", str(one), "-o", str(two)],
        [],
        ["-o", str(tmp_path / "x.bin")],
        ["--format", "pcap", "-o", str(two)],
    ):
        assert cli_main(["export", str(recording), *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("youbot-hil export: ") and err.count("\n") == 1, err
    assert cli_main(["export", str(tmp_path / "none.mcap"), "-o", str(two)]) == 1
    assert "No such file" in capsys.readouterr().err


def _mcap(path: Path, frames: list[can.Message]) -> Path:
    """A recording of frames only, read at 1.9e9 s + i ns (the recorder's own writer, no processes)."""
    sink = McapSink(path, {})
    rec = Recorder(sink, Keys("r"), "virtual:x")
    for i, msg in enumerate(frames):
        rec.frames([msg], 1_900_000_000_000_000_000 + i)
    sink.close(rec.stats())
    return path


def test_what_a_format_cannot_hold_is_left_out_and_counted(tmp_path: Path) -> None:
    """Remote, error and CAN FD frames."""
    error = can.Message(arbitration_id=0x80, is_error_frame=True, dlc=8, data=bytes(8), timestamp=1.8e9 + 5)
    frames = [*FRAMES, error]
    path = _mcap(tmp_path / "frames.mcap", frames)
    for fmt, left_out in (("blf", 0), ("candump", 0), ("asc", 0), ("trc", 4), ("csv", 2)):
        out = tmp_path / f"f{SUFFIX[fmt]}"
        done = export_can(path, out, fmt)
        assert (done.frames, done.left_out) == (len(frames) - left_out, left_out), fmt
        assert len(list(can.LogReader(out))) == done.frames
    for i, (a, b) in enumerate(zip(frames, can.LogReader(tmp_path / "f.blf"), strict=True)):  # BLF holds them all
        ts = a.timestamp if a.timestamp > 0 else 1.9e9 + i * 1e-9  # no bus time: the time it was read
        assert b.equals(a, timestamp_delta=None, check_channel=False) and abs(b.timestamp - ts) < 2e-6, (a, b)


@pytest.mark.parametrize("start", [0.019_873, 0.000_5, 0.999_9])
def test_asc_gives_the_start_to_the_millisecond(tmp_path: Path, start: float) -> None:
    frames = [can.Message(arbitration_id=0x181, data=b"\x01", timestamp=1.8e9 + start + i) for i in range(3)]
    out = tmp_path / "f.asc"
    export_can(_mcap(tmp_path / "f.mcap", frames), out, "asc")
    back = list(can.LogReader(out, relative_timestamp=False))
    assert [round(b.timestamp - a.timestamp, 6) for a, b in zip(frames, back, strict=True)] == [
        round(back[0].timestamp - frames[0].timestamp, 6)
    ] * 3
    assert -1e-3 < back[0].timestamp - frames[0].timestamp <= 0.0  # the start, cut to the millisecond
