"""The manager's small pieces: lifecycle rules, telemetry encoding, sd_notify, the watchdog rule."""

from __future__ import annotations

import json
import math
import socket
from pathlib import Path

import numpy as np
import pytest

from youbot_hil.infra.events import LIMIT_BURST, LIMIT_RATE, EventLog, LimitedEvents
from youbot_hil.infra.sdnotify import SdNotifier
from youbot_hil.manager.lifecycle import Lifecycle, State, TransitionError
from youbot_hil.manager.timing import LoopStats
from youbot_hil.protocol.messages import EstimatorTelemetry, StateTelemetry
from youbot_hil.protocol.telemetry import EstimatorDoc, StateDoc, estimator_json, state_json


def test_lifecycle_allows_only_the_documented_transitions() -> None:
    heard: list[tuple[str, str, str]] = []
    lc = Lifecycle(lambda a, b, r: heard.append((a.value, b.value, r)))
    with pytest.raises(TransitionError):
        lc.to(State.ACTIVE, "skip configuring")
    lc.to(State.CONFIGURING, "start")
    lc.to(State.INACTIVE, "configured")
    lc.to(State.ACTIVE, "activate")
    with pytest.raises(TransitionError):
        lc.to(State.CONFIGURING, "reset while active")
    lc.to(State.FAULT, "EMCY")
    assert lc.faults == ["EMCY"]
    with pytest.raises(TransitionError):
        lc.to(State.ACTIVE, "activate in fault")
    lc.to(State.CONFIGURING, "reset")
    assert lc.faults == []
    assert heard[-1] == ("fault", "configuring", "reset")
    assert len(heard) == lc.transitions == 5


def _state_doc(v3: list[float], v8: list[float], cause: str | None = None) -> StateDoc:
    a3, a8 = np.array(v3), np.array(v8)
    return {
        "k": 3,
        "t": 1.5,
        "stamp": 1e9,
        "lifecycle": "active",
        "phase": "tracking",
        "controller": "stkf",
        "setpoint_seq": 7,
        "traj_t": 0.2,
        "chi": a3,
        "chi_d": a3,
        "e": a3,
        "s": a3,
        "G": a3,
        "omega": a8,
        "q": a8,
        "late_us": 1.0,
        "compute_us": 2.0,
        "latency_us": 3.0,
        "late_cause": cause,
    }


def _estimator_doc(J: list[list[float]], hk: list[float | None]) -> EstimatorDoc:
    return {
        "k": 3,
        "t": 1.5,
        "stamp": 1e9,
        "estimator": "stkf",
        "J": J,
        "lam": 1.2,
        "trace_p": 0.5,
        "innovation": [0.1, -0.2, 0.55],
        "frozen": False,
        "rejected": 2,
        "nis": 2.1,
        "consistency": "ok",
        "nis_window": 2.9,
        "alignment": 0.99,
        "excitation": hk,
        "failing_windows": 0,
    }


def test_telemetry_payloads_validate_against_their_models() -> None:
    v3, v8 = [0.1, -0.2, 0.55], (np.arange(8, dtype=float) / 10).tolist()
    StateTelemetry.model_validate_json(state_json(_state_doc(v3, v8)))
    J = np.arange(24, dtype=float).reshape(3, 8).tolist()
    est = estimator_json(_estimator_doc(J, [0.1, 0.9]))
    assert EstimatorTelemetry.model_validate_json(est).J[2][7] == 23.0
    assert EstimatorTelemetry.model_validate_json(est).rejected == 2
    nan = estimator_json(_estimator_doc(J, [None, None]))
    assert EstimatorTelemetry.model_validate_json(nan).excitation == (None, None)
    with pytest.raises(ValueError):  # a non-finite state is never put on the wire
        state_json(_state_doc([float("nan")] * 3, v8))
    with pytest.raises(ValueError):  # nor a vector of the wrong size
        state_json(_state_doc([0.1, 0.2], v8))


def test_the_state_template_says_what_the_json_encoder_says() -> None:
    rng = np.random.default_rng(3)
    v3, v8 = rng.normal(size=3).tolist(), (rng.normal(size=8) * 1e-4).tolist()
    doc = _state_doc(v3, v8, "gc")
    fast = StateTelemetry.model_validate_json(state_json(doc))
    plain = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in doc.items()}
    slow = StateTelemetry.model_validate_json(json.dumps(plain))
    assert fast.late_cause == "gc" and fast.lifecycle == slow.lifecycle and fast.k == slow.k
    for name in ("chi", "chi_d", "e", "s", "G", "omega", "q"):
        assert np.allclose(getattr(fast, name), getattr(slow, name), rtol=1e-8, atol=0), name
    assert abs(fast.t - slow.t) <= 1e-6 and abs(fast.stamp - slow.stamp) <= 1e-6
    assert StateTelemetry.model_validate_json(state_json(_state_doc(v3, v8))).late_cause is None


