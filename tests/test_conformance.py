"""CiA 301 / CiA 402 conformance of the emulator, through an independent master written with canopen only.

The emulator runs in a thread, on each transport it serves: a python-can virtual bus, the socketcand
hub (the master a TCP client of it, through the project's ``youbot_hub`` interface and through
python-can's own ``socketcand`` client), and SocketCAN
vcan0 (that variant is marked ``vcan`` and runs in the vcan tier). The master is ``canopen.Network`` with
``RemoteNode`` and ``BaseNode402`` objects made from the EDS files (never the project's driver), and the
rig logs every frame the master receives, with its send time. Timing is asserted only where the
protocol defines it (heartbeat period, heartbeat consumer time), with tolerances for VM stalls.
"""

from __future__ import annotations

import functools
import itertools
import statistics
import struct
import threading
import time
from collections.abc import Iterator

import can
import numpy as np
import pytest
from canopen.pdo.base import PdoMap

from firmware_sim.config import load_emulator_config
from firmware_sim.world.plant import PlantParams
from tests.emulator_fixtures import (
    ALL_NODE_IDS,
    CSV,
    LIVENESS_S,
    SYNC_PERIOD_S,
    Rig,
    emulator_rig,
    operate,
    sw_state,
    ticks,
    tpdo1,
    tpdo2,
)
from youbot_hil.evaluation.topology import vcan_available
from youbot_hil.protocol.messages import SimFault
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, DRIVE_TICKS_PER_RAD, POSE_NODE_ID

MASTER_HB_COB = 0x700 + 0x7F
#: the hub with each python-can interface that connects to it
HUB_CLIENTS = ("socketcand", "socketcand?client=python-can")
SW_FAULT = 1 << 3


#: the tests that also run on SocketCAN vcan0 in the vcan tier. Its VM emulates the CPU (TCG, 10-35x
#: slower): there the in-process emulator cannot keep up with 100 Hz SYNC and SDO at once (the SDO
#: replies time out), so only the tests without cyclic traffic run there: SDO and PDO mapping. EMCY
#: on vcan0 is covered by tests/test_vcan.py (the process topology, at 10 Hz).
ALSO_ON_VCAN = pytest.mark.parametrize(
    "rig", ["virtual", *HUB_CLIENTS, pytest.param("socketcan:vcan0", marks=pytest.mark.vcan)], indirect=True
)


@pytest.fixture(params=["virtual", *HUB_CLIENTS])
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    transport: str = request.param
    if transport.startswith("socketcan:") and not vcan_available(transport.split(":", 1)[1]):
        pytest.skip(f"{transport} is not up: run the vcan tier with 'make test-vcan' (natively or in a VM)")
    with emulator_rig(transport=transport) as r:
        yield r


# ---------------------------------------------------------------------- identity


@ALSO_ON_VCAN
def test_identity_objects_of_every_node(rig: Rig) -> None:
    serials = set()
    for nid in ALL_NODE_IDS:
        sdo = rig.node(nid).sdo
        device_type = sdo[0x1000].raw
        assert device_type & 0xFFFF == (404 if nid == POSE_NODE_ID else 402), f"node {nid}"
        identity = sdo[0x1018]
        assert identity[0].raw == 4
        assert identity[1].raw == 0x00594248  # vendor ID, as the EDS says
        assert identity[2].raw == (0x404 if nid == POSE_NODE_ID else 0x402)
        assert identity[3].raw == 0x00010000
        serials.add(identity[4].raw)
        assert sdo[0x1001].raw == 0  # no error at power-on
        name = sdo[0x1008].raw  # a segmented upload
        assert name == ("youbot-sim pose sensor" if nid == POSE_NODE_ID else "youbot-sim drive")
    assert len(serials) == len(ALL_NODE_IDS)


# ---------------------------------------------------------------------- PDO mapping by SDO


def remap_synchronous(pdo: PdoMap, *indices: int) -> None:
    """Map the objects ``indices`` (subindex 0) into ``pdo``, on every SYNC, and write it to the node by SDO."""
    pdo.clear()
    for index in indices:
        pdo.add_variable(index)
    pdo.trans_type = 1
    pdo.enabled = True
    pdo.save()


