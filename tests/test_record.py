"""The recorder as a real process: real Zenoh sessions on loopback, real frames through the socketcand
hub, real MCAP files read back with mcap's own readers; then the tools on what it wrote.

No test asserts on timing: waits are liveness guards on conditions that must become true (the
recorder's status queryable says what it has), and every count is compared with what was sent.
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import logging
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from firmware_sim.bus.hub import SocketcandHub
from firmware_sim.bus.hub_bus import HubBus
from tests.stack import BIN
from youbot_hil.bench import record as bench_record
from youbot_hil.cli.main import main as cli_main
from youbot_hil.evaluation.analysis import jacobian_rel_error
from youbot_hil.evaluation.history import recorded_run
from youbot_hil.evaluation.topology import free_port, wait_until
from youbot_hil.infra.zenoh_session import ZenohConfig, json_encoding, open_session
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import EstimatorTelemetry, StateTelemetry
from youbot_hil.record.channel_writer import MAX_EXTRA_KEYS
from youbot_hil.record.inspect import inspect
from youbot_hil.record.reader import Recording
from youbot_hil.record.recorder import connect_config, status_key
from youbot_hil.record.replay import replay
from youbot_hil.record.schemas import CAN_TOPIC, INVALID_TOPIC, LOG_TOPIC, CanFrame, InvalidPayload

logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)

LIVENESS_S = 30.0


class Rig:
    """The daemon's side of a recording: a listening peer session, the CAN hub, and recorders."""

    def __init__(self, tmp: Path, robot: str, backlog: int = 4_000_000) -> None:
        self.tmp = tmp
        self.keys = Keys(robot)
        self.hub = SocketcandHub("127.0.0.1", 0, max_client_backlog_bytes=backlog)
        self.hub.start()
        self.bus_spec = f"socketcand://127.0.0.1:{self.hub.port}"
        self.sender: HubBus = self.hub.attach("sender")
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = open_session(ZenohConfig(mode="peer", listen=[self.endpoint]))
        self._events = self.session.declare_subscriber(self.keys.event, zenoh.handlers.RingChannel(10_000))
        self.events: list[dict[str, Any]] = []
        self._pubs: dict[str, zenoh.Publisher] = {}
        self.procs: list[subprocess.Popen[bytes]] = []
        self.frames: list[can.Message] = []

    def config(self) -> Path:
        """A daemon config naming this rig's robot, Zenoh endpoint and bus."""
        p = self.tmp / "daemon.toml"
        p.write_text(
            f'robot = "{self.keys.robot}"\n[can]\nbus = "{self.bus_spec}"\n'
            f'[zenoh]\nlisten = ["{self.endpoint}"]\n[logging]\nformat = "json"\n'
        )
        return p

    def start(self, out: Path, *extra: str, config: bool = False, wait: bool = True) -> subprocess.Popen[bytes]:
        """A recorder on this rig; with wait, once its "recording to" event has come."""
        where = ["--config", str(self.config())] if config else self.where()
        log = (self.tmp / f"record-{len(self.procs)}.log").open("wb")
        p = subprocess.Popen(
            [str(BIN / "youbot-hil"), "record", *where, "-o", str(out), *extra], stdout=log, stderr=log
        )
        self.procs.append(p)
        if wait:
            wait_until(lambda: self.recorder_event("recording to") or p.poll() is not None, LIVENESS_S, "recorder up")
            assert p.poll() is None, self.log(p)
        return p

    def where(self) -> list[str]:
        return ["--robot", self.keys.robot, "--connect", self.endpoint, "--can", self.bus_spec]

    def log(self, p: subprocess.Popen[bytes]) -> str:
        return (self.tmp / f"record-{self.procs.index(p)}.log").read_text(errors="replace")

    def recorder_event(self, starts: str) -> dict[str, Any] | None:
        while (s := self._events.try_recv()) is not None:
            self.events.append(json.loads(s.payload.to_bytes()))
        return next((e for e in self.events if e["source"] == "recorder" and e["message"].startswith(starts)), None)

    def put(self, key: str, payload: bytes, model: str = "x") -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(
                key, encoding=json_encoding(model), congestion_control=zenoh.CongestionControl.BLOCK
            )
        pub.put(payload)

    def send(self, msg: can.Message) -> None:
        self.sender.send(msg)
        self.frames.append(msg)

    def status(self) -> dict[str, Any]:
        for r in self.session.get(status_key(self.keys), timeout=5.0):
            if r.ok is not None:
                doc: dict[str, Any] = json.loads(r.ok.payload.to_bytes())
                return doc
        return {}

    def wait_status(self, cond: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
        return wait_until(lambda: (st := self.status()) and cond(st) and st, LIVENESS_S, what, step=0.05)  # type: ignore[no-any-return]

    def stop(self, p: subprocess.Popen[bytes]) -> int:
        p.send_signal(signal.SIGTERM)
        return p.wait(LIVENESS_S)

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
        with contextlib.suppress(zenoh.ZError):
            self.session.close()
        self.sender.shutdown()
        self.hub.stop()


ROBOTS = itertools.count(1)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path, f"rec{next(ROBOTS)}")
    yield r
    r.close()


