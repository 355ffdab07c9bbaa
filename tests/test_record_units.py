"""The recording's parts on their own: frame encoding, schemas Foxglove can read, file naming, the
reader on a torn file, candump lines, the recorder's choice of channel and time, and the layout.
"""

from __future__ import annotations

import base64
import io
import json
import random
import threading
import time
from pathlib import Path
from typing import Any

import can
import jsonschema
import pytest
import zenoh
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel, ValidationError

from youbot_hil.infra.config_files import DATA_DIR as CONFIG_DIR
from youbot_hil.infra.events import EventLog, event_publisher
from youbot_hil.infra.zenoh_session import ZenohConfig, build_config
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import EstimatorTelemetry, Event, Setpoint, schemas
from youbot_hil.record.channel_writer import Recorder
from youbot_hil.record.export import candump_line
from youbot_hil.record.mcap_writer import McapWriter
from youbot_hil.record.reader import Recording, RecordingFormatError
from youbot_hil.record.record_options import RecordOptions
from youbot_hil.record.recorder import status_key
from youbot_hil.record.recorder_loop import Inbox, RecorderLoop, StopRequest
from youbot_hil.record.schemas import (
    ANY_JSON_SCHEMA,
    CAN_TOPIC,
    FOXGLOVE_LOG_SCHEMA,
    INVALID_TOPIC,
    LOG_TOPIC,
    CanFrame,
    InvalidPayload,
    RecorderStatus,
    can_frame_json,
    can_message,
    foxglove_schema,
    log_json,
    model_schema,
    models_by_key,
)
from youbot_hil.record.sink import McapSink, RecordingError, output_base, part_path
from youbot_hil.tools.foxglove_bridge import SCENE_TOPIC, TF_TOPIC

FRAMES = [
    can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\x01\x02", timestamp=1.8e9 + 0.123456),
    can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=bytes(range(8)), timestamp=1.8e9 + 1),
    can.Message(arbitration_id=0x080, is_extended_id=False, data=b"", timestamp=1.8e9 + 2),
    can.Message(arbitration_id=0x601, is_extended_id=False, is_remote_frame=True, dlc=4, timestamp=1.8e9 + 3),
    can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(12)),
    can.Message(arbitration_id=0x124, is_extended_id=True, is_fd=True, error_state_indicator=True, data=bytes(64)),
]


def foxglove_parse(schema: dict[str, Any], path: str = "") -> None:
    """The rules of Foxglove's parseJsonSchema (@mcap/support): it throws on anything else."""
    assert schema.get("type") == "object", f"{path}: not an object"
    for name, field in schema["properties"].items():
        where = f"{path}.{name}"
        if isinstance(field.get("oneOf"), list):
            assert all(isinstance(a.get("const"), int) for a in field["oneOf"]), where
            continue
        kind = field.get("type")
        if kind == "string":
            assert field.get("contentEncoding") in (None, "base64"), where
        elif kind == "object":
            foxglove_parse(field, where)
        elif kind == "array":
            item = field["items"]
            if item.get("type") == "object":
                foxglove_parse(item, where)
            else:
                assert item.get("type") in ("boolean", "number", "integer") or (
                    item.get("type") == "string" and "contentEncoding" not in item
                ), f"{where}: array of {item.get('type')}"
        else:
            assert kind in ("boolean", "number", "integer"), f"{where}: type {kind!r}"


@pytest.mark.parametrize("msg", FRAMES, ids=lambda m: f"{m.arbitration_id:x}")
def test_can_frames_encode_to_their_schema_and_back(msg: can.Message) -> None:
    raw = can_frame_json(msg)
    frame = CanFrame.model_validate_json(raw)
    assert json.loads(raw) == frame.model_dump()
    back = can_message(json.loads(raw))
    assert back.equals(msg, timestamp_delta=1e-6)