@ALSO_ON_VCAN
def test_tpdo_remapped_by_sdo_carries_the_new_objects(rig: Rig) -> None:
    node = rig.drive(3)
    node.sdo[0x6060].raw = 9
    node.tpdo.read()
    tp = node.tpdo[1]
    remap_synchronous(tp, 0x6061, 0x6041)
    # the mapping reads back as written
    assert node.sdo[0x1A00][0].raw == 2
    assert node.sdo[0x1A00][1].raw == 0x60610008
    assert node.sdo[0x1A00][2].raw == 0x60410010
    node.nmt.state = "OPERATIONAL"
    mark = rig.log.mark()
    rig.sync(3)
    frames = rig.log.wait_cob(0x183, mark, n=3)
    for m in frames:
        assert len(m.data) == 3  # INTEGER8 + UNSIGNED16
        mode, sw = struct.unpack("<bH", m.data)
        assert mode == 9
        assert sw_state(sw) == "SWITCH ON DISABLED"
    # canopen's own PDO decoding agrees (its listener runs after the log's: wait for it)
    deadline = time.monotonic() + LIVENESS_S
    while tp.timestamp is None and time.monotonic() < deadline:
        rig.sync()
        time.sleep(SYNC_PERIOD_S)
    assert tp[0x6061].raw == 9
    assert sw_state(tp[0x6041].raw) == "SWITCH ON DISABLED"
    # the other nodes only started with the NMT command addressed to node 3: no TPDO from them
    assert not [m for m in rig.log.since(mark) if m.arbitration_id in (0x181, 0x184, 0x1A0)]


def test_rpdo_remapped_with_the_mode_of_operation(rig: Rig) -> None:
    node = rig.drive(7)
    node.nmt.state = "PRE-OPERATIONAL"
    node.rpdo.read()
    rp = node.rpdo[1]
    remap_synchronous(rp, 0x6040, 0x60FF, 0x6060)
    assert node.sdo[0x1600][3].raw == 0x60600008
    node.setup_402_state_machine(read_pdos=True)
    rig.network.sync.start(SYNC_PERIOD_S)
    rig.nmt_start_all()
    rp.start(SYNC_PERIOD_S)
    node.op_mode = CSV  # BaseNode402 sets it through the RPDO now, and confirms it by SDO
    assert node.sdo[0x6061].raw == 9
    node.state = "OPERATION ENABLED"
    v = ticks(7, 0.3)
    rp[0x60FF].raw = v
    mark = rig.log.mark()
    rig.log.wait_for(lambda m: m.arbitration_id == 0x287 and abs(struct.unpack("<ih", m.data)[0] - v) < 0.02 * v, mark)
    assert node.sdo[0x60FF].raw == v  # an object an RPDO wrote reads back by SDO as the RPDO carried it
    # an unsupported mode by RPDO cannot be refused with an abort: the drive keeps its mode
    rp[0x6060].raw = 3
    time.sleep(0.1)
    assert node.sdo[0x6061].raw == 9
    assert node.sdo[0x6060].raw == 9


# ---------------------------------------------------------------------- CiA 402 in mode 9


WALK_VELOCITIES = {1: 2.0, 2: -1.5, 3: 1.0, 4: -2.5, 5: 0.3, 6: -0.2, 7: 0.25, 8: -0.3, 9: 0.4}  # rad/s


