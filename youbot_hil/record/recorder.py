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

This module is the process: it opens the session, the file and the bus, and hands them to the
loop (``recorder_loop``), which writes through a ``channel_writer.Recorder``.
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path
from typing import Any, Final

import can
import structlog
import zenoh

from youbot_hil.infra import logs
from youbot_hil.infra.allocator import return_big_blocks
from youbot_hil.infra.canbus import open_bus
from youbot_hil.infra.events import LINGER_S, EventLog, event_publisher
from youbot_hil.infra.zenoh_session import SessionError, ZenohConfig, open_session, tool_config
from youbot_hil.protocol.keys import Keys
from youbot_hil.record.channel_writer import Recorder
from youbot_hil.record.record_options import RecordOptions, recording_metadata
from youbot_hil.record.recorder_loop import Inbox, RecorderLoop, StopRequest
from youbot_hil.record.sink import McapSink, RecordingError, output_base

log = structlog.get_logger("youbot_hil.record")

INBOX_BYTES: Final = 2 << 20  #: bytes held while the loop is busy (about a second of the robot's own traffic);
#: past it samples are dropped and counted


def status_key(keys: Keys) -> str:
    """The recorder's status queryable."""
    return f"{keys.root}/recorder/status"


def connect_config(endpoints: list[str], user: str | None = None, password_file: Path | None = None) -> ZenohConfig:
    """A session that connects to every endpoint and listens on none: a client for one endpoint,
    a peer for several (a client links to the first that answers only); usrpwd when given."""
    cfg = tool_config(endpoints, user=user, password_file=password_file)
    return cfg.model_copy(update={"mode": "peer"}) if len(endpoints) > 1 else cfg


def run(opts: RecordOptions) -> int:
    """Record until SIGTERM/SIGINT or a write error; the exit code."""
    stop = StopRequest()  # from the start: a stop during start-up still finishes the file
    return_big_blocks()  # before any thread: the inbox's and the chunks' buffers go back to the OS when freed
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


def _record_to(opts: RecordOptions, keys: Keys, session: zenoh.Session, stop: StopRequest, events: EventLog) -> int:
    inbox = Inbox(INBOX_BYTES)
    # direct: on Zenoh's own thread, so that nothing queues without bound before the inbox
    sub = session.declare_subscriber(f"{keys.root}/**", zenoh.handlers.Callback(inbox, indirect=False))
    status = session.declare_queryable(status_key(keys), zenoh.handlers.RingChannel(16))
    try:
        sink = McapSink(
            output_base(opts.output, opts.robot),
            recording_metadata(opts),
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
