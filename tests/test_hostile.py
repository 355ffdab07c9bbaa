"""Hostile input against a real stack on loopback: a plain Zenoh sender, no youbot_hil in it.

The sender (youbot_hil/bench/hostile_sender.py, run by file path) knows the robot by its key space
and the schemas ``youbot-hil schema`` publishes. Against an active, holding robot with its
recorder: every class of payload that broke such systems, and hypothesis-generated payloads made
from the schemas and then made invalid. Then floods against an inactive one. What must hold: the
daemon and the recorder alive, the lifecycle unchanged, no motion, one rejection per message (or
its share of a summed-up event), bounded memory.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

import youbot_hil.bench
from tests.stack import BIN, Stack, wait_until
from youbot_hil.bench.hostile import RssTrace
from youbot_hil.infra import procfs
from youbot_hil.record.reader import Recording
from youbot_hil.record.schemas import INVALID_TOPIC

pytestmark = pytest.mark.slow
SENDER = Path(youbot_hil.bench.__file__).with_name("hostile_sender.py")
RSS_GROWTH_MB = 10.0


def run_sender(st: Stack, tmp: Path, *args: str, timeout: float = 300.0) -> dict[str, Any]:
    schemas = tmp / "schemas.json"
    if not schemas.exists():
        schemas.write_text(
            subprocess.run([str(BIN / "youbot-hil"), "schema"], capture_output=True, check=True).stdout.decode()
        )
    out = tmp / f"sender-{time.monotonic_ns()}.json"
    argv = [sys.executable, str(SENDER), "--connect", st.z_daemon, "--robot", st.robot, "--schemas", str(schemas)]
    subprocess.run([*argv, "--out", str(out), *args], check=True, timeout=timeout)
    doc: dict[str, Any] = json.loads(out.read_text())
    return doc


def rss_mb(pid: int) -> float:
    s = procfs.sample(pid)
    assert s is not None
    return s.rss_mb


def counted_rejections(events: list[dict[str, Any]]) -> int:
    """Messages the rejection events stand for: one each, or the count of a summed-up one."""
    return sum(int(e["detail"].get("count", 1)) for e in events if e["kind"] == "rejected")


def settled(st: Stack, fields: tuple[str, ...]) -> dict[str, Any]:
    """The status once the named counters stopped moving (the daemon handled what was queued)."""
    last: tuple[int, ...] | None = None

    def steady() -> dict[str, Any] | None:
        nonlocal last
        s = st.status()
        now = tuple(s["counters"][f] for f in fields)
        same = now == last
        last = now
        return s if same else None

    time.sleep(1.2)  # a summed-up event is published at most a second after its last rejection
    status: dict[str, Any] = wait_until(steady, 30, "the daemon's counters settled", step=0.5)
    return status


def test_every_hostile_class_is_refused_once_and_the_robot_holds(stack_factory: type[Stack], tmp_path: Path) -> None:
    # a high rate limit, so that every payload reaches the parser (the flood test keeps the default)
    st = stack_factory(daemon_cfg={"setpoints": {"rate_limit_hz": 10_000.0, "rate_burst": 1000}}).up()
    rec = st.topo.start_recorder(tmp_path / "hostile.mcap")
    wait_until(lambda: '"recording"' in rec.text(), 30, "the recorder recording")
    st.activate_and_track()
    time.sleep(0.5)
    assert st.daemon is not None
    before, s0, seq0 = st.status(), st.last_state(), st.event_seq()
    assert s0 is not None
    rss0 = (rss_mb(st.daemon.pid), rss_mb(rec.pid))
    t0 = time.monotonic()
    sent = run_sender(st, tmp_path, "--classes", "--fuzz", "150", "--rate", "300")
    after = settled(st, ("rejected", "inbound_dropped"))
    c0, c1 = before["counters"], after["counters"]
    handled = (c1["rejected"] - c0["rejected"]) + (c1["inbound_dropped"] - c0["inbound_dropped"])
    to_daemon = sum(sent["by_key"].get(k, 0) for k in ("setpoint", "cmd", "below"))
    # Zenoh may not even reassemble what is over its cap; everything else is refused, each once
    assert to_daemon - sent["over_zenoh_cap"] <= handled <= to_daemon, (handled, sent)
    assert counted_rejections(st.events(seq0)) == c1["rejected"] - c0["rejected"]
    assert c1["setpoints_accepted"] == c0["setpoints_accepted"] and c1["estops"] == c0["estops"]
    during = st.states_since(t0)
    # active throughout; tracking, or holding still while a platform stall leaves the pose stale
    seen = {(s["lifecycle"], s["phase"]) for s in during}
    assert during and ("active", "tracking") in seen and seen <= {("active", "tracking"), ("active", "holding")}, seen
    assert all(s["setpoint_seq"] == 0 for s in during)  # still holding: no setpoint got through
    assert max(math.dist(s["chi"], s0["chi"]) for s in during) < 0.002
    assert st.daemon.alive() and rec.alive()
    assert rss_mb(st.daemon.pid) - rss0[0] < RSS_GROWTH_MB
    assert rss_mb(rec.pid) - rss0[1] < RSS_GROWTH_MB
    assert rec.stop() == 0  # and the recording holds what was sent, the refused ones on /invalid
    invalid = sum(1 for _ in Recording(tmp_path / "hostile.mcap").messages([INVALID_TOPIC]))
    assert invalid >= sent["sent"] - sent["over_zenoh_cap"] - sent["by_class"].get("coercion", 0) - 100


def test_floods_are_summed_up_and_the_daemon_keeps_its_state(stack_factory: type[Stack], tmp_path: Path) -> None:
    st = stack_factory().up()  # inactive, the default rate limits
    assert st.daemon is not None
    # the recorder takes in the whole flood (the daemon forwards it): its memory must stay bounded too
    rec = st.topo.start_recorder(tmp_path / "flood.mcap")
    wait_until(lambda: '"recording"' in rec.text(), 30, "the recorder recording")
    before, seq0 = st.status(), st.event_seq()
    rss0, rec_rss0 = rss_mb(st.daemon.pid), rss_mb(rec.pid)
    t0 = time.monotonic()
    sent = run_sender(st, tmp_path, "--flood", "4", "--estops", "--seed", "1")
    after = settled(st, ("rejected", "inbound_dropped", "estops"))
    c0, c1 = before["counters"], after["counters"]
    events = st.events(seq0)
    assert counted_rejections(events) == c1["rejected"] - c0["rejected"]
    # a few events a second per key class, never one per message of a flood
    seconds = time.monotonic() - t0
    assert len(events) <= 4 * (10 + 10 * seconds) + 4 * (seconds + 2), (len(events), sent["sent"])
    assert sent["sent"] > 5 * len(events)
    assert c1["estops"] > c0["estops"] and c1["setpoints_accepted"] == c0["setpoints_accepted"]
    assert st.status()["lifecycle"] == "inactive" and st.daemon.alive()
    assert all(s["lifecycle"] == "inactive" for s in st.states_since(t0))
    assert rss_mb(st.daemon.pid) - rss0 < RSS_GROWTH_MB
    assert rec.alive() and rss_mb(rec.pid) - rec_rss0 < RSS_GROWTH_MB
    assert rec.stop() == 0


def test_rss_growth_tells_a_buffer_filling_early_from_a_leak() -> None:
    """The bench's growth figures: a step as buffers fill in the first quarter is growth since the
    start but not since settling; a steady climb is both; +-6 MB swings do not count."""
    trace = RssTrace({})
    trace.close()
    swing = [6.0 * (-1) ** i for i in range(80)]
    trace.samples = {
        "filled": [80.0 + (20.0 if i > 10 else 0.0) + swing[i] for i in range(80)],
        "leaking": [80.0 + 0.5 * i + swing[i] for i in range(80)],
        "gone": [80.0],
    }
    since_start, since_settled = trace.growth(0), trace.growth(1)
    assert since_start["gone"] is None and since_settled["gone"] is None
    filled, leaking = since_settled["filled"], since_settled["leaking"]
    assert since_start["filled"] == pytest.approx(20.0, abs=6.5)
    assert filled is not None and abs(filled) < 6.5
    assert leaking is not None and leaking > 10.0
