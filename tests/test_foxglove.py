"""The live view in Foxglove: ``youbot-hil foxglove`` as a real process between a real daemon and a
WebSocket client that speaks Foxglove's protocol, and the robot it draws against the emulator's model.

The client reads what Foxglove reads: the server's info, the advertised channels with their
schemas, subscribed messages (JSON validated against the advertised JSON schema, the 3D scene
decoded with the advertised protobuf descriptors). Counts are compared with the daemon's own cycle
times (its ``t``), never with the test's clock.
"""

from __future__ import annotations

import base64
import json
import math
import signal
import struct
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message, message_factory
from websockets.sync.client import ClientConnection, connect

from firmware_sim.world.kinematics import YoubotKinematics
from tests.stack import Stack, wait_until
from youbot_hil.evaluation.topology import YOUBOT_HIL, free_port
from youbot_hil.infra.config_files import data_file
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import StateTelemetry
from youbot_hil.record.schemas import FOXGLOVE_LOG, LOG_TOPIC, model_schema, schema_name
from youbot_hil.tools import robot_description as rd
from youbot_hil.tools.foxglove_bridge import (
    ARM_JOINTS,
    SCENE_TOPIC,
    TF_TOPIC,
    URDF_FILE,
    WORLD_FRAME,
    load_description,
    robot_frames,
)

SUBPROTOCOL = "foxglove.sdk.v1"  #: what foxglove-sdk's server accepts (it refuses foxglove.websocket.v1)
ROBOT = "youbot1"  #: the layout's robot
LIVENESS_S = 60.0
WINDOW_S = 2.0  #: of the daemon's time, over which state messages are counted


def rotate(q: rd.Quat, v: np.ndarray) -> np.ndarray:
    u, w = np.array(q[:3]), q[3]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)  # type: ignore[no-any-return]


def world_frames(frames: list[tuple[str, str, rd.Pose]]) -> dict[str, tuple[np.ndarray, rd.Quat]]:
    """Every frame's origin and rotation in the world frame, composed down the tree."""
    out: dict[str, tuple[np.ndarray, rd.Quat]] = {WORLD_FRAME: (np.zeros(3), (0.0, 0.0, 0.0, 1.0))}
    for parent, child, p in frames:
        t, q = out[parent]
        out[child] = (t + rotate(q, np.array(p.xyz)), rd.quat_mul(q, p.rotation))
    return out


def test_the_robot_is_drawn_where_the_emulator_has_it() -> None:
    desc = load_description(data_file(URDF_FILE))
    kin = YoubotKinematics()
    rng = np.random.default_rng(7)
    g = kin.geometry
    for _ in range(50):
        base = rng.uniform([-2.0, -2.0, -math.pi], [2.0, 2.0, math.pi])
        theta = rng.uniform(g.lower, g.upper)
        frames = world_frames(robot_frames(desc, [*base, *theta]))
        # the emulator's world has base_link at z = 0 (the pose sensor's chi is measured from there)
        tool = frames["tool_point"][0] - np.array([0.0, 0.0, frames["base_link"][0][2]])
        np.testing.assert_allclose(tool, kin.position(base, theta), atol=1e-12)
    assert frames["base_footprint"][0][2] == 0.0 and frames["base_link"][0][2] > 0.0  # on the floor
    limits = {j.name: j for j in desc.joints}
    assert [limits[name].kind for name in ARM_JOINTS] == ["revolute"] * 5


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("<robot><link name='a'/></robot", "not XML"),
        ("<model/>", "not a URDF"),
        ("<robot><link name='a'><visual><geometry><mesh filename='x.stl'/></geometry></visual></link></robot>", "mesh"),
        ("<robot><link name='a'/><link name='b'/></robot>", "2 trees"),
        ("<robot><link name='a'/></robot>", "no revolute joint arm_joint_1"),
        (
            "<robot><link name='a'/><link name='b'/><joint name='j' type='fixed'><parent link='a'/><child link='c'/>"
            "</joint></robot>",
            "no link 'c'",
        ),
    ],
)
def test_a_description_that_cannot_be_drawn_is_refused_in_one_line(tmp_path: Path, text: str, problem: str) -> None:
    p = tmp_path / "bad.urdf"
    p.write_text(text)
    with pytest.raises(rd.DescriptionError) as err:
        load_description(p)
    assert str(err.value).startswith(f"{p}: ") and problem in str(err.value) and "\n" not in str(err.value)


