"""A hostile sender: what an outside tester with control rights can put on a robot's Zenoh keys.

Run as a script by file path (``python hostile_sender.py ...``): it deliberately imports nothing of
youbot_hil, and knows the robot only by its key space and the JSON schemas that ``youbot-hil
schema`` publishes. It sends payload classes known to have broken such systems (nesting bombs,
duplicate keys, strings and bools where numbers belong, oversized and binary payloads, keys
below the real ones, a command that names estop in its text), hypothesis-generated payloads
made from the schemas and then made invalid, and floods; and writes what it sent, per key, as
JSON. hypothesis-jsonschema would build the strategies from the schemas, but its last release does
not run on current hypothesis, so the few JSON Schema keywords the wire models use are walked here.
"""

from __future__ import annotations

import argparse
import json
import random
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Final

import jsonschema
import zenoh
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

Json = Any
Send = Callable[[str, str, bytes], None]  # (class, key suffix, payload)

ZENOH_CAP = 131_072  #: the robot's sessions reassemble no larger message (it may never arrive)


# ---------------------------------------------------------------------------- schemas -> strategies


def strategy(schema: dict[str, Any], defs: dict[str, Any]) -> st.SearchStrategy[Json]:
    """Values that (mostly) satisfy a JSON schema of the subset pydantic emits."""
    if "$ref" in schema:
        return st.deferred(lambda: strategy(defs[schema["$ref"].rsplit("/", 1)[-1]], defs))
    if "const" in schema:
        return st.just(schema["const"])
    if "enum" in schema:
        return st.sampled_from(schema["enum"])
    alts = schema.get("anyOf") or schema.get("oneOf")
    if alts:
        return st.one_of([strategy(a, defs) for a in alts])
    kind = schema.get("type")
    if kind == "object":
        props = schema.get("properties", {})
        required = set(schema.get("required", []))
        fixed = {k: strategy(v, defs) for k, v in props.items() if k in required}
        optional = {k: strategy(v, defs) for k, v in props.items() if k not in required}
        return st.fixed_dictionaries(fixed, optional=optional)
    if kind == "array":
        prefix = schema.get("prefixItems")
        if prefix:
            return st.tuples(*[strategy(p, defs) for p in prefix]).map(list)
        return st.lists(
            strategy(schema.get("items", {}), defs),
            min_size=schema.get("minItems", 0),
            max_size=min(schema.get("maxItems", 5), 5),
        )
    if kind == "number":
        return st.floats(schema.get("minimum", schema.get("exclusiveMinimum")), schema.get("maximum"), allow_nan=False)
    if kind == "integer":
        return st.integers(schema.get("minimum", schema.get("exclusiveMinimum")), schema.get("maximum"))
    if kind == "string":
        return st.text(max_size=20)
    if kind == "boolean":
        return st.booleans()
    if kind == "null":
        return st.none()
    return st.recursive(
        st.none() | st.booleans() | st.integers() | st.text(max_size=8), lambda c: st.lists(c, max_size=3), max_leaves=5
    )


def _paths(doc: Json, here: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield here
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*here, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*here, i))


def _set(doc: Json, path: tuple[Any, ...], value: Json) -> Json:
    if not path:
        return value
    head, *rest = path
    doc[head] = _set(doc[head], tuple(rest), value)
    return doc


def mutations(doc: Json) -> st.SearchStrategy[Json]:
    """A document made invalid: a value of the wrong type, an unknown key, or a required key gone."""
    paths = [p for p in _paths(doc) if p]
    wrong: st.SearchStrategy[Json] = st.sampled_from(["0.25", True, None, [], {"x": 1}, "NaN", 1e400, -1, "", [[[[]]]]])

    @st.composite
    def mutate(draw: st.DrawFn) -> Json:
        d = json.loads(json.dumps(doc))
        how = draw(st.sampled_from(["type", "extra", "drop"] if paths else ["extra"]))
        if how == "type":
            return _set(d, draw(st.sampled_from(paths)), draw(wrong))
        if how == "extra" or not isinstance(d, dict) or not d:
            return {**d, "sneaky": draw(wrong)} if isinstance(d, dict) else {"wrapped": d}
        d.pop(draw(st.sampled_from(sorted(d))))
        return d

    return mutate()


