"""The one way an inbound payload becomes a wire model: anything a sender puts is hostile until here.

Every process that takes messages from Zenoh (the daemon's setpoints and commands, the recorder's
channels, the emulator's fault injections) decodes them with ``decode``, in this order: the size
cap (before anything is copied or parsed); a bounded JSON parse (jiter: a recursion limit, no
duplicate keys, which JSON allows and which would let ``{"command":"estop","command":"reset"}``
read as two things); then the pydantic model in strict mode (no string or bool becomes a number).
Nothing in here raises: every failure is a ``Rejection`` with a reason and, when the payload still
had one, the sender's ``seq``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

import jiter
from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)

MAX_KEY_CHARS = 200  #: a key expression is quoted in a rejection up to this length


@dataclass(frozen=True)
class Rejection:
    """Why an inbound message was not used."""

    key: str
    reason: str
    size: int
    rate_limited: bool = False
    seq: int | None = None  #: the sender's sequence number, when the payload still had one


def quoted_key(key: str) -> str:
    """A sender-chosen key, short enough for an event or a log line."""
    return key if len(key) <= MAX_KEY_CHARS else key[:MAX_KEY_CHARS] + "…"


def parse_json(payload: bytes) -> Any:
    """The JSON document of payload; ValueError (with line and column) when it is not one.

    Bounded: jiter stops at its recursion limit instead of exhausting the stack, and a key given
    twice in one object is an error. NaN and Infinity are parsed so that the model can refuse
    them with its own message ("finite number").
    """
    return jiter.from_json(payload, allow_inf_nan=True, catch_duplicate_keys=True, cache_mode="none")


def _seq(doc: Any) -> int | None:
    seq = doc.get("seq") if isinstance(doc, dict) else None
    return seq if isinstance(seq, int) and not isinstance(seq, bool) and 0 <= seq < 2**63 else None


def first_errors(err: ValidationError, n: int = 3) -> str:
    """The first n validation errors as ``field: message``, and how many more there were."""
    errors = err.errors(include_url=False, include_input=False)
    parts = [f"{'.'.join(str(p) for p in e['loc']) or '(message)'}: {e['msg']}" for e in errors[:n]]
    more = len(errors) - n
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def decode(model: type[M], key: str, payload: bytes, max_bytes: int) -> M | Rejection:
    """payload as a model (strict types), or the Rejection that says why not."""
    size = len(payload)
    if size > max_bytes:
        return Rejection(quoted_key(key), f"payload of {size} bytes exceeds {max_bytes}", size)
    try:
        doc = parse_json(payload)
    except ValueError as err:
        return Rejection(quoted_key(key), f"Invalid JSON: {err}", size)
    try:
        return model.model_validate_json(payload, strict=True)
    except ValidationError as err:
        return Rejection(quoted_key(key), f"invalid {model.__name__.lower()}: {first_errors(err)}", size, seq=_seq(doc))


def decode_any(key: str, payload: bytes, max_bytes: int) -> Any:
    """The JSON document of a payload no model is known for, or a Rejection."""
    size = len(payload)
    if size > max_bytes:
        return Rejection(quoted_key(key), f"payload of {size} bytes exceeds {max_bytes}", size)
    try:
        return parse_json(payload)
    except ValueError as err:
        return Rejection(quoted_key(key), f"Invalid JSON: {err}", size)