class FoxgloveClient:
    """A Foxglove WebSocket client: channels by topic, messages by topic as (timestamp ns, payload)."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.server_info = json.loads(self.ws.recv(timeout=10))
        self.channels: dict[str, dict[str, Any]] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = {}
        self._subs: dict[int, str] = {}

    def pump(self) -> None:
        """Read one message, if one comes soon."""
        try:
            m = self.ws.recv(timeout=0.5)
        except TimeoutError:
            return
        if isinstance(m, str):
            doc = json.loads(m)
            if doc["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in doc["channels"]})
            return
        opcode, sub_id, ts = struct.unpack_from("<BIQ", m)
        assert opcode == 1  # message data
        self.messages.setdefault(self._subs[sub_id], []).append((ts, m[13:]))

    def until(self, cond: Callable[[], bool], what: str) -> None:
        def pumped() -> bool:
            self.pump()
            return cond()

        wait_until(pumped, LIVENESS_S, what, step=0.0)

    def subscribe(self, topics: list[str]) -> None:
        subs = [{"id": i, "channelId": self.channels[t]["id"]} for i, t in enumerate(topics, start=len(self._subs))]
        self._subs.update({s["id"]: t for s, t in zip(subs, topics, strict=True)})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def protobuf(self, topic: str) -> type[message.Message]:
        """The message class of a protobuf channel, from the descriptors it advertised."""
        ch = self.channels[topic]
        assert ch["encoding"] == "protobuf" and ch["schemaEncoding"] == "protobuf"
        files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for f in files.file:
            pool.Add(f)
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))


def layout_refs() -> tuple[set[str], dict[str, set[str]]]:
    """The topics configs/foxglove-layout.json shows, and the fields it plots of each."""
    doc = json.loads(data_file("foxglove-layout.json").read_text())
    topics: set[str] = set()
    fields: dict[str, set[str]] = {}
    for cfg in doc["configById"].values():
        topics |= {cfg[k] for k in ("topicToRender",) if k in cfg}
        topics |= set(cfg.get("topics", {}))
        paths = [p["value"] for p in cfg.get("paths", [])] + [cfg[k]["value"] for k in ("xAxisPath",) if k in cfg]
        paths += [cfg["topicPath"]] if "topicPath" in cfg else []
        for path in paths:
            topic, _, field = path.removeprefix('"').partition('"')
            topics.add(topic)
            if field:
                fields.setdefault(topic, set()).add(field.removeprefix(".").split("[")[0])
    return topics, fields


@pytest.mark.slow
def test_foxglove_shows_the_live_robot_with_the_recordings_channels(stack_factory: type[Stack]) -> None:
    stack = stack_factory(robot=ROBOT).up()
    rate_hz = stack.status()["config"]["rate_hz"]
    port = free_port()
    argv = [*YOUBOT_HIL, "foxglove", "--port", str(port), "--connect", stack.z_daemon, "--robot", ROBOT]
    bridge = stack.topo.spawn("foxglove", argv)
    wait_until(lambda: f"ws://127.0.0.1:{port}" in bridge.text() or not bridge.alive(), LIVENESS_S, "the bridge up")
    assert bridge.alive(), bridge.text()

    with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10, max_size=None) as ws:
        fg = FoxgloveClient(ws)
        assert fg.server_info["op"] == "serverInfo" and ROBOT in fg.server_info["name"]
        keys = Keys(ROBOT)
        layout_topics, layout_fields = layout_refs()
        assert {keys.state, keys.estimator, keys.timing, LOG_TOPIC, SCENE_TOPIC, TF_TOPIC} <= layout_topics
        fg.until(lambda: layout_topics <= set(fg.channels), f"every topic the layout shows: {sorted(layout_topics)}")
        stack.activate_and_track()  # events: a channel of its own, advertised when the first comes
        fg.until(lambda: keys.event in fg.channels, "the event channel")

        # the recording's channels: topic = key, the schema name and JSON schema a recording has
        state = fg.channels[keys.state]
        assert (state["encoding"], state["schemaName"], state["schemaEncoding"]) == (
            "json",
            schema_name(StateTelemetry),
            "jsonschema",
        )
        assert json.loads(state["schema"]) == json.loads(model_schema(StateTelemetry))
        assert fg.channels[LOG_TOPIC]["schemaName"] == FOXGLOVE_LOG
        for topic, fields in layout_fields.items():
            described = set(json.loads(fg.channels[topic]["schema"])["properties"])
            assert fields <= described, f"{topic}: the layout plots {sorted(fields - described)}, not in the schema"

        json_topics = [t for t, c in fg.channels.items() if c["encoding"] == "json"]
        fg.subscribe([*json_topics, TF_TOPIC, SCENE_TOPIC])

        def states() -> list[dict[str, Any]]:
            return [json.loads(p) for _, p in fg.messages.get(keys.state, [])]

        def window() -> float:
            s = fg.messages.get(keys.state, [])
            return json.loads(s[-1][1])["t"] - json.loads(s[0][1])["t"] if len(s) > 1 else 0.0

        fg.until(lambda: window() >= WINDOW_S and bool(fg.messages.get(SCENE_TOPIC)), "2 s of state and a scene")
        events_before = len(fg.messages.get(keys.event, []))
        stack.cmd("deactivate")  # an event, live
        fg.until(lambda: len(fg.messages.get(keys.event, [])) > events_before, "the deactivate's event")
        fg.until(lambda: bool(fg.messages.get(LOG_TOPIC)), "the event again on /log")

        # about the daemon's rate: the daemon's own cycle times span the window
        got = states()
        span = got[-1]["t"] - got[0]["t"]
        expected = rate_hz * span
        assert 0.5 * expected <= len(got) - 1 <= 1.05 * expected + 1, (len(got), span, rate_hz)
        assert len({s["k"] for s in got}) == len(got)  # each cycle once

        # every JSON message is valid against the schema its channel advertised
        for topic in json_topics:
            check = jsonschema.Draft202012Validator(json.loads(fg.channels[topic]["schema"]))
            for _, payload in fg.messages.get(topic, []):
                check.validate(json.loads(payload))

        # the 3D scene: every link with shapes, and transforms that are the state telemetry's q
        Scene, Tf = fg.protobuf(SCENE_TOPIC), fg.protobuf(TF_TOPIC)
        scene = Scene.FromString(fg.messages[SCENE_TOPIC][-1][1])
        desc = load_description(data_file(URDF_FILE))
        drawn = {link for link, visuals in desc.visuals.items() if visuals}
        assert {e.id for e in scene.entities} == drawn and all(
            e.frame_id == e.id and e.frame_locked for e in scene.entities
        )
        by_stamp = {round(s["stamp"] * 1e6): s for s in got}
        matched = 0
        for _, payload in fg.messages[TF_TOPIC]:
            tf = {t.child_frame_id: t for t in Tf.FromString(payload).transforms}
            base = tf[desc.root]
            s = by_stamp.get(round(base.timestamp.seconds * 1e6 + base.timestamp.nanos / 1e3))
            if s is None:
                continue
            matched += 1
            assert base.parent_frame_id == WORLD_FRAME
            assert (base.translation.x, base.translation.y) == pytest.approx(s["q"][:2], abs=1e-9)
            for name, angle in zip(ARM_JOINTS, s["q"][3:], strict=True):
                child = next(j.child for j in desc.joints if j.name == name)
                r, axis = tf[child].rotation, next(j.axis for j in desc.joints if j.name == name)
                assert [r.x, r.y, r.z, r.w] == pytest.approx(list(rd.quat_axis_angle(axis, angle)), abs=1e-9)
        assert matched >= 0.5 * len(got)

    # a second bridge on the same port says why it cannot start; bad usage is one line, exit 2
    again = subprocess.run(
        [*YOUBOT_HIL, "foxglove", "--port", str(port), "--connect", stack.z_daemon],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert again.returncode == 1 and f"cannot serve on 127.0.0.1:{port}" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1, again.stderr
    for bad, why in ((["--port", "70000"], "not a port"), (["--connect", "7447"], "PROTOCOL/ADDRESS")):
        r = subprocess.run([*YOUBOT_HIL, "foxglove", *bad], capture_output=True, text=True, timeout=60, check=False)
        assert r.returncode == 2 and why in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr

    bridge.signal(signal.SIGTERM)
    assert bridge.stop() == 0, bridge.text()
    assert "stopped after" in bridge.text()
