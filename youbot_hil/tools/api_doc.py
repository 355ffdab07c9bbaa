"""docs/api.md, generated from the code that defines the robot's Zenoh interface.

``python -m youbot_hil.tools.api_doc > docs/api.md``. The keys come from youbot_hil.protocol.keys,
each key's model from youbot_hil.record.schemas.models_by_key (the generator refuses to run while a
key with a model is left undocumented), the field tables from the pydantic models, and one example
of each message is built from its model and validated by it. The quality of service of each key
is stated here (what the daemon's, the emulator's and the tools' publishers declare); a test reads
it off the samples a running daemon sends, and regenerates this file to compare it with the one
committed.
"""

from __future__ import annotations

import json
import sys
import types
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated, Any, Final, Literal, Union, get_args, get_origin

from pydantic import BaseModel

from youbot_hil.protocol.keys import ALIVE_ALL, Keys
from youbot_hil.protocol.messages import (
    CircleSetpoint,
    Command,
    EstimatorTelemetry,
    Event,
    HoldSetpoint,
    PoseSetpoint,
    Setpoint,
    SimFault,
    SimTruth,
    StateTelemetry,
    Status,
    TimingTelemetry,
    Waypoint,
    WaypointsSetpoint,
)
from youbot_hil.record.recorder import status_key
from youbot_hil.record.schemas import RecorderStatus, models_by_key, schema_name
from youbot_hil.system.config import DaemonConfig

ROBOT: Final = "<robot>"
STAMP: Final = 1_767_225_600.0  #: the examples' wall-clock time (2026-01-01 00:00 UTC)


@dataclass(frozen=True)
class Qos:
    """How a key's samples travel (Zenoh's priority, congestion control and express flag)."""

    priority: str  #: a zenoh.Priority name
    congestion: str  #: a zenoh.CongestionControl name
    express: bool

    def __str__(self) -> str:
        return f"{self.priority}, {self.congestion}" + (", express" if self.express else "")


TELEMETRY: Final = Qos("DATA", "DROP", False)
EVENTS: Final = Qos("DATA_HIGH", "BLOCK", True)
#: the quality of service the senders of each key declare
QOS: Final[dict[str, Qos]] = {
    "telemetry/state": TELEMETRY,
    "telemetry/estimator": TELEMETRY,
    "telemetry/timing": Qos("DATA_LOW", "DROP", False),
    "event": EVENTS,
    "cmd": Qos("REAL_TIME", "BLOCK", True),
    "setpoint": Qos("INTERACTIVE_HIGH", "BLOCK", True),
    "sim/truth": TELEMETRY,
    "sim/event": Qos("DATA", "BLOCK", True),
}


@dataclass(frozen=True)
class KeyDoc:
    """One key: how it is used, by whom, with what."""

    key: str
    kind: Literal["put", "queryable", "liveliness"]
    puts: str  #: who puts (answers, for a queryable; holds the token, for liveliness)
    takes: str  #: who subscribes (queries, for a queryable)
    model: type[BaseModel] | None
    about: str

    @property
    def suffix(self) -> str:
        """The key below youbot/<robot>/."""
        return self.key.removeprefix(f"youbot/{ROBOT}/")

    @property
    def qos(self) -> Qos | None:
        """The senders' quality of service, for a put key."""
        return QOS.get(self.suffix) if self.kind == "put" else None