def test_every_drive_walks_to_operation_enabled_and_follows_its_target_velocity(rig: Rig) -> None:
    nodes = operate(rig, WALK_VELOCITIES)
    for nid, node in nodes.items():
        sw = node.statusword
        assert sw & (1 << 12), f"node {nid}: csv 'drive follows the command value' bit"
        assert not sw & (1 << 11), f"node {nid}: no internal limit within the speed limit"
    time.sleep(0.3)  # the velocity loops settle (first-order lag, acceleration limit)
    mark = rig.log.mark()
    time.sleep(1.0)
    for nid, rad_s in WALK_VELOCITIES.items():
        v = ticks(nid, rad_s)
        samples = tpdo1(rig, nid, mark)
        assert len(samples) > 50, f"node {nid}: {len(samples)} TPDO1 in 1 s of SYNC at 100 Hz"
        t = np.array([s[0] for s in samples])
        pos = np.array([s[2] for s in samples], dtype=float)
        slope = float(np.polyfit(t - t[0], pos, 1)[0])
        assert slope == pytest.approx(v, rel=0.03), f"node {nid}: position moves at {slope:.0f} ticks/s, not {v}"
        # ticks = velocity x elapsed, end to end; each end is the median of ten samples, so that one
        # frame stamped late by a stall of the bus client (socketcand's TCP) does not move the end
        ends = [(float(np.median(t[sl])), float(np.median(pos[sl]))) for sl in (slice(0, 10), slice(-10, None))]
        (t_a, p_a), (t_b, p_b) = ends
        assert p_b - p_a == pytest.approx(v * (t_b - t_a), rel=0.05, abs=0.01 * abs(v))
        vel = [s[1] for s in tpdo2(rig, nid, mark)]
        assert statistics.median(vel) == pytest.approx(v, rel=0.01), f"node {nid}: velocity actual"
        assert all(sw_state(s[1]) == "OPERATION ENABLED" for s in samples)
    # target 0: every drive stops and holds
    for node in nodes.values():
        node.rpdo[1][0x60FF].raw = 0
    mark = rig.log.mark()
    for nid in WALK_VELOCITIES:
        still = rig.log.wait_for(lambda m, cob=0x280 + nid: m.arbitration_id == cob and m.data[:4] == bytes(4), mark)
        time.sleep(0.1)
        pos = [s[2] for s in tpdo1(rig, nid, mark) if s[0] > still.timestamp]
        assert pos and max(pos) - min(pos) <= 1, f"node {nid} still moves at target 0"


# ---------------------------------------------------------------------- heartbeat producer


def is_heartbeat(nid: int, state: bytes, m: can.Message) -> bool:
    return bool(m.arbitration_id == 0x700 + nid and m.data == state)


def test_heartbeat_period_of_every_node(rig: Rig) -> None:
    periods_ms = {nid: 50 + 10 * k for k, nid in enumerate(ALL_NODE_IDS)}  # 50 ... 140 ms, one per node
    for nid, ms in periods_ms.items():
        rig.node(nid).sdo[0x1017].raw = ms
    mark = rig.log.mark()
    time.sleep(1.6)
    for nid, ms in periods_ms.items():
        beats = rig.heartbeats(nid, mark)
        assert len(beats) >= 8, f"node {nid}: {len(beats)} heartbeats in 1.6 s at {ms} ms"
        assert {bytes(b.data) for b in beats} == {b"\x7f"}, "Pre-operational"
        median = statistics.median(b.timestamp - a.timestamp for a, b in itertools.pairwise(beats))
        # the median shrugs off the VM's stalls (a late beat is followed by an early one)
        assert median == pytest.approx(ms / 1000, abs=max(0.1 * ms / 1000, 0.005)), f"node {nid}"
    mark = rig.log.mark()
    rig.network.nmt.send_command(0x01)
    for nid in ALL_NODE_IDS:
        first = rig.log.wait_for(functools.partial(is_heartbeat, nid, b"\x05"), mark)
        beats = rig.heartbeats(nid, mark)
        assert {bytes(b.data) for b in beats[beats.index(first) :]} == {b"\x05"}, "Operational after NMT start"
    # 0 switches the producer off
    rig.node(1).sdo[0x1017].raw = 0
    mark = rig.log.mark()
    time.sleep(0.4)
    assert not rig.heartbeats(1, mark)
    assert rig.heartbeats(2, mark)


# ---------------------------------------------------------------------- heartbeat consumer: master loss


class MasterHeartbeat:
    """The test master's heartbeat (node 0x7F, Operational), from a thread, until stopped."""

    def __init__(self, rig: Rig, period_s: float) -> None:
        self.rig = rig
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        deadline = time.monotonic()
        while not self._stop.is_set():
            self.rig.send(MASTER_HB_COB, b"\x05")
            deadline += self.period_s
            self._stop.wait(max(0.0, deadline - time.monotonic()))

    def __enter__(self) -> MasterHeartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


CONSUMER_S = 0.3  # >= 300 ms: these VMs stall tens of ms, now and then ~200 ms
CYCLE_S = 0.002  # one emulator cycle: it wakes at the consumer deadline, give or take a physics step
STALL_MARGIN_S = 0.25


