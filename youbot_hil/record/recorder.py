"""``youbot-hil record``: every Zenoh message under the robot's prefix and every CAN frame, into MCAP.

A process of its own, so recording never takes time from the control loop, and one more
participant everywhere: a Zenoh subscriber on ``youbot/<robot>/**`` (into an inbox bounded in bytes,
which counts what it must drop) and its own python-can bus (on the socketcand hub it is one
more client and sees every frame). Each Zenoh key gets a channel with its wire model's schema;
a payload that is not JSON or not its model is still kept, whole, on ``/invalid``; events also
go to ``/log`` as foxglove.Log. log_time is when the recorder read the message (a wall clock
that never steps back), publish_time the message's own stamp (the bus timestamp for frames).

Chunks close at least every ``chunk_s``; SIGTERM/SIGINT finish the file with its summary. If
the file cannot be written (disk full, read-only, no such folder) recording stops: a fault
event on ``youbot/<robot>/event`` (source "recorder"), one clear line on stderr, exit 1. If the
CAN bus goes away, a fault event, Zenoh is still recorded, and the bus is tried again every
second. A status queryable at ``youbot/<robot>/recorder/status`` reports the counts.
"""

from __future__ import annotations

import json
import platform
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from importlib import metadata as pkg_metadata
from pathlib import Path
from types import FrameType
from typing import Any, Final

import can
import structlog
import zenoh
from pydantic import BaseModel

from youbot_hil import __version__
from youbot_hil.infra import logs
from youbot_hil.infra.canbus import open_bus
from youbot_hil.infra.events import LINGER_S, EventLog, event_publisher
from youbot_hil.infra.zenoh_session import SessionError, ZenohConfig, json_encoding, open_session, tool_config
from youbot_hil.protocol.inbound import Rejection, decode, decode_any
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import Event
from youbot_hil.record.schemas import (
    ANY_JSON,
    ANY_JSON_SCHEMA,
    CAN_TOPIC,
    FOXGLOVE_LOG,
    FOXGLOVE_LOG_SCHEMA,
    INVALID_TOPIC,
    LOG_TOPIC,
    CanFrame,
    InvalidPayload,
    RecorderStatus,
    can_frame_json,
    invalid_json,
    log_json,
    model_schema,
    models_by_key,
    schema_name,
)
from youbot_hil.record.sink import ChannelDef, ChannelSink, McapSink, RecordingError, output_base
from youbot_hil.system.config import DaemonConfig

log = structlog.get_logger("youbot_hil.record")

MAX_EXTRA_KEYS: Final = 256  #: keys without a wire model that get a channel of their own; the rest go to /invalid
POLL_S: Final = 0.01  #: longest wait for a CAN frame before the Zenoh ring is drained again
INBOX_BYTES: Final = 4 << 20  #: bytes held while the loop is busy; past it samples are dropped and counted
ITEM_OVERHEAD: Final = 256  #: what a held sample costs besides its payload (key, encoding, Python objects)
FRAMES_PER_TURN: Final = 2000  #: CAN frames read in a row before the Zenoh samples get their turn
SAMPLES_PER_TURN: Final = 5000  #: Zenoh samples written in a row before the CAN frames get their turn
MAX_STAMP_S: Final = 1e10  #: a stamp beyond this (year 2286) is not a wall-clock time
STOP_DRAIN_S: Final = 0.2  #: after a stop request, how long to go on writing what keeps coming...
STOP_QUIET_S: Final = 0.05  #: ... unless nothing came for this long
DEAD_SPINS: Final = 50  #: empty waits in a row spent on the CPU: the bus connection is gone
REOPEN_S: Final = 1.0  #: how often to try a lost bus again


_STATUS_ENCODING: Final = json_encoding(schema_name(RecorderStatus))


def status_key(keys: Keys) -> str:
    """The recorder's status queryable."""
    return f"{keys.root}/recorder/status"


def connect_config(endpoints: list[str], user: str | None = None, password_file: Path | None = None) -> ZenohConfig:
    """A session that connects to every endpoint and listens on none: a client for one endpoint,
    a peer for several (a client links to the first that answers only); usrpwd when given."""
    cfg = tool_config(endpoints, user=user, password_file=password_file)
    return cfg.model_copy(update={"mode": "peer"}) if len(endpoints) > 1 else cfg