def key_docs() -> list[KeyDoc]:
    """Every key of a robot, in the order docs/api.md lists them."""
    k = Keys(ROBOT)
    docs = [
        KeyDoc(k.cmd, "put", "operator tools, clients", "daemon, recorder", Command, "a command"),
        KeyDoc(k.setpoint, "put", "operator tools, clients", "daemon, recorder", Setpoint, "a target to track"),
        KeyDoc(
            f"{k.cmd}/*/**, {k.setpoint}/*/**",
            "put",
            "nobody, by mistake",
            "daemon",
            None,
            "mistyped keys below cmd/ and setpoint/: the daemon rejects them with an event that names the key",
        ),
        KeyDoc(
            k.state,
            "put",
            "daemon, every cycle",
            "tools, recorder, viewer",
            StateTelemetry,
            "the loop's state: `chi` the tool's position (m, world frame, the pose sensor's), `chi_d` where it "
            "should be (the trajectory; stale while not active), `e` = chi - chi_d (eq. 26), `s` the sliding "
            "surface (eq. 27), `G` the FREN gains, `omega` the controller's outputs (vx, vy, wz of the base in "
            "its own frame, m/s and rad/s, then the arm joints' rates, rad/s)",
        ),
        KeyDoc(k.estimator, "put", "daemon, decimated", "recorder, viewer", EstimatorTelemetry, "the estimator's"),
        KeyDoc(k.timing, "put", "daemon, decimated", "tools, recorder, viewer", TimingTelemetry, "loop timing"),
        KeyDoc(k.event, "put", "daemon, recorder", "tools, recorder, viewer", Event, "what happened, and answers"),
        KeyDoc(k.status, "queryable", "daemon", "tools (status, fleet)", Status, "the daemon's status, on request"),
        KeyDoc(k.alive, "liveliness", "daemon", "tools, clients", None, "the daemon runs (and its session is up)"),
        KeyDoc(k.sim_truth, "put", "emulator, decimated", "recorder, evaluation", SimTruth, "the simulation's truth"),
        KeyDoc(k.sim_fault, "put", "firmware-sim inject, tests", "emulator", SimFault, "inject a fault"),
        KeyDoc(k.sim_event, "put", "emulator", "recorder", Event, "the faults the emulator injected"),
        KeyDoc(f"{k.sim}/alive", "liveliness", "emulator", "tools, tests", None, "the emulator runs"),
        KeyDoc(status_key(k), "queryable", "recorder", "operators", RecorderStatus, "what the recorder wrote"),
    ]
    documented = {d.key for d in docs if d.model is not None}
    missing = set(models_by_key(k)) - documented
    if missing:
        raise RuntimeError(f"keys with a model but no documentation: {sorted(missing)}")
    return docs


# ------------------------------------------------------------------ examples, built from the models

_V8 = (0.1, 0.0, 0.0, 0.2, -0.1, 0.05, 0.0, 0.0)
_J = (
    (1.0, 0.0, -0.02, -0.01, 0.21, 0.12, 0.05, 0.0),
    (0.0, 1.0, 0.31, 0.31, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 0.0, -0.31, -0.19, -0.07, 0.0),
)