def frame(i: int) -> can.Message:
    """Frame number i of a varied stream: standard and extended identifiers, 0 to 8 data bytes."""
    ext = i % 7 == 3
    return can.Message(
        arbitration_id=(0x18FF0000 + i % 256) if ext else 0x181 + i % 0x600,
        is_extended_id=ext,
        data=bytes((i + j) % 256 for j in range(i % 9)),
    )


# ------------------------------------------------------------------------ a recorded run


J_TRUE = np.linspace(-0.5, 0.5, 24).reshape(3, 8)
T0 = 1.8e9  # stamps of the synthetic run (s since the epoch)
DT = 0.005
DROPPED_K = range(100, 120)  # never sent: 20 drops and one 105 ms hole in the stamps
N_K = 400
N_FRAMES = 3000


def j_hat(k: int) -> np.ndarray:
    out: np.ndarray = J_TRUE + 0.2 * np.exp(-k / 100.0)
    return out


def state_json(k: int) -> bytes:
    chi_d = (0.5 * np.cos(k * DT), 0.5 * np.sin(k * DT), 0.5)
    return StateTelemetry(
        k=k, t=k * DT, stamp=T0 + k * DT, lifecycle="active", phase="tracking", controller="stkf", setpoint_seq=1,
        traj_t=k * DT, chi=tuple(c + 0.001 for c in chi_d), chi_d=chi_d, e=(0.001,) * 3, s=(0.0,) * 3,
        G=(0.5,) * 3, omega=(0.01,) * 8, q=(0.0,) * 8, late_us=10.0, compute_us=100.0, latency_us=500.0,
    ).model_dump_json().encode()  # fmt: skip


def estimator_json(k: int) -> bytes:
    return EstimatorTelemetry(
        k=k, t=k * DT, stamp=T0 + k * DT, estimator="stkf", J=j_hat(k).tolist(), lam=1.0, trace_p=0.1,
        innovation=(0.0,) * 3, excitation=(0.5, 1.5), frozen=False,
    ).model_dump_json().encode()  # fmt: skip


def truth_json(k: int) -> bytes:
    return json.dumps(
        {
            "t": k * DT,
            "stamp": T0 + k * DT,
            "chi": [0.0, 0.0, 0.5],
            "J": J_TRUE.tolist(),
            "base": [0.0, 0.0, 0.0],
            "theta": [0.0] * 5,
            "bus_load_pct": 55.0,
            "frames": k * 30,
        }
    ).encode()


def event_json(seq: int, kind: str = "lifecycle", source: str = "daemon") -> bytes:
    return json.dumps(
        {"stamp": T0 + seq, "seq": seq, "kind": kind, "message": f"event {seq}", "source": source}
    ).encode()


