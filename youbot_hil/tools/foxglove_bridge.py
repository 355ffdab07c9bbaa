"""``youbot-hil foxglove``: the robot live in Foxglove, on the same channels as its recordings.

Foxglove connects to foxglove-sdk's WebSocket server (``ws://HOST:PORT``); this process bridges
every Zenoh message under ``youbot/<robot>/**`` to it through the recorder's own code (a Recorder
with a live sink instead of an MCAP file), so the topics (the Zenoh keys), schema names, JSON
schemas and message encoding are a recording's, and one layout (``configs/foxglove-layout.json``)
shows a running robot and a recorded one alike. Events are also on ``/log`` (foxglove.Log);
payloads that are not their key's model go to ``/invalid``, as in a recording.

It also draws the robot in 3D: the shapes of ``configs/youbot.urdf`` as a foxglove.SceneUpdate on
``/scene`` (sent again every second, for clients that connect later), moved by each state
telemetry's ``q`` as foxglove.FrameTransforms on ``/tf``: odometry (x, y, phi) places
``base_footprint`` in ``odom``, arm joints 1-5 turn the arm. Only the viewer reads the URDF.

One thread: a RingChannel subscriber polled by this loop (no Python callback runs on Zenoh's
threads; a full ring drops the oldest samples); the server sends from its own threads.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import foxglove
import zenoh
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from youbot_hil.infra.config_files import data_file
from youbot_hil.infra.zenoh_session import SessionError, open_session
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import StateTelemetry
from youbot_hil.record.channel_writer import Recorder, WallClock
from youbot_hil.record.recorder import connect_config
from youbot_hil.record.recorder_loop import StopRequest
from youbot_hil.record.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING
from youbot_hil.record.sink import ChannelDef
from youbot_hil.tools import robot_description as rd

URDF_FILE: Final = "youbot.urdf"
#: the URDF joints of the arm, in the order of the state telemetry's q[3:8]
ARM_JOINTS: Final = ("arm_joint_1", "arm_joint_2", "arm_joint_3", "arm_joint_4", "arm_joint_5")
WORLD_FRAME: Final = "odom"  #: the frame odometry is in
SCENE_TOPIC: Final = "/scene"
TF_TOPIC: Final = "/tf"
SCENE_PERIOD_S: Final = 1.0  #: how often the scene is sent again, for clients that came later
POLL_S: Final = 0.005  #: sleep when the ring is empty
RING: Final = 8192  #: Zenoh samples held while the loop is busy


class FoxgloveSink:
    """The recorder's channels as Foxglove channels: advertised when defined, each message sent as it comes."""

    def __init__(self, context: foxglove.Context) -> None:
        self._context = context
        self._channels: dict[str, foxglove.Channel] = {}

    def define(self, topic: str, channel: ChannelDef) -> None:
        """Advertise topic with the schema a recording gives it."""
        schema = foxglove.Schema(name=channel.schema_name, encoding=SCHEMA_ENCODING, data=channel.schema)
        self._channels[topic] = foxglove.Channel(
            topic,
            schema=schema,
            message_encoding=MESSAGE_ENCODING,
            context=self._context,
            metadata=dict(channel.metadata),
        )

    def defined(self, topic: str) -> bool:
        """Whether topic is advertised."""
        return topic in self._channels

    def write(self, topic: str, log_ns: int, publish_ns: int, data: bytes) -> None:
        """Send one message, timed as it was received (a recording's log_time)."""
        self._channels[topic].log(data, log_time=log_ns)


def robot_frames(desc: rd.RobotDescription, q: Sequence[float]) -> list[tuple[str, str, rd.Pose]]:
    """(parent, child, pose of child in parent) of every frame of the robot, for telemetry q
    (odometry x, y, phi, then arm joints 1-5)."""
    base = rd.Pose((q[0], q[1], 0.0), rd.quat_axis_angle((0.0, 0.0, 1.0), q[2]))
    arm = dict(zip(ARM_JOINTS, q[3:], strict=True))
    return [(WORLD_FRAME, desc.root, base), *((j.parent, j.child, p) for j, p in desc.poses(arm))]


def _vector(v: rd.Vec3) -> Vector3:
    return Vector3(x=v[0], y=v[1], z=v[2])


def _quaternion(q: rd.Quat) -> Quaternion:
    return Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])


def frame_transforms(desc: rd.RobotDescription, q: Sequence[float], stamp: float) -> FrameTransforms:
    """The robot's frames at telemetry q, stamped with the telemetry's wall-clock time."""
    ts = Timestamp.from_epoch_secs(stamp)
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=ts,
                parent_frame_id=parent,
                child_frame_id=child,
                translation=_vector(p.xyz),
                rotation=_quaternion(p.rotation),
            )
            for parent, child, p in robot_frames(desc, q)
        ]
    )