def versions() -> dict[str, str]:
    """Versions of what wrote the recording."""
    out = {"youbot-hil": __version__, "python": platform.python_version()}
    for dist in ("mcap", "eclipse-zenoh", "python-can", "pydantic"):
        try:
            out[dist] = pkg_metadata.version(dist)
        except pkg_metadata.PackageNotFoundError:
            out[dist] = "unknown"
    return out


class WallClock:
    """Nanoseconds since the epoch, read from the monotonic clock: it never steps back."""

    def __init__(self) -> None:
        self._offset = time.time_ns() - time.monotonic_ns()

    def now_ns(self) -> int:
        """Now, in ns since the epoch."""
        return self._offset + time.monotonic_ns()


def _stamp_ns(stamp: object, default: int) -> int:
    if isinstance(stamp, (int, float)) and 0.0 < stamp < MAX_STAMP_S:
        return int(stamp * 1e9)
    return default


class Recorder:
    """Turns Zenoh samples and CAN frames into messages of a sink (a recording, or the live Foxglove view)
    and counts them: every channel is the same wherever it goes."""

    def __init__(self, sink: ChannelSink, keys: Keys, can_bus: str | None, max_bytes: int = 131_072) -> None:
        self._sink = sink
        self._models = models_by_key(keys)
        self._max_bytes = max_bytes
        self._extra_keys = 0
        self.samples = 0
        self.invalid = 0
        self.can_frames = 0
        self.can_lag_max_s = 0.0
        self.by_topic: dict[str, int] = {}
        sink.define(INVALID_TOPIC, ChannelDef(schema_name(InvalidPayload), model_schema(InvalidPayload)))
        sink.define(LOG_TOPIC, ChannelDef(FOXGLOVE_LOG, json.dumps(FOXGLOVE_LOG_SCHEMA).encode()))
        if can_bus is not None:
            sink.define(CAN_TOPIC, ChannelDef(schema_name(CanFrame), model_schema(CanFrame), {"bus": can_bus}))

    def _define(self, key: str, model: type[BaseModel] | None, encoding: str) -> None:
        meta = {"zenoh_key": key, "zenoh_encoding": encoding}
        if model is None:
            self._sink.define(key, ChannelDef(ANY_JSON, json.dumps(ANY_JSON_SCHEMA).encode(), meta))
        else:
            self._sink.define(key, ChannelDef(schema_name(model), model_schema(model), meta))

    def _count(self, topic: str) -> None:
        self.by_topic[topic] = self.by_topic.get(topic, 0) + 1

    def sample(self, key: str, payload: bytes, encoding: str, put: bool, now_ns: int) -> BaseModel | None:
        """One Zenoh sample: on its key's channel if valid, else whole on /invalid; the message if it
        was its key's model. Never raises but for the recording itself (RecordingError): a sample that
        trips the recorder is kept as invalid."""
        self.samples += 1
        try:
            return self._sample(key, payload, encoding, put, now_ns)
        except RecordingError:
            raise
        except Exception as err:  # last resort: what a sender puts can never end the recording
            log.exception("sample not recorded normally", key=key[:200], bytes=len(payload))
            self._invalid(key, put, encoding, f"recorder error: {type(err).__name__}", payload, now_ns)
            return None

    def _sample(self, key: str, payload: bytes, encoding: str, put: bool, now_ns: int) -> BaseModel | None:
        model = self._models.get(key)
        if not self._sink.defined(key):
            if model is None and self._extra_keys >= MAX_EXTRA_KEYS:
                self._invalid(
                    key, put, encoding, f"no channel: over {MAX_EXTRA_KEYS} keys without a model", payload, now_ns
                )
                return None
            self._extra_keys += model is None
            self._define(key, model, encoding)
        stamp_ns = now_ns
        value: BaseModel | None = None
        error: str | None = None
        if not put:
            error = "delete"
        elif model is not None:
            decoded = decode(model, key, payload, self._max_bytes)
            if isinstance(decoded, Rejection):
                error = decoded.reason
            else:
                value = decoded
                stamp_ns = _stamp_ns(getattr(value, "stamp", None), now_ns)
        else:
            doc = decode_any(key, payload, self._max_bytes)
            if isinstance(doc, Rejection):
                error = doc.reason
            else:
                stamp_ns = _stamp_ns(doc.get("stamp") if isinstance(doc, dict) else None, now_ns)
        if error is not None:
            self._invalid(key, put, encoding, error, payload, now_ns)
            return None
        self._sink.write(key, now_ns, stamp_ns, payload)
        self._count(key)
        if isinstance(value, Event):
            self._sink.write(LOG_TOPIC, now_ns, stamp_ns, log_json(value, key, stamp_ns))
            self._count(LOG_TOPIC)
        return value

    def _invalid(self, key: str, put: bool, encoding: str, error: str, payload: bytes, now_ns: int) -> None:
        self.invalid += 1
        self._sink.write(
            INVALID_TOPIC, now_ns, now_ns, invalid_json(key, "put" if put else "delete", encoding, error, payload)
        )
        self._count(INVALID_TOPIC)

    def frame(self, msg: can.Message, now_ns: int) -> None:
        """One CAN frame, with the bus timestamp as publish_time."""
        ts = msg.timestamp
        self._sink.write(CAN_TOPIC, now_ns, int(ts * 1e9) if ts > 0.0 else now_ns, can_frame_json(msg))
        self.can_frames += 1
        lag = now_ns * 1e-9 - ts
        self.can_lag_max_s = max(self.can_lag_max_s, lag)

    def stats(self) -> dict[str, str]:
        """The counters, as MCAP metadata."""
        return {
            "samples": str(self.samples),
            "can_frames": str(self.can_frames),
            "invalid": str(self.invalid),
            "can_lag_max_s": f"{self.can_lag_max_s:.6f}",
            "by_topic": json.dumps({**self.by_topic, CAN_TOPIC: self.can_frames}, sort_keys=True),
        }