def test_every_channel_schema_is_one_foxglove_reads() -> None:
    models: list[type[BaseModel]] = [*set(models_by_key(Keys("r")).values()), CanFrame, InvalidPayload, RecorderStatus]
    assert {m.__name__ for m in models} >= set(schemas()) - {"SimFaultScenario"}
    for model in models:
        foxglove_parse(json.loads(model_schema(model)), model.__name__)
    foxglove_parse(FOXGLOVE_LOG_SCHEMA)
    foxglove_parse(ANY_JSON_SCHEMA)
    est = json.loads(model_schema(models_by_key(Keys("r"))[Keys("r").estimator]))
    assert "J" not in est["properties"]  # a matrix: Foxglove has no form for it...
    assert est["allOf"][0]["properties"]["J"]["prefixItems"][0]["type"] == "array"  # ...the exact schema has
    # nullable items: a float64 array for Foxglove, whose items keyword covers no position of the tuple
    assert est["properties"]["excitation"] == {"type": "array", "prefixItems": [{}, {}], "items": {"type": "number"}}
    ev = json.loads(model_schema(Event))
    assert "reason" not in ev["properties"] and ev["allOf"][0]["properties"]["reason"]["anyOf"][1] == {"type": "null"}


def test_stored_schemas_accept_exactly_what_the_models_accept() -> None:
    est = json.loads(model_schema(EstimatorTelemetry))
    ok = {"k": 1, "t": 0.0, "stamp": 1.0, "estimator": "stkf", "J": [[0.0] * 8] * 3, "lam": 1.0, "trace_p": 1.0}
    ok |= {"innovation": [0.0, 0.0, 0.0], "excitation": [None, 1.5], "frozen": False}
    EstimatorTelemetry.model_validate(ok)
    jsonschema.validate(ok, est)
    for bad in ({"excitation": [None, "x"]}, {"J": [[0.0] * 7] * 3}, {"extra": 1}, {"excitation": [1.0, 1.0, 1.0]}):
        with pytest.raises(ValidationError):
            EstimatorTelemetry.model_validate(ok | bad)
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(ok | bad, est)
    sp = json.loads(model_schema(Setpoint))
    for target in ({"kind": "pose", "position": [0.1, 0.0, 0.5]}, {"kind": "hold"}, {"kind": "circle", "laps": 1}):
        jsonschema.validate({"seq": 1, "target": target}, sp)  # every alternative of the union, not the first
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"seq": 1, "target": {"kind": "pose"}}, sp)


def test_a_union_foxglove_cannot_describe_is_refused() -> None:
    class Mixed(BaseModel):
        v: int | str

    with pytest.raises(ValueError, match="no Foxglove form"):
        foxglove_schema(Mixed.model_json_schema())


def test_events_become_foxglove_logs() -> None:
    ev = Event(stamp=1.8e9, seq=7, kind="fault", message="drive 3 lost", source="daemon", reason="heartbeat")
    doc = json.loads(log_json(ev, "youbot/r/event", 1_800_000_000_123_456_789))
    assert doc == {
        "timestamp": {"sec": 1_800_000_000, "nsec": 123_456_789},
        "level": 4,
        "message": "[fault] drive 3 lost (heartbeat)",
        "name": "daemon",
        "file": "youbot/r/event",
        "line": 7,
    }
    assert set(doc) == set(FOXGLOVE_LOG_SCHEMA["required"])


def test_file_names_of_a_split_recording() -> None:
    assert part_path(Path("/d/run.mcap"), 0) == Path("/d/run.mcap")
    assert part_path(Path("/d/run.mcap"), 12) == Path("/d/run_012.mcap")
    assert output_base(Path("/d/run.mcap"), "r1") == Path("/d/run.mcap")
    assert output_base(Path("/d/runs"), "r1").parent == Path("/d/runs")
    assert output_base(Path("/d/runs"), "r1").name.startswith("r1-")


def test_a_new_recording_never_overwrites_the_parts_of_an_old_one(tmp_path: Path) -> None:
    (tmp_path / "run_002.mcap").write_bytes(b"old")
    with pytest.raises(RecordingError, match=r"run_002\.mcap: File exists"):
        McapSink(tmp_path / "run.mcap", {})
    McapSink(tmp_path / "run.mcap", {}, overwrite=True).close({})
    assert (tmp_path / "run_002.mcap").read_bytes() == b"old"
    rec = Recording(tmp_path / "run.mcap")
    assert list(rec.messages()) == [] and rec.complete and rec.metadata["recorder_stats"]["closed_by"] == "stop"


