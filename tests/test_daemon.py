"""The controller daemon against the emulator, as separate processes over the socketcand hub.

Bring-up, the paper's circle over the bus, estop, every supervision path with its injected
fault and its time to quick stop, recovery by reset, systemd notifications, SIGTERM and
SIGKILL. Limits are the test configs' (heartbeat consumers 400 ms, pose fault 0.5 s), sized
for VMs that stall for tens of ms; a margin covers one such stall on top of the limit.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.evaluation.offline import OfflineSpec, run_offline
from tests.stack import Frame, Stack, wait_until
from youbot_hil.control.controller import ControllerParams
from youbot_hil.control.trajectory import Circle
from youbot_hil.protocol.cia402 import CMD_QUICK_STOP
from youbot_hil.protocol.youbot import ARM_NODE_IDS, DRIVE_NODE_IDS
from youbot_hil.system.config import DaemonConfig

PERIOD = 0.005
STALL_MARGIN = 0.25  # s: one VM stall on top of a limit
MISSING_LIMIT = (DaemonConfig().supervision.pdo_missing_cycles + 1) * PERIOD
pytestmark = pytest.mark.slow


def quick_stops(frames: list[Frame]) -> list[Frame]:
    """RPDOs (0x200 + drive) whose controlword is quick stop."""
    return [
        f
        for f in frames
        if 0x201 <= f.id <= 0x209 and len(f.data) >= 2 and struct.unpack_from("<H", f.data)[0] == CMD_QUICK_STOP
    ]


def emcy(frames: list[Frame], node: int, code: int) -> list[Frame]:
    return [
        f for f in frames if f.id == 0x80 + node and len(f.data) >= 2 and struct.unpack_from("<H", f.data)[0] == code
    ]


@pytest.fixture
def stack(stack_factory: type[Stack]) -> Stack:
    return stack_factory().up()


def test_bring_up_to_inactive_and_status(stack: Stack) -> None:
    st = stack.status()
    assert st["lifecycle"] == "inactive"
    assert st["faults"] == []
    assert st["counters"]["bringups"] == 1
    ids = {i["node"]: i for i in st["config"]["identities"]}  # 0x1018 of every node, read at bring-up
    assert sorted(ids) == [*DRIVE_NODE_IDS, 0x20]
    assert ids[5]["serial"] == "0x59420005" and ids[0x20]["name"] == "youbot-sim pose sensor"
    # the master's own heartbeat is on the bus, as node 0x7F, operational
    hb = wait_until(lambda: [f for f in stack.observer.frames if f.id == 0x77F], 2, "master heartbeat")  # type: ignore[union-attr]
    assert hb[-1].data == b"\x05"
    # the arm drives' software position limits (0x607D), read at bring-up, are the controller's
    limits = st["config"]["joint_limits"]
    assert limits["from"] == "drives (0x607D)"
    assert limits["min_deg"] == pytest.approx([-169.0, -65.0, -151.0, -102.5, -167.5], abs=1e-3)
    assert limits["max_deg"] == pytest.approx([169.0, 90.0, 146.0, 102.5, 167.5], abs=1e-3)


def test_circle_tracked_over_the_bus_close_to_offline(stack: Stack) -> None:
    stack.activate_and_track()
    start = {"kind": "pose", "position": [0.0, 0.5, 0.55], "speed": 0.15}
    stack.put("setpoint", {"target": start})
    wait_until(
        lambda: (s := stack.last_state()) and math.dist(s["chi"], [0.0, 0.5, 0.55]) < 0.01,
        15,
        "arrival at the circle's start",
    )
    laps, duration = 2, 16.0
    t0 = time.monotonic()
    stack.put("setpoint", {"target": {"kind": "circle", "laps": laps, "duration": duration}})
    time.sleep(duration + 0.5)
    stack.drain()
    states = [s for s in stack.received["telemetry/state"] if s["t"] >= t0 and s["phase"] == "tracking"]
    lap2 = [s for s in states if duration / 2 <= s["traj_t"] <= duration]
    assert len(lap2) > 0.5 * (duration / 2) / PERIOD  # most cycles arrived
    err = np.array([s["e"] for s in lap2])
    rms_bus = float(np.sqrt(np.mean(np.sum(err**2, axis=1)))) * 1e3
    offline = run_offline(OfflineSpec(controller=ControllerParams(), circle=Circle(laps=laps, duration=duration)))
    # over the bus as offline (which models the one-period command delay): within 30 % + 2 mm
    assert rms_bus < 1.3 * offline.metrics.rms_error_mm + 2.0, (rms_bus, offline.metrics.rms_error_mm)


def test_estop_reaches_the_bus_as_quick_stop_within_one_cycle(stack: Stack) -> None:
    stack.activate_and_track()
    stack.put("setpoint", {"target": {"kind": "pose", "position": [0.3, 0.3, 0.55], "speed": 0.1}})
    time.sleep(0.5)
    t = stack.cmd("estop")
    qs = wait_until(lambda: quick_stops(stack.observer.since(t)), 2, "quick-stop RPDOs")  # type: ignore[union-attr]
    assert qs[0].t - t < PERIOD + STALL_MARGIN
    assert {f.id - 0x200 for f in qs[:9]} == set(DRIVE_NODE_IDS)
    stack.wait_lifecycle("inactive", 2)
    ev = stack.wait_event(lambda e: e.get("reason") == "estop" and e["kind"] == "lifecycle", 2, "estop transition")
    assert ev["previous"] == "active"
    # the robot stops and stays stopped
    time.sleep(0.6)
    a = stack.last_state()
    time.sleep(0.5)
    b = stack.last_state()
    assert a and b and math.dist(a["chi"], b["chi"]) < 0.002
    # and can be activated again
    stack.activate_and_track()


def _fault_then_recover(
    stack: Stack, fault: dict[str, object], reason: str | tuple[str, ...], limit_s: float, floor_s: float = 0.0
) -> None:
    """Inject while tracking; the fault must come with its reason (one of them) and reach the bus as
    quick stops no later than its limit plus one cycle (plus one VM stall), then clear + reset recovers."""
    reasons = (reason,) if isinstance(reason, str) else reason
    stack.activate_and_track()
    t = stack.inject(**fault)  # type: ignore[arg-type]
    ev = stack.wait_event(
        lambda e: e["kind"] == "fault" and any(r in (e.get("reason") or "") for r in reasons),
        limit_s + 3,
        f"fault {reasons}",
    )
    qs = wait_until(lambda: quick_stops(stack.observer.since(t)), 2, "quick-stop RPDOs after the fault")  # type: ignore[union-attr]
    dt = qs[0].t - t
    assert floor_s <= dt <= limit_s + PERIOD + STALL_MARGIN, (dt, ev["reason"])
    assert stack.status()["lifecycle"] == "fault"
    stack.cmd("activate")  # refused in fault: needs an explicit reset
    stack.wait_event(
        lambda e: e["kind"] == "rejected" and "activate needs inactive" in (e.get("reason") or ""),
        2,
        "activate refused in fault",
    )
    stack.inject("clear")
    time.sleep(0.3)
    stack.cmd("reset")
    stack.wait_lifecycle("inactive", 15)
    assert stack.status()["faults"] == []


def test_dead_drive_is_noticed_by_its_missing_pdos(stack: Stack) -> None:
    # a dead drive stops its PDOs and its heartbeat: on a stalling machine, 61 executed cycles can
    # take longer than the 400 ms heartbeat limit, so either check may see it first
    _fault_then_recover(
        stack,
        {"fault": "kill_node", "node": 5},
        ("PDOs of node 5 missing", "heartbeat of node 5 lost"),
        min(MISSING_LIMIT, 0.4),
    )


def test_heartbeat_loss_of_a_drive(stack_factory: type[Stack]) -> None:
    # PDO supervision made slow so that the heartbeat consumer is what notices the dead node
    stack = stack_factory(daemon_cfg={"supervision": {"pdo_missing_cycles": 2000}}).up()
    _fault_then_recover(stack, {"fault": "kill_node", "node": 5}, "heartbeat of node 5 lost", 0.4, floor_s=0.3)


def test_emcy_of_a_drive(stack: Stack) -> None:
    _fault_then_recover(stack, {"fault": "emcy", "node": 6, "code": 0x2310}, "EMCY from node 6: 0x2310", PERIOD)


def test_pdos_of_a_node_missing(stack_factory: type[Stack]) -> None:
    # heartbeat supervision made slow so that the PDO check is what notices the node: the frame loss
    # silences its heartbeats too, and when the loop skips periods (stalls), 61 cycles take longer
    # than the 400 ms heartbeat limit, so the heartbeat consumer could win the race
    stack = stack_factory(daemon_cfg={"canopen": {"node_heartbeat_timeout_ms": 5000}}).up()
    _fault_then_recover(
        stack, {"fault": "frame_loss", "node": 7, "value": 1.0}, "PDOs of node 7 missing", MISSING_LIMIT
    )


def test_stale_pose_holds_then_faults(stack: Stack) -> None:
    stack.activate_and_track()
    t = stack.inject("pose_dropout", duration_s=0.2)  # shorter than the fault limit: hold, then carry on
    wait_until(lambda: any(s["phase"] == "holding" for s in stack.states_since(t)), 3, "holding")
    wait_until(
        lambda: (s := stack.last_state()) and s["phase"] == "tracking" and time.monotonic() - t > 0.3,
        3,
        "tracking again after the dropout",
    )
    assert stack.status()["lifecycle"] == "active"
    _fault_then_recover(stack, {"fault": "pose_dropout", "duration_s": 2.0}, "pose stale", 0.5, floor_s=0.4)


def test_bus_hub_gone_then_recovery(stack: Stack) -> None:
    stack.activate_and_track()
    assert stack.observer is not None and stack.sim is not None
    stack.observer.close()
    stack.observer = None
    stack.sim.signal(9)
    stack.sim.popen.wait(5)
    ev = stack.wait_event(lambda e: e["kind"] == "fault", 3, "a fault after the hub died")
    assert "connection to the bus hub lost" in ev["reason"]
    stack.cmd("reset")  # the bus is still gone: bring-up fails with the reason
    stack.wait_event(
        lambda e: e["kind"] == "fault" and "open socketcand" in (e.get("reason") or ""),
        5,
        "reset refused while the bus is gone",
    )
    stack.start_sim()
    stack.cmd("reset")
    stack.wait_lifecycle("inactive", 15)
    stack.activate_and_track()


def _moving(stack: Stack) -> None:
    """Active, on the way to a pose: the drives are turning."""
    stack.activate_and_track()
    stack.put("setpoint", {"target": {"kind": "pose", "position": [0.3, 0.3, 0.55], "speed": 0.1}})
    time.sleep(0.5)


def test_sigterm_quick_stops_disables_and_stops_the_network(stack: Stack) -> None:
    _moving(stack)
    assert stack.daemon is not None and stack.observer is not None
    t = time.monotonic()
    stack.daemon.signal(15)
    code = stack.daemon.popen.wait(5)
    took = time.monotonic() - t
    assert code == 0
    assert took < 1.0 + STALL_MARGIN, took
    time.sleep(0.3)
    frames = stack.observer.since(t)
    assert quick_stops(frames), "no quick stop on SIGTERM"
    disable = [f for f in frames if 0x201 <= f.id <= 0x209 and struct.unpack_from("<H", f.data)[0] == 0x0000]
    assert {f.id - 0x200 for f in disable} == set(DRIVE_NODE_IDS)
    nmt_stop = [f for f in frames if f.id == 0x000 and f.data == b"\x02\x00"]
    assert nmt_stop and nmt_stop[0].t > disable[0].t
    late = stack.observer.since(nmt_stop[0].t + 0.15)
    hb = {f.id - 0x700: f.data[0] for f in late if 0x701 <= f.id <= 0x709}
    assert hb and all(state == 0x04 for state in hb.values()), hb  # NMT stopped
    assert "active -> finalized" in stack.daemon.text()


def test_sigkill_drives_stop_by_their_own_heartbeat_consumer_then_restart_is_inactive(stack: Stack) -> None:
    _moving(stack)
    assert stack.daemon is not None and stack.observer is not None
    t = time.monotonic()
    stack.daemon.signal(9)
    stack.daemon.popen.wait(5)
    time.sleep(1.0)
    last_hb = max(f.t for f in stack.observer.frames if f.id == 0x77F)
    assert last_hb <= t + 0.05
    for node in DRIVE_NODE_IDS:
        hits = emcy(stack.observer.since(last_hb), node, 0x8130)
        assert hits, f"drive {node} did not react to the master's silence"
        assert hits[0].t - last_hb <= 0.4 + 0.001 + STALL_MARGIN, (node, hits[0].t - last_hb)
        assert hits[0].t - last_hb >= 0.35
    # restarted, the daemon comes up inactive and nothing moves until activate
    stack.received["telemetry/state"].clear()
    stack.start_daemon()
    stack.wait_lifecycle("inactive", 30)
    time.sleep(0.3)
    t1 = time.monotonic()
    time.sleep(1.0)
    pos = {}
    for f in stack.observer.since(t1):
        if 0x185 <= f.id <= 0x189 and len(f.data) >= 6:
            pos.setdefault(f.id, set()).add(struct.unpack_from("<i", f.data, 2)[0])
    assert set(pos) == {0x180 + n for n in ARM_NODE_IDS}
    assert all(len(v) == 1 for v in pos.values()), pos  # every arm encoder constant: no motion


def test_sd_notify_ready_watchdog_cadence_stall_and_stopping(stack_factory: type[Stack], tmp_path: Path) -> None:
    sock_path = tmp_path / "notify.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(str(sock_path))
    srv.settimeout(0.05)
    got: list[tuple[float, str]] = []
    st = stack_factory()
    st.start_sim()
    st.connect()
    d = st.start_daemon(env={"NOTIFY_SOCKET": str(sock_path), "WATCHDOG_USEC": "300000"})

    def pump(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            with contextlib.suppress(TimeoutError):
                got.append((time.monotonic(), srv.recv(4096).decode()))

    try:
        pump(6.0)
        texts = [m for _, m in got]
        ready = next(i for i, m in enumerate(texts) if "READY=1" in m)
        assert "STATUS=inactive" in texts[ready]
        assert any("STATUS=configuring" in m for m in texts[:ready])
        wd = [t for t, m in got if m == "WATCHDOG=1"]
        span = wd[-1] - wd[0]
        assert len(wd) >= 0.5 * span / 0.15  # half of WATCHDOG_USEC, with room for stalls
        d.signal(19)  # SIGSTOP: a stalled loop
        t_stop = time.monotonic()
        pump(1.0)
        d.signal(18)  # SIGCONT
        t_cont = time.monotonic()
        pump(1.0)
        assert not [t for t, m in got if m == "WATCHDOG=1" and t_stop + 0.05 < t < t_cont]
        assert [t for t, m in got if m == "WATCHDOG=1" and t > t_cont]
        d.signal(15)
        pump(1.5)
        assert any("STOPPING=1" in m for _, m in got)
        assert d.popen.wait(5) == 0
    finally:
        srv.close()
