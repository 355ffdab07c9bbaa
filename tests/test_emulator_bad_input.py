"""The emulator under bad input: malformed frames, refused SDO accesses, out-of-range commands, stray NMT.

No crash, the replies CiA 301 prescribes, and the other nodes unaffected. Absence of a reply is proven
through bus order (the emulator handles frames in order, so a reply to a request would come before the
reply to a later valid one), never by waiting for a timeout.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator

import pytest
from canopen import SdoAbortedError

from tests.emulator_fixtures import (
    ALL_NODE_IDS,
    SYNC_PERIOD_S,
    Rig,
    emulator_rig,
    operate,
    sw_state,
    ticks,
    tpdo1,
)
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, DRIVE_TICKS_PER_RAD, POSE_NODE_ID

UPLOAD_1000 = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])  # expedited upload request of 0x1000:00
UPLOAD_1018_1 = bytes([0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0])


@pytest.fixture
def rig() -> Iterator[Rig]:
    with emulator_rig() as r:
        yield r


def abort_code(reply: bytes) -> int:
    assert reply[0] == 0x80, f"not an abort: {reply.hex()}"
    return int(struct.unpack_from("<I", reply, 4)[0])


def next_sdo_reply_is_for(rig: Rig, nid: int, mark: int, index: int, subindex: int) -> bytes:
    """The first SDO reply of node nid after mark answers index:subindex (so nothing before it did)."""
    reply = rig.log.wait_cob(0x580 + nid, mark)[0].data
    assert struct.unpack_from("<HB", reply, 1) == (index, subindex), f"reply {bytes(reply).hex()}"
    return bytes(reply)


def no_tpdo_after_sync(rig: Rig) -> None:
    """A SYNC, then an SDO round trip: no node sent a TPDO in between (none is Operational)."""
    mark = rig.log.mark()
    rig.send(0x080)
    rig.send(0x601, UPLOAD_1000)
    next_sdo_reply_is_for(rig, 1, mark, 0x1000, 0)
    assert not [m for m in rig.log.since(mark) if 0x180 < m.arbitration_id < 0x580]


# ---------------------------------------------------------------------- malformed frames


def test_malformed_frames_are_dropped_and_the_nodes_carry_on(rig: Rig) -> None:
    before = rig.emulator.call(lambda emu: emu.stats.malformed)
    # NMT start with the wrong length (and an extended-ID one): nobody starts
    rig.send(0x000, b"\x01")
    rig.send(0x000, b"\x01\x00\x00")
    rig.send(0x000, b"\x01\x00", extended=True)
    no_tpdo_after_sync(rig)
    # SDO requests shorter than 8 bytes, with an extended ID, or as remote frames: no reply
    mark = rig.log.mark()
    rig.send(0x601, UPLOAD_1018_1[:7])
    rig.send(0x601, UPLOAD_1018_1[:1])
    rig.send(0x601, UPLOAD_1018_1, extended=True)
    rig.send(0x601, remote=True)
    rig.send(0x181, remote=True)  # a TPDO request by RTR (not allowed on this bus)
    rig.send(0x601, UPLOAD_1000)
    assert next_sdo_reply_is_for(rig, 1, mark, 0x1000, 0)[4:] == struct.pack("<I", 0x00020192)
    assert not [m for m in rig.log.since(mark) if m.arbitration_id == 0x181 and not m.is_remote_frame]
    after = rig.emulator.call(lambda emu: emu.stats.malformed)
    assert after - before == 8  # NMT: 2 wrong lengths; SDO: 2 short; 2 extended IDs; 2 remote frames
    # a short RPDO in Operational: EMCY "PDO not processed due to length error", and nothing applied
    operate(rig, {1: 1.0})
    rig.network.sync.stop()
    rig.drive(1).rpdo[1].stop()
    mark = rig.log.mark()
    rig.send(0x201, b"\x00\x00")  # controlword 0 (disable voltage) but no target velocity: must not apply
    emcy = rig.wait_emcy(1, 0x8210, mark)
    assert emcy.data[2] == 0x11  # generic + communication
    rig.sync(3)
    rig.log.wait_cob(0x181, mark, n=3)
    assert sw_state(tpdo1(rig, 1, mark)[-1][1]) == "OPERATION ENABLED"
    # every node still serves SDO, the emulator loop is alive
    for nid in ALL_NODE_IDS:
        assert rig.node(nid).sdo[0x1018][1].raw == 0x00594248
    assert rig.emulator.alive


def test_malformed_sdo_command_specifiers_are_aborted(rig: Rig) -> None:
    # each as the node's first SDO request: canopen's server used to crash the emulator loop on these
    cases = {
        1: bytes([0xE0, 0x00, 0x10, 0x00, 0, 0, 0, 0]),  # command specifier 7 does not exist
        2: bytes([0x60, 0, 0, 0, 0, 0, 0, 0]),  # upload segment with no upload begun
        3: bytes([0x00, 1, 2, 3, 4, 5, 6, 7]),  # download segment with no download begun
        4: bytes([0x80, 0x00, 0x10, 0x00, 0, 0, 0, 0]),  # an abort from the client: no reply
    }
    for nid, request in cases.items():
        mark = rig.log.mark()
        rig.send(0x600 + nid, request)
        rig.send(0x600 + nid, UPLOAD_1000)
        replies = [bytes(m.data) for m in rig.log.wait_cob(0x580 + nid, mark, n=1 if nid == 4 else 2)]
        if nid != 4:
            assert abort_code(replies[0]) == 0x05040001, f"node {nid}: {replies[0].hex()}"
        assert replies[-1][:4] == bytes([0x43, 0x00, 0x10, 0x00]), f"node {nid} serves SDO after it"
    assert rig.emulator.alive


# ---------------------------------------------------------------------- SDO aborts


ABORTS = [
    # (node, index, subindex, data to write or None to read, abort code)
    (1, 0x5000, 0, None, 0x06020000),  # no such object
    (POSE_NODE_ID, 0x6041, 0, None, 0x06020000),  # a drive object on the sensor
    (1, 0x5000, 0, b"\x01", 0x06020000),
    (1, 0x1018, 9, None, 0x06090011),  # no such subindex
    (1, 0x1000, 5, None, 0x06090011),  # a VAR has only subindex 0
    (2, 0x1016, 2, b"\x00\x00\x00\x00", 0x06090011),
    (3, 0x6041, 0, b"\x00\x00", 0x06010002),  # statusword is read-only
    (3, 0x1018, 1, b"\x00\x00\x00\x00", 0x06010002),
    (3, 0x1018, 0, b"\x05", 0x06010002),  # const
    (4, 0x6040, 0, b"\x06\x00\x00\x00", 0x06070010),  # 4 bytes into an UNSIGNED16
    (4, 0x60FF, 0, b"\x00\x10", 0x06070010),  # 2 bytes into an INTEGER32
    (4, 0x1017, 0, b"\x64", 0x06070010),
    (5, 0x6060, 0, b"\x01", 0x06090030),  # profile position: not supported
    (5, 0x6060, 0, b"\x03", 0x06090030),  # profile velocity
    (5, 0x6060, 0, b"\xf7", 0x06090030),  # manufacturer mode -9
    (6, 0x1A00, 1, struct.pack("<I", 0x10000020), 0x06040041),  # device type is not mappable
    (6, 0x1A00, 1, struct.pack("<I", 0x60400020), 0x06040041),  # controlword mapped with 32 bits
    (6, 0x1600, 1, struct.pack("<I", 0x50000010), 0x06040041),  # no such object
    (6, 0x1A01, 1, struct.pack("<I", 0x605A0010), 0x06040041),  # quick stop option: not mappable
    (7, 0x6007, 0, struct.pack("<h", 5), 0x06090031),  # above the EDS HighLimit
]


@pytest.mark.parametrize(("nid", "index", "subindex", "data", "code"), ABORTS)
def test_sdo_abort_codes(rig: Rig, nid: int, index: int, subindex: int, data: bytes | None, code: int) -> None:
    sdo = rig.node(nid).sdo
    with pytest.raises(SdoAbortedError) as err:
        if data is None:
            sdo.upload(index, subindex)
        else:
            sdo.download(index, subindex, data)
    assert err.value.code == code, f"0x{err.value.code:08X}"
    assert sdo[0x1000].raw & 0xFFFF in (402, 404), "the node serves SDO after the abort"


def test_refused_writes_leave_the_objects_unchanged(rig: Rig) -> None:
    node = rig.drive(5)
    for value in (1, 3, 7):
        with pytest.raises(SdoAbortedError):
            node.sdo[0x6060].raw = value
    assert node.sdo[0x6061].raw == 0
    node.sdo[0x6060].raw = 9
    assert node.sdo[0x6061].raw == 9
    with pytest.raises(SdoAbortedError):
        node.sdo[0x1A00][1].raw = 0x10000020
    assert node.sdo[0x1A00][1].raw == 0x60410010
    with pytest.raises(SdoAbortedError):
        node.sdo[0x1A00][0].raw = 9  # more than 8 entries
    assert node.sdo[0x1A00][0].raw == 2
    # and the TPDO still carries statusword + position
    node.nmt.state = "OPERATIONAL"
    mark = rig.log.mark()
    rig.sync(2)
    assert [len(m.data) for m in rig.log.wait_cob(0x185, mark, n=2)] == [6, 6]


# ---------------------------------------------------------------------- out-of-range commands


def test_out_of_range_target_velocity_is_clamped_and_flagged(rig: Rig) -> None:
    vmax = {1: 20.0, 5: 3.141592653589793 / 2}  # PlantParams defaults: wheel_vmax, arm_vmax (rad/s)
    nodes = operate(rig, {1: 0.0, 5: 0.0})
    nodes[1].rpdo[1][0x60FF].raw = ticks(1, 5 * vmax[1])
    nodes[5].rpdo[1][0x60FF].raw = -(2**31)  # the most negative INTEGER32
    limits = {nid: sign * vmax[nid] * DRIVE_TICKS_PER_RAD[DRIVE_NODE_IDS.index(nid)] for nid, sign in ((1, 1), (5, -1))}
    for nid, limit in limits.items():  # up to speed (acceleration limits 60 and 12 rad/s^2)
        rig.log.wait_for(
            lambda m, cob=0x280 + nid, v=limit: (
                m.arbitration_id == cob and abs(struct.unpack("<ih", m.data)[0] - v) < 0.01 * abs(v)
            ),
            0,
            f"node {nid} at its speed limit",
        )
    mark = rig.log.mark()
    for nid, limit in limits.items():  # ... and held there, flagged, still enabled
        vel = [struct.unpack("<ih", m.data)[0] for m in rig.log.wait_cob(0x280 + nid, mark, n=10)]
        assert all(v == pytest.approx(limit, rel=0.01) for v in vel), f"node {nid}: {vel} vs {limit}"
        sws = [struct.unpack("<Hi", m.data)[0] for m in rig.log.wait_cob(0x180 + nid, mark, n=10)]
        assert all(sw & (1 << 11) for sw in sws), f"node {nid}: internal limit active"
        assert all(sw_state(sw) == "OPERATION ENABLED" for sw in sws)
    # back within the limit: the flag clears
    nodes[1].rpdo[1][0x60FF].raw = ticks(1, 0.5 * vmax[1])
    mark = rig.log.mark()
    rig.log.wait_for(lambda m: m.arbitration_id == 0x181 and not struct.unpack("<Hi", m.data)[0] & (1 << 11), mark)
    time.sleep(5 * SYNC_PERIOD_S)
    assert tpdo1(rig, 5)[-1][1] & (1 << 11), "node 5 is still limited"


# ---------------------------------------------------------------------- NMT


def test_nmt_to_unknown_nodes_changes_nothing(rig: Rig) -> None:
    for nid in ALL_NODE_IDS:
        rig.node(nid).sdo[0x1017].raw = 100
    mark = rig.log.mark()
    for command, target in ((0x01, 0x33), (0x81, 0x42), (0x82, 0x7E), (0x02, 0x10), (0x01, 0x7F), (0x81, 0x21)):
        rig.send(0x000, bytes((command, target)))
    rig.send(0x000, b"\x05\x00")  # no such command specifier, to all
    no_tpdo_after_sync(rig)
    time.sleep(0.25)
    assert not [m for m in rig.log.since(mark) if m.arbitration_id >= 0x700 and m.data == b"\x00"], "no boot-up"
    for nid in ALL_NODE_IDS:
        beats = rig.heartbeats(nid, mark)
        assert beats and beats[-1].data == b"\x7f", f"node {nid} still Pre-operational"
        assert rig.node(nid).sdo[0x1017].raw == 100, f"node {nid} kept its configuration"
    # addressed NMT acts on its node only
    mark = rig.log.mark()
    rig.send(0x000, b"\x02\x04")  # stop node 4
    rig.send(0x604, UPLOAD_1000)  # a stopped node does not serve SDO ...
    rig.send(0x603, UPLOAD_1000)  # ... the others do
    next_sdo_reply_is_for(rig, 3, mark, 0x1000, 0)
    assert not rig.log.since(mark, 0x584)
    rig.log.wait_for(lambda m: m.arbitration_id == 0x704 and m.data == b"\x04", mark, "heartbeat: Stopped")
    mark = rig.log.mark()
    rig.send(0x000, b"\x81\x05")  # reset node 5: boot-up, defaults back
    rig.log.wait_for(lambda m: m.arbitration_id == 0x705 and m.data == b"\x00", mark, "boot-up of node 5")
    assert rig.node(5).sdo[0x1017].raw == 0
    assert rig.node(6).sdo[0x1017].raw == 100
    assert [m.arbitration_id for m in rig.log.since(mark) if m.data == b"\x00" and m.arbitration_id >= 0x700] == [0x705]