SENT_KS = [k for k in range(N_K) if k not in DROPPED_K]
BAD = [  # (key suffix, payload): kept on /invalid, byte for byte
    ("telemetry/state", b"\x00\xffnot json"),
    ("telemetry/estimator", b'{"k": 1}'),
    ("mystery", b"{broken"),
]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Rig, Path, dict[str, int]]]:
    """One recording of a synthetic run, made through the config file; shared by the tool tests."""
    rig = Rig(tmp_path_factory.mktemp("recorded"), "rec-main")
    try:
        out = rig.tmp / "run.mcap"
        p = rig.start(out, "--chunk-s", "0.2", config=True)
        k = rig.keys
        sent: dict[str, int] = {}

        def put(key: str, payload: bytes, model: str = "x") -> None:
            rig.put(key, payload, model)
            sent[key] = sent.get(key, 0) + 1

        for n, kk in enumerate(SENT_KS):
            put(k.state, state_json(kk), "StateTelemetry")
            if kk % 10 == 0:
                put(k.estimator, estimator_json(kk), "EstimatorTelemetry")
            if kk % 4 == 0:
                put(k.sim_truth, truth_json(kk), "SimTruth")
            for _ in range(N_FRAMES // len(SENT_KS) + (n < N_FRAMES % len(SENT_KS))):
                rig.send(frame(len(rig.frames)))
            if n % 50 == 0:
                time.sleep(0.01)
        for seq in (1, 2, 4):  # seq 3 never sent: one drop from the daemon
            put(k.event, event_json(seq), "Event")
        put(k.sim_event, event_json(1, "warning", "sim"), "Event")
        put(k.setpoint, json.dumps({"seq": 1, "stamp": T0, "target": {"kind": "hold"}}).encode(), "Setpoint")
        put(k.cmd, json.dumps({"command": "activate", "seq": 1}).encode(), "Command")
        put(k.sim_fault, json.dumps({"fault": "kill_node", "node": 3}).encode(), "SimFault")
        put(f"{k.root}/notes/operator", json.dumps({"stamp": T0 + 2, "text": "all fine"}).encode())
        for suffix, payload in BAD:
            put(f"{k.root}/{suffix}", payload)
        rig.session.delete(f"{k.root}/notes/operator")
        sent["delete"] = 1
        total_samples = sum(sent.values()) + 1  # + the recorder's own "recording to" event
        rig.wait_status(
            lambda st: st["samples"] >= total_samples and st["can_frames"] >= N_FRAMES, "everything recorded"
        )
        assert rig.stop(p) == 0, rig.log(p)
        yield rig, out, sent
    finally:
        rig.close()


def test_every_message_is_recorded_with_its_schema_and_monotonic_times(
    recorded: tuple[Rig, Path, dict[str, int]],
) -> None:
    rig, out, sent = recorded
    k = rig.keys
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None and summary.chunk_indexes
        for ch in summary.channels.values():
            assert ch.schema_id != 0, f"{ch.topic} has no schema"
            sch = summary.schemas[ch.schema_id]
            assert sch.encoding == "jsonschema" and json.loads(sch.data)["type"] == "object"
            assert ch.message_encoding == "json"
        topics = {ch.topic: cid for cid, ch in summary.channels.items()}
        counts = {t: summary.statistics.channel_message_counts.get(cid, 0) for t, cid in topics.items()}
        last: dict[str, int] = {}
        frames: list[tuple[int, bool, bytes]] = []
        states = []
        invalid = []
        for _, channel, message in reader.iter_messages(log_time_order=False):
            assert message.log_time >= last.get(channel.topic, 0), f"{channel.topic}: log_time went back"
            last[channel.topic] = message.log_time
            if channel.topic == CAN_TOPIC:
                fr = CanFrame.model_validate_json(message.data)
                frames.append((fr.id, fr.extended, bytes.fromhex(fr.data)))
                assert abs(message.publish_time - fr.timestamp * 1e9) < 1e3
            elif channel.topic == k.state:
                states.append((json.loads(message.data), message.publish_time))
            elif channel.topic == INVALID_TOPIC:
                invalid.append(InvalidPayload.model_validate_json(message.data))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    good = {key: n for key, n in sent.items() if key != "delete"}
    for suffix, _ in BAD:
        good[f"{k.root}/{suffix}"] -= 1
    good = {key: n for key, n in good.items() if n}
    assert {t: n for t, n in counts.items() if not t.startswith("/")} == {**good, k.event: good[k.event] + 1}
    assert counts[CAN_TOPIC] == N_FRAMES
    assert counts[LOG_TOPIC] == good[k.event] + 1 + good[k.sim_event]  # the recorder's "recording to" too
    assert frames == [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in rig.frames]
    assert [s["k"] for s, _ in states] == SENT_KS
    assert all(pub == round(s["stamp"] * 1e9) for s, pub in states)
    assert sorted((i.key, base64.b64decode(i.payload)) for i in invalid if i.kind == "put") == sorted(
        (f"{k.root}/{suffix}", payload) for suffix, payload in BAD
    )
    assert [i.key for i in invalid if i.kind == "delete"] == [f"{k.root}/notes/operator"]
    assert {"youbot-hil", "python", "mcap", "eclipse-zenoh"} <= set(meta["versions"])
    assert meta["config"]["path"].endswith("daemon.toml") and rig.endpoint in meta["config"]["toml"]
    assert json.loads(meta["config"]["json"])["robot"] == k.robot
    assert meta["recorder_stats"]["closed_by"] == "stop"
    assert json.loads(meta["recorder_stats"]["by_topic"])[CAN_TOPIC] == N_FRAMES


def test_inspect_reports_counts_gaps_and_drops(recorded: tuple[Rig, Path, dict[str, int]]) -> None:
    rig, out, _ = recorded
    report = inspect(out)
    assert report["complete"] and report["truncated"] is None
    by_topic = {c["topic"]: c for c in report["channels"]}
    state = by_topic[rig.keys.state]
    assert state["count"] == len(SENT_KS) and state["drops"] == len(DROPPED_K) and state["gaps"] == 1
    assert by_topic[rig.keys.estimator]["drops"] == 2  # k = 100 and 110, decimated by 10
    assert by_topic[rig.keys.event]["drops_by_source"] == {"daemon": 1, "recorder": 0}
    assert report["can"]["frames"] == N_FRAMES
    assert report["can"]["extended"] == sum(m.is_extended_id for m in rig.frames)
    assert sum(report["can"]["by_id"].values()) == N_FRAMES
    assert report["invalid"] == {f"{rig.keys.root}/{s}": 1 for s, _ in BAD} | {f"{rig.keys.root}/notes/operator": 1}
    assert cli_main(["inspect", str(out), "--json"]) == 0


def test_plot_rebuilds_the_run_and_the_jacobian_error(
    recorded: tuple[Rig, Path, dict[str, int]], tmp_path: Path
) -> None:
    _, out, _ = recorded
    run = recorded_run(out)
    h = run.history
    assert run.segments == 1 and len(h.t) == len(SENT_KS)
    assert np.allclose(h.t, [kk * DT for kk in SENT_KS])
    assert np.allclose(h.e, 0.001)
    assert h.jacobian_error is not None
    est_ks = np.array([kk for kk in SENT_KS if kk % 10 == 0])
    stamps, est_stamps = T0 + np.array(SENT_KS) * DT, T0 + est_ks * DT
    nearest = est_ks[np.abs(stamps[:, None] - est_stamps[None, :]).argmin(axis=1)]  # the first of two as near
    expected = [jacobian_rel_error(j_hat(int(kk)), J_TRUE) for kk in nearest]
    assert np.allclose(h.jacobian_error, expected)
    assert run.metrics.rms_error_mm == pytest.approx(np.sqrt(3) * 1.0, rel=1e-6)
    fig = tmp_path / "fig4.png"
    assert cli_main(["plot", str(out), "-o", str(fig)]) == 0
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_export_to_candump_reads_back_with_python_can(
    recorded: tuple[Rig, Path, dict[str, int]], tmp_path: Path
) -> None:
    rig, out, _ = recorded
    log = tmp_path / "run.log"
    assert cli_main(["export", str(out), "--candump", str(log), "--interface", "vcan0"]) == 0
    back = list(can.LogReader(str(log)))
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data), m.channel) for m in back] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data), "vcan0") for m in rig.frames
    ]
    stamps = [CanFrame.model_validate_json(m.data).timestamp for m in Recording(out).messages([CAN_TOPIC])]
    assert np.allclose([m.timestamp for m in back], stamps, rtol=0.0, atol=2e-6)
    assert log.read_text().splitlines()[0].startswith("(")


