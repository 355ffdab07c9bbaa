"""What a recording's channels carry: topics, schemas, and the fast encoders of the recorder.

Zenoh keys keep their wire model (youbot_hil.protocol.messages); the recorder adds three channels of its
own, defined here as pydantic models like every wire message: raw CAN frames (``/can``),
payloads that failed validation (``/invalid``, kept byte for byte) and Foxglove's well-known
``foxglove.Log`` (``/log``) so events show in Foxglove's log panel. A channel's MCAP schema is
the model's JSON schema rewritten into the subset Foxglove parses (see foxglove_schema); the
exact schemas are what ``youbot-hil schema`` prints.
"""

from __future__ import annotations

import base64
import binascii
import json
from typing import Any, Final

import can
from pydantic import BaseModel, ConfigDict, Field

from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import (
    Command,
    EstimatorTelemetry,
    Event,
    Setpoint,
    SimFault,
    SimTruth,
    StateTelemetry,
    Status,
    TimingTelemetry,
)

CAN_TOPIC: Final = "/can"
LOG_TOPIC: Final = "/log"
INVALID_TOPIC: Final = "/invalid"
RECORDER_TOPICS: Final = (CAN_TOPIC, LOG_TOPIC, INVALID_TOPIC)

SCHEMA_ENCODING: Final = "jsonschema"
MESSAGE_ENCODING: Final = "json"
ANY_JSON: Final = "youbot_hil.AnyJson"
FOXGLOVE_LOG: Final = "foxglove.Log"


class CanFrame(BaseModel):
    """One raw CAN frame as the recorder's bus saw it (``/can``); timestamp is the bus's, in s."""

    model_config = ConfigDict(extra="forbid", title="youbot_hil.CanFrame")

    timestamp: float = Field(description="bus timestamp (s since the epoch)")
    id: int = Field(ge=0, le=0x1FFFFFFF, description="arbitration id")
    extended: bool
    rtr: bool
    error: bool
    dlc: int = Field(ge=0, le=64)
    data: str = Field(pattern=r"^([0-9a-f]{2})*$", description="payload bytes, lowercase hex")
    fd: bool
    brs: bool
    esi: bool


class InvalidPayload(BaseModel):
    """A Zenoh sample whose payload was not JSON or not its key's model (``/invalid``), kept whole."""

    model_config = ConfigDict(extra="forbid", title="youbot_hil.InvalidPayload")

    key: str
    kind: str = Field(description="put or delete")
    encoding: str = Field(description="the sample's Zenoh encoding")
    error: str = Field(description="why it was not valid")
    size: int = Field(ge=0)
    payload: str = Field(json_schema_extra={"contentEncoding": "base64"}, description="the payload, base64")


#: foxglove.Log as Foxglove publishes it (foxglove/schemas, jsonschema/Log.json), the classic fields
FOXGLOVE_LOG_SCHEMA: Final[dict[str, Any]] = {
    "title": FOXGLOVE_LOG,
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
            },
            "description": "Timestamp of log message",
        },
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {"title": name, "const": value}
                for value, name in enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))
            ],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

ANY_JSON_SCHEMA: Final[dict[str, Any]] = {
    "title": ANY_JSON,
    "description": "a key with no wire model: any JSON",
    "type": "object",
    "properties": {},
    "additionalProperties": True,
}

#: foxglove.LogLevel of each event kind
LOG_LEVELS: Final[dict[str, int]] = {
    "fault": 4,
    "rejected": 3,
    "warning": 3,
    "lifecycle": 2,
    "info": 2,
    "recovered": 2,
}


def models_by_key(keys: Keys) -> dict[str, type[BaseModel]]:
    """The wire model of each of the robot's keys (status is a queryable, recorded if ever put)."""
    return {
        keys.state: StateTelemetry,
        keys.estimator: EstimatorTelemetry,
        keys.timing: TimingTelemetry,
        keys.event: Event,
        keys.status: Status,
        keys.setpoint: Setpoint,
        keys.cmd: Command,
        keys.sim_truth: SimTruth,
        keys.sim_fault: SimFault,
        keys.sim_event: Event,
    }


