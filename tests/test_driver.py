"""The CAN driver's cycle: which frames count as the answer to which SYNC.

A second participant on a python-can ``virtual`` bus plays the nodes: it sends each cycle's 20
TPDOs (9 drives x 2, pose x 2) packed with the driver's own codecs, so these tests look only
at the attribution of frames to cycles, not at any node behaviour.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator

import can
import pytest

from youbot_hil.config import DaemonConfig, load_daemon_config
from youbot_hil.hardware.driver import YoubotCanDriver
from youbot_hil.hardware.pdo import DRIVE_TPDOS, POSE_TPDOS, PdoCodec, tpdo_codec
from youbot_hil.hardware.youbot import DRIVE_NODE_IDS, POSE_NODE_ID
from youbot_hil.manager.supervisor import Supervisor

PAST = -1.0  # a feedback deadline that has already passed


class Nodes:
    """The 9 drives and the pose sensor, as frames."""

    def __init__(self, drv: YoubotCanDriver, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        master = drv.master
        self.drives = [
            [tpdo_codec(master.drives[nid].object_dictionary, nid, n, e) for n, e in DRIVE_TPDOS]
            for nid in DRIVE_NODE_IDS
        ]
        self.pose = [tpdo_codec(master.pose.object_dictionary, POSE_NODE_ID, n, e) for n, e in POSE_TPDOS]

    def answer(self, position: int, counter: int, lose_first: bool = False) -> None:
        """One SYNC's TPDOs: every drive at ``position`` increments, the pose with ``counter``."""
        frames: list[tuple[PdoCodec, tuple[int, ...]]] = [
            (c1, (0x0237, position)) for c1, _ in self.drives[1 if lose_first else 0 :]
        ]
        frames += [(c2, (0, 0)) for _, c2 in self.drives]
        frames += [(self.pose[0], (1000, 2000)), (self.pose[1], (55000, counter & 0xFF, 0x01))]
        for codec, values in frames:
            self.bus.send(can.Message(arbitration_id=codec.cob_id, data=codec.fmt.pack(*values), is_extended_id=False))


@pytest.fixture
def rig() -> Iterator[tuple[YoubotCanDriver, Nodes]]:
    channel = f"drv-{uuid.uuid4().hex[:8]}"
    cfg: DaemonConfig = load_daemon_config(None).model_copy(
        update={"can": load_daemon_config(None).can.model_copy(update={"bus": f"virtual:{channel}"})}
    )
    drv = YoubotCanDriver(cfg)
    drv.open()
    nodes = Nodes(drv, channel)
    try:
        yield drv, nodes
    finally:
        nodes.bus.shutdown()
        drv.close()


def test_a_complete_cycle_gives_its_own_feedback(rig: tuple[YoubotCanDriver, Nodes]) -> None:
    drv, nodes = rig
    drv.sync()
    nodes.answer(position=100, counter=1)
    assert drv.collect(time.monotonic() + 1.0)
    assert drv.position_raw == [100] * 9
    assert drv.pose_counter == 1
    assert drv.syncs == 1


def test_frames_queued_before_a_sync_are_not_counted_as_its_answer(rig: tuple[YoubotCanDriver, Nodes]) -> None:
    """A loop stalled past a whole cycle: the old answer sits queued when the next SYNC goes out."""
    drv, nodes = rig
    drv.sync()
    nodes.answer(position=100, counter=1)
    assert drv.collect(time.monotonic() + 1.0)
    drv.sync()
    nodes.answer(position=200, counter=2)  # the answer to SYNC 2, never collected: the stall
    drv.sync()  # SYNC 3
    assert drv.received == 0  # the queued answer to SYNC 2 was taken, but not for this cycle
    assert drv.pose_counter == 2
    assert not drv.collect(time.monotonic() + 0.05)  # nothing answered SYNC 3 yet
    drv.sync()
    nodes.answer(position=400, counter=4)
    assert drv.collect(time.monotonic() + 1.0)
    assert drv.pose_counter == 4
    assert drv.position_raw == [400] * 9


def test_frames_already_queued_count_even_past_the_deadline(rig: tuple[YoubotCanDriver, Nodes]) -> None:
    """The loop was descheduled inside collect: the frames arrived in time, the reader did not."""
    drv, nodes = rig
    drv.sync()
    nodes.answer(position=300, counter=7)
    time.sleep(0.01)
    assert drv.collect(PAST)
    assert drv.pose_counter == 7
    drv.sync()
    assert not drv.collect(PAST)  # and nothing queued: the deadline still ends the cycle at once


def test_a_lost_frame_s_motion_shows_in_the_next_delta(rig: tuple[YoubotCanDriver, Nodes]) -> None:
    """What lets odometry integrate every cycle, complete or not."""
    drv, nodes = rig
    for k, (position, lose) in enumerate([(1000, False), (2000, True), (3000, False)]):
        drv.sync()
        nodes.answer(position=position, counter=k, lose_first=lose)
        assert drv.collect(time.monotonic() + (0.05 if lose else 1.0)) is not lose
        if k == 1:
            assert drv.delta[0] == 0.0
            assert drv.delta[1] == pytest.approx(1000 / drv.tpr[1])
    assert drv.delta[0] == pytest.approx(2000 / drv.tpr[0])
    assert drv.delta[1] == pytest.approx(1000 / drv.tpr[1])


def test_a_missed_deadline_is_told_apart_from_a_lost_frame(rig: tuple[YoubotCanDriver, Nodes]) -> None:
    """Missed: not in by the deadline (node-cycles). Lost: never came, late ones count when they come."""
    drv, nodes = rig
    sup = Supervisor(drv.cfg.supervision, drv.cfg.canopen)
    sup.arm(time.monotonic())
    drive1, drive2 = DRIVE_NODE_IDS[:2]

    def cycle(on_time: bool = True, late: bool = False, lose_first: bool = False) -> None:
        drv.sync()
        if on_time:
            nodes.answer(position=0, counter=drv.syncs, lose_first=lose_first)
        drv.collect(time.monotonic() + (1.0 if on_time and not lose_first else 0.02))
        sup.check(drv, time.monotonic())
        if late:  # after the deadline, before the next SYNC
            nodes.answer(position=0, counter=drv.syncs)
            time.sleep(0.01)

    cycle()
    cycle(on_time=False, late=True)  # every node late
    cycle(lose_first=True)  # drive 1's first TPDO lost
    cycle()
    assert sup.missed_frames[drive1] == 2 and sup.missed_frames[drive2] == 1
    assert sup.lost_frames()[drive1] == 1 and sup.lost_frames()[drive2] == 0 and sup.lost_frames()[POSE_NODE_ID] == 0
    cycle(on_time=False)  # nobody answers, and this cycle is not over: pending, not yet lost
    assert sup.lost_frames()[drive2] == 0
    cycle()
    assert sup.lost_frames()[drive2] == 2 and sup.lost_frames()[drive1] == 3