def test_sdnotify_sends_to_the_socket_and_reads_the_watchdog_interval(tmp_path: Path) -> None:
    path = tmp_path / "n.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(str(path))
    try:
        n = SdNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000"})
        assert n.watchdog_interval_s == 0.2
        n.ready("inactive")
        n.watchdog(10.0, on_time=True)
        n.watchdog(10.1, on_time=True)  # within half the interval: no second ping
        n.watchdog(10.3, on_time=False)  # late: left for systemd to see
        n.watchdog(10.4, on_time=True)
        n.stopping()
        assert srv.recv(100) == b"READY=1\nSTATUS=inactive"
        assert srv.recv(100) == b"WATCHDOG=1"
        assert srv.recv(100) == b"WATCHDOG=1"
        assert srv.recv(100) == b"STOPPING=1\nSTATUS=stopping"
        assert n.pings == 2
        n.close()
    finally:
        srv.close()
    quiet = SdNotifier({})
    assert not quiet.enabled and quiet.watchdog_interval_s is None
    quiet.ready("x")  # no socket: a no-op
    other = SdNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000", "WATCHDOG_PID": "1"})
    assert other.watchdog_interval_s is None  # the watchdog is someone else's


def test_loop_stats_percentiles_over_the_window() -> None:
    s = LoopStats(100)
    for i in range(250):
        s.add(float(i % 100), 10.0, 500.0)
    m = s.summary()
    assert m.samples == 100
    assert m.jitter_max_us == 99.0
    assert 48.0 <= m.jitter_p50_us <= 51.0
    assert m.compute_p99_us == 10.0 and m.latency_p50_us == 500.0
    assert json.dumps(m.__dict__)


def test_master_walks_every_drive_state_to_its_target_on_the_emulated_state_machine() -> None:
    """The master's controlword rule against the emulator's CiA 402 machine: from any state
    (but Fault, which needs a reset) it reaches Switched On and Operation Enabled."""
    from firmware_sim.nodes.power_drive import PowerDriveSystem
    from youbot_hil.hardware.drive_states import controlword_towards
    from youbot_hil.protocol.cia402 import State

    starts = [State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED]
    for target in (State.SWITCHED_ON, State.OPERATION_ENABLED):
        for start in starts:
            pds = PowerDriveSystem()
            pds.state = start
            for _ in range(5):
                pds.controlword(controlword_towards(pds.state, target))
            assert pds.state is target, (start, target, pds.state)
    pds = PowerDriveSystem()
    pds.state = State.OPERATION_ENABLED
    pds.controlword(controlword_towards(pds.state, State.SWITCHED_ON, quick_stop=True))  # estop
    assert pds.state is State.QUICK_STOP_ACTIVE
    pds.controlword(controlword_towards(pds.state, State.SWITCHED_ON))  # held until the ramp ends
    assert pds.state is State.QUICK_STOP_ACTIVE
    pds.stopped()
    for _ in range(3):
        pds.controlword(controlword_towards(pds.state, State.SWITCHED_ON))
    assert pds.state is State.SWITCHED_ON


def test_limited_events_publish_a_burst_then_the_rate_and_sum_up_the_rest() -> None:
    sent: list[dict[str, object]] = []
    limited = LimitedEvents(EventLog(lambda b: sent.append(json.loads(b)), "test", logger=_Quiet()))
    for i in range(1000):  # 1000 rejections within 1 s: a flood
        limited.put("cmd", 100.0 + i / 1000, "rejected", f"bad {i}", f"not JSON: {i}", {})
        limited.put("other", 100.0 + i / 1000, "rejected", "bad", "too big", {})
    limited.flush(100.999)
    one_by_one = [e for e in sent if e["reason"] != "too many rejections"]
    summaries = {e["detail"]["key_class"]: e for e in sent if e["reason"] == "too many rejections"}  # type: ignore[index]
    per_class = LIMIT_BURST + int(LIMIT_RATE * 0.999)  # the burst, and what the rate refilled in 1 s
    assert len(one_by_one) == 2 * per_class
    assert summaries["cmd"]["detail"]["count"] == 1000 - per_class  # type: ignore[index]
    assert summaries["cmd"]["detail"]["reasons"] == {"not JSON": 1000 - per_class}  # type: ignore[index]
    assert summaries["other"]["detail"]["reasons"] == {"too big": 1000 - per_class}  # type: ignore[index]
    assert limited.summed == 2 * (1000 - per_class)
    sent.clear()
    limited.flush(101.5)  # nothing new, and within the second: nothing
    assert sent == []


