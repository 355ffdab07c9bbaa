"""``firmware-sim bench``: the emulator alone against a minimal SYNC/RPDO driver, at the control rate.

Three processes, all on loopback:

* the emulator, as ``firmware-sim`` serves the bus (the socketcand hub on 127.0.0.1 at a free port, or
  a SocketCAN interface such as vcan0 where the kernel has CAN), without Zenoh; it reports its own
  bus-load meter (``firmware_sim.bus.load.BusLoadMeter``) at the marks the driver sets (over its stdin);
* the driver (this process): SDO mode 9 to every drive, NMT start, then per cycle a SYNC and the nine
  drives' RPDOs on absolute deadlines, counting the TPDO replies that arrive before the next SYNC;
* the floor: a process that only sleeps to the same deadlines, for the machine's own scheduling noise
  (docs/notes/vcan-vm.md: a timing goal here is a ratio against a floor measured in the same run).

Reported: ``cpu_pct`` of the emulator process (utime + stime from /proc over the measured window, percent
of one core), ``missed_sync`` (SYNCs answered by fewer than the expected 20 TPDOs before the next SYNC),
``bus_load_pct`` (the emulator's meter: the median of its 1 s readings in the window) beside the load
computed from the EDS PDO layout with the frame formula of docs/architecture.md (worst-case stuffing, as the meter
counts, and without stuff bits), the load from the frames the driver counted, and the driver's and the
floor's wake-up lateness. A missed SYNC here is mostly a VM stall: ``missed_sync_vs_floor`` relates it to
the floor's wake-ups later than one period (an 80 ms stall costs 16 cycles at 200 Hz, to either).

    firmware-sim bench --rate 200 --seconds 30 --json
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import select
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from youbot_hil.infra import procfs
from youbot_hil.infra.stats import percentiles
from youbot_hil.protocol.bus_time import frame_bits
from youbot_hil.protocol.canopen import (
    EMCY_BASE,
    NMT_COB,
    RPDO_BASE,
    SDO_RX_BASE,
    SDO_TX_BASE,
    SYNC_COB,
    TPDO_BASE,
    NmtCommand,
)
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS, NODE_ORDER, POSE_NODE_ID, WHEEL_NODE_IDS

DRIVES = DRIVE_NODE_IDS
POSE = POSE_NODE_ID
TPDO_COBS = frozenset(TPDO_BASE[i] + n for n in NODE_ORDER for i in (0, 1))
TPDOS_PER_SYNC = len(TPDO_COBS)  # 20: two per drive, two from the pose sensor
READY_TIMEOUT_S = 30.0
WHEEL_TICKS_PER_S = 16_000  # about 1 rad/s at a wheel: the base turns its wheels during the run
MODE_9_REQUEST = struct.pack("<BHBb3x", 0x2F, 0x6060, 0, 9)  #: SDO expedited download: 0x6060 = 9


def cycle_rpdos(k: int) -> list[tuple[int, bytes]]:
    """Cycle k's RPDO of every drive (COB-ID, data): shutdown for 10 cycles, then enable operation; the
    wheels turn."""
    cw = 0x06 if k < 10 else 0x0F
    ticks = {nid: WHEEL_TICKS_PER_S if nid in WHEEL_NODE_IDS else 0 for nid in DRIVES}
    return [(RPDO_BASE[0] + nid, struct.pack("<Hi", cw, ticks[nid])) for nid in DRIVES]


# ---------------------------------------------------------------------- helpers


def lateness_stats(late_s: Sequence[float], period_s: float) -> dict[str, float]:
    """p50/p99/max of wake-up lateness (ms) and the wake-ups later than one period."""
    if not late_s:
        return {}
    ms = percentiles([1e3 * x for x in late_s], "", "_ms")
    return {**{k: round(v, 3) for k, v in ms.items()}, "over_one_period": sum(1 for x in late_s if x > period_s)}


def pdo_sizes(eds: Path, node_id: int, comm_base: int, map_base: int) -> list[int]:
    """Data bytes of each valid PDO of a node, from the EDS defaults (the plan the emulator boots with)."""
    import canopen
    from canopen import objectdictionary as odmod

    od = canopen.import_od(str(eds), node_id)

    def default(index: int, sub: int) -> int:
        obj = od[index]
        assert isinstance(obj, odmod.ODRecord | odmod.ODArray)
        return int(obj[sub].default or 0)

    sizes = []
    for n in range(4):
        if comm_base + n not in od or default(comm_base + n, 1) & 0x80000000:
            continue  # no such PDO, or not valid
        bits = sum(default(map_base + n, s) & 0xFF for s in range(1, default(map_base + n, 0) + 1))
        if bits:
            sizes.append(bits // 8)
    return sizes


def expected_cycle_bits(drive_eds: Path, pose_eds: Path) -> tuple[int, int]:
    """(worst case, no stuff bits) bus bits of one cycle: SYNC + 9 x (RPDOs + TPDOs) + pose TPDOs."""
    sizes = [0]  # SYNC
    for nid in DRIVES:
        sizes += pdo_sizes(drive_eds, nid, 0x1400, 0x1600) + pdo_sizes(drive_eds, nid, 0x1800, 0x1A00)
    sizes += pdo_sizes(pose_eds, POSE, 0x1800, 0x1A00)
    return sum(frame_bits(n) for n in sizes), sum(47 + 8 * n for n in sizes)


# ---------------------------------------------------------------------- child: the emulator


def _child_emulator(argv: Sequence[str]) -> int:
    """The emulator as ``firmware-sim --no-zenoh`` serves the bus, plus its bus-load meter at the driver's marks.

    Controlled through stdin, not signals: a line ``mark`` records the meter, ``stop`` (or EOF: the
    parent is gone) ends the run; the report is one JSON line on stdout. Signals are avoided because
    CPython 3.11's ``queue.SimpleQueue.get(timeout)``, which the hub's in-process bus waits in, can block
    forever when a signal interrupts it near the end of its timeout.
    """
    p = argparse.ArgumentParser(prog="firmware-sim bench (emulator)")
    p.add_argument("--can", required=True)
    a = p.parse_args(argv)
    from firmware_sim.bus.attach import serve_emulator_bus
    from firmware_sim.config import load_emulator_config
    from firmware_sim.emulator import Emulator
    from youbot_hil.infra import logs

    cfg = load_emulator_config(None, bus=a.can)
    logs.configure("warning", "console")
    bus, close, hub = serve_emulator_bus(cfg)
    emu = Emulator(cfg, bus)
    stop = threading.Event()
    marks_wanted = 0
    marks: list[dict[str, float]] = []
    samples: list[tuple[float, float]] = []

    def control() -> None:
        nonlocal marks_wanted
        for line in sys.stdin:
            if line.strip() == "mark":
                marks_wanted += 1
            elif line.strip() == "stop":
                break
        stop.set()

    threading.Thread(target=control, name="bench-control", daemon=True).start()
    emu.start()
    print(json.dumps({"ready": True, "port": hub.port if hub is not None else None}), flush=True)
    meter = emu.meter
    next_sample = time.monotonic() + 1.0
    try:
        while not stop.is_set():
            emu.poll(0.01)  # as serve() polls (frames, due replies and node timers wake it earlier)
            now = time.monotonic()
            if len(marks) < marks_wanted:
                marks.append({"t": now, "bits": meter.total_bits, "frames": meter.frames, "load": meter.load_pct(now)})
            if now >= next_sample:  # the meter's own reading (sliding 1 s window), once a second
                samples.append((now, meter.load_pct(now)))
                next_sample += 1.0
    finally:
        s = emu.stats
        report = {
            "marks": marks,
            "samples": samples,
            "bitrate": meter.bitrate,
            "frames_rx": s.frames_rx,
            "frames_tx": s.frames_tx,
            "syncs": s.syncs,
            "malformed": s.malformed,
            "tx_errors": s.tx_errors,
            "meter_frames": meter.frames,
            "meter_bits": meter.total_bits,
        }
        print(json.dumps(report), flush=True)
        close()
    return 0


# ---------------------------------------------------------------------- child: the floor


def _child_floor(argv: Sequence[str]) -> int:
    """Sleep to the driver's deadlines and nothing else; print the wake-up lateness."""
    p = argparse.ArgumentParser(prog="firmware-sim bench (floor)")
    p.add_argument("--rate", type=float, required=True)
    p.add_argument("--seconds", type=float, required=True)
    a = p.parse_args(argv)
    period = 1.0 / a.rate
    late: list[float] = []
    t0 = time.monotonic() + period
    for k in range(round(a.seconds * a.rate)):
        deadline = t0 + k * period
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late.append(max(0.0, time.monotonic() - deadline))
    print(json.dumps(lateness_stats(late, period)), flush=True)
    return 0