@dataclass(frozen=True)
class RecordOptions:
    """Everything ``youbot-hil record`` needs."""

    robot: str
    connect: list[str]
    can: str | None
    output: Path
    user: str | None = None
    password_file: Path | None = None
    split_bytes: int = 0
    split_s: float = 0.0
    chunk_s: float = 1.0
    overwrite: bool = False
    config: DaemonConfig = field(default_factory=DaemonConfig)
    config_path: Path | None = None


def _metadata(opts: RecordOptions) -> dict[str, dict[str, str]]:
    meta = {
        "versions": versions(),
        "recording": {
            "robot": opts.robot,
            "zenoh_connect": json.dumps(opts.connect),
            "can": opts.can or "",
            "chunk_s": str(opts.chunk_s),
            "split_bytes": str(opts.split_bytes),
            "split_s": str(opts.split_s),
        },
    }
    if opts.config_path is not None:
        meta["config"] = {
            "path": str(opts.config_path),
            "toml": opts.config_path.read_text(encoding="utf-8"),
            "json": opts.config.model_dump_json(),
        }
    return meta


class StopRequest:
    """SIGTERM/SIGINT handler: asks the loop to finish."""

    requested = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True


def run(opts: RecordOptions) -> int:
    """Record until SIGTERM/SIGINT or a write error; the exit code."""
    stop = StopRequest()  # from the start: a stop during start-up still finishes the file
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    logs.configure(opts.config.logging.level, opts.config.logging.format)
    keys = Keys(opts.robot)
    try:
        session = open_session(connect_config(opts.connect, opts.user, opts.password_file), listen=False)
    except SessionError as err:
        print(f"youbot-hil record: {err}", file=sys.stderr)
        return 1
    try:
        return _record(opts, keys, session, stop)
    finally:
        try:
            session.close()
        except zenoh.ZError as err:
            log.warning("zenoh session close failed", error=str(err))


def _fail(events: EventLog, what: str, err: Exception, **detail: Any) -> int:
    events.put("fault", f"recording stopped: {what}", reason=str(err), detail=detail)
    print(f"youbot-hil record: {what}: {err}", file=sys.stderr)
    return 1


def _record(opts: RecordOptions, keys: Keys, session: zenoh.Session, stop: StopRequest) -> int:
    publisher = event_publisher(session, keys.event)
    events = EventLog(publisher.put, "recorder", log)
    try:
        return _record_to(opts, keys, session, stop, events)
    finally:
        time.sleep(LINGER_S)  # the last event must leave before the session closes (peers too)
        publisher.undeclare()


