"""The CAN hardware's cycle: which frames count as the answer to which SYNC, and what it makes of them.

A second participant on a python-can ``virtual`` bus plays the nodes: it sends each cycle's 20
TPDOs (9 drives x 2, pose x 2) packed with the master's own codecs, so these tests look only at
the attribution of frames to cycles and at the SI feedback, not at any node behaviour.
"""

from __future__ import annotations

import math
import struct
import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import can
import numpy as np
import pytest

from youbot_hil.hardware.interface import DriveCommand, Feedback, HardwareError
from youbot_hil.hardware.youbot_can import POSE_UNIT_M, YoubotCanHardware
from youbot_hil.protocol.canopen import SYNC_COB
from youbot_hil.protocol.cia402 import CMD_DISABLE_OPERATION, CMD_ENABLE_OPERATION, CMD_QUICK_STOP
from youbot_hil.protocol.pdo import DRIVE_TPDOS, POSE_TPDOS, PdoCodec, tpdo_codec
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, POSE_NODE_ID
from youbot_hil.system.config import DaemonConfig

PAST = -1.0  # a feedback deadline that has already passed


class Nodes:
    """The 9 drives and the pose sensor, as frames."""

    def __init__(self, hw: YoubotCanHardware, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        nodes = hw.master.nodes
        self.drives = [
            [tpdo_codec(nodes[nid].object_dictionary, nid, n, e) for n, e in DRIVE_TPDOS] for nid in DRIVE_NODE_IDS
        ]
        self.pose = [tpdo_codec(nodes[POSE_NODE_ID].object_dictionary, POSE_NODE_ID, n, e) for n, e in POSE_TPDOS]

    def respond(self, program: list[tuple[int, int, bool]]) -> threading.Thread:
        """Answer each of the next SYNCs with (position, counter, lose_first) of the program."""

        def run() -> None:
            for position, counter, lose in program:
                while (m := self.bus.recv(2.0)) is not None and m.arbitration_id != SYNC_COB:
                    pass
                if m is None:
                    return
                self.answer(position, counter, lose)

        t = threading.Thread(target=run, daemon=True)
        t.start()
        return t

    def answer(
        self, position: int, counter: int, lose_first: bool = False, xy: int = 1000, lose_pose_z: bool = False
    ) -> None:
        """One SYNC's TPDOs: every drive at ``position`` increments, the pose at (xy, 2 xy, 55000) with
        ``counter``; ``lose_first``: drive 1's first TPDO is lost, ``lose_pose_z``: the pose's second."""
        frames: list[tuple[PdoCodec, tuple[int, ...]]] = [
            (c1, (0x0237, position)) for c1, _ in self.drives[1 if lose_first else 0 :]
        ]
        frames += [(c2, (0, 0)) for _, c2 in self.drives]
        frames += [(self.pose[0], (xy, 2 * xy))]
        if not lose_pose_z:
            frames += [(self.pose[1], (55000, counter & 0xFF, 0x01))]
        for codec, values in frames:
            self.bus.send(can.Message(arbitration_id=codec.cob_id, data=codec.fmt.pack(*values), is_extended_id=False))


@pytest.fixture
def rig() -> Iterator[tuple[YoubotCanHardware, Nodes]]:
    channel = f"drv-{uuid.uuid4().hex[:8]}"
    cfg = DaemonConfig.model_validate({"can": {"bus": f"virtual:{channel}"}})
    hw = YoubotCanHardware(cfg.can, cfg.canopen, cfg.drives, cfg.period)
    hw.open()
    nodes = Nodes(hw, channel)
    try:
        yield hw, nodes
    finally:
        nodes.bus.shutdown()
        hw.close()


def answered_cycle(hw: YoubotCanHardware, nodes: Nodes, position: int, counter: int) -> bool:
    """A SYNC, the nodes' answer to it, and whether the cycle's frames were all collected within a second."""
    hw.frames.sync()
    nodes.answer(position=position, counter=counter)
    return hw.frames.collect(time.monotonic() + 1.0)


def test_a_complete_cycle_gives_its_own_feedback(rig: tuple[YoubotCanHardware, Nodes]) -> None:
    hw, nodes = rig
    fr = hw.frames
    assert answered_cycle(hw, nodes, position=100, counter=1)
    assert fr.position_raw == [100] * 9
    assert fr.pose_counter == 1
    assert fr.syncs == 1


def test_frames_queued_before_a_sync_are_not_counted_as_its_answer(rig: tuple[YoubotCanHardware, Nodes]) -> None:
    """A loop stalled past a whole cycle: the old answer sits queued when the next SYNC goes out."""
    hw, nodes = rig
    fr = hw.frames
    assert answered_cycle(hw, nodes, position=100, counter=1)
    fr.sync()
    nodes.answer(position=200, counter=2)  # the answer to SYNC 2, never collected: the stall
    fr.sync()  # SYNC 3
    assert fr.received == 0  # the queued answer to SYNC 2 was taken, but not for this cycle
    assert fr.pose_counter == 2
    assert not fr.collect(time.monotonic() + 0.05)  # nothing answered SYNC 3 yet
    assert answered_cycle(hw, nodes, position=400, counter=4)
    assert fr.pose_counter == 4
    assert fr.position_raw == [400] * 9


def test_frames_already_queued_count_even_past_the_deadline(rig: tuple[YoubotCanHardware, Nodes]) -> None:
    """The loop was descheduled inside collect: the frames arrived in time, the reader did not."""
    hw, nodes = rig
    fr = hw.frames
    fr.sync()
    nodes.answer(position=300, counter=7)
    time.sleep(0.01)
    assert fr.collect(PAST)
    assert fr.pose_counter == 7
    fr.sync()
    assert not fr.collect(PAST)  # and nothing queued: the deadline still ends the cycle at once


def test_between_cycles_frames_wait_for_the_next_sync_and_count_in_its_cycle(
    rig: tuple[YoubotCanHardware, Nodes],
) -> None:
    """No bring-up runs: serve leaves the bus alone (no wake-up per heartbeat), and the next read takes
    the heartbeat and the EMCY that came in between, before its SYNC, into that cycle's feedback."""
    hw, nodes = rig
    nid = DRIVE_NODE_IDS[4]
    t_before = time.monotonic()
    nodes.bus.send(can.Message(arbitration_id=0x700 + nid, data=bytes([0x05]), is_extended_id=False))
    nodes.bus.send(can.Message(arbitration_id=0x080 + nid, data=struct.pack("<HB", 0x8612, 0x81), is_extended_id=False))
    time.sleep(0.01)
    hw.serve(time.monotonic() + 0.02)
    assert hw.frames.emergencies == []  # still queued
    assert hw.feedback.heartbeat_t[4] == -math.inf
    fb = hw.read(PAST)
    assert [(e.node_id, e.code, e.register) for e in fb.emergencies] == [(nid, 0x8612, 0x81)]
    assert fb.heartbeat_t[4] >= t_before
    assert fb.nmt_state[4] == 0x05
    assert hw.frames.syncs == 1  # and the SYNC went out after them


def test_a_lost_frame_s_motion_shows_in_the_next_delta(rig: tuple[YoubotCanHardware, Nodes]) -> None:
    """What lets odometry integrate every cycle, complete or not (SI feedback through read)."""
    hw, nodes = rig
    program = [(1000, False), (2000, True), (3000, False)]
    responder = nodes.respond([(position, k, lose) for k, (position, lose) in enumerate(program)])
    for k, (_, lose) in enumerate(program):
        fb = hw.read(time.monotonic() + (0.05 if lose else 1.0))
        assert fb.complete is not lose
        if k == 1:
            assert hw.delta[0] == 0.0
            assert hw.delta[1] == pytest.approx(1000 / hw.tpr[1])
    responder.join(2.0)
    assert hw.delta[0] == pytest.approx(2000 / hw.tpr[0])
    assert hw.delta[1] == pytest.approx(1000 / hw.tpr[1])


def _read_answered(hw: YoubotCanHardware, nodes: Nodes, **answer: Any) -> Feedback:
    """One cycle of ``read``, the nodes answering its SYNC as ``answer`` says (Nodes.answer's arguments)."""
    lossy = answer.get("lose_first", False) or answer.get("lose_pose_z", False)

    def run() -> None:
        while (m := nodes.bus.recv(2.0)) is not None and m.arbitration_id != SYNC_COB:
            pass
        nodes.answer(**answer)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    fb = hw.read(time.monotonic() + (0.05 if lossy else 1.0))
    t.join(2.0)
    return fb


def test_a_lost_drive_frame_leaves_the_pose_fresh_and_paired(rig: tuple[YoubotCanHardware, Nodes]) -> None:
    """The loop runs the control law on such a cycle (its pose is good) and gives the estimator no sample
    (the drive's delta is 0 now, two periods next cycle): it needs complete and paired apart."""
    hw, nodes = rig
    for k in (1, 2):
        fb = _read_answered(hw, nodes, position=100 * k, counter=k, xy=1000 * k)
        assert fb.complete and fb.pose_fresh
    assert fb.paired
    fb = _read_answered(hw, nodes, position=300, counter=3, xy=3000, lose_first=True)
    assert not fb.complete and fb.pose_fresh and fb.paired
    assert fb.chi[0] == pytest.approx(3000 * POSE_UNIT_M)


def test_a_half_received_pose_keeps_the_last_fresh_chi(rig: tuple[YoubotCanHardware, Nodes]) -> None:
    """The pose's second frame lost: x, y of the new SYNC came, z and the counter did not. chi must not mix
    the two samples (telemetry and a setpoint's start read it); it stays the last fresh pose."""
    hw, nodes = rig
    for k in (1, 2):
        fb = _read_answered(hw, nodes, position=100 * k, counter=k, xy=1000 * k)
    fresh = fb.chi.copy()
    fb = _read_answered(hw, nodes, position=300, counter=3, xy=3000, lose_pose_z=True)
    assert not fb.pose_fresh and not fb.complete
    assert np.array_equal(fb.chi, fresh)
    fb = _read_answered(hw, nodes, position=400, counter=4, xy=4000)
    assert fb.pose_fresh and fb.chi[0] == pytest.approx(4000 * POSE_UNIT_M)


def test_a_missed_deadline_is_told_apart_from_a_lost_frame(rig: tuple[YoubotCanHardware, Nodes]) -> None:
    """Missed: not in by the deadline (node-cycles). Lost: never came, late ones count when they come."""
    hw, nodes = rig
    fr = hw.frames
    drive1, drive2 = DRIVE_NODE_IDS[:2]

    def cycle(on_time: bool = True, late: bool = False, lose_first: bool = False) -> None:
        fr.sync()
        if on_time:
            nodes.answer(position=0, counter=fr.syncs, lose_first=lose_first)
        fr.collect(time.monotonic() + (1.0 if on_time and not lose_first else 0.02))
        if late:  # after the deadline, before the next SYNC
            nodes.answer(position=0, counter=fr.syncs)
            time.sleep(0.01)

    cycle()
    cycle(on_time=False, late=True)  # every node late
    cycle(lose_first=True)  # drive 1's first TPDO lost
    cycle()
    missed = hw.missed_frames()
    assert missed[drive1] == 2 and missed[drive2] == 1
    lost = hw.lost_frames()
    assert lost[drive1] == 1 and lost[drive2] == 0 and lost[POSE_NODE_ID] == 0
    cycle(on_time=False)  # nobody answers, and this cycle is not over: pending, not yet lost
    assert hw.lost_frames()[drive2] == 0
    cycle()
    assert hw.lost_frames()[drive2] == 2 and hw.lost_frames()[drive1] == 3


def test_writes_walk_the_drives_and_send_velocities_only_when_enabled(rig: tuple[YoubotCanHardware, Nodes]) -> None:
    """No controlword above the hardware: a DriveCommand and omega become one RPDO per drive."""
    hw, nodes = rig
    responder = nodes.respond([(0, 1, False)])  # every drive reports 0x0237: Operation Enabled
    fb = hw.read(time.monotonic() + 1.0)
    responder.join(2.0)
    assert fb.enabled and not fb.stopped and fb.complete and fb.pose_fresh

    def rpdos(command: DriveCommand) -> list[tuple[int, int]]:
        hw.write(command, np.full(8, 0.1))
        got = []
        while (m := nodes.bus.recv(0.05)) is not None:
            if 0x201 <= m.arbitration_id <= 0x209:
                got.append(struct.unpack_from("<Hi", m.data))
        return got

    enable = rpdos(DriveCommand.ENABLE)
    assert len(enable) == 9 and all(cw == CMD_ENABLE_OPERATION for cw, _ in enable)
    assert all(v != 0 for _, v in enable)  # omega = 0.1 everywhere: every drive turns
    hold = rpdos(DriveCommand.HOLD)
    assert all(cw == CMD_DISABLE_OPERATION and v == 0 for cw, v in hold)  # towards Switched On, standing
    stop = rpdos(DriveCommand.STOP)
    assert all(cw == CMD_QUICK_STOP and v == 0 for cw, v in stop)  # an estop: quick stop first


def test_a_reset_counts_send_errors_anew(rig: tuple[YoubotCanHardware, Nodes], monkeypatch: pytest.MonkeyPatch) -> None:
    """ENOBUFS faulted the robot; the operator fixed the queue and reset: the old errors must not count again."""
    hw, _ = rig
    real = hw.frames.command

    def full(cw: list[int], target: list[int]) -> None:
        raise HardwareError("send RPDOs: transmit queue full (ENOBUFS)", transient=True)

    monkeypatch.setattr(hw.frames, "command", full)
    for _ in range(5):
        hw.write(DriveCommand.HOLD, np.zeros(8))
    assert hw.feedback.tx_error_cycles == 5  # what the supervisor faults on
    monkeypatch.setattr(hw.frames, "command", real)
    hw.begin_bring_up()  # the reset (no nodes answer here: it only has to start)
    try:
        assert hw.feedback.tx_error_cycles == 0
        monkeypatch.setattr(hw.frames, "command", full)
        hw.write(DriveCommand.HOLD, np.zeros(8))
        assert hw.feedback.tx_error_cycles == 1  # one new error is one, not six
    finally:
        hw.cancel_bring_up()