def test_replay_republishes_zenoh_and_can(recorded: tuple[Rig, Path, dict[str, int]]) -> None:
    rig, out, sent = recorded
    target = Keys("replayed")
    sub = rig.session.declare_subscriber(f"{target.root}/**", zenoh.handlers.RingChannel(100_000))
    listener = rig.hub.attach("listener")
    try:
        session = open_session(connect_config([rig.endpoint]), listen=False)
        try:
            bus = can.Bus(interface="socketcand", host="127.0.0.1", port=rig.hub.port, channel="can0")
            try:
                report = replay(out, session=session, bus=bus, rate=0.0, robot="replayed")
            finally:
                bus.shutdown()
        finally:
            session.close()
        got: dict[str, list[bytes]] = {}

        def drained() -> bool:
            while (s := sub.try_recv()) is not None:
                got.setdefault(str(s.key_expr), []).append(s.payload.to_bytes())
            return sum(map(len, got.values())) >= report.zenoh

        wait_until(drained, LIVENESS_S, "the replayed samples")
        frames = [listener.recv(LIVENESS_S) for _ in range(report.can)]
    finally:
        listener.shutdown()
        sub.undeclare()
    k = rig.keys
    inbound = {k.setpoint, k.cmd, k.sim_fault}
    expected = {key.replace(k.root, target.root): n for key, n in sent.items() if key not in inbound | {"delete"}}
    expected[target.event] += 1  # the recorder's own event was recorded, so it is replayed
    expected[f"{target.root}/notes/operator"] += 1  # and the delete, as a delete
    assert {key: len(v) for key, v in got.items()} == expected
    assert b"\x00\xffnot json" in got[target.state]  # an invalid payload goes back byte for byte
    assert report.can == N_FRAMES and report.skipped == len(inbound)
    assert [(m.arbitration_id, bytes(m.data)) for m in frames if m] == [
        (m.arbitration_id, bytes(m.data)) for m in rig.frames
    ]


