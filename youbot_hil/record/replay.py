"""``youbot-hil replay``: a recording played back onto Zenoh and a CAN bus, at a chosen rate.

Each Zenoh message goes back to its key (optionally under another robot's prefix, so a replay
never mixes with a live robot), with the encoding it was recorded with, reliably (congestion
control BLOCK: nothing is dropped on the way out). Payloads kept on ``/invalid`` are replayed
byte for byte. Raw CAN frames go onto the bus like can-utils' canplayer. Inbound keys
(setpoint, cmd, sim/fault) are left out unless asked for: replaying them would drive a robot.
Time follows the messages' log_time divided by the rate (0: as fast as possible).
"""

from __future__ import annotations

import base64
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import zenoh

from youbot_hil.infra.clock import sleep_until
from youbot_hil.protocol.keys import PREFIX, Keys, robot_of
from youbot_hil.record.reader import Recording
from youbot_hil.record.schemas import CAN_TOPIC, INVALID_TOPIC, RECORDER_TOPICS, can_message


@dataclass
class ReplayReport:
    """What was sent."""

    zenoh: int = 0
    can: int = 0
    skipped: int = 0  #: inbound keys left out, and topics with nowhere to go
    by_topic: dict[str, int] = field(default_factory=dict)


def _inbound(key: str) -> bool:
    robot = robot_of(key)
    if robot is None:
        return False
    k = Keys(robot)
    return any(key == base or key.startswith(f"{base}/") for base in (k.setpoint, k.cmd, k.sim_fault))


def _rename(key: str, robot: str | None) -> str:
    old = robot_of(key)
    if robot is None or old is None:
        return key
    return f"{PREFIX}/{robot}{key[len(PREFIX) + 1 + len(old) :]}"


def replay(
    path: Path,
    *,
    session: zenoh.Session | None,
    bus: can.BusABC | None,
    rate: float = 1.0,
    robot: str | None = None,
    include_inbound: bool = False,
) -> ReplayReport:
    """Play path back; rate 1 is real time, 0 as fast as possible."""
    if rate < 0:
        raise ValueError("rate must be >= 0")
    rec = Recording(path)
    report = ReplayReport()
    pubs: dict[str, zenoh.Publisher] = {}
    t0: int | None = None
    start = time.monotonic()
    for m in rec.messages():
        if m.topic == CAN_TOPIC:
            if bus is None:
                report.skipped += 1
                continue
            target, payload, encoding, delete = CAN_TOPIC, b"", "", False
        elif m.topic == INVALID_TOPIC:
            doc = m.json()
            target, payload, encoding = doc["key"], base64.b64decode(doc["payload"]), doc["encoding"]
            delete = doc["kind"] == "delete"
        elif m.topic in RECORDER_TOPICS:
            continue  # /log repeats the events, which are replayed on their own key
        else:
            target, payload, delete = m.topic, m.data, False
            encoding = rec.channels[m.channel_id].metadata.get("zenoh_encoding", "application/json")
        if target != CAN_TOPIC and (session is None or (_inbound(target) and not include_inbound)):
            report.skipped += 1
            continue
        if rate > 0:
            if t0 is None:
                t0 = m.log_time
            sleep_until(start + (m.log_time - t0) / 1e9 / rate)
        if target == CAN_TOPIC:
            assert bus is not None
            bus.send(can_message(json.loads(m.data)))
            report.can += 1
        else:
            assert session is not None
            key = _rename(target, robot)
            if delete:
                session.delete(key)
            else:
                pub = pubs.get(key)
                if pub is None:
                    pub = pubs[key] = session.declare_publisher(
                        key, encoding=zenoh.Encoding(encoding), congestion_control=zenoh.CongestionControl.BLOCK
                    )
                pub.put(payload)
            report.zenoh += 1
        report.by_topic[target] = report.by_topic.get(target, 0) + 1
    for pub in pubs.values():
        pub.undeclare()
    return report