# ---------------------------------------------------------------------- the driver


@dataclass
class DriverResult:
    """What the driver saw in the measured window."""

    syncs: int = 0
    missed_sync: int = 0
    tpdo_in_time: int = 0
    tpdo_total: int = 0  # in time, late, and in the drain after the last SYNC
    emcy_frames: int = 0
    other_frames: int = 0
    counted_bits: int = 0
    late_s: list[float] = field(default_factory=list)
    worst_replies: int = TPDOS_PER_SYNC


class Driver:
    """A minimal CANopen master: SDO mode 9, NMT start, then SYNC + 9 RPDOs per cycle on absolute deadlines.

    It counts every frame it sends and receives over the session (``frames_total``, ``bits_total``): on
    this bus that is every frame but the boot-ups sent before it connected, so it checks the meter.
    """

    def __init__(self, bus: Any, rate_hz: float) -> None:
        self.bus = bus
        self.period = 1.0 / rate_hz
        self.frames_total = 0
        self.bits_total = 0
        self.syncs_sent = 0
        self.tpdos_received = 0

    def _send(self, cob: int, data: bytes = b"") -> None:
        import can

        self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        self.frames_total += 1
        self.bits_total += frame_bits(len(data))
        if cob == SYNC_COB:
            self.syncs_sent += 1

    def _recv(self, timeout: float) -> Any:
        msg = self.bus.recv(timeout=timeout)
        if msg is not None:
            self.frames_total += 1
            self.bits_total += frame_bits(len(msg.data), msg.is_extended_id)
            if msg.arbitration_id in TPDO_COBS:
                self.tpdos_received += 1
        return msg

    def _sdo(self, nid: int, request: bytes) -> bytes:
        """One SDO request and the node's reply (frames in between are counted and dropped)."""
        self._send(SDO_RX_BASE + nid, request)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while (left := deadline - time.monotonic()) > 0:
            msg = self._recv(left)
            if msg is not None and msg.arbitration_id == SDO_TX_BASE + nid:
                return bytes(msg.data)
        raise RuntimeError(f"node {nid}: no SDO reply")

    def setup(self) -> None:
        """Mode 9 by SDO (expedited download of 0x6060) to each drive, then NMT start all."""
        for nid in DRIVES:
            reply = self._sdo(nid, MODE_9_REQUEST)
            if reply[0] != 0x60:
                raise RuntimeError(f"node {nid}: mode 9 refused: {reply.hex()}")
        self._send(NMT_COB, bytes([NmtCommand.START, 0]))

    def barrier(self) -> None:
        """An SDO round trip: the emulator handles frames in order, so it has handled all sent before."""
        self._sdo(1, struct.pack("<BHB4x", 0x40, 0x1000, 0))

    def _rpdos(self, k: int) -> None:
        for cob, data in cycle_rpdos(k):
            self._send(cob, data)

    def run(self, cycles: int, on_cycle: dict[int, Any] | None = None, k0: int = 0) -> DriverResult:
        """cycles cycles; on_cycle[k] is called just before cycle k's SYNC (the window marks).

        Bus bits are counted (every frame received or sent, as the emulator's meter counts them) from the
        first to the last mark of on_cycle. At the end it waits (a liveness guard) for the TPDOs of every
        SYNC it ever sent, so that nothing is still in flight when the next run or the report begins.
        """
        res = DriverResult()
        period = self.period
        t0 = time.monotonic() + period
        replies = -1  # -1: no SYNC sent yet
        marks = sorted(on_cycle or {})
        window = range(marks[0], marks[-1]) if marks else range(0)
        counting = False

        def count(msg: Any) -> None:
            nonlocal replies
            cob = msg.arbitration_id
            if counting:
                res.counted_bits += frame_bits(len(msg.data), msg.is_extended_id)
            if cob in TPDO_COBS:
                res.tpdo_total += 1
                if replies >= 0:
                    replies += 1
            elif EMCY_BASE < cob < EMCY_BASE + 0x80:
                res.emcy_frames += 1
            else:
                res.other_frames += 1

        def close_cycle() -> None:
            res.syncs += 1
            res.tpdo_in_time += min(replies, TPDOS_PER_SYNC)
            if replies < TPDOS_PER_SYNC:
                res.missed_sync += 1
            res.worst_replies = min(res.worst_replies, replies)

        for k in range(cycles):
            deadline = t0 + k * period
            while (left := deadline - time.monotonic()) > 0:
                if (msg := self._recv(left)) is not None:
                    count(msg)
            while (msg := self._recv(0.0)) is not None:  # what arrived before this SYNC is in time
                count(msg)
            res.late_s.append(time.monotonic() - deadline)
            if replies >= 0:
                close_cycle()
            if on_cycle and k in on_cycle:
                on_cycle[k]()
            counting = k in window
            self._send(SYNC_COB)
            self._rpdos(k0 + k)
            if counting:  # the driver's own frames are on the bus too
                res.counted_bits += frame_bits(0) + len(DRIVES) * frame_bits(6)
            replies = 0
        # the last SYNC's replies: one more period
        end = time.monotonic() + period
        while (left := end - time.monotonic()) > 0:
            if (msg := self._recv(left)) is not None:
                count(msg)
        close_cycle()
        # late replies, until every SYNC's are in (nothing is lost on this bus) or the liveness guard
        end = time.monotonic() + READY_TIMEOUT_S
        while self.tpdos_received < TPDOS_PER_SYNC * self.syncs_sent and (left := end - time.monotonic()) > 0:
            if (msg := self._recv(min(left, 0.1))) is not None:
                count(msg)
        return res