def examples() -> dict[str, list[tuple[str, BaseModel]]]:
    """(caption, message) examples by key suffix; each is a model instance, so valid by construction."""
    state = StateTelemetry(
        k=12_000,
        t=6012.345,
        stamp=STAMP,
        lifecycle="active",
        phase="tracking",
        controller="stkf",
        setpoint_seq=18,
        traj_t=4.205,
        chi=(0.3021, 0.2113, 0.5497),
        chi_d=(0.3025, 0.2110, 0.55),
        e=(0.0004, -0.0003, 0.0003),
        s=(0.0009, -0.0006, 0.0007),
        G=(1.21, 1.18, 1.3),
        omega=_V8,
        q=(0.02, 0.15, 0.1, 0.31, 0.42, 0.51, 0.63, 0.0),
        late_us=42.0,
        compute_us=180.0,
        latency_us=1450.0,
    )
    estimator = EstimatorTelemetry(
        k=12_000,
        t=6012.345,
        stamp=STAMP,
        estimator="stkf",
        J=_J,
        lam=1.02,
        trace_p=0.84,
        innovation=(0.0001, -0.0002, 0.0),
        frozen=False,
        rejected=0,
        nis=2.4,
        consistency="ok",
        nis_window=2.9,
        alignment=0.998,
        excitation=(1.2e-9, 0.031),
        failing_windows=0,
    )
    timing = TimingTelemetry(
        k=12_000,
        t=6012.345,
        stamp=STAMP,
        rate_hz=200.0,
        period_us=5000.0,
        jitter_p50_us=35.0,
        jitter_p99_us=240.0,
        jitter_max_us=900.0,
        compute_us=180.0,
        compute_p99_us=420.0,
        feedback_latency_us=1450.0,
        overruns=0,
        skipped_periods=0,
        missed_frames={},
        lost_frames={},
        tx_errors=0,
    )
    ev = {"stamp": STAMP, "source": "daemon"}
    return {
        "cmd": [
            ("activate (the answer: an info event whose detail.seq is 17)", Command(command="activate", seq=17)),
            ("choose the estimator", Command(command="controller", controller="broyden", seq=19, stamp=STAMP)),
        ],
        "setpoint": [
            ("the paper's circle, while active", Setpoint(seq=18, stamp=STAMP, target=CircleSetpoint())),
            (
                "a pose, queued while inactive: it starts when tracking begins after the next activate",
                Setpoint(seq=20, stamp=STAMP, queue=True, target=PoseSetpoint(position=(0.3, 0.1, 0.5), speed=0.1)),
            ),
            (
                "waypoints",
                Setpoint(
                    seq=21,
                    stamp=STAMP,
                    target=WaypointsSetpoint(
                        points=[Waypoint(t=0.0, position=(0.3, 0.0, 0.5)), Waypoint(t=5.0, position=(0.3, 0.2, 0.5))]
                    ),
                ),
            ),
            ("hold where the tool is", Setpoint(seq=22, stamp=STAMP, target=HoldSetpoint())),
        ],
        "telemetry/state": [("tracking", state)],
        "telemetry/estimator": [("after the probe", estimator)],
        "telemetry/timing": [("a quiet loop", timing)],
        "event": [
            (
                "the answer to a command (detail.seq: the command's seq)",
                Event(
                    **ev,
                    seq=41,
                    kind="info",
                    message="command activate accepted",
                    detail={"command": "activate", "seq": 17, "state": "inactive"},
                ),
            ),
            (
                "a transition",
                Event(
                    **ev,
                    seq=42,
                    kind="lifecycle",
                    message="inactive -> active",
                    lifecycle="active",
                    previous="inactive",
                ),
            ),
            (
                "the probe is over: tracking starts",
                Event(
                    **ev,
                    seq=43,
                    kind="info",
                    message="probe done: J_hat(0) fitted, tracking",
                    reason="probe done",
                    detail={"cycles": 400, "estimator": "stkf"},
                ),
            ),
            (
                "a setpoint refused (sent while inactive without queue)",
                Event(
                    **ev,
                    seq=44,
                    kind="rejected",
                    message="setpoint circle refused",
                    reason="setpoints are taken while active, not inactive (activate first, or send it with queue: "
                    "true)",
                    detail={"seq": 23, "kind": "circle"},
                ),
            ),
        ],
        "status": [
            (
                "inactive, after a clean bring-up",
                Status(
                    robot="youbot1",
                    stamp=STAMP,
                    lifecycle="inactive",
                    phase="idle",
                    controller="stkf",
                    faults=[],
                    counters={"cycles": 12_000, "faults": 0, "setpoints_accepted": 0, "commands_accepted": 1},
                    config={"rate_hz": 200.0, "bus": "socketcan:can0", "controller": "stkf"},
                    version="0.1.0",
                ),
            )
        ],
        "sim/truth": [
            (
                "the true tool position and Jacobian",
                SimTruth(
                    t=61.2,
                    stamp=STAMP,
                    chi=(0.3019, 0.2114, 0.5496),
                    J=_J,
                    base=(0.02, 0.15, 0.1),
                    theta=(0.31, 0.42, 0.51, 0.63, 0.0),
                    bus_load_pct=68.2,
                    frames=2_400_000,
                ),
            )
        ],
        "sim/fault": [("drive 3 silent for 2 s", SimFault(fault="kill_node", node=3, duration_s=2.0))],
        "sim/event": [
            (
                "a fault injected",
                Event(
                    stamp=STAMP,
                    seq=3,
                    kind="warning",
                    message="fault kill_node injected",
                    source="sim",
                    reason="fault_injected",
                    detail={"fault": "kill_node", "node": 3, "duration_s": 2.0},
                ),
            )
        ],
        "recorder/status": [
            (
                "recording",
                RecorderStatus(
                    robot="youbot1",
                    stamp=STAMP,
                    file="runs/youbot1-20260101T000000Z.mcap",
                    files=["runs/youbot1-20260101T000000Z.mcap"],
                    samples=40_100,
                    can_frames=640_000,
                    invalid=0,
                    messages=680_100,
                    flushed=679_000,
                    by_topic={"/can": 640_000, "youbot/youbot1/telemetry/state": 20_000},
                    can_lag_max_s=0.004,
                ),
            )
        ],
    }


