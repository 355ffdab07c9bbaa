"""The robot's Zenoh keys as docs/api.md lists them: who puts and takes each, its model, its QoS.

The collecting half of the API document (``api_doc`` renders it): one place that says how every
key is used, which a test also holds against the quality of service a running daemon's samples
arrive with. Each key's model is the recorder's (``models_by_key``), so the two cannot disagree.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

from pydantic import BaseModel

from youbot_hil.protocol.keys import Keys
from youbot_hil.record.recorder import status_key
from youbot_hil.record.schemas import RecorderStatus, models_by_key

ROBOT: Final = "<robot>"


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
    models = models_by_key(k)
    docs = [
        KeyDoc(k.cmd, "put", "operator tools, clients", "daemon, recorder", models[k.cmd], "a command"),
        KeyDoc(
            k.setpoint, "put", "operator tools, clients", "daemon, recorder", models[k.setpoint], "a target to track"
        ),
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
            models[k.state],
            "the loop's state: `chi` the tool's position (m, world frame, the pose sensor's), `chi_d` where it "
            "should be (the trajectory; stale while not active), `e` = chi - chi_d (eq. 26), `s` the sliding "
            "surface (eq. 27), `G` the FREN gains, `omega` the controller's outputs (vx, vy, wz of the base in "
            "its own frame, m/s and rad/s, then the arm joints' rates, rad/s)",
        ),
        KeyDoc(k.estimator, "put", "daemon, decimated", "recorder, viewer", models[k.estimator], "the estimator's"),
        KeyDoc(k.timing, "put", "daemon, decimated", "tools, recorder, viewer", models[k.timing], "loop timing"),
        KeyDoc(
            k.event, "put", "daemon, recorder", "tools, recorder, viewer", models[k.event], "what happened, and answers"
        ),
        KeyDoc(
            k.status,
            "queryable",
            "daemon",
            "tools (status, fleet)",
            models[k.status],
            "the daemon's status, on request",
        ),
        KeyDoc(k.alive, "liveliness", "daemon", "tools, clients", None, "the daemon runs (and its session is up)"),
        KeyDoc(
            k.sim_truth,
            "put",
            "emulator, decimated",
            "recorder, evaluation",
            models[k.sim_truth],
            "the simulation's truth",
        ),
        KeyDoc(k.sim_fault, "put", "firmware-sim inject, tests", "emulator", models[k.sim_fault], "inject a fault"),
        KeyDoc(k.sim_event, "put", "emulator", "recorder", models[k.sim_event], "the faults the emulator injected"),
        KeyDoc(f"{k.sim}/alive", "liveliness", "emulator", "tools, tests", None, "the emulator runs"),
        KeyDoc(status_key(k), "queryable", "recorder", "operators", RecorderStatus, "what the recorder wrote"),
    ]
    documented = {d.key for d in docs if d.model is not None}
    missing = set(models) - documented
    if missing:
        raise RuntimeError(f"keys with a model but no documentation: {sorted(missing)}")
    return docs