# ---------------------------------------------------------------------------- the known classes


#: the classes of small JSON payloads that look like a message but are not one: (key suffix, payload) by class
MALFORMED_JSON: Final[dict[str, tuple[tuple[str, bytes], ...]]] = {
    "duplicate keys": (
        ("cmd", b'{"command":"estop","command":"reset"}'),
        ("cmd", b'{"command":"activate","command":"activate"}'),
        ("setpoint", b'{"target":{"kind":"hold"},"target":{"kind":"hold"}}'),
    ),
    "estop word": (
        ("cmd", b'{"command":"reset","note":"estop"}'),
        ("cmd", b'{"command":"deactivate","seq":"estop"}'),
    ),
    "coercion": (
        ("setpoint", b'{"target":{"kind":"pose","position":["0.25","0","0.6"]}}'),
        ("setpoint", b'{"target":{"kind":"pose","position":[true,0,0.6]}}'),
        ("setpoint", b'{"target":{"kind":"circle","radius":"0.3"}}'),
        ("cmd", b'{"command":"activate","seq":"7"}'),
        ("setpoint", b'{"seq":1.5,"target":{"kind":"hold"}}'),
    ),
    "non-finite": (
        ("setpoint", b'{"target":{"kind":"pose","position":[NaN,0,0.6]}}'),
        ("setpoint", b'{"target":{"kind":"pose","position":[1e999,0,0.6]}}'),
    ),
}


def classes(rng: random.Random) -> Iterator[tuple[str, str, bytes]]:
    """(class, key suffix, payload) of every payload class the robot must refuse."""
    bomb = b"[" * 1000 + b"]" * 1000
    deep = b'{"a":' * 300 + b"1" + b"}" * 300
    for key in ("setpoint", "cmd", "junk", "setpoint/extra", "cmd/x/y"):
        yield "nesting", key, bomb
        yield "nesting", key, deep
    for cls, payloads in MALFORMED_JSON.items():
        for key, payload in payloads:
            yield cls, key, payload
    for key in ("setpoint", "cmd", "junk"):
        yield "binary", key, bytes(rng.randrange(256) for _ in range(64))
        yield "binary", key, b"\xff\xfe\xfd" * 10
        yield "huge", key, b'{"target":{"kind":"hold"},"pad":"' + b"x" * 100_000 + b'"}'
    yield "huge over the Zenoh cap", "setpoint", b"x" * 1_000_000
    yield "huge over the Zenoh cap", "cmd", b"y" * 10_000_000
    yield "empty", "setpoint", b""
    yield "empty", "cmd", b"{}"


# ---------------------------------------------------------------------------- sending


def open_session(connect: str) -> zenoh.Session:
    """A client session: scouting off, no listener."""
    cfg = {
        "mode": "client",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "listen": {"endpoints": []},
        "connect": {"endpoints": [connect]},
    }
    return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


def key_class(suffix: str) -> str:
    """setpoint and cmd themselves, keys below them (the daemon watches those too), or other keys."""
    if suffix in ("setpoint", "cmd"):
        return suffix
    return "below" if suffix.startswith(("setpoint/", "cmd/")) else "other"