def test_quick_stop_on_master_heartbeat_loss(rig: Rig) -> None:
    drive = rig.drive(2)
    drive.sdo[0x1016][1].raw = 0x7F << 16 | round(CONSUMER_S * 1000)
    assert drive.sdo[0x6007].raw == 3  # abort connection option: quick stop
    with MasterHeartbeat(rig, 0.05) as hb:
        operate(rig, {2: 8.0})
        time.sleep(2 * CONSUMER_S)  # the heartbeats keep it going: no timeout while they flow
        mark = rig.log.mark()
        assert not [e for e in rig.emcys(2) if e[0] == 0x8130]
        assert sw_state(tpdo1(rig, 2)[-1][1]) == "OPERATION ENABLED"
        moving = tpdo2(rig, 2)[-1][1]
        assert moving == pytest.approx(ticks(2, 8.0), rel=0.02)
        hb.stop()
    last_hb = rig.log.since(0, MASTER_HB_COB)[-1].timestamp
    emcy = rig.wait_emcy(2, 0x8130, mark)
    assert emcy.data[2] & 0x10, "error register: communication error"
    assert bytes(emcy.data[3:]) == b"\x00" * 5
    waited = emcy.timestamp - last_hb
    assert CONSUMER_S <= waited <= CONSUMER_S + CYCLE_S + STALL_MARGIN_S, (
        f"EMCY {waited * 1e3:.0f} ms after the last hb"
    )
    # Quick Stop Active while it ramps down, then Switch On Disabled (quick stop option code 2)
    rig.log.wait_for(
        lambda m: m.arbitration_id == 0x182 and sw_state(struct.unpack("<Hi", m.data)[0]) == "SWITCH ON DISABLED",
        mark,
        "Switch On Disabled",
    )
    time.sleep(0.1)
    states = [sw_state(s[1]) for s in tpdo1(rig, 2, mark)]
    first_qs = states.index("QUICK STOP ACTIVE")
    first_sod = states.index("SWITCH ON DISABLED")
    assert first_qs < first_sod
    assert set(states[first_qs:first_sod]) == {"QUICK STOP ACTIVE"}
    assert set(states[first_sod:]) == {"SWITCH ON DISABLED"}, "it stays disabled while RPDOs still say 0x0F"
    # the ramp ends at standstill (the velocity loop's lag takes the last rad/s down) and the joint stays there
    vel_after = [s[1] for s in tpdo2(rig, 2, mark)]
    assert abs(vel_after[0]) > 0.5 * abs(moving)
    still = rig.log.wait_for(lambda m: m.arbitration_id == 0x282 and m.data[:4] == b"\0\0\0\0", mark, "standstill")
    time.sleep(0.1)
    pos = [s[2] for s in tpdo1(rig, 2, mark) if s[0] > still.timestamp]
    assert pos and max(pos) - min(pos) <= 1


# ---------------------------------------------------------------------- EMCY and Fault


def check_fault_then_reset(rig: Rig, nid: int, code: int, register: int, mark: int) -> None:
    """The drive sent EMCY code/register after mark, shows Fault, stops; fault reset clears it with EMCY 0."""
    emcy = rig.wait_emcy(nid, code, mark)
    assert emcy.data[2] == register, f"error register 0x{emcy.data[2]:02X}, expected 0x{register:02X}"
    assert bytes(emcy.data[3:]) == b"\x00" * 5
    faulted = rig.log.wait_for(
        lambda m: m.arbitration_id == 0x180 + nid and sw_state(struct.unpack("<Hi", m.data)[0]) == "FAULT",
        mark,
        f"node {nid} in Fault",
    )
    assert struct.unpack("<Hi", faulted.data)[0] & SW_FAULT
    node = rig.drive(nid)
    assert node.sdo[0x603F].raw == code
    assert node.sdo[0x1001].raw == register
    time.sleep(0.1)
    after = rig.log.mark()
    time.sleep(0.1)
    assert all(s[1] == 0 for s in tpdo2(rig, nid, after)), "a faulted drive does not move"
    assert all(sw_state(s[1]) == "FAULT" for s in tpdo1(rig, nid, after)), "Fault holds while RPDOs say 0x0F"
    # fault reset: rising edge of controlword bit 7, by the RPDO
    mark = rig.log.mark()
    node.rpdo[1][0x6040].raw = 0x80
    reset = rig.wait_emcy(nid, 0x0000, mark)
    assert bytes(reset.data) == b"\x00" * 8
    rig.log.wait_for(
        lambda m: m.arbitration_id == 0x180 + nid and sw_state(struct.unpack("<Hi", m.data)[0]) == "SWITCH ON DISABLED",
        mark,
        "Switch On Disabled after the reset",
    )
    assert node.sdo[0x603F].raw == 0
    assert node.sdo[0x1001].raw == 0