def _recorded(tmp_path: Path, feed: list[tuple[str, bytes, bool]]) -> list[tuple[str, int, int, bytes]]:
    keys = Keys("r")
    sink = McapSink(tmp_path / "r.mcap", {})
    rec = Recorder(sink, keys, "virtual:x")
    for i, (suffix, payload, put) in enumerate(feed):
        rec.sample(f"{keys.root}/{suffix}", payload, "application/json", put, 1_000 + i)
    rec.frames([can.Message(arbitration_id=1, data=b"", timestamp=0.0)], 5_000)
    sink.close(rec.stats())
    return [(m.topic, m.log_time, m.publish_time, m.data) for m in Recording(tmp_path / "r.mcap").messages()]


def test_the_recorder_picks_channel_and_publish_time(tmp_path: Path) -> None:
    setpoint = json.dumps({"target": {"kind": "hold"}}).encode()  # stamp 0: no stamp of its own
    event = Event(stamp=1.5e9, seq=1, kind="info", message="hi").model_dump_json().encode()
    extra = json.dumps({"seq": 1, "stamp": 1.6e9, "target": {"kind": "hold"}, "surprise": 1}).encode()
    got = _recorded(
        tmp_path,
        [
            ("setpoint", setpoint, True),
            ("event", event, True),
            ("setpoint", extra, True),  # not the model: an unknown field
            ("else", b"[1, 2]", True),  # a key without a model: any JSON
            ("else", json.dumps({"stamp": 1e300}).encode(), True),  # not a wall-clock stamp
            ("else", b"", False),  # a delete
        ],
    )
    topics = [g[0] for g in got]
    assert topics == [
        *("youbot/r/setpoint", "youbot/r/event", LOG_TOPIC, INVALID_TOPIC),
        *("youbot/r/else", "youbot/r/else", INVALID_TOPIC, CAN_TOPIC),
    ]
    assert got[0][1:3] == (1000, 1000)  # publish_time: the receive time
    assert got[1][2] == 1_500_000_000_000_000_000 == got[2][2]  # the event's stamp, also on /log
    bad = InvalidPayload.model_validate_json(got[3][3])
    assert "surprise" in bad.error and base64.b64decode(bad.payload) == extra
    assert got[5][1:3] == (1004, 1004)
    assert InvalidPayload.model_validate_json(got[6][3]).kind == "delete"
    assert got[7][1:3] == (5000, 5000)  # a frame without a bus timestamp


