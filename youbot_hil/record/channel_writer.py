"""Zenoh samples and CAN frames onto the channels of a sink, with the counts of what went where.

Its own module because two processes share it: the recorder writes these channels into MCAP and
the live Foxglove view shows the same channels, so a message looks the same wherever it goes.
Which channel a sample gets, its schema and its publish_time are decided here and nowhere else.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from typing import Final

import can
import structlog
from pydantic import BaseModel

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
    can_frame_json,
    invalid_json,
    log_json,
    model_schema,
    models_by_key,
    schema_name,
)
from youbot_hil.record.sink import ChannelDef, ChannelSink, RecordingError

log = structlog.get_logger("youbot_hil.record")

MAX_EXTRA_KEYS: Final = 256  #: keys without a wire model that get a channel of their own; the rest go to /invalid
MAX_STAMP_S: Final = 1e10  #: a stamp beyond this (year 2286) is not a wall-clock time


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

    def frames(self, msgs: Sequence[can.Message], now_ns: int) -> None:
        """CAN frames received at now_ns, each with its bus timestamp as publish_time."""
        write, lag_max = self._sink.write, self.can_lag_max_s
        now_s = now_ns * 1e-9
        for msg in msgs:
            ts = msg.timestamp
            write(CAN_TOPIC, now_ns, int(ts * 1e9) if ts > 0.0 else now_ns, can_frame_json(msg))
            lag_max = max(lag_max, now_s - ts)
        self.can_frames += len(msgs)
        self.can_lag_max_s = lag_max

    def stats(self) -> dict[str, str]:
        """The counters, as MCAP metadata."""
        return {
            "samples": str(self.samples),
            "can_frames": str(self.can_frames),
            "invalid": str(self.invalid),
            "can_lag_max_s": f"{self.can_lag_max_s:.6f}",
            "by_topic": json.dumps({**self.by_topic, CAN_TOPIC: self.can_frames}, sort_keys=True),
        }