# ------------------------------------------------------------------ rendering


def _type(t: Any) -> str:
    """A field's type, as JSON sees it."""
    origin, args = get_origin(t), get_args(t)
    if t is type(None):
        return "null"
    if t is Any:
        return "any"
    if origin is Annotated:
        return _type(args[0])
    if origin is Literal:
        return " \\| ".join(json.dumps(a) for a in args)
    if origin in (Union, types.UnionType):
        return " \\| ".join(_type(a) for a in args)
    if origin is tuple:
        item = _type(args[0])
        if not all(a == args[0] for a in args):
            return "[" + ", ".join(_type(a) for a in args) + "]"
        if get_origin(args[0]) is tuple:  # a matrix: number[3][8] is 3 rows of 8
            cut = item.index("[")
            return f"{item[:cut]}[{len(args)}]{item[cut:]}"
        return f"({item})[{len(args)}]" if "|" in item else f"{item}[{len(args)}]"
    if origin is list:
        return f"list of {_type(args[0])}"
    if origin is dict:
        return f"object: {_type(args[0])} -> {_type(args[1])}"
    names = {float: "number", int: "integer", str: "string", bool: "boolean"}
    return names.get(t, getattr(t, "__name__", str(t)))


def _models(model: type[BaseModel]) -> Iterator[type[BaseModel]]:
    """model, then the models its fields contain, each once."""
    seen: list[type[BaseModel]] = []

    def walk(t: Any) -> None:
        if isinstance(t, type) and issubclass(t, BaseModel) and t not in seen:
            seen.append(t)
            for f in t.model_fields.values():
                walk(f.annotation)
        for a in get_args(t):
            walk(a)

    walk(model)
    yield from seen


def _default(f: Any) -> str:
    if f.is_required():
        return "required"
    value = f.default_factory() if f.default_factory is not None else f.default
    return f"`{json.dumps(value)}`"


def _fields(model: type[BaseModel]) -> list[str]:
    rows = [f"**{schema_name(model)}**: {(model.__doc__ or '').strip()}", "", "| field | type | default | |"]
    rows.append("| --- | --- | --- | --- |")
    for name, f in model.model_fields.items():
        about = (f.description or "").replace("|", "\\|")
        rows.append(f"| `{name}` | {_type(f.annotation)} | {_default(f)} | {about} |")
    return [*rows, ""]


def _json(v: Any, depth: int = 0) -> str:
    """JSON with an object's members and an array's arrays or objects on lines of their own."""
    pad, end = "  " * (depth + 1), "  " * depth
    if isinstance(v, dict) and v:
        return "{\n" + ",\n".join(f"{pad}{json.dumps(k)}: {_json(x, depth + 1)}" for k, x in v.items()) + f"\n{end}}}"
    if isinstance(v, list) and any(isinstance(x, (dict, list)) for x in v):
        return "[\n" + ",\n".join(pad + _json(x, depth + 1) for x in v) + f"\n{end}]"
    return json.dumps(v)


def _example(caption: str, msg: BaseModel) -> list[str]:
    return [f"{caption}:", "", "```json", _json(json.loads(msg.model_dump_json())), "```", ""]


def _anchor(heading: str) -> str:
    """The link to a heading, as Markdown renderers make it."""
    return "".join(c for c in heading.lower() if c.isalnum() or c in "-_")