def test_a_torn_file_reads_up_to_its_last_chunk(tmp_path: Path) -> None:
    sink = McapSink(tmp_path / "t.mcap", {"versions": {"x": "1"}})
    rec = Recorder(sink, Keys("r"), "virtual:x")
    for i in range(100):
        rec.frames([can.Message(arbitration_id=i, data=b"\x01", timestamp=1.8e9 + i)], 1_000 + i)
    sink.flush()
    for i in range(100, 150):
        rec.frames([can.Message(arbitration_id=i, data=b"\x01", timestamp=1.8e9 + i)], 1_000 + i)
    sink.flush()
    data = (tmp_path / "t.mcap").read_bytes()
    sink.abandon()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[:-20])  # into the second chunk's message index... or the chunk itself
    r = Recording(torn)
    n = sum(1 for _ in r.messages())
    assert n in (100, 150) and not r.complete and r.truncated and r.metadata["versions"] == {"x": "1"}
    torn.write_bytes(data[: len(data) // 2 + 1])
    assert sum(1 for _ in Recording(torn).messages()) in range(0, 101)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingFormatError):
        list(Recording(tmp_path / "junk.mcap").messages())


@pytest.mark.parametrize("msg", FRAMES, ids=lambda m: f"{m.arbitration_id:x}")
def test_candump_lines_read_back_with_python_can(msg: can.Message, tmp_path: Path) -> None:
    line = candump_line(json.loads(can_frame_json(msg)), "can0")
    log = tmp_path / "one.log"
    log.write_text(line)
    (back,) = list(can.LogReader(str(log)))
    assert back.equals(msg, timestamp_delta=1e-6, check_channel=False)
    assert line.startswith(f"({int(msg.timestamp):010d}.") and " can0 " in line


def test_candump_error_frames_carry_the_error_flag() -> None:
    msg = can.Message(arbitration_id=0x80, is_error_frame=True, is_extended_id=True, data=bytes(8), timestamp=1.0)
    line = candump_line(json.loads(can_frame_json(msg)), "can0")
    assert line == "(0000000001.000000) can0 20000080#0000000000000000\n"


def test_the_foxglove_layout_is_well_formed() -> None:
    doc = json.loads((CONFIG_DIR / "foxglove-layout.json").read_text())
    assert set(doc) >= {"configById", "layout", "globalVariables", "playbackConfig"}

    def leaves(node: Any) -> list[str]:
        if isinstance(node, str):
            return [node]
        assert node["direction"] in ("row", "column")
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(doc["layout"])) == sorted(doc["configById"])
    keys = Keys("youbot1")
    fields = {
        f'"{key}"': set(json.loads(model_schema(model))["properties"]) for key, model in models_by_key(keys).items()
    }
    for panel, cfg in doc["configById"].items():
        kind = panel.split("!")[0]
        assert kind in ("Plot", "RosOut", "RawMessages", "3D"), panel
        if kind == "RosOut":
            assert cfg["topicToRender"] == LOG_TOPIC
        if kind == "3D":  # the live view's scene (youbot_hil.tools.foxglove_bridge)
            assert set(cfg["topics"]) == {SCENE_TOPIC, TF_TOPIC} and cfg["followTf"] == "base_footprint"
        for p in [*cfg.get("paths", []), *([cfg["xAxisPath"]] if "xAxisPath" in cfg else [])]:
            topic, _, rest = p["value"].rpartition('".')
            field = rest.split("[")[0]
            assert field in fields[topic + '"'], f"{panel}: {p['value']}"


class _Bus(can.BusABC):
    """A bus that fails on the first read, or never runs dry."""

    def __init__(self, broken: bool) -> None:
        self.broken = broken
        super().__init__(channel="fake")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.broken:
            raise can.CanOperationError("the interface went down")
        return can.Message(arbitration_id=0x181, data=b"\x01", timestamp=1.8e9), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise NotImplementedError


@pytest.mark.timeout(60)
@pytest.mark.parametrize("broken", [True, False], ids=["bus-lost", "endless-traffic"])
def test_the_loop_survives_a_lost_bus_and_stops_under_traffic(tmp_path: Path, broken: bool) -> None:
    keys = Keys("loop")
    session = zenoh.open(build_config(ZenohConfig(mode="peer", listen=[], connect=[])))
    try:
        events = session.declare_subscriber(keys.event, zenoh.handlers.RingChannel(16))
        inbox = Inbox(1 << 20)
        sub = session.declare_subscriber(f"{keys.root}/**", inbox)
        status = session.declare_queryable(status_key(keys), zenoh.handlers.RingChannel(4))
        publisher = event_publisher(session, keys.event)
        sink = McapSink(tmp_path / "l.mcap", {})
        opts = RecordOptions(robot="loop", connect=[], can="fake", output=tmp_path / "l.mcap", chunk_s=0.05)
        loop = RecorderLoop(
            Recorder(sink, keys, "fake"), sink, inbox, status, _Bus(broken), EventLog(publisher.put, "recorder"), opts
        )
        session.put(f"{keys.root}/note", b'{"a": 1}')
        stop = StopRequest()
        stop.requested = True  # the loop drains what arrived, for a bounded time, then returns
        time.sleep(0.2)  # the put reaches the inbox (a callback on Zenoh's thread)
        loop.run(stop)
        sub.undeclare()
        sink.close(loop.rec.stats())
        got = [m.topic for m in Recording(tmp_path / "l.mcap").messages()]
        assert f"{keys.root}/note" in got
        if broken:
            ev = json.loads(events.recv().payload.to_bytes())
            assert ev["kind"] == "fault" and "CAN bus lost" in ev["message"] and "went down" in ev["reason"]
            assert f"{keys.event}" in got and CAN_TOPIC not in got  # its own fault event is recorded
        else:
            assert got.count(CAN_TOPIC) >= 1
    finally:
        session.close()