def scene_update(desc: rd.RobotDescription) -> SceneUpdate:
    """One entity per link with shapes, drawn in the link's frame (and moving with it)."""
    entities = []
    for link, visuals in desc.visuals.items():
        cubes: list[CubePrimitive] = []
        cylinders: list[CylinderPrimitive] = []
        spheres: list[SpherePrimitive] = []
        for v in visuals:
            pose = Pose(position=_vector(v.origin.xyz), orientation=_quaternion(v.origin.rotation))
            size = _vector(v.size)
            color = Color(r=v.rgba[0], g=v.rgba[1], b=v.rgba[2], a=v.rgba[3])
            if v.shape == "box":
                cubes.append(CubePrimitive(pose=pose, size=size, color=color))
            elif v.shape == "cylinder":
                cylinders.append(CylinderPrimitive(pose=pose, size=size, color=color))
            else:
                spheres.append(SpherePrimitive(pose=pose, size=size, color=color))
        if visuals:
            entities.append(
                SceneEntity(
                    frame_id=link, id=link, frame_locked=True, cubes=cubes, cylinders=cylinders, spheres=spheres
                )
            )
    return SceneUpdate(entities=entities)


class Bridge:
    """Zenoh samples in, Foxglove messages out: the recorder's channels, then the 3D scene."""

    def __init__(self, context: foxglove.Context, keys: Keys, desc: rd.RobotDescription) -> None:
        self.rec = Recorder(FoxgloveSink(context), keys, can_bus=None)
        self._desc = desc
        self._tf = FrameTransformsChannel(TF_TOPIC, context=context)
        self._scene = SceneUpdateChannel(SCENE_TOPIC, context=context)
        self._scene_msg = scene_update(desc)

    def sample(self, key: str, payload: bytes, encoding: str, put: bool, now_ns: int) -> None:
        """One Zenoh sample; a state telemetry also moves the robot."""
        value = self.rec.sample(key, payload, encoding, put, now_ns)
        if isinstance(value, StateTelemetry):
            self._tf.log(frame_transforms(self._desc, value.q, value.stamp), log_time=now_ns)

    def scene(self, now_ns: int) -> None:
        """The robot's shapes."""
        self._scene.log(self._scene_msg, log_time=now_ns)


@dataclass(frozen=True)
class BridgeOptions:
    """Everything ``youbot-hil foxglove`` needs."""

    robot: str
    connect: list[str]
    host: str = "127.0.0.1"
    port: int = 8765
    user: str | None = None
    password_file: Path | None = None


def load_description(path: Path) -> rd.RobotDescription:
    """The robot description, checked to have the arm joints the telemetry moves."""
    desc = rd.load(path)
    missing = [name for name in ARM_JOINTS if name not in desc.moving]
    if missing:
        raise rd.DescriptionError(f"{path}: no revolute joint {', '.join(missing)} (the telemetry's q[3:8])")
    return desc


def run(opts: BridgeOptions) -> int:
    """Bridge until SIGTERM/SIGINT; the exit code (1: the robot's description, Zenoh or the port failed)."""
    stop = StopRequest()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    keys = Keys(opts.robot)
    try:
        desc = load_description(data_file(URDF_FILE))
        session = open_session(connect_config(opts.connect, opts.user, opts.password_file), listen=False)
    except (rd.DescriptionError, SessionError) as err:
        print(f"youbot-hil foxglove: {err}", file=sys.stderr)
        return 1
    try:
        context = foxglove.Context()
        try:
            server = foxglove.start_server(
                name=f"youbot-hil {keys.root}", host=opts.host, port=opts.port, context=context
            )
        except RuntimeError as err:
            print(f"youbot-hil foxglove: cannot serve on {opts.host}:{opts.port}: {err}", file=sys.stderr)
            return 1
        try:
            _serve(Bridge(context, keys, desc), session, keys, stop, server.port, opts)
        finally:
            server.stop()
    finally:
        session.close()
    return 0


def _serve(
    bridge: Bridge, session: zenoh.Session, keys: Keys, stop: StopRequest, port: int, opts: BridgeOptions
) -> None:
    sub = session.declare_subscriber(f"{keys.root}/**", zenoh.handlers.RingChannel(RING))
    clock = WallClock()
    print(
        f"youbot-hil foxglove: ws://{opts.host}:{port} serves {keys.root}/** from {', '.join(opts.connect)}",
        flush=True,
    )
    put = zenoh.SampleKind.PUT
    next_scene = 0.0
    while not stop.requested:
        n = 0
        while (s := sub.try_recv()) is not None:
            n += 1
            bridge.sample(str(s.key_expr), s.payload.to_bytes(), str(s.encoding), s.kind == put, clock.now_ns())
        if time.monotonic() >= next_scene:
            bridge.scene(clock.now_ns())
            next_scene = time.monotonic() + SCENE_PERIOD_S
        if n == 0:
            time.sleep(POLL_S)
    sub.undeclare()
    print(f"youbot-hil foxglove: stopped after {bridge.rec.samples} samples ({bridge.rec.invalid} invalid)", flush=True)