# ---------------------------------------------------------------------- one run


def _read_json_line(proc: subprocess.Popen[str], timeout: float, what: str) -> dict[str, Any]:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline() if ready else ""
    if not line:
        raise RuntimeError(f"{what}: no report within {timeout:g} s (exit code {proc.poll()})")
    data: dict[str, Any] = json.loads(line)
    return data


def _tell(proc: subprocess.Popen[str], command: str) -> None:
    assert proc.stdin is not None
    proc.stdin.write(command + "\n")
    proc.stdin.flush()


def _end(proc: subprocess.Popen[str]) -> None:
    """Let a child finish; kill it (by its pid, it is ours) if it does not."""
    try:
        proc.wait(timeout=READY_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_once(rate_hz: float, seconds: float, warmup_s: float, can_spec: str) -> dict[str, Any]:
    """One bench run; a dict of the numbers."""
    import can

    from firmware_sim.config import load_emulator_config

    logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)  # "incomplete message": TCP splits
    cfg = load_emulator_config(None)
    worst_bits, min_bits = expected_cycle_bits(Path(cfg.drive_eds), Path(cfg.pose_eds))
    child = [sys.executable, "-m", "firmware_sim.evaluation.bench"]
    emu = subprocess.Popen(
        [*child, "_emulator", "--can", can_spec], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    floor: subprocess.Popen[str] | None = None
    bus: can.BusABC | None = None
    try:
        ready = _read_json_line(emu, READY_TIMEOUT_S, "emulator")
        if can_spec.startswith("socketcand://"):
            bus = can.Bus(interface="socketcand", host="127.0.0.1", port=ready["port"], channel="can0", tcp_tune=True)
        else:
            bus = can.Bus(interface="socketcan", channel=can_spec.partition(":")[2], receive_own_messages=False)
        driver = Driver(bus, rate_hz)
        driver.setup()
        warm = round(warmup_s * rate_hz)
        cycles = round(seconds * rate_hz)
        driver.run(warm)  # the drives reach Operation Enabled, the wheels get up to speed
        window: dict[str, float] = {}

        def mark(name: str) -> None:
            window[f"{name}_t"] = time.monotonic()
            cpu = procfs.sample(emu.pid)
            window[f"{name}_cpu"] = cpu.cpu_s if cpu is not None else math.nan
            _tell(emu, "mark")

        floor = subprocess.Popen(
            [*child, "_floor", "--rate", str(rate_hz), "--seconds", str(seconds)], stdout=subprocess.PIPE, text=True
        )
        usage0 = os.times()
        res = driver.run(cycles + 1, {0: lambda: mark("start"), cycles: lambda: mark("end")}, k0=warm)
        usage1 = os.times()
        floor_stats = _read_json_line(floor, READY_TIMEOUT_S + seconds, "floor")
        driver.barrier()
        _tell(emu, "stop")
        report = _read_json_line(emu, READY_TIMEOUT_S, "emulator")
    finally:
        if bus is not None:
            bus.shutdown()
        if emu.stdin is not None:
            emu.stdin.close()  # EOF: the emulator stops if it has not yet
        _end(emu)
        if floor is not None:
            _end(floor)
    wall = window["end_t"] - window["start_t"]
    marks = report["marks"]
    bitrate = report["bitrate"]
    in_window = [load for t, load in report["samples"] if marks[0]["t"] + 1.0 <= t <= marks[1]["t"]]
    driver_cpu = (usage1.user + usage1.system) - (usage0.user + usage0.system)
    return {
        "rate_hz": rate_hz,
        "seconds": round(wall, 3),
        "bus": "socketcand hub" if can_spec.startswith("socketcand://") else can_spec,
        "syncs": res.syncs,
        "missed_sync": res.missed_sync,
        "worst_replies_per_sync": res.worst_replies,
        "tpdo_expected": res.syncs * TPDOS_PER_SYNC,
        "tpdo_in_time": res.tpdo_in_time,
        "tpdo_total": res.tpdo_total,
        "emcy_frames": res.emcy_frames,
        "other_frames": res.other_frames,
        "cpu_pct": round(100.0 * (window["end_cpu"] - window["start_cpu"]) / wall, 2),
        "driver_cpu_pct": round(100.0 * driver_cpu / wall, 2),
        "bus_load_pct": round(statistics.median(in_window), 2) if in_window else None,
        "bus_load_window_avg_pct": round(
            100.0 * (marks[1]["bits"] - marks[0]["bits"]) / (bitrate * (marks[1]["t"] - marks[0]["t"])), 2
        ),
        "bus_load_counted_pct": round(100.0 * res.counted_bits / (bitrate * wall), 2),
        "expected_bus_load_pct": round(100.0 * worst_bits * rate_hz / bitrate, 2),
        "expected_bus_load_no_stuffing_pct": round(100.0 * min_bits * rate_hz / bitrate, 2),
        "expected_bits_per_cycle": worst_bits,
        "cycles_in_window": cycles,
        "emulator_frames_in_window": marks[1]["frames"] - marks[0]["frames"],
        "expected_frames_in_window": cycles * (1 + len(DRIVES) + TPDOS_PER_SYNC),
        "emulator_bits_in_window": marks[1]["bits"] - marks[0]["bits"],
        "expected_bits_in_window": cycles * worst_bits,
        # the whole session: the meter counted every frame on the bus (the driver saw all but the boot-ups)
        "meter_frames_total": report["meter_frames"],
        "bus_frames_total": driver.frames_total + len(DRIVES) + 1,
        "meter_bits_total": report["meter_bits"],
        "bus_bits_total": driver.bits_total + (len(DRIVES) + 1) * frame_bits(1),
        "driver_lateness": lateness_stats(res.late_s, 1.0 / rate_hz),
        "floor_lateness": floor_stats,
        # the floor's wake-ups later than one period are cycles that no process here could have kept
        "missed_sync_vs_floor": round(res.missed_sync / max(1, floor_stats.get("over_one_period", 0)), 2),
    }


# ---------------------------------------------------------------------- entry point


def _median_report(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in runs[0].items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            out[k] = v if not isinstance(v, dict) else _median_report([r[k] for r in runs])
        else:
            vals = [r[k] for r in runs if isinstance(r.get(k), int | float)]
            out[k] = statistics.median(vals) if vals else None
    return out


def _print_table(result: dict[str, Any]) -> None:
    for k, v in result.items():
        text = ", ".join(f"{kk} {vv}" for kk, vv in v.items()) if isinstance(v, dict) else v
        print(f"{k:36s} {text}")


def main(argv: Sequence[str] | None = None) -> int:
    """``firmware-sim bench [--rate HZ] [--seconds S] [--runs N] [--can SPEC] [--json]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "_emulator":
        return _child_emulator(args[1:])
    if args and args[0] == "_floor":
        return _child_floor(args[1:])
    p = argparse.ArgumentParser(prog="firmware-sim bench", description="the emulator against a SYNC/RPDO driver")
    p.add_argument("--rate", type=float, default=200.0, help="SYNC rate (Hz)")
    p.add_argument("--seconds", type=float, default=30.0, help="measured time per run")
    p.add_argument("--warmup", type=float, default=2.0, help="cycles before the measurement (s)")
    p.add_argument("--runs", type=int, default=1, help="runs; with more than one, the medians are reported")
    p.add_argument(
        "--can",
        default="socketcand://127.0.0.1:0",
        help="where the emulator serves the bus: socketcand://127.0.0.1:0 (a hub on a free port) or socketcan:vcan0",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    a = p.parse_args(args)
    if not 1.0 <= a.rate <= 2000.0 or a.seconds <= 0 or a.runs < 1:
        print("firmware-sim bench: --rate in [1, 2000], --seconds > 0, --runs >= 1", file=sys.stderr)
        return 2
    if a.can.startswith("socketcand://") and a.can != "socketcand://127.0.0.1:0":
        print("firmware-sim bench: the hub is served on socketcand://127.0.0.1:0 (a free port)", file=sys.stderr)
        return 2
    try:
        runs = [run_once(a.rate, a.seconds, a.warmup, a.can) for _ in range(a.runs)]
    except (RuntimeError, OSError) as err:
        print(f"firmware-sim bench: {err}", file=sys.stderr)
        return 1
    result = runs[0] if len(runs) == 1 else {"runs": len(runs), **_median_report(runs)}
    result["goals"] = {
        "every_sync_answered": result["missed_sync"] == 0,
        "cpu_under_25_pct": result["cpu_pct"] < 25.0,
    }
    if a.json:
        print(json.dumps(result if len(runs) == 1 else {**result, "all_runs": runs}))
    else:
        _print_table(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