class Sender:
    """Puts payloads on youbot/<robot>/<suffix>, paced, and counts them by class and key."""

    def __init__(self, session: zenoh.Session, robot: str, rate: float) -> None:
        self.session = session
        self.root = f"youbot/{robot}"
        self.period = 1.0 / rate if rate > 0 else 0.0
        self._next = time.monotonic()
        self.by_class: Counter[str] = Counter()
        self.by_key: Counter[str] = Counter()
        self.over_cap = 0

    def __call__(self, cls: str, suffix: str, payload: bytes) -> None:
        if self.period:
            self._next += self.period
            delay = self._next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self.session.put(f"{self.root}/{suffix}", payload, congestion_control=zenoh.CongestionControl.BLOCK)
        self.by_class[cls] += 1
        self.by_key[key_class(suffix)] += 1
        self.over_cap += len(payload) > ZENOH_CAP


def fuzz(send: Send, schemas: dict[str, Any], n: int, seed: int) -> None:
    """n payloads per inbound model: hypothesis-generated from its schema, then made invalid."""
    for model, suffix in (("Setpoint", "setpoint"), ("Command", "cmd")):
        _fuzz_one(send, schemas[model], suffix, n, seed)


def _fuzz_one(send: Send, schema: dict[str, Any], suffix: str, n: int, seed: int) -> None:
    base = strategy(schema, schema.get("$defs", {}))
    valid = jsonschema.Draft202012Validator(schema).is_valid

    @settings(
        max_examples=n, database=None, deadline=None, derandomize=seed == 0, suppress_health_check=list(HealthCheck)
    )
    @given(base.flatmap(mutations))
    def one(doc: Json) -> None:
        assume(not valid(doc))  # only what the schema itself refuses: the robot must refuse it too
        send("schema fuzz", suffix, json.dumps(doc, allow_nan=True).encode())

    one()


def flood(send: Send, seconds: float, rng: random.Random, estops: bool) -> None:
    """Everything at once, as fast as the session takes it (with estops: a third of it estops)."""
    known = list(classes(rng))
    end = time.monotonic() + seconds
    i = 0
    while time.monotonic() < end:
        i += 1
        r = i % 10
        if estops and i % 3 == 0:
            send("flood: estop", "cmd", b'{"command":"estop","seq":%d}' % i)
        elif r < 4:
            send("flood: junk key", f"junk/{rng.randrange(1 << 30)}", b'{"a":1}')
        elif r < 6:
            send("flood: hold setpoint", "setpoint", b'{"target":{"kind":"hold"}}')
        elif r < 7:
            send("flood: setpoint below", f"setpoint/{i}", b"{}")
        else:
            cls, suffix, payload = known[i % len(known)]
            if len(payload) <= ZENOH_CAP:
                send(f"flood: {cls}", suffix, payload)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--connect", required=True)
    p.add_argument("--robot", required=True)
    p.add_argument("--schemas", type=Path, help="output of `youbot-hil schema` (for --fuzz)")
    p.add_argument("--classes", action="store_true", help="every known class once")
    p.add_argument("--fuzz", type=int, default=0, help="schema-fuzzed payloads per inbound model")
    p.add_argument("--flood", type=float, default=0.0, help="seconds of everything at full speed")
    p.add_argument("--estops", action="store_true", help="the flood carries estops too")
    p.add_argument("--rate", type=float, default=0.0, help="messages/s (0: as fast as possible)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    rng = random.Random(a.seed)
    session = open_session(a.connect)
    send = Sender(session, a.robot, a.rate)
    t0 = time.monotonic()
    try:
        time.sleep(0.5)  # the link is up
        if a.classes:
            for cls, suffix, payload in classes(rng):
                send(cls, suffix, payload)
        if a.fuzz:
            fuzz(send, json.loads(a.schemas.read_text())["messages"], a.fuzz, a.seed)
        if a.flood:
            flood(send, a.flood, rng, a.estops)
        time.sleep(0.5)  # the last puts leave before the session closes
    finally:
        session.close()
    a.out.write_text(
        json.dumps(
            {
                "by_class": dict(send.by_class),
                "by_key": dict(send.by_key),
                "sent": sum(send.by_class.values()),
                "over_zenoh_cap": send.over_cap,
                "seconds": time.monotonic() - t0,
            }
        )
    )


if __name__ == "__main__":
    main()
