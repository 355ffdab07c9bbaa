"""The emulator's CPU per cycle, in one process: through the socketcand hub, and on a bare bus.

A scripted master, a raw TCP client of the hub writing what the daemon's ``youbot_hub`` interface
writes (the nine RPDOs and the SYNC in one write), and a second client in the recorder's place; the
emulator's ``poll`` is timed by the thread's CPU clock, cycle by cycle, back to back (warm) and after
a 4 ms sleep (as at 200 Hz: a thread that slept finds its caches cold, docs/scaling.md). The same
cycle on a bus that only counts what is sent (no hub) is measured in the same run: the difference is
what the hub's transport costs the emulator. The stack's 8-12 s runs swing +-10 % on these machines;
this is how to compare the emulator's code between two commits (each run from its own worktree with
``PYTHONPATH``).

    python -m benchmarks.emulator_cycle [--cycles 1500] [--json]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import can

from firmware_sim.bus.hub import SocketcandHub
from firmware_sim.config import load_emulator_config
from firmware_sim.emulator import Emulator
from firmware_sim.evaluation.bench import MODE_9_REQUEST, cycle_rpdos
from youbot_hil.infra.hubcan import HubBus
from youbot_hil.protocol.canopen import NMT_COB, SDO_RX_BASE, SYNC_COB, NmtCommand
from youbot_hil.protocol.youbot import DRIVE_NODE_IDS

PERIOD_S = 0.005
ASLEEP_S = 0.004  #: before each cold cycle: most of a 200 Hz period
TPDOS_PER_SYNC = 2 * len(DRIVE_NODE_IDS) + 2


class CountingBus(can.BusABC):
    """A bus that hands out queued frames and only counts what is sent: the emulator without a transport."""

    def __init__(self) -> None:
        self.inbox: deque[can.Message] = deque()
        self.sent = 0
        super().__init__(channel="counting")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.inbox.popleft() if self.inbox else None), False


class SimTime:
    """The emulator's clock: one period per cycle, whatever the wall clock does."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _setup_frames() -> list[can.Message]:
    """What firmware-sim bench's driver sends before its cycles: mode 9 to every drive, NMT start all."""
    sdo = [_msg(SDO_RX_BASE + nid, MODE_9_REQUEST) for nid in DRIVE_NODE_IDS]
    return [*sdo, _msg(NMT_COB, bytes([NmtCommand.START, 0]))]


def _cycle_frames(k: int) -> list[can.Message]:
    """Cycle k's RPDOs, as firmware-sim bench's driver sends them, and its SYNC."""
    return [*(_msg(cob, data) for cob, data in cycle_rpdos(k)), _msg(SYNC_COB)]


def _msg(cob: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=cob, data=data, is_extended_id=False)


def _timed(emu: Emulator, clock: SimTime, put: Callable[[list[can.Message]], None], cycles: int, cold: bool) -> float:
    """Median CPU microseconds of the emulator's poll per cycle (the first 100 cycles, the bring-up, left out)."""
    times = []
    syncs = emu.stats.syncs
    for k in range(cycles):
        clock.t += PERIOD_S
        put(_cycle_frames(k))
        time.sleep(ASLEEP_S if cold else 0.0002)  # the hub's frames are in the socket when poll looks
        t0 = time.thread_time_ns()
        emu.poll(0.0)
        times.append(time.thread_time_ns() - t0)
    if emu.stats.syncs - syncs != cycles or emu.stats.frames_tx < cycles * TPDOS_PER_SYNC:
        raise RuntimeError(f"the emulator did not answer every SYNC: {emu.stats}")
    return statistics.median(times[100:]) / 1e3


def bare(cycles: int, cold: bool) -> float:
    """The cycle on a bus that only counts."""
    bus, clock = CountingBus(), SimTime()
    emu = Emulator(load_emulator_config(None), bus, clock=clock)
    emu.start()
    bus.inbox.extend(_setup_frames())
    emu.poll(0.0)
    try:
        return _timed(emu, clock, bus.inbox.extend, cycles, cold)
    finally:
        bus.shutdown()


def through_hub(cycles: int, cold: bool) -> float:
    """The cycle through the socketcand hub, the emulator's loop serving it (as ``firmware-sim`` does)."""
    hub = SocketcandHub(port=0, handshake_quiet_s=0.0, io_thread=False)
    hub.start()
    bus = hub.attach("emulator")
    clock = SimTime()
    emu = Emulator(load_emulator_config(None), bus, clock=clock)
    emu.start()
    socks = [socket.create_connection(("127.0.0.1", hub.port)) for _ in range(2)]  # the master, a recorder
    try:
        for s in socks:
            for request in (b"", b"< open can0 >", b"< rawmode >"):
                s.sendall(request)
                for _ in range(20):  # the handshake is served while the emulator receives
                    bus.recv(0.002)
            s.setblocking(False)
        master = socks[0]

        def put(msgs: list[can.Message]) -> None:
            drain()
            master.sendall("".join(HubBus._line(m) for m in msgs).encode("ascii"))

        def drain() -> None:
            for s in socks:
                try:
                    while s.recv(1 << 20):
                        pass
                except BlockingIOError:
                    pass

        put(_setup_frames())
        time.sleep(0.001)
        emu.poll(0.0)
        return _timed(emu, clock, put, cycles, cold)
    finally:
        for s in socks:
            s.close()
        bus.shutdown()
        hub.stop()


def run(cycles: int = 1500) -> dict[str, Any]:
    """Both buses, warm and cold; the JSON fields of the report."""
    out: dict[str, Any] = {"benchmark": "emulator_cycle", "cycles": cycles, "asleep_ms": ASLEEP_S * 1e3}
    for cold in (False, True):
        mode = "cold" if cold else "warm"
        out[f"hub_{mode}_us"] = through_hub(cycles, cold)
        out[f"bare_{mode}_us"] = bare(cycles, cold)
        out[f"hub_over_bare_{mode}"] = out[f"hub_{mode}_us"] / out[f"bare_{mode}_us"]
    out["cold_over_warm_hub"] = out["hub_cold_us"] / out["hub_warm_us"]
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=1500)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    r = run(a.cycles)
    lines = (f"{k}: {v:.3g}" if isinstance(v, float) else f"{k}: {v}" for k, v in r.items())
    print(json.dumps(r) if a.json else "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