# ------------------------------------------------------------------------ crashes and full disks


def test_sigkill_then_recover_keeps_every_closed_chunk(rig: Rig, tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    p = rig.start(out, "--chunk-s", "0.2")
    for _ in range(2000):
        rig.send(frame(len(rig.frames)))
    st = rig.wait_status(lambda st: st["can_frames"] >= 2000 and st["flushed"] >= st["messages"], "a closed chunk")
    safe = st["flushed"]
    for _ in range(2000):
        rig.send(frame(len(rig.frames)))
    p.kill()
    p.wait(LIVENESS_S)
    torn = Recording(out)
    assert sum(1 for _ in torn.messages()) >= safe and not torn.complete
    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run(
        [str(BIN / "youbot-hil"), "mcap", "recover", str(out), str(fixed)], capture_output=True, text=True, check=False
    )
    assert r.returncode == 0, r.stderr
    with fixed.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes and summary.statistics is not None
        frames = [CanFrame.model_validate_json(m.data) for _, ch, m in reader.iter_messages() if ch.topic == CAN_TOPIC]
    assert summary.statistics.message_count >= safe
    assert len(frames) >= 2000
    sent = [(m.arbitration_id, bytes(m.data)) for m in rig.frames]
    assert [(fr.id, bytes.fromhex(fr.data)) for fr in frames] == sent[: len(frames)]


@contextlib.contextmanager
def mounted(path: Path, options: str) -> Iterator[Path]:
    """A tmpfs of our own at path (root only), unmounted after."""
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, check=False)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield path
    finally:
        if subprocess.run(["umount", str(path)], check=False).returncode != 0:
            subprocess.run(["umount", "-l", str(path)], check=False)


def test_disk_full_stops_recording_cleanly_with_an_event(rig: Rig, tmp_path: Path) -> None:
    with mounted(tmp_path / "small", "size=256k,mode=0755") as small:
        out = small / "run.mcap"
        p = rig.start(out, "--chunk-s", "0.1")
        deadline = time.monotonic() + 120
        while p.poll() is None and time.monotonic() < deadline:
            for _ in range(200):
                rig.send(frame(len(rig.frames)))
            time.sleep(0.01)
        assert p.wait(LIVENESS_S) == 1
        log = rig.log(p)
        assert "cannot write the recording" in log and "disk full" in log
        ev = wait_until(lambda: rig.recorder_event("recording stopped: cannot write"), LIVENESS_S, "fault event")
        assert ev["kind"] == "fault" and "disk full" in ev["reason"] and ev["detail"]["file"] == str(out)
        fixed = tmp_path / "fixed.mcap"
        assert cli_main(["mcap", "recover", str(out), str(fixed)]) == 0
        assert sum(1 for m in Recording(fixed).messages([CAN_TOPIC])) > 0


