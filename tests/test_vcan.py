"""The vcan tier: the real topology as separate processes on a real SocketCAN interface (vcan0).

firmware-sim, youbot-hil run and youbot-hil record run on vcan0 and are driven with the CLI
tools and fault injections; each scenario is checked from the MCAP recording (the raw CAN
frames and the events in it), and reports the time from the fault to the first quick-stop
frame on the bus against its configured limit. Runs natively where the kernel has vcan, else
inside a VM (tests/vcan_tier.py); in the VM (YOUBOT_HIL_VM=1) the stack runs at 5 Hz with
wide limits: TCG emulation is 10-35x slower and its timing means nothing (docs/notes/vcan-vm.md).
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import struct
import subprocess
import time
from collections.abc import Iterator
from typing import Any

import pytest

from tests.stack import Stack, wait_until
from youbot_hil.evaluation.topology import vcan_available
from youbot_hil.protocol.cia402 import CMD_QUICK_STOP
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS
from youbot_hil.record.inspect import inspect
from youbot_hil.record.reader import Recording
from youbot_hil.record.recover import recover
from youbot_hil.record.schemas import CAN_TOPIC

IN_VM = os.environ.get("YOUBOT_HIL_VM") == "1"
# in the VM the first scenario's setup boots the stack (about 4 minutes under TCG)
pytestmark = [pytest.mark.vcan, pytest.mark.slow, pytest.mark.timeout(900 if IN_VM else 300)]
RATE = 5.0 if IN_VM else 200.0
PERIOD = 1.0 / RATE
HB_MS = 5000 if IN_VM else 400  # the VM: TCG has stalled the daemon for seconds
MISSING = 30 if IN_VM else 60  # cycles; in the VM (5 Hz) 6 s
POSE_FAULT = 5.0 if IN_VM else 0.5
POSE_HOLD = 0.5 if IN_VM else 0.05
MARGIN = 2.0 if IN_VM else 0.25  # one stall of the platform on top of a limit
# In the VM the loop thread and the emulator run SCHED_FIFO (as deployed, and as a bench whose
# drives a busy host never starves): the guest's two vCPUs are shared with the recorder and this
# test process, and a burst of theirs starved the drives' replies for seconds under TCG (PDOs
# missing, pose stale; docs/notes/vcan-vm.md). Natively they stay normal.
DAEMON = {
    "loop": {"rate_hz": RATE, "sched_fifo": IN_VM, "mlockall": False},
    "canopen": {
        "node_heartbeat_timeout_ms": HB_MS,
        "drive_master_timeout_ms": HB_MS,
        "boot_timeout_s": 30.0,
        "master_heartbeat_ms": 300 if IN_VM else 50,
        "node_heartbeat_ms": 500 if IN_VM else 50,
        "sdo_timeout_s": 2.0 if IN_VM else 0.5,
        "enable_timeout_s": 5.0 if IN_VM else 1.0,
    },
    "supervision": {"pdo_missing_cycles": MISSING, "pose_fault_s": POSE_FAULT, "pose_hold_s": POSE_HOLD},
    # Ts / eps = 0.5 at 5 Hz: the stability limit. At 5 Hz the paper's law lags by 0.2 m (its
    # error is of the order of eps); the feedforward term keeps it small (docs/control.md).
    "controller.smc": {"epsilon": 0.4, "mode": "feedforward"} if IN_VM else {},
}
# in the VM the arm starts bent (well away from the candle singularity): an overrunning 5 Hz
# loop is a poor controller, and this tier tests fault handling, not tracking quality
SIM = {"physics_hz": 10.0, "sched_fifo": True, "plant": {"initial_theta": [0.0, 0.35, 0.7, 0.5, 0.0]}} if IN_VM else {}
STARTUP = 240.0 if IN_VM else 30.0
TRACKING = 120.0 if IN_VM else 20.0  # activate -> the probe done


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True)


def tc(*args: str, check: bool = True) -> None:
    subprocess.run(["tc", *args], check=check, capture_output=True)


@pytest.fixture(scope="module")
def vstack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    if not vcan_available("vcan0"):
        pytest.skip("vcan0 is not up: run the vcan tier with 'make test-vcan' (natively or in a VM)")
    tmp = tmp_path_factory.mktemp("vcan")
    st = Stack(tmp, robot="v1", bus="socketcan:vcan0", daemon_cfg=DAEMON, sim_cfg=SIM)
    st.recording = tmp / "run.mcap"  # type: ignore[attr-defined]
    try:
        st.start_sim(STARTUP)  # the emulator and the recorder start while the daemon boots
        st.topo.start_recorder(st.recording, ["--chunk-s", "0.5"])  # type: ignore[attr-defined]
        st.connect()
        st.start_daemon(timeout=STARTUP)
        st.wait_lifecycle("inactive", STARTUP)
        yield st
    finally:
        st.close()


@pytest.fixture(autouse=True)
def from_inactive(vstack: Stack) -> Stack:
    """Every scenario starts from inactive, whatever the one before left (a failure stays its own)."""
    st = vstack
    if st.daemon is None or st.daemon.popen.poll() is not None:
        st.start_daemon(timeout=STARTUP)
    st.inject("clear")
    lifecycle = wait_until(st.status_or_none, STARTUP, "the daemon's status")["lifecycle"]
    if lifecycle in ("fault", "active"):
        st.cmd("reset" if lifecycle == "fault" else "deactivate")
    wait_until(lambda: (s := st.status_or_none()) and s["lifecycle"] == "inactive", STARTUP, "lifecycle inactive")
    return st


def recorded(st: Stack, since: float) -> tuple[list[tuple[float, int, bytes]], list[dict[str, Any]]]:
    """CAN frames (wall time, id, data) and events recorded since the wall time `since`."""
    time.sleep(1.2)  # the recorder closes a chunk every 0.5 s: what happened is on disk now
    frames, events = [], []
    for m in Recording(st.recording).messages():  # type: ignore[attr-defined]
        # frames: their bus timestamp (the kernel's, on the wall clock time.time() reads), not when the
        # recorder, a loaded process, got round to reading them; the rest: when the recorder read them
        t = (m.publish_time if m.topic == CAN_TOPIC else m.log_time) / 1e9
        if t < since:
            continue
        if m.topic == CAN_TOPIC:
            d = m.json()
            frames.append((t, int(d["id"]), bytes.fromhex(d["data"])))
        elif m.schema == "Event":
            events.append(m.json())
    return frames, events


def first_quick_stop(frames: list[tuple[float, int, bytes]]) -> float | None:
    for t, cid, data in frames:
        if 0x201 <= cid <= 0x209 and len(data) >= 2 and struct.unpack_from("<H", data)[0] == CMD_QUICK_STOP:
            return t
    return None


def fault_scenario(st: Stack, fault: dict[str, Any], reason: str, limit: float) -> None:
    """Inject, check the fault and the time to quick stop from the recording, then clear and reset."""
    st.activate_and_track(TRACKING)
    t0 = time.time()
    st.inject(**fault)
    ev = st.wait_event(
        lambda e: e["kind"] == "fault", limit + 10 * MARGIN, f"the fault '{reason}'", after=st.event_seq()
    )
    assert reason in ev["reason"], ev["reason"]
    frames, events = recorded(st, t0)
    assert any(e["kind"] == "fault" and reason in (e.get("reason") or "") for e in events), "fault not recorded"
    tq = first_quick_stop(frames)
    assert tq is not None, "no quick stop on the bus"
    print(f"\n{fault['fault']}: fault -> first quick stop {1e3 * (tq - t0):.0f} ms (limit {1e3 * limit:.0f} ms)")
    assert tq - t0 <= limit + PERIOD + MARGIN
    st.inject("clear")
    time.sleep(0.5)
    st.cmd("reset")
    st.wait_lifecycle("inactive", STARTUP)


def test_circle_tracked_then_estop_then_reset_and_activate(vstack: Stack) -> None:
    st = vstack
    st.activate_and_track(TRACKING)
    t_start = time.time()
    # from this test's own session, as a remote tool would: a CLI process would take a vCPU for
    # about 30 s just to start under TCG and starve the stack (test_zenoh covers the CLI's setpoint)
    seen = st.event_seq()
    st.put("setpoint", {"seq": 1001, "target": {"kind": "circle", "laps": 1, "duration": 20}})
    answer = st.wait_event(lambda e: (e.get("detail") or {}).get("seq") == 1001, 30, "the circle's answer", seen)
    assert answer["kind"] != "rejected", answer
    time.sleep(28.0)  # the approach (4-6 s) and one lap
    # the estop from this test's own session: the time the put left it is the time the command was
    # given (a CLI process takes about 30 s just to start under TCG; test_zenoh covers the CLI's cmd)
    t_estop = time.time()
    st.cmd("estop")
    st.wait_lifecycle("inactive", 10)
    frames, _ = recorded(st, t_start)
    states = [m.json() for m in Recording(st.recording).messages() if m.schema == "StateTelemetry"]  # type: ignore[attr-defined]
    lap = [
        s
        for s in states
        if s["phase"] == "tracking" and s["setpoint_seq"] and s["traj_t"] > 8.0 and s["stamp"] < t_estop
    ]
    assert len(lap) > 0.5 * 12.0 * RATE
    rms = math.sqrt(sum(sum(x * x for x in s["e"]) for s in lap) / len(lap))
    angles = sorted(math.degrees(math.atan2(s["chi"][1], s["chi"][0])) % 360 for s in lap)
    gaps = [b - a for a, b in itertools.pairwise(angles)] + [360 - angles[-1] + angles[0]]
    covered = 360 - max(gaps)  # how much of the circle the tool actually went round
    print(
        f"\ncircle over vcan0 at {RATE:g} Hz: RMS error {1e3 * rms:.1f} mm over {len(lap)} cycles, "
        f"{covered:.0f} degrees covered"
    )
    assert covered > 300
    # natively at 200 Hz: millimetres; in the VM an overrunning 5 Hz loop lags, the check is functional
    assert rms < (0.25 if IN_VM else 0.01)
    tq = first_quick_stop([f for f in frames if f[0] >= t_estop])
    assert tq is not None and tq - t_estop <= PERIOD + MARGIN
    print(f"estop -> first quick stop {1e3 * (tq - t_estop):.0f} ms (one cycle: {1e3 * PERIOD:.0f} ms)")
    seen = st.event_seq()
    st.cmd("reset")
    # reset from inactive: the states say inactive before it too, so its end is the lifecycle event
    st.wait_event(lambda e: e["kind"] == "lifecycle" and e.get("reason") == "configured", STARTUP, "the reset", seen)
    st.activate_and_track(TRACKING)


def test_drive_killed(vstack: Stack) -> None:
    fault_scenario(vstack, {"fault": "kill_node", "node": 6}, "node 6", min(HB_MS / 1000, (MISSING + 1) * PERIOD))


def test_drive_emcy(vstack: Stack) -> None:
    fault_scenario(vstack, {"fault": "emcy", "node": 7, "code": 0x8611}, "EMCY from node 7: 0x8611", PERIOD)


def test_pose_sensor_silent_then_back(vstack: Stack) -> None:
    st = vstack
    st.activate_and_track(TRACKING)
    limit = min((MISSING + 1) * PERIOD, POSE_FAULT, HB_MS / 1000)
    silence = 0.5 if not IN_VM else 3 * POSE_HOLD  # natively beyond the limits, in the VM within them
    if limit < silence:  # the silence outlasts a limit: a fault, as for any other node
        fault_scenario(st, {"fault": "frame_loss", "node": 0x20, "value": 1.0, "duration_s": silence}, "node 32", limit)
        return
    seen = st.event_seq()
    t0 = time.monotonic()
    st.inject("frame_loss", node=0x20, value=1.0, duration_s=silence)  # silent, heartbeat too, then back
    wait_until(lambda: any(s["phase"] == "holding" for s in st.states_since(t0)), 10, "holding while silent")
    time.sleep(3.0)
    assert st.status()["lifecycle"] == "active"
    assert not [e for e in st.events(seen) if e["kind"] == "fault"]


def test_bus_down_for_a_second_then_up(vstack: Stack) -> None:
    st = vstack
    st.activate_and_track(TRACKING)
    seen = st.event_seq()
    ip("link", "set", "vcan0", "down")
    try:
        ev = st.wait_event(lambda e: e["kind"] == "fault", 5 + MARGIN, "a fault with the bus down", after=seen)
        assert "bus down (ENETDOWN)" in ev["reason"], ev["reason"]
        time.sleep(max(0.0, 1.0 - 0.2))
    finally:
        ip("link", "set", "vcan0", "up")
    _, events = recorded(st, time.time() - 5)
    assert any("ENETDOWN" in (e.get("reason") or "") for e in events)  # the recorder kept recording
    st.cmd("reset")
    st.wait_lifecycle("inactive", STARTUP)


def test_transmit_queue_full_enobufs(vstack: Stack) -> None:
    st = vstack
    if shutil.which("tc") is None:
        pytest.skip("no tc (iproute2) to fill the transmit queue")
    seen = st.event_seq()
    tc("qdisc", "replace", "dev", "vcan0", "root", "pfifo", "limit", "0")
    try:
        ev = st.wait_event(lambda e: e["kind"] == "fault", 5 + MARGIN, "a fault with ENOBUFS", after=seen)
        assert "ENOBUFS" in ev["reason"], ev["reason"]
    finally:
        tc("qdisc", "del", "dev", "vcan0", "root", check=False)
    st.cmd("reset")
    st.wait_lifecycle("inactive", STARTUP)


def test_daemon_sigkilled_drives_stop_by_themselves_then_restart_is_inactive(vstack: Stack) -> None:
    st = vstack
    st.activate_and_track(TRACKING)
    assert st.daemon is not None
    t0 = time.time()
    st.daemon.signal(9)
    st.daemon.popen.wait(10)
    time.sleep(HB_MS / 1000 + 2 * MARGIN)
    frames, _ = recorded(st, t0 - 1.0)
    last_hb = max(t for t, cid, _ in frames if cid == 0x77F)
    for node in DRIVE_NODE_IDS:
        hits = [t for t, cid, d in frames if cid == 0x80 + node and d[:2] == b"\x30\x81" and t > last_hb]
        assert hits, f"drive {node}: no heartbeat-consumer EMCY 0x8130"
        dt = hits[0] - last_hb
        assert HB_MS / 1000 - 0.1 <= dt <= HB_MS / 1000 + PERIOD + MARGIN, (node, dt)
    print(
        f"\ndaemon SIGKILL: drives stopped {1e3 * (hits[0] - last_hb):.0f} ms after its last heartbeat "
        f"(0x1016: {HB_MS} ms)"
    )
    st.received["telemetry/state"].clear()
    st.start_daemon(timeout=STARTUP)
    st.wait_lifecycle("inactive", STARTUP)
    t1 = time.time()
    time.sleep(3.0)
    frames, _ = recorded(st, t1)
    positions: dict[int, set[int]] = {}
    for _, cid, d in frames:
        if 0x181 <= cid <= 0x189 and len(d) >= 6:
            positions.setdefault(cid, set()).add(struct.unpack_from("<i", d, 2)[0])
    assert len(positions) == 9 and all(len(v) == 1 for v in positions.values()), "a drive moved while inactive"


def test_recorder_sigkilled_old_file_recovers_new_one_starts(vstack: Stack) -> None:
    st = vstack
    rec = st.topo.recorder
    assert rec is not None
    time.sleep(2.0)
    t_kill = time.time()
    rec.signal(9)
    rec.popen.wait(10)
    old = st.recording  # type: ignore[attr-defined]
    fixed = old.with_name("recovered.mcap")
    # recover and inspect in this process (the code of `youbot-hil mcap recover` and `inspect`, whose
    # CLIs test_record covers): a CLI process takes a vCPU for about 30 s just to start under TCG
    recover(old, fixed)
    last = max(m.log_time for m in Recording(fixed).messages()) / 1e9
    assert t_kill - last < 2.0  # at most about a second lost (chunk 0.5 s)
    assert inspect(fixed)["complete"] is True
    new = old.with_name("after.mcap")
    st.topo.start_recorder(new, ["--chunk-s", "0.5"])
    wait_until(lambda: new.exists() and new.stat().st_size > 10_000, STARTUP if IN_VM else 15, "the new recording")