class _Quiet:
    def __getattr__(self, name: str) -> object:
        return lambda *a, **k: None


def test_the_emulated_drive_follows_the_cia402_device_control_commands() -> None:
    """Controlwords by their CiA 402 bit patterns, including the ones the master never sends."""
    from firmware_sim.nodes.power_drive import PowerDriveSystem
    from youbot_hil.protocol.cia402 import State

    def after(start: State, *cws: int, option: int = 2) -> State:
        pds = PowerDriveSystem(option)
        pds.state = start
        for cw in cws:
            pds.controlword(cw)
        return pds.state

    assert after(State.SWITCH_ON_DISABLED, 0x06, 0x07, 0x0F) is State.OPERATION_ENABLED  # 2, 3, 4
    assert after(State.SWITCH_ON_DISABLED, 0x0E) is State.READY_TO_SWITCH_ON  # shutdown ignores bit 3
    assert after(State.SWITCH_ON_DISABLED, 0x86) is State.SWITCH_ON_DISABLED  # bit 7 set: no shutdown
    assert after(State.OPERATION_ENABLED, 0x07) is State.SWITCHED_ON  # 5, disable operation
    assert after(State.OPERATION_ENABLED, 0x06) is State.READY_TO_SWITCH_ON  # 8
    assert after(State.OPERATION_ENABLED, 0x0D) is State.SWITCH_ON_DISABLED  # 9, bit 1 low
    assert after(State.OPERATION_ENABLED, 0x0B) is State.QUICK_STOP_ACTIVE  # 11, bit 2 low
    assert after(State.QUICK_STOP_ACTIVE, 0x0F) is State.QUICK_STOP_ACTIVE  # option 2: no way back
    assert after(State.QUICK_STOP_ACTIVE, 0x0F, option=5) is State.OPERATION_ENABLED  # 16
    assert after(State.QUICK_STOP_ACTIVE, 0x00) is State.SWITCH_ON_DISABLED  # 12
    assert after(State.FAULT, 0x0F, 0x80) is State.SWITCH_ON_DISABLED  # 15 on the rising edge only
    assert after(State.FAULT, 0x80) is State.SWITCH_ON_DISABLED


def test_percentile_summaries_are_named_alike_everywhere() -> None:
    from youbot_hil.infra.stats import percentiles

    got = percentiles(range(1, 101), "jitter", "_us", (50, 99, 99.9))
    assert got == pytest.approx(
        {"jitter_p50_us": 50.5, "jitter_p99_us": 99.01, "jitter_p999_us": 99.901, "jitter_max_us": 100}
    )
    assert percentiles([3.0], "", "_ms", (99,), with_max=False) == {"p99_ms": 3.0}
    empty = percentiles([], "rtt", with_max=True, empty=0.0)
    assert empty == {"rtt_p50": 0.0, "rtt_p99": 0.0, "rtt_max": 0.0}


def test_percentiles_are_numpys_linear_percentiles_bit_for_bit() -> None:
    """The hand-written percentiles (one partition, numpy's interpolation) against np.percentile itself:
    sizes from 1, duplicates, q at 0 and 100 and anywhere between, NaN passed through as numpy does."""
    from youbot_hil.infra.stats import percentiles

    rng = np.random.default_rng(7)
    for trial in range(400):
        a = rng.normal(size=int(rng.integers(1, 2500))) * 10.0 ** int(rng.integers(-3, 6))
        if trial % 3 == 0:
            a = np.round(a)  # ties
        qs = (0.0, 50.0, 99.0, 99.9, 100.0, float(rng.uniform(0.0, 100.0)))
        got = percentiles(a, "x", qs=qs, with_max=False)
        assert list(got.values()) == [float(v) for v in np.percentile(a, qs)], (a.size, qs)
    with_nan = percentiles([1.0, float("nan"), 3.0], "x", qs=(50,), with_max=False)
    assert math.isnan(with_nan["x_p50"])
    with pytest.raises(ValueError, match="range"):
        percentiles([1.0, 2.0], "x", qs=(101,))
