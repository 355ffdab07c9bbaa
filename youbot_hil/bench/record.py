"""``youbot-hil bench record``: how much the recorder takes without loss, and what it costs.

Three processes on loopback: the emulator (``firmware-sim``, only as the socketcand hub that
carries the frames: no SYNC is sent, so its drives stay silent), the recorder (``youbot-hil
record``), and this process as the load generator. The generator plays the daemon at the
nominal load, per cycle about 30 CAN frames and the state telemetry, estimator and timing
telemetry decimated as the shipped config does, on absolute deadlines; then at multiples of that
rate. Zenoh puts are reliable (BLOCK), so anything missing was lost by the recorder.

Reported: per level the messages/s sent, the messages the recorder wrote against those sent (from
its status queryable), its CPU share of one core (from /proc) and RSS; the recorder idle (the
floor: the same process with no load); the highest rate with no loss and its ratio to nominal;
RSS at start and end; and the message counts in the finished file's summary.
"""

from __future__ import annotations

import io
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

import can
import zenoh
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from youbot_hil.evaluation.topology import YOUBOT_HIL, Topology, free_port, wait_until
from youbot_hil.infra import procfs
from youbot_hil.infra.canbus import open_bus
from youbot_hil.infra.clock import sleep_until
from youbot_hil.infra.zenoh_session import ZenohConfig, json_encoding, open_session
from youbot_hil.protocol.keys import Keys
from youbot_hil.protocol.messages import EstimatorTelemetry, StateTelemetry, TimingTelemetry
from youbot_hil.record.mcap_writer import McapWriter
from youbot_hil.record.recorder import status_key
from youbot_hil.record.schemas import can_frame_json
from youbot_hil.record.sink import CHUNK_BYTES

ROBOT: Final = "bench"
ESTIMATOR_EVERY: Final = 10  #: the shipped config's decimations (configs/youbot.toml [telemetry])
TIMING_EVERY: Final = 20
FRAME_IDS: Final = (  # SYNC, 9 RPDOs, 9 x 2 TPDOs, the pose sensor's 2 TPDOs: 30 per cycle
    0x080,
    *range(0x201, 0x20A),
    *range(0x181, 0x18A),
    *range(0x281, 0x28A),
    0x1A0,
    0x2A0,
)
GOAL_RATIO: Final = 5.0
GOAL_CPU_PCT: Final = 30.0


def _templates() -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """One valid message of each telemetry model; the generator changes k and stamp only."""
    v3, v8 = (0.1, 0.2, 0.3), tuple(0.01 * i for i in range(8))
    state = StateTelemetry(
        k=0, t=0.0, stamp=0.0, lifecycle="active", phase="tracking", controller="stkf", setpoint_seq=1,
        traj_t=0.0, chi=v3, chi_d=v3, e=v3, s=v3, G=v3, omega=v8, q=v8, late_us=50.0, compute_us=200.0,
        latency_us=900.0,
    )  # fmt: skip
    est = EstimatorTelemetry(
        k=0, t=0.0, stamp=0.0, estimator="stkf", J=(v8, v8, v8), lam=1.0, trace_p=0.5, innovation=v3,
        excitation=(0.4, 1.2), frozen=False,
    )  # fmt: skip
    timing = TimingTelemetry(
        k=0, t=0.0, stamp=0.0, rate_hz=200.0, period_us=5000.0, jitter_p50_us=100.0, jitter_p99_us=900.0,
        jitter_max_us=2000.0, compute_us=200.0, compute_p99_us=400.0, feedback_latency_us=900.0, overruns=0,
        skipped_periods=0, missed_frames={"pose": 0}, tx_errors=0,
    )  # fmt: skip
    return state.model_dump(mode="json"), est.model_dump(mode="json"), timing.model_dump(mode="json")