def render() -> str:
    """The whole of docs/api.md."""
    cfg = DaemonConfig()
    tel = cfg.telemetry
    docs = key_docs()
    ex = examples()
    out = [
        "# The robot's Zenoh API",
        "",
        "<!-- generated by `python -m youbot_hil.tools.api_doc > docs/api.md`: edit youbot_hil/tools/api_doc.py -->",
        "",
        "Everything a program needs to drive one robot and read what it does, without this package: every key",
        f"under `youbot/{ROBOT}/`, who puts and who takes it, its message, an example of each. "
        "[`examples/zenoh_circle.py`](../examples/zenoh_circle.py) is a client that uses plain `zenoh` only.",
        "",
        "## Connecting",
        "",
        "- The daemon is a Zenoh peer listening on its endpoints (`tcp/127.0.0.1:7447` by default, loopback",
        "  only); deployed, every process is a client of a router, with user/password authentication and",
        "  access control. Connect as a `client` to one endpoint, with multicast scouting off: nothing here",
        "  relies on discovery.",
        f"- `youbot/{ROBOT}/alive` is the daemon's liveliness token: present while it runs. A liveliness get",
        f"  on `{ALIVE_ALL}` lists the robots (`youbot-hil fleet`). Wait for it before sending anything.",
        "- Every payload is JSON of one pydantic model (the tables below; `youbot-hil schema` prints their",
        "  JSON schemas). Its Zenoh encoding is `application/json;<Model>` (e.g. `application/json;Command`).",
        "  The daemon refuses unknown fields, non-finite numbers and out-of-range values, with an event",
        "  that says why.",
        "",
        "## Sequence numbers, answers, probing and tracking",
        "",
        "- `seq` in a `Command` or a `Setpoint` is the sender's own number (any integer >= 0; tools pick a",
        "  random one). The daemon answers every command and setpoint with an `Event` on `…/event` that",
        "  carries it in `detail.seq`: kind `info` (accepted) or `rejected` (with the `reason`). A sender",
        "  waits for the event whose `detail.seq` is its own, as `youbot-hil cmd` and `setpoint` do, and",
        "  fails when none comes in time. (`Event.seq` is the event's own number, per source: a gap shows a",
        "  lost event.)",
        "- Commands are taken in every state they make sense in (`activate` from inactive, `reset` from",
        "  fault, `estop` always). A setpoint is taken only while the robot is active; sent while inactive it",
        '  is refused, unless it has `"queue": true`: then it is kept and starts when tracking begins after',
        "  the next `activate` (leaving active drops it, as it drops any trajectory).",
        "- After `activate` the robot probes (small motions to fit its Jacobian estimate), then tracks:",
        "  `…/telemetry/state` has `phase` `probing`, then `tracking` (`holding` while the pose is stale), and",
        "  the daemon publishes an `Event` with `reason` `probe done` when the probe ends. It probes on the",
        "  first activation after the daemon started, a `reset` or a `controller` change; otherwise it keeps",
        "  the last estimate and tracks at once (`phase` `tracking` from the start, no `probe done`). A",
        "  setpoint that comes during the probe is answered at once (`accepted (starts when tracking)`) and",
        "  again, with the same `detail.seq`, when it starts. With no setpoint the robot holds where it is.",
        f"- Telemetry rates, by default: state every cycle ({cfg.loop.rate_hz:g} Hz), the estimator's every",
        f"  {tel.estimator_decimation}th cycle, timing every {tel.timing_decimation}th.",
        "",
        "## Keys",
        "",
        "Quality of service is what the senders declare: telemetry is best effort (congestion control",
        "DROP: the loop never blocks on a slow subscriber), events are reliable (BLOCK) and express, commands",
        "travel at REAL_TIME priority (never queued behind telemetry), setpoints at INTERACTIVE_HIGH. A",
        "client that puts on `…/cmd` or `…/setpoint` should declare the same.",
        "",
        "| key | kind | put by | taken by | message | encoding | QoS |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for d in docs:
        link = f"[{schema_name(d.model)}](#{_anchor(d.suffix)})" if d.model is not None else "-"
        encoding = f"`application/json;{schema_name(d.model)}`" if d.model is not None else "-"
        out.append(f"| `{d.key}` | {d.kind} | {d.puts} | {d.takes} | {link} | {encoding} | {d.qos or '-'} |")
    out.append("")
    described: dict[type[BaseModel], str] = {}
    for d in docs:
        if d.model is None:
            continue
        out += [f"### {d.suffix}", "", f"`{d.key}` ({d.kind}): {d.about}.", ""]
        for model in _models(d.model):
            if model in described:
                out += [f"**{schema_name(model)}**: as on [{described[model]}](#{_anchor(described[model])}).", ""]
            else:
                described[model] = d.suffix
                out += _fields(model)
        for caption, msg in ex[d.suffix]:
            out += _example(caption[:1].upper() + caption[1:], msg)
    return "\n".join(out).rstrip() + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