@pytest.mark.parametrize(
    ("nid", "code", "register"),
    [(6, 0x8611, 0x81), (2, 0x2310, 0x03)],  # following error (manufacturer); over-current (current bit)
    ids=["following_error", "over_current"],
)
def test_injected_fault_emcy_and_reset(rig: Rig, nid: int, code: int, register: int) -> None:
    nodes = operate(rig, {nid: 0.2})
    mark = rig.log.mark()
    rig.emulator.call(lambda emu: emu.inject(SimFault(fault="emcy", node=nid, code=code)))
    check_fault_then_reset(rig, nid, code, register, mark)
    # and the drive can be enabled again
    nodes[nid].rpdo[1][0x6040].raw = 0
    nodes[nid].state = "OPERATION ENABLED"
    # the others were not touched
    assert all(e[0] != code for n in DRIVE_NODE_IDS if n != nid for e in rig.emcys(n))


def test_a_drive_reset_by_nmt_reports_its_new_power_drive_state(rig: Rig) -> None:
    # reset node makes the drive's state machine anew: its TPDOs must carry the new one's statusword
    nid = 2
    operate(rig, {nid: 0.2})
    mark = rig.log.mark()
    rig.emulator.call(lambda emu: emu.inject(SimFault(fault="emcy", node=nid, code=0x2310)))
    rig.log.wait_for(
        lambda m: m.arbitration_id == 0x180 + nid and sw_state(struct.unpack("<Hi", m.data)[0]) == "FAULT",
        mark,
        "Fault in TPDO1",
    )
    mark = rig.log.mark()
    rig.send(0x000, bytes((0x81, nid)))  # reset node
    rig.log.wait_for(lambda m: m.arbitration_id == 0x700 + nid and m.data == b"\x00", mark, "boot-up")
    rig.send(0x000, bytes((0x01, nid)))  # start
    rig.log.wait_for(
        lambda m: m.arbitration_id == 0x180 + nid and sw_state(struct.unpack("<Hi", m.data)[0]) == "SWITCH ON DISABLED",
        mark,
        "Switch On Disabled in TPDO1 after the reset",
    )


def test_arm_joint_into_its_position_limit() -> None:
    # joint 2 (node 6) starts 0.07 rad from its lower limit of -65 degrees
    cfg = load_emulator_config(None)
    cfg = cfg.model_copy(update={"plant": PlantParams(initial_theta=(0.0, -1.065, 0.0, 0.0, 0.0))})
    with emulator_rig(cfg) as rig:
        mark = rig.log.mark()
        operate(rig, {6: -0.5})
        check_fault_then_reset(rig, 6, 0x8612, 0x81, mark)
        pos = tpdo1(rig, 6)[-1][2]
        assert pos == pytest.approx(-65 * np.pi / 180 * DRIVE_TICKS_PER_RAD[5], abs=5), "held at the limit"


def test_stuck_encoder_under_motion() -> None:
    # detection after 0.5 s of motion with a stuck encoder (default 50 ms): time to see it frozen on the bus
    cfg = load_emulator_config(None).model_copy(update={"encoder_fault_delay_s": 0.5})
    with emulator_rig(cfg) as rig:
        operate(rig, {3: 2.0})
        time.sleep(0.2)
        mark = rig.log.mark()
        t_stuck = rig.emulator.call(lambda emu: (emu.inject(SimFault(fault="stuck_encoder", node=3)), time.time())[1])
        emcy = rig.wait_emcy(3, 0x7305, mark)
        assert emcy.timestamp - t_stuck >= 0.5 - 0.02  # physics time trails the clock by a step or two
        # the reported position froze when the encoder stuck, while the drive still ran in Operation Enabled
        frozen = [s for s in tpdo1(rig, 3, mark) if t_stuck < s[0] < emcy.timestamp]
        assert len(frozen) >= 2
        assert len({s[2] for s in frozen}) == 1
        assert {sw_state(s[1]) for s in frozen} == {"OPERATION ENABLED"}
        assert all(s[1] == 0 for s in tpdo2(rig, 3, mark) if s[0] > t_stuck), "velocity actual reads 0"
        check_fault_then_reset(rig, 3, 0x7305, 0x81, mark)