@pytest.mark.parametrize("case", ["read-only", "not-a-folder", "exists"])
def test_an_unwritable_path_fails_fast_with_an_event(rig: Rig, tmp_path: Path, case: str) -> None:
    with contextlib.ExitStack() as stack:
        if case == "read-only":
            out = stack.enter_context(mounted(tmp_path / "ro", "ro,size=64k")) / "run.mcap"
            reason = "Read-only file system"
        elif case == "not-a-folder":
            (tmp_path / "file").write_text("")
            out, reason = tmp_path / "file" / "run.mcap", "Not a directory"  # its folder is a file
        else:
            out, reason = tmp_path / "taken.mcap", "File exists"
            out.write_bytes(b"keep me")
        p = rig.start(out, wait=False)
        assert p.wait(LIVENESS_S) == 1
        log = rig.log(p)
        assert "cannot create the recording" in log and reason in log, log
        ev = wait_until(lambda: rig.recorder_event("recording stopped"), LIVENESS_S, "fault event")
        assert ev["kind"] == "fault" and reason in ev["reason"]
    if case == "exists":
        assert out.read_bytes() == b"keep me"


def test_a_recorder_the_hub_drops_says_so_and_records_can_again(tmp_path: Path) -> None:
    rig = Rig(tmp_path, "recdrop", backlog=20_000)
    try:
        p = rig.start(tmp_path / "dropped.mcap", "--chunk-s", "0.2")
        p.send_signal(signal.SIGSTOP)  # it falls behind, as on an overloaded machine
        try:
            wait_until(
                lambda: [rig.send(frame(len(rig.frames))) for _ in range(500)] and rig.hub.stats().dropped_clients,
                LIVENESS_S,
                "the hub to drop the stopped recorder",
            )
        finally:
            p.send_signal(signal.SIGCONT)
        lost = wait_until(lambda: rig.recorder_event("CAN bus lost"), LIVENESS_S, "the lost-bus event")
        assert lost["kind"] == "fault" and lost["detail"]["bus"] == rig.bus_spec
        back = wait_until(lambda: rig.recorder_event("CAN bus back"), LIVENESS_S, "the bus back")
        assert back["kind"] == "recovered"
        before = rig.status()["can_frames"]
        for _ in range(100):
            rig.send(frame(len(rig.frames)))
        rig.wait_status(lambda st: st["can_frames"] >= before + 100, "frames after the reconnection")
        assert rig.stop(p) == 0, rig.log(p)
        kinds = [m.json()["kind"] for m in Recording(tmp_path / "dropped.mcap").messages([rig.keys.event])]
        assert kinds == ["info", "fault", "recovered"]
    finally:
        rig.close()


def test_split_by_size_and_duration_loses_nothing(rig: Rig, tmp_path: Path) -> None:
    out = tmp_path / "split.mcap"
    p = rig.start(out, "--chunk-s", "0.1", "--split-mb", "0.03", "--split-s", "0.5")
    for i in range(6000):
        rig.send(frame(len(rig.frames)))
        if i % 500 == 499:
            time.sleep(0.05)
    rig.wait_status(lambda st: st["can_frames"] >= 6000, "every frame")
    assert rig.stop(p) == 0, rig.log(p)
    files = sorted(tmp_path.glob("split*.mcap"))  # split.mcap, then split_001.mcap, split_002.mcap...
    assert len(files) >= 2 and files[0] == out and files[1] == tmp_path / "split_001.mcap"
    frames = []
    for f in files:
        rec = Recording(f)
        part = [CanFrame.model_validate_json(m.data) for m in rec.messages([CAN_TOPIC])]
        assert rec.complete and "versions" in rec.metadata and rec.metadata["part"]["index"] == str(files.index(f))
        frames += part
    assert [(fr.id, bytes.fromhex(fr.data)) for fr in frames] == [(m.arbitration_id, bytes(m.data)) for m in rig.frames]