class _BurstyBus(can.BusABC):
    """A bus whose frames come in bursts of ``per_burst`` every millisecond, until ``stop`` is requested;
    it counts the loop's turns (a read that found the bus dry) while the bursts come."""

    def __init__(self, stop: StopRequest, per_burst: int = 5, period_s: float = 0.001) -> None:
        self.stop, self.per_burst, self.period_s = stop, per_burst, period_s
        self.t0 = time.monotonic()
        self.sent = self.turns = 0
        super().__init__(channel="bursty")

    def _due(self) -> int:
        if self.stop.requested:
            return self.sent  # no more bursts
        return (int((time.monotonic() - self.t0) / self.period_s) + 1) * self.per_burst

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.sent >= self._due() and timeout:
            time.sleep(min(timeout, self.period_s))
        if self.sent >= self._due():
            if not self.stop.requested:
                self.turns += 1
            return None, False
        self.sent += 1
        return can.Message(arbitration_id=0x181, data=b"\x01", timestamp=time.time()), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise NotImplementedError


@pytest.mark.timeout(60)
def test_the_loop_takes_a_turn_per_pace_while_the_bus_talks_and_loses_nothing(tmp_path: Path) -> None:
    """Bursts every millisecond for 0.5 s: the loop reads them in turns of PACE_S (about 50), not one
    turn per burst (500), and every frame is in the file."""
    keys = Keys("pace")
    session = zenoh.open(build_config(ZenohConfig(mode="peer", listen=[], connect=[])))
    try:
        inbox = Inbox(1 << 20)
        status = session.declare_queryable(status_key(keys), zenoh.handlers.RingChannel(4))
        publisher = event_publisher(session, keys.event)
        sink = McapSink(tmp_path / "p.mcap", {})
        opts = RecordOptions(robot="pace", connect=[], can="bursty", output=tmp_path / "p.mcap", chunk_s=0.05)
        stop = StopRequest()
        bus = _BurstyBus(stop)
        events = EventLog(publisher.put, "recorder")
        loop = RecorderLoop(Recorder(sink, keys, "bursty"), sink, inbox, status, bus, events, opts)
        timer = threading.Timer(0.5, lambda: setattr(stop, "requested", True))
        timer.start()
        loop.run(stop)
        timer.join()
        sink.close(loop.rec.stats())
        bursts = bus.sent // bus.per_burst
        assert bursts >= 100  # the bus did talk
        assert bus.turns <= bursts / 4  # paced: one turn per PACE_S, not per burst
        assert [m.topic for m in Recording(tmp_path / "p.mcap").messages()].count(CAN_TOPIC) == bus.sent
    finally:
        session.close()


# ---------------------------------------------------------------------------------------------------- McapWriter


def _write_mcap(writer_class: type[Writer], messages: list[tuple[int, int, bytes, int, int]], chunk: int) -> bytes:
    out = io.BytesIO()
    w = writer_class(out, chunk_size=chunk, compression=CompressionType.LZ4)
    w.start(profile="", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    channels = [w.register_channel(f"/t{i}", "json", sid) for i in range(3)]
    for ch, log_ns, data, pub_ns, seq in messages:
        w.add_message(channels[ch], log_ns, data, pub_ns, seq)
    w.finish()
    return out.getvalue()


@pytest.mark.parametrize("chunk", [200, 1 << 20], ids=["many-chunks", "one-chunk"])
def test_the_recorders_mcap_writer_writes_the_very_bytes_of_mcaps_own(chunk: int) -> None:
    # log times out of order (messages of several sources interleave), sequences, empty and long data
    rng = random.Random(7)
    messages = [
        (
            rng.randrange(3),
            10**18 + rng.randrange(10**9),
            rng.randbytes(rng.choice((0, 1, 8, 300))),
            rng.randrange(2**63),
            rng.randrange(2**32),
        )
        for _ in range(2000)
    ]
    ours = McapWriter(io.BytesIO(), chunk_size=chunk)
    assert ours.fast, "the fast path is not in use with this mcap release: see record/mcap_writer.py"
    assert _write_mcap(McapWriter, messages, chunk) == _write_mcap(Writer, messages, chunk)