#: the JSON Schema dialect of pydantic's schemas, and so of every channel's (prefixItems, $defs)
JSON_SCHEMA_DIALECT: Final = "https://json-schema.org/draft/2020-12/schema"
#: what a view of a field is made of: Foxglove's parser reads nothing else
_SCALARS: Final = frozenset({"string", "number", "integer", "boolean"})


def foxglove_schema(schema: dict[str, Any]) -> dict[str, Any]:
    """A model's JSON schema as a channel schema that Foxglove parses and a validator checks exactly.

    Foxglove's parser (parseJsonSchema of @mcap/support) reads ``type``, ``properties``, ``items``
    and ``contentEncoding``, one type per field, and refuses the whole channel on anything else it
    meets there: ``"type": ["number", "null"]``, ``"type": "null"``, a field without a type, an array
    of arrays. A validator applies every keyword. So the schema is two in one (JSON Schema 2020-12):

    - at the top, Foxglove's view: names and types only, loose enough to accept every valid message.
      A field it has no form for is left out of the view (still in every message, undescribed): a
      nullable one, a matrix, one of any type. A union of objects is merged (the fields the
      alternatives agree on), a tuple is an array of its items' type (with nullable items, ``items``
      covers no position: ``prefixItems`` of ``{}`` come first);
    - under ``allOf``, the model's own schema (its ``$defs`` at the top), exact: nullability, ranges,
      tuples, unions, matrices. Foxglove does not read it.

    A union of different types is refused (Foxglove could not show it): give the field one type.
    """
    defs: dict[str, Any] = schema.get("$defs", {})

    def resolve(node: dict[str, Any]) -> dict[str, Any]:
        ref = node.get("$ref")
        if not isinstance(ref, str):
            return node
        return resolve({**defs[ref.rsplit("/", 1)[-1]], **{k: v for k, v in node.items() if k != "$ref"}})

    def view(node: dict[str, Any]) -> tuple[dict[str, Any] | None, bool]:
        """(Foxglove's view of node without its null alternative, or None; whether node allows null)."""
        node = resolve(node)
        alternatives = node.get("anyOf", node.get("oneOf"))
        if alternatives is not None:
            alts = [resolve(a) for a in alternatives]
            rest = [a for a in alts if a.get("type") != "null"]
            nullable = len(rest) < len(alts)
            if len(rest) == 1:
                return view(rest[0])[0], nullable
            if not all(a.get("type") == "object" for a in rest):
                raise ValueError(f"no Foxglove form for a union of {[a.get('type') for a in rest]}")
            merged: dict[str, Any] = {}
            dropped: set[str] = set()
            for a in rest:
                for name, prop in (view(a)[0] or {}).get("properties", {}).items():
                    if merged.setdefault(name, prop) != prop:
                        dropped.add(name)  # the alternatives disagree: no view accepts both
            props = {name: prop for name, prop in merged.items() if name not in dropped}
            return {"type": "object", "properties": props}, nullable
        kind = node.get("type")
        if kind == "object":
            props = {}
            for name, prop in node.get("properties", {}).items():
                v, nullable = view(prop)
                if v is not None and not nullable:
                    props[name] = v
            return {"type": "object", "properties": props}, False
        if kind == "array":
            prefix: list[dict[str, Any]] = node.get("prefixItems", [])
            extra = node.get("items")
            items = [view(i) for i in [*prefix, *([extra] if isinstance(extra, dict) else [])]]
            first = items[0][0] if items else None
            if first is None or first["type"] == "array" or any(v != first for v, _ in items):
                return None, False  # a matrix, an array of anything, or a tuple of different types
            if not any(nullable for _, nullable in items):
                return {"type": "array", "items": first}, False
            if len(items) > len(prefix):
                return None, False  # a list of nullable items: items would have to cover them
            return {"type": "array", "prefixItems": [{} for _ in prefix], "items": first}, False
        if kind in _SCALARS:
            encoding = node.get("contentEncoding")
            return {"type": kind, **({"contentEncoding": encoding} if encoding else {})}, False
        return None, False

    top, _ = view(schema)
    if top is None or top["type"] != "object":
        raise ValueError("a channel's schema must describe an object")
    notes: dict[str, Any] = {k: schema[k] for k in ("title", "description") if k in schema}
    exact = {k: v for k, v in schema.items() if k != "$defs"}
    return {"$schema": JSON_SCHEMA_DIALECT, **notes, **top, **({"$defs": defs} if defs else {}), "allOf": [exact]}