class Generator:
    """The daemon's traffic: telemetry on Zenoh (this session listens), frames on the bus."""

    def __init__(self, bus_spec: str, endpoint: str) -> None:
        self.keys = Keys(ROBOT)
        self.session = open_session(ZenohConfig(mode="peer", listen=[endpoint]))
        self.bus = open_bus(bus_spec)
        block = zenoh.CongestionControl.BLOCK
        self._pubs = [
            self.session.declare_publisher(key, encoding=json_encoding(name), congestion_control=block)
            for key, name in (
                (self.keys.state, "StateTelemetry"),
                (self.keys.estimator, "EstimatorTelemetry"),
                (self.keys.timing, "TimingTelemetry"),
            )
        ]
        self._docs = _templates()
        self._frames = [can.Message(arbitration_id=i, is_extended_id=False, data=bytes(8)) for i in FRAME_IDS]
        self.events = self.session.declare_subscriber(self.keys.event, zenoh.handlers.RingChannel(64))
        self.k = 0
        self.sent_zenoh = 0
        self.sent_can = 0

    def cycle(self) -> None:
        """One control cycle's traffic."""
        k = self.k
        self.k += 1
        stamp = time.time()
        for msg in self._frames:
            msg.data[0:4] = k.to_bytes(4, "little")
            self.bus.send(msg)
        self.sent_can += len(self._frames)
        for i, every in enumerate((1, ESTIMATOR_EVERY, TIMING_EVERY)):
            if k % every == 0:
                doc = self._docs[i]
                doc["k"], doc["stamp"], doc["t"] = k, stamp, k * 0.005
                self._pubs[i].put(json.dumps(doc, separators=(",", ":")))
                self.sent_zenoh += 1

    def run(self, rate_hz: float, seconds: float) -> float:
        """Cycles at rate_hz on absolute deadlines (no sleep when behind); the seconds it took."""
        n = max(1, round(rate_hz * seconds))
        t0 = time.monotonic()
        for i in range(n):
            sleep_until(t0 + i / rate_hz)
            self.cycle()
        return time.monotonic() - t0

    @property
    def sent(self) -> int:
        """Messages sent so far, both transports."""
        return self.sent_zenoh + self.sent_can

    def recorder_status(self) -> dict[str, Any]:
        """The recorder's counts (empty if it does not answer)."""
        for r in self.session.get(status_key(self.keys), timeout=5.0):
            if r.ok is not None:
                doc: dict[str, Any] = json.loads(r.ok.payload.to_bytes())
                return doc
        return {}

    def close(self) -> None:
        """Close the bus and the session."""
        self.bus.shutdown()
        self.session.close()


def _written(st: dict[str, Any]) -> int:
    """Generator messages the recorder wrote: frames and telemetry (not its own event)."""
    by = st.get("by_topic", {})
    return int(st.get("can_frames", 0)) + sum(int(n) for t, n in by.items() if "/telemetry/" in t)


def _settle(gen: Generator, expect: int, timeout_s: float = 30.0) -> int:
    """Wait until the recorder has written expect messages, or stops making progress; what it wrote."""
    last, still = -1, time.monotonic()
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        n = _written(gen.recorder_status())
        if n >= expect:
            return n
        if n != last:
            last, still = n, time.monotonic()
        elif time.monotonic() - still > 3.0:
            break
        time.sleep(0.1)
    return max(last, 0)


def _measure(gen: Generator, pid: int, rate_hz: float, seconds: float) -> dict[str, Any]:
    before = _written(gen.recorder_status())
    sent0 = gen.sent
    a = procfs.sample(pid)
    wall = gen.run(rate_hz, seconds)
    b = procfs.sample(pid)
    sent = gen.sent - sent0
    written = _settle(gen, before + sent) - before
    if a is None or b is None:
        raise RuntimeError("the recorder exited during the benchmark")
    return {
        "rate_hz": rate_hz,
        "cycles_per_s": round(rate_hz * seconds) / wall,
        "msgs_per_s": sent / wall,
        "sent": sent,
        "written": written,
        "lost": max(0, sent - written),
        "cpu_pct": procfs.cpu_pct(a, b, wall),
        "rss_mb": b.rss_mb,
    }


