"""Zenoh in and out, with real sessions on loopback: the CLI tools, bad input, floods, estop.

The CLI is run as a real process against a real daemon; bad inputs are put on the real keys.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest

from tests.stack import BIN, Stack, wait_until
from tests.test_daemon import PERIOD, STALL_MARGIN, quick_stops

pytestmark = pytest.mark.slow


def cli(stack: Stack, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / "youbot-hil"), *args, "--robot", stack.robot, "--connect", stack.z_daemon, "--timeout", "3"],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture
def stack(stack_factory: type[Stack]) -> Stack:
    return stack_factory().up()


def test_cli_round_trip_moves_the_robot_status_and_fleet(stack: Stack) -> None:
    r = cli(stack, "cmd", "activate")
    assert r.returncode == 0, r.stderr
    assert "command activate accepted" in r.stdout
    wait_until(lambda: (s := stack.last_state()) and s["phase"] == "tracking", 20, "tracking")
    r = cli(stack, "setpoint", "pose", "0.25", "0.1", "0.6", "--speed", "0.1")
    assert r.returncode == 0, r.stderr
    wait_until(
        lambda: (s := stack.last_state()) and math.dist(s["chi"], [0.25, 0.1, 0.6]) < 0.005,
        15,
        "the robot at the pose target",
    )
    st = cli(stack, "status", "--json")
    assert st.returncode == 0
    doc = json.loads(st.stdout)
    assert doc["lifecycle"] == "active" and doc["counters"]["setpoints_accepted"] >= 1
    fl = cli(stack, "fleet", "--json")
    assert fl.returncode == 0 and [row["robot"] for row in json.loads(fl.stdout)] == [stack.robot]
    again = cli(stack, "cmd", "activate")  # already active: refused, with the reason
    assert again.returncode == 1 and "activate needs inactive, not active" in again.stderr
    bad = cli(stack, "setpoint", "pose", "9", "0", "0.5")
    assert bad.returncode == 1 and "outside the workspace" in bad.stderr
    w = cli(stack, "watch", "--count", "50")
    assert w.returncode == 0 and "active / tracking" in w.stdout


def test_liveliness_follows_the_daemon_and_tools_fail_fast_without_it(stack_factory: type[Stack]) -> None:
    st = stack_factory()
    st.start_sim()
    st.connect()
    r = cli(st, "status")  # nothing listens on the daemon's endpoint yet
    assert r.returncode == 1 and f"cannot reach {st.z_daemon}: no daemon or router is listening there" in r.stderr
    st.start_daemon()
    st.wait_lifecycle("inactive", 30)
    assert json.loads(cli(st, "fleet", "--json").stdout)[0]["lifecycle"] == "inactive"
    assert st.daemon is not None
    st.daemon.signal(15)
    st.daemon.popen.wait(5)
    r = cli(st, "cmd", "activate")
    assert r.returncode == 1 and "cannot reach" in r.stderr


BAD = [
    ("setpoint", b'{"target": {"kind": "pose", "position": [NaN, 0, 0.5]}}', "finite number"),
    ("setpoint", b'{"target": {"kind": "pose", "position": [Infinity, 0, 0.5]}}', "finite number"),
    ("setpoint", b'{"target": {"kind": "pose", "position": [1e308, 0, 0.5]}}', "outside the workspace"),
    ("setpoint", b'{"target": {"kind": "pose", "position": [true, "x", 0.5]}}', "valid number"),
    ("setpoint", b'{"target": {"kind": "pose"}}', "Field required"),
    ("setpoint", b'{"target": {"kind": "hold"}, "sneaky": 1}', "Extra inputs"),
    ("setpoint", b'{"target": {"kind": "pose", "position": [0, 7, 0.5]}}', "outside the workspace"),
    # over the daemon's limit but under its Zenoh session's cap (128 KiB): refused, unparsed; a larger
    # one is not reassembled by Zenoh at all (tests/test_hostile.py)
    ("setpoint", b'{"target": {"kind": "hold"}, "pad": "' + b"x" * 100_000 + b'"}', "exceeds 65536"),
    ("cmd", b'{"command": "selfdestruct"}', "invalid command"),
    ("setpoint", b"{not json at all", "Invalid JSON"),
    ("setpoint/extra", b'{"target": {"kind": "hold"}}', "unknown key"),
    ("cmd/activate", b'{"command": "activate"}', "unknown key"),
]


def test_bad_inputs_are_rejected_with_reasons_and_change_nothing(stack: Stack) -> None:
    stack.activate_and_track()
    time.sleep(0.3)
    before = stack.last_state()
    assert before is not None
    k0, t0 = before["k"], time.monotonic()
    for suffix, payload, reason in BAD:
        seen = stack.event_seq()
        stack.put(suffix, payload)
        ev = stack.wait_event(
            lambda e, r=reason: e["kind"] == "rejected" and r in (e.get("reason") or ""),
            3,
            f"rejection '{reason}'",
            after=seen,
        )
        assert ev["detail"]["key"].endswith(suffix)
    time.sleep(0.5)
    after = stack.last_state()
    assert after is not None
    assert after["lifecycle"] == "active" and after["phase"] == "tracking"
    assert math.dist(after["chi_d"], before["chi_d"]) < 1e-9  # still holding the same point
    assert math.dist(after["chi"], before["chi"]) < 0.003
    elapsed = time.monotonic() - t0
    assert after["k"] - k0 >= 0.5 * elapsed / PERIOD  # the loop kept its rate (allowing for VM stalls)
    assert stack.status()["counters"]["rejected"] >= len(BAD)


def test_a_flood_of_setpoints_is_rate_limited_and_estop_still_reaches_the_bus(stack: Stack) -> None:
    stack.activate_and_track()
    assert stack.session is not None and stack.observer is not None
    pub = stack.session.declare_publisher(f"{stack.keys.root}/setpoint")
    hold = b'{"target": {"kind": "hold"}}'
    t0 = time.monotonic()
    n = 0
    try:
        while n < 10_000:  # 10,000 setpoints within about one second
            pub.put(hold)
            n += 1
            if n == 5_000:
                t_estop = stack.cmd("estop")
    finally:
        pub.undeclare()
    flood_s = time.monotonic() - t0
    assert flood_s < 3.0
    qs = wait_until(lambda: quick_stops(stack.observer.since(t_estop)), 3, "quick stop during the flood")  # type: ignore[union-attr]
    assert qs[0].t - t_estop < PERIOD + STALL_MARGIN
    stack.wait_lifecycle("inactive", 3)
    stack.wait_event(
        lambda e: e["kind"] == "rejected" and e.get("reason") == "rate limit", 5, "the aggregated rate-limit event"
    )
    time.sleep(1.2)
    limited = [e for e in stack.events() if e["kind"] == "rejected" and e.get("reason") == "rate limit"]
    counters = stack.status()["counters"]
    # What reached admission (the ring keeps the newest when the flood outruns the loop) was mostly
    # refused by the rate limit, reported in a few aggregated events rather than one per message.
    assert sum(e["detail"]["count"] for e in limited) > 0
    assert len(limited) <= 5
    assert counters["setpoints_accepted"] <= 10 + 50 * (flood_s + 2.0)  # burst + rate, never the flood
    assert counters["estops"] == 1
    # The loop kept its rate through the flood and after it (a window of at least 0.5 s, so that a
    # flood the zenoh session drains in a few milliseconds still measures the rate, not one sample).
    window = max(flood_s, 0.5)
    during = [st for st in stack.received["telemetry/state"] if t0 <= st["t"] <= t0 + window]
    assert len(during) >= 2
    span = during[-1]["t"] - during[0]["t"]
    assert during[-1]["k"] - during[0]["k"] >= 0.5 * span / PERIOD
    assert span >= 0.5 * window


def test_json_payloads_name_their_schema(stack: Stack) -> None:
    assert stack.session is not None
    sub = stack.session.declare_subscriber(
        f"{stack.keys.root}/telemetry/state", __import__("zenoh").handlers.RingChannel(8)
    )
    try:
        s = wait_until(sub.try_recv, 3, "a state sample")
        assert str(s.encoding) == "application/json;StateTelemetry"
    finally:
        sub.undeclare()
    sys.stdout.flush()


def test_telemetry_leaves_when_the_cycle_flushes_and_close_sends_what_is_left() -> None:
    """One wake-up of the sender per cycle: a cycle's telemetry is put at flush, not put by put."""
    import zenoh

    from youbot_hil.infra.zenoh_session import ZenohConfig, open_session
    from youbot_hil.protocol.keys import Keys
    from youbot_hil.transport.zenoh_io import ZenohOutbound

    session = open_session(ZenohConfig(mode="peer", listen=[], connect=[]))
    try:
        keys = Keys(f"flush-{time.monotonic_ns()}")
        sub = session.declare_subscriber(keys.state, zenoh.handlers.FifoChannel(16))
        out = ZenohOutbound(session, keys)
        out.state(b'{"k":1}')
        out.state(b'{"k":2}')
        time.sleep(0.2)  # a sender woken at each put would have put both by now
        assert sub.try_recv() is None
        got: list[bytes] = []

        def take(n: int) -> bool:
            while (sample := sub.try_recv()) is not None:
                got.append(sample.payload.to_bytes())
            return len(got) >= n

        out.flush()
        wait_until(lambda: take(2), 5.0, "the flushed telemetry")
        assert got == [b'{"k":1}', b'{"k":2}']
        out.state(b'{"k":3}')  # the daemon stops before this cycle's flush: close still sends it
        out.close()
        wait_until(lambda: take(3), 5.0, "the telemetry close sends")
        assert got[2:] == [b'{"k":3}']
    finally:
        session.close()