def model_schema(model: type[BaseModel]) -> bytes:
    """The MCAP schema data of a model (see foxglove_schema)."""
    return json.dumps(foxglove_schema(model.model_json_schema()), separators=(",", ":")).encode()


def schema_name(model: type[BaseModel]) -> str:
    """The name a model's schema has in a recording (the name the Zenoh encoding carries)."""
    title = model.model_config.get("title")
    return title if isinstance(title, str) else model.__name__


_CAN_JSON: Final = (
    b'{"timestamp":%.6f,"id":%d,"extended":%s,"rtr":%s,"error":%s,"dlc":%d,"data":"%s","fd":%s,"brs":%s,"esi":%s}'
)
_BOOL: Final = (b"false", b"true")


def can_frame_json(msg: can.Message) -> bytes:
    """A CanFrame, formatted by hand: this runs for every frame on the bus."""
    b = _BOOL
    return _CAN_JSON % (
        msg.timestamp,
        msg.arbitration_id,
        b[msg.is_extended_id],
        b[msg.is_remote_frame],
        b[msg.is_error_frame],
        msg.dlc,
        binascii.hexlify(msg.data),
        b[msg.is_fd],
        b[msg.bitrate_switch],
        b[msg.error_state_indicator],
    )


def can_message(frame: dict[str, Any]) -> can.Message:
    """The python-can message of a recorded CanFrame (decoded JSON)."""
    return can.Message(
        timestamp=frame["timestamp"],
        arbitration_id=frame["id"],
        is_extended_id=frame["extended"],
        is_remote_frame=frame["rtr"],
        is_error_frame=frame["error"],
        dlc=frame["dlc"],
        data=bytes.fromhex(frame["data"]),
        is_fd=frame["fd"],
        bitrate_switch=frame["brs"],
        error_state_indicator=frame["esi"],
    )


def invalid_json(key: str, kind: str, encoding: str, error: str, payload: bytes) -> bytes:
    """An InvalidPayload carrying payload exactly (base64)."""
    return json.dumps(
        {
            "key": key,
            "kind": kind,
            "encoding": encoding,
            "error": error,
            "size": len(payload),
            "payload": base64.b64encode(payload).decode("ascii"),
        },
        separators=(",", ":"),
    ).encode()


def log_json(event: Event, key: str, stamp_ns: int) -> bytes:
    """The foxglove.Log of an event, named after its source, filed under its key."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    text = f"[{event.kind}] {event.message}" + (f" ({event.reason})" if event.reason else "")
    return json.dumps(
        {
            "timestamp": {"sec": sec, "nsec": nsec},
            "level": LOG_LEVELS.get(event.kind, 0),
            "message": text,
            "name": event.source,
            "file": key,
            "line": max(event.seq, 0),
        },
        separators=(",", ":"),
    ).encode()


class RecorderStatus(BaseModel):
    """What the recorder's status queryable (``youbot/<robot>/recorder/status``) answers."""

    model_config = ConfigDict(extra="forbid", title="youbot_hil.RecorderStatus")

    robot: str
    stamp: float
    file: str = Field(description="the file being written")
    files: list[str]
    samples: int = Field(description="Zenoh samples received")
    can_frames: int
    invalid: int = Field(description="samples kept on /invalid")
    messages: int = Field(description="messages written, all channels and files")
    flushed: int = Field(description="messages of the current file in closed chunks (safe from a crash)")
    by_topic: dict[str, int]
    can_lag_max_s: float = Field(description="largest age of a CAN frame when the recorder read it")
    dropped: int = Field(0, description="Zenoh samples not recorded: they came while the inbox was full")