def test_the_benchmark_counts_every_message_it_sends(tmp_path: Path) -> None:
    result = bench_record.run(seconds=3.0, multipliers=(2.0,), windows=2, workdir=tmp_path)
    assert [lv["multiplier"] for lv in result["levels"]] == [1.0, 1.0, 2.0]
    nominal = result["levels"][0]
    assert nominal["sent"] == nominal["written"] > 0 and nominal["lost"] == 0
    assert result["recorder_exit"] == 0 and result["file_matches_status"]
    assert result["file_messages"] == sum(lv["written"] for lv in result["levels"]) + 2  # + its event, on /log too
    assert set(result["goals"]) and isinstance(result["pass"], bool)


def test_hostile_payloads_go_to_invalid_and_never_stop_the_recorder(rig: Rig, tmp_path: Path) -> None:
    """A nesting bomb on a key without a model, duplicate keys, binary junk, and more keys than the
    recorder gives channels to: all kept (on /invalid when they must be), the recorder alive."""
    out = tmp_path / "hostile.mcap"
    p = rig.start(out)
    bomb = b"[" * 1000 + b"]" * 1000
    rig.put(f"{rig.keys.root}/junk", bomb)
    rig.put(rig.keys.state, b'{"k": 1, "k": 2}')
    rig.put(f"{rig.keys.root}/bin", bytes(range(256)))
    for i in range(MAX_EXTRA_KEYS + 20):  # keys a sender makes up: bounded channels
        rig.put(f"{rig.keys.root}/made-up/{i}", b'{"a": 1}')
    rig.wait_status(lambda st: st["samples"] >= 3 + MAX_EXTRA_KEYS + 20, "every hostile sample recorded")
    assert p.poll() is None, rig.log(p)
    assert rig.stop(p) == 0
    rec = Recording(out)
    invalid = [InvalidPayload.model_validate_json(m.data) for m in rec.messages([INVALID_TOPIC])]
    by_key = {i.key: i for i in invalid}
    assert "recursion limit" in by_key[f"{rig.keys.root}/junk"].error
    assert base64.b64decode(by_key[f"{rig.keys.root}/junk"].payload) == bomb  # kept whole
    assert "duplicate key" in by_key[rig.keys.state].error
    assert "Invalid JSON" in by_key[f"{rig.keys.root}/bin"].error
    made_up = {m.topic for m in rec.messages() if "/made-up/" in m.topic}
    assert len(made_up) == MAX_EXTRA_KEYS - 2  # junk and bin took two of the channels
    assert sum("no channel" in i.error for i in invalid) == 22


@pytest.mark.parametrize("attempt", range(3))
def test_the_stop_event_reaches_clients_and_peers(rig: Rig, tmp_path: Path, attempt: int) -> None:
    """The recorder's last event leaves before its session closes: a client of the daemon's session
    and a peer linked to it both hear "recording stopped". The recorder is a peer of two sessions
    (the daemon's and the emulator's), as in the demo's layout."""
    sim_ep = f"tcp/127.0.0.1:{free_port()}"
    sim = open_session(ZenohConfig(mode="peer", listen=[sim_ep]))
    peer = open_session(ZenohConfig(mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[rig.endpoint]))
    client = open_session(ZenohConfig(mode="client", listen=[], connect=[rig.endpoint]))
    subs = [s.declare_subscriber(rig.keys.event, zenoh.handlers.RingChannel(100)) for s in (peer, client)]
    try:
        time.sleep(0.5)  # both links are up before the recorder starts
        p = rig.start(tmp_path / f"stop-{attempt}.mcap", "--connect", sim_ep)
        assert rig.stop(p) == 0
        for sub, who in zip(subs, ("peer", "client"), strict=True):
            got = wait_until(
                lambda sub=sub: any(
                    json.loads(s.payload.to_bytes())["message"] == "recording stopped" for s in iter(sub.try_recv, None)
                ),
                5,
                f"the stop event at the {who}",
            )
            assert got
    finally:
        for s in (peer, client, sim):
            s.close()
