"""``firmware-sim bench`` end to end, short: the processes start, count and report; nothing is lost.

The timing numbers themselves (cpu_pct, missed_sync) are the benchmark's output, not asserted here:
this VM stalls for tens of ms every second or two. What is asserted is what must hold on any machine.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from benchmarks import emulator_cycle
from firmware_sim.bus.load import BusLoadMeter
from firmware_sim.emulator import Emulator
from youbot_hil.protocol.bus_time import frame_bits

RATE = 100.0
SECONDS = 2.0


def bench(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "firmware_sim.cli", "bench", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)


def test_bench_reports_every_frame_and_the_expected_bus_load() -> None:
    done = bench("--rate", str(RATE), "--seconds", str(SECONDS), "--warmup", "0.5", "--json")
    assert done.returncode == 0, done.stderr
    r = json.loads(done.stdout)
    cycles = round(RATE * SECONDS)
    assert r["syncs"] == cycles + 1  # the window's SYNCs and the one that closes it
    assert r["tpdo_total"] == r["tpdo_expected"] == 20 * r["syncs"], "every SYNC answered, eventually"
    assert 0 <= r["missed_sync"] <= r["syncs"]
    assert r["emcy_frames"] == 0
    # the PDO layout of the EDS files: SYNC + 9 x (RPDO 6 + TPDO 6 + TPDO 6 bytes) + pose 8 + 6 bytes
    assert r["expected_bits_per_cycle"] == 55 + 27 * 115 + 135 + 115
    assert r["expected_bus_load_pct"] == round(100 * 3410 * RATE / 1e6, 2)
    # the emulator's meter counted every frame on the bus, with the bits of docs/architecture.md's formula
    assert r["meter_frames_total"] == r["bus_frames_total"]
    assert r["meter_bits_total"] == r["bus_bits_total"]
    assert r["cycles_in_window"] == cycles
    assert r["expected_frames_in_window"] == 30 * cycles
    assert r["expected_bits_in_window"] == 3410 * cycles
    assert r["cpu_pct"] > 0.0
    assert set(r["goals"]) == {"every_sync_answered", "cpu_under_25_pct"}


def test_bench_refuses_bad_arguments() -> None:
    assert bench("--rate", "0").returncode == 2
    assert bench("--can", "socketcand://127.0.0.1:29536").returncode == 2  # never a fixed port


def test_a_burst_counted_at_once_loads_the_bus_as_its_frames_one_by_one() -> None:
    one, burst = BusLoadMeter(), BusLoadMeter()
    dlcs = [6] * 18 + [8, 6, 0, 1]
    for k in range(3):
        t = 0.4 * k
        for n in dlcs:
            one.add(t, n)
        burst.add_batch(t, dlcs)
    assert (burst.frames, burst.total_bits) == (one.frames, one.total_bits) == (66, 3 * sum(map(frame_bits, dlcs)))
    loads = [(burst.load_pct(t), one.load_pct(t)) for t in (0.8, 1.1, 1.5, 2.0)]  # the window drops them in turn
    assert all(a == b for a, b in loads)
    assert loads[0][0] > loads[1][0] > loads[2][0] > loads[3][0] == 0.0


def test_the_in_process_cycle_bench_times_answered_cycles_and_refuses_a_silent_emulator(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    for measure in (emulator_cycle.through_hub, emulator_cycle.bare):
        assert measure(150, False) > 0.0  # every SYNC answered by its 20 TPDOs, else it raises
    monkeypatch.setattr(Emulator, "_on_sync", lambda self, now: None)  # an emulator that never answers
    for measure in (emulator_cycle.through_hub, emulator_cycle.bare):
        with pytest.raises(RuntimeError, match="did not answer"):
            measure(150, False)