def run(
    seconds: float = 60.0,
    rate_hz: float = 200.0,
    multipliers: tuple[float, ...] = (2.0, 5.0, 10.0, 15.0),
    windows: int = 3,
    workdir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The benchmark; the JSON fields of its report. seconds of load in all, shared equally by the
    nominal windows (their median is quoted) and the faster levels."""
    window_s = seconds / (windows + len(multipliers))
    say = progress or (lambda _msg: None)
    tmp = Path(workdir or tempfile.mkdtemp(prefix="bench-record-"))
    quiet = {"logging": {"level": "warning", "format": "json"}}
    topo = Topology(tmp, ROBOT, sim_cfg=quiet)
    out: dict[str, Any] = {"transport": topo.transport, "nominal_rate_hz": rate_hz, "window_s": window_s}
    gen: Generator | None = None
    try:
        topo.start_sim()
        assert topo.bus is not None
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        gen = Generator(topo.bus, endpoint)
        mcap_path = tmp / "bench.mcap"
        where = ["--robot", ROBOT, "--connect", endpoint, "--can", topo.bus]
        rec = topo.spawn("record", [*YOUBOT_HIL, "record", *where, "-o", str(mcap_path), "--overwrite"])
        wait_until(lambda: gen is not None and gen.events.try_recv() is not None, 30.0, "the recorder")
        time.sleep(0.5)
        start = procfs.sample(rec.pid)
        time.sleep(2.0)
        idle_end = procfs.sample(rec.pid)
        assert start is not None and idle_end is not None
        out["rss_mb_start"] = start.rss_mb
        out["idle_cpu_pct"] = procfs.cpu_pct(start, idle_end, 2.0)
        say(f"recorder up, idle {out['idle_cpu_pct']:.1f} % CPU")
        nominal = [_measure(gen, rec.pid, rate_hz, window_s) for _ in range(windows)]
        say(f"nominal: {[round(w['cpu_pct'], 1) for w in nominal]} % CPU")
        levels = [{"multiplier": 1.0, **w} for w in nominal]
        for m in multipliers:
            levels.append({"multiplier": m, **_measure(gen, rec.pid, rate_hz * m, window_s)})
            say(f"x{m:g}: {levels[-1]['msgs_per_s']:.0f} msg/s, lost {levels[-1]['lost']}")
        end = procfs.sample(rec.pid)
        out["rss_mb_end"] = end.rss_mb if end is not None else None
        status = gen.recorder_status()
        code = rec.stop(30.0)
        out["recorder_exit"] = code
        with mcap_path.open("rb") as f:
            summary = make_reader(f).get_summary()
        stats = summary.statistics if summary is not None else None
        out["file_mb"] = mcap_path.stat().st_size / 2**20
        out["file_messages"] = stats.message_count if stats is not None else None
        out["status_messages"] = status.get("messages")
        out["can_lag_max_s"] = status.get("can_lag_max_s")
    finally:
        if gen is not None:
            gen.close()
        topo.stop_all()
    nominal_rate = statistics.median(w["msgs_per_s"] for w in nominal)
    lossless = [lv["msgs_per_s"] for lv in levels if lv["lost"] == 0]
    best = max(lossless, default=0.0)
    cpu = statistics.median(w["cpu_pct"] for w in nominal)
    out.update(
        levels=levels,
        nominal_msgs_per_s=nominal_rate,
        cpu_pct=cpu,
        cpu_pct_windows=[w["cpu_pct"] for w in nominal],
        rss_mb_nominal_windows=[w["rss_mb"] for w in nominal],
        msgs_per_s=best,
        ratio_to_nominal=best / nominal_rate if nominal_rate else 0.0,
        rss_growth_mb=(out["rss_mb_end"] or 0.0) - out["rss_mb_start"],
        file_matches_status=out["file_messages"] == out["status_messages"],
    )
    out.update(writer_cost())
    out["goals"] = {
        f"lossless at {GOAL_RATIO:g}x nominal": out["ratio_to_nominal"] >= GOAL_RATIO,
        f"cpu under {GOAL_CPU_PCT:g} % at nominal": cpu < GOAL_CPU_PCT,
        "no loss at nominal": all(w["lost"] == 0 for w in nominal),
        "file complete": out["recorder_exit"] == 0 and out["file_matches_status"],
    }
    out["pass"] = all(out["goals"].values())
    return out


def writer_cost(messages: int = 20_000, rounds: int = 5) -> dict[str, float]:
    """The recorder's McapWriter against mcap's own Writer, in this process, on the same CAN frames.

    CPU per message of ``add_message`` (chunked, LZ4, as the sink writes), the two alternated round by
    round; the median of the rounds, and ours over the library's.
    """
    frames = [
        can_frame_json(
            can.Message(timestamp=1e9 + i / 6000, arbitration_id=FRAME_IDS[i % len(FRAME_IDS)], data=bytes(8))
        )
        for i in range(messages)
    ]
    per: dict[str, list[float]] = {"ours": [], "library": []}
    for _ in range(rounds):
        for name, cls in (("ours", McapWriter), ("library", Writer)):
            w = cls(io.BytesIO(), chunk_size=CHUNK_BYTES, compression=CompressionType.LZ4)
            w.start(profile="", library="bench")
            cid = w.register_channel("/can", "json", w.register_schema("CanFrame", "jsonschema", b"{}"))
            t0 = time.thread_time_ns()
            for i, data in enumerate(frames):
                w.add_message(cid, i, data, i)
            per[name].append((time.thread_time_ns() - t0) / 1e3 / messages)
            w.finish()
    ours, library = statistics.median(per["ours"]), statistics.median(per["library"])
    return {"writer_us_per_msg": ours, "writer_library_us_per_msg": library, "writer_ratio": ours / library}