class Inbox:
    """Zenoh samples waiting for the recorder's loop, bounded in bytes, with the drops counted.

    Filled by a callback on Zenoh's thread, which the daemon's loop avoids (it would take the GIL at
    the sender's pace) but the recorder can afford: it keeps no deadline, and only a callback can
    bound the bytes held (a RingChannel counts samples, and a sender can make each one 128 KiB)
    and count exactly what it had to drop.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._q: deque[tuple[str, bytes, str, bool]] = deque()
        self._lock = threading.Lock()
        self.bytes = 0
        self.dropped = 0  #: samples refused because the inbox was full

    def __call__(self, sample: zenoh.Sample) -> None:
        """On Zenoh's thread: keep the sample if it fits."""
        size = len(sample.payload) + ITEM_OVERHEAD
        with self._lock:
            if self.bytes + size > self.max_bytes:
                self.dropped += 1
                return
            self.bytes += size
        item = (
            str(sample.key_expr),
            sample.payload.to_bytes(),
            str(sample.encoding),
            sample.kind == zenoh.SampleKind.PUT,
        )
        self._q.append(item)

    def pop(self) -> tuple[str, bytes, str, bool] | None:
        """The oldest sample, or None."""
        try:
            item = self._q.popleft()
        except IndexError:
            return None
        with self._lock:
            self.bytes -= len(item[1]) + ITEM_OVERHEAD
        return item


def _record_to(opts: RecordOptions, keys: Keys, session: zenoh.Session, stop: StopRequest, events: EventLog) -> int:
    inbox = Inbox(INBOX_BYTES)
    sub = session.declare_subscriber(f"{keys.root}/**", inbox)
    status = session.declare_queryable(status_key(keys), zenoh.handlers.RingChannel(16))
    try:
        sink = McapSink(
            output_base(opts.output, opts.robot),
            _metadata(opts),
            split_bytes=opts.split_bytes,
            split_s=opts.split_s,
            overwrite=opts.overwrite,
        )
    except RecordingError as err:
        return _fail(events, "cannot create the recording", err, file=str(err.path))
    bus: can.BusABC | None = None
    try:
        if opts.can is not None:
            try:
                bus = open_bus(opts.can)
            except (can.CanError, OSError, ValueError) as err:
                sink.close({"error": f"CAN bus {opts.can}: {err}"})
                return _fail(events, f"cannot open the CAN bus {opts.can}", err)
        recorder = Recorder(sink, keys, opts.can, opts.config.zenoh.max_message_bytes)
        loop = RecorderLoop(recorder, sink, inbox, status, bus, events, opts)
        events.put("info", f"recording to {sink.path}", detail={"file": str(sink.path)})
        log.info("recording", file=str(sink.path), robot=opts.robot, zenoh=opts.connect, can=opts.can)
        loop.run(stop)
        sink.close({**loop.rec.stats(), "dropped": str(inbox.dropped)})
    except RecordingError as err:
        sink.abandon()
        hint = f"youbot-hil mcap recover {err.path} FIXED.mcap restores it up to its last closed chunk"
        return _fail(events, "cannot write the recording", err, file=str(err.path), hint=hint)
    finally:
        sub.undeclare()  # no callback after this
        if bus is not None:
            bus.shutdown()
    events.put("info", "recording stopped", detail={"files": [str(p) for p in sink.files], "messages": sink.total})
    log.info("recording stopped", files=[str(p) for p in sink.files], **loop.rec.stats())
    return 0


class RecorderLoop:
    """The recorder's one thread: CAN frames, Zenoh samples, status queries, chunk flushes."""

    def __init__(
        self,
        rec: Recorder,
        sink: McapSink,
        inbox: Inbox,
        status: zenoh.Queryable[zenoh.handlers.Handler[zenoh.Query]],
        bus: can.BusABC | None,
        events: EventLog,
        opts: RecordOptions,
    ) -> None:
        self.rec = rec
        self._sink = sink
        self._inbox = inbox
        self._status = status
        self._dropped_reported = 0
        self._dropped_at = 0.0
        self._bus = bus
        self._events = events
        self._opts = opts
        self._clock = WallClock()
        self._spins = 0  #: waits in a row that burnt the CPU instead of sleeping
        self._reopen_at = 0.0

    def run(self, stop: StopRequest) -> None:
        """Until a stop request, then for at most STOP_DRAIN_S more (until STOP_QUIET_S without anything
        new), to write what already arrived."""
        chunk_ns = int(self._opts.chunk_s * 1e9)
        next_flush = time.monotonic_ns() + chunk_ns
        busy = False
        drain_until: float | None = None
        last_got = time.monotonic()
        while True:
            if stop.requested and drain_until is None:
                drain_until = time.monotonic() + STOP_DRAIN_S
            got = self._frames(0.0 if busy or drain_until else POLL_S) + self._samples()
            busy = got > 0
            self._answer_status()
            if time.monotonic_ns() >= next_flush:
                index = self._sink.index
                self._sink.flush()
                next_flush = time.monotonic_ns() + chunk_ns
                if self._sink.index != index:  # no event: it would be recorded, and split the file again
                    log.info("recording split", file=str(self._sink.path), part=self._sink.index)
            now = time.monotonic()
            if busy:
                last_got = now
            elif drain_until is not None:
                time.sleep(0.005)  # the last samples are delivered by Zenoh's thread
            if drain_until is not None and (now - last_got > STOP_QUIET_S or now > drain_until):
                return

    def _frames(self, wait_s: float) -> int:
        bus = self._bus
        if bus is None:
            self._reopen()
            if wait_s:
                time.sleep(wait_s)
            return 0
        n = 0
        try:
            cpu = time.thread_time()
            msg = bus.recv(wait_s)
            if msg is None and wait_s:
                # python-can's socketcand client reports a closed connection (the hub drops a client
                # that falls too far behind) by spinning through every wait instead of sleeping in it
                self._spins = self._spins + 1 if time.thread_time() - cpu > wait_s / 2 else 0
                if self._spins >= DEAD_SPINS:
                    self._lost("the connection to the bus closed")
            while msg is not None:
                self.rec.frame(msg, self._clock.now_ns())
                n += 1
                if n >= FRAMES_PER_TURN:
                    break
                msg = bus.recv(0.0)
        except can.CanError as err:
            self._lost(str(err))
        return n

    def _lost(self, reason: str) -> None:
        """Keep recording Zenoh, say from when CAN is missing, and try the bus again every REOPEN_S."""
        self._events.put("fault", "CAN bus lost: recording Zenoh only", reason=reason, detail={"bus": self._opts.can})
        if self._bus is not None:
            self._bus.shutdown()
        self._bus = None
        self._spins = 0
        self._reopen_at = time.monotonic() + REOPEN_S

    def _reopen(self) -> None:
        if self._opts.can is None or time.monotonic() < self._reopen_at:
            return
        try:
            self._bus = open_bus(self._opts.can)
        except (can.CanError, OSError, ValueError) as err:
            log.info("CAN bus still lost", bus=self._opts.can, error=str(err))
            self._reopen_at = time.monotonic() + REOPEN_S
            return
        self._events.put("recovered", "CAN bus back: recording it again", detail={"bus": self._opts.can})

    def _samples(self) -> int:
        n = 0
        now = self._clock.now_ns
        while n < SAMPLES_PER_TURN and (item := self._inbox.pop()) is not None:
            n += 1
            key, payload, encoding, put = item
            self.rec.sample(key, payload, encoding, put, now())
        dropped = self._inbox.dropped
        if dropped > self._dropped_reported and time.monotonic() - self._dropped_at >= 1.0:
            self._events.put(
                "warning",
                f"{dropped - self._dropped_reported} Zenoh samples not recorded: the recorder's inbox was full",
                reason="inbox full",
                detail={"dropped": dropped, "inbox_bytes": self._inbox.max_bytes},
            )
            self._dropped_reported, self._dropped_at = dropped, time.monotonic()
        return n

    def _answer_status(self) -> None:
        while (query := self._status.try_recv()) is not None:
            with query:
                query.reply(query.key_expr, self._status_json(), encoding=_STATUS_ENCODING)

    def _status_json(self) -> bytes:
        rec, sink = self.rec, self._sink
        status = RecorderStatus(
            robot=self._opts.robot,
            stamp=time.time(),
            file=str(sink.path),
            files=[str(p) for p in sink.files],
            samples=rec.samples,
            can_frames=rec.can_frames,
            invalid=rec.invalid,
            messages=sink.total,
            flushed=sink.flushed,
            by_topic={**rec.by_topic, CAN_TOPIC: rec.can_frames},
            dropped=self._inbox.dropped,
            can_lag_max_s=rec.can_lag_max_s,
        )
        return status.model_dump_json().encode()
