"""``youbot-hil bench hostile``: a hostile sender at full speed against an active robot, against a quiet run.

Two runs of the whole stack (emulator, daemon, recorder) holding an active robot for the same
time, the second under the hostile sender's flood (every payload class and hypothesis-fuzzed
ones, no estop: the robot is to stay active). In both, a probe client asks for the status every
40-60 ms, and the timing floor (bench.floor) sleeps beside the daemon, to show what the platform
itself does to a periodic process under that load. The daemon and the emulator run SCHED_FIFO,
as the daemon is deployed and as drives are never starved; the sender runs niced, as on another
machine. Reported per run: processes alive, the largest motion of the end effector (nothing
accepted asks it to move: the flood's hold setpoints say stay), RSS growth of every process
(RssTrace: medians of quarters of the run, not point samples), status round trips in periods
(p50, p99), skipped periods, the floor's; and the ratio of the attack's skipped periods to the
quiet run's. Goal: 0 crashes, 0 mm of motion, every process's RSS growth < 10 MB, buffers
included, and none growing by 10 MB once its buffers have filled (the recorder's inbox and MCAP
chunk fill some seconds into the flood: growth from the second quarter of the run to the last), status p99
within 3 periods, skipped periods at most 2x the quiet run's (+ 2 for a run that skipped none).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import random
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from youbot_hil.bench.floor import Beside
from youbot_hil.evaluation.topology import YOUBOT_HIL, Topology, start_tracking
from youbot_hil.infra import procfs, realtime
from youbot_hil.infra.stats import percentiles
from youbot_hil.tools.client import ToolClient

SENDER = Path(__file__).with_name("hostile_sender.py")
RSS_EVERY_S = 0.5  #: how often every process's RSS is sampled during a run
MOTION_MM = 1.0  #: what the pose noise and the hold's own corrections reach; more is motion
RSS_MB = 10.0


def probe(endpoint: str, robot: str, seconds: float, out: Path) -> None:
    """A process of its own: status round trips (s), one every 50 ms on average, for seconds. It runs
    SCHED_FIFO below the daemon and the emulator, so it stands for an operator's station elsewhere
    rather than for one more process that the flood starves on this machine. The pause between
    queries is random (40-60 ms): the loop answers once per period, and a probe that asked every
    50 ms, 10 periods, would ask at the same phase each time, just after that cycle's answers went
    out, and measure a full period for every answer (p50 exactly 1.00 period in the quiet run)."""
    realtime.apply(True, 50, False, None)
    pause = random.Random(0)
    rtt: list[float] = []
    with ToolClient(robot, [endpoint], timeout_s=2.0) as tool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            t0 = time.monotonic()
            for reply in tool.session.get(tool.keys.status, timeout=2.0):
                if reply.ok is not None:
                    rtt.append(time.monotonic() - t0)
                    break
            time.sleep(pause.uniform(0.04, 0.06))
    out.write_text(json.dumps(rtt))


def one_run(seconds: float, attack: bool, workdir: Path) -> dict[str, Any]:
    """One run, quiet or under attack."""
    quiet = {"logging": {"level": "warning", "format": "json"}}
    # the daemon as deployed: its loop thread SCHED_FIFO (the unit grants it), so a flood it has to
    # route and parse competes with its Zenoh threads, not with its loop
    # and the emulator just below it: it stands for drives, which the host's load never starves
    sim = {"sched_fifo": True, **quiet}
    # and the nice values of the units in deploy/systemd: the recorder yields to the daemon's Zenoh threads
    daemon = {"loop": {"sched_fifo": True, "mlockall": True}, **quiet}
    topo = Topology(workdir, "hostile", None, daemon, sim, nice={"daemon": -5, "record": 5})
    period = 1.0 / 200.0
    out: dict[str, Any] = {"attack": attack, "seconds": seconds}
    try:
        topo.start_sim()
        topo.start_daemon()
        topo.start_recorder(workdir / "run.mcap")
        with ToolClient("hostile", [topo.z_daemon], timeout_s=5.0) as tool:
            start_tracking(tool)
            time.sleep(1.0)
            states = tool.session.declare_subscriber(tool.keys.state, zenoh.handlers.RingChannel(1 << 20))
            before = tool.status()
            procs = {p.name: p for p in topo.procs}
            rss = RssTrace({n: p.pid for n, p in procs.items()})
            floor = Beside(200.0, seconds, workdir / "floor.json", fifo=True)
            rtt_file = workdir / "rtt.json"
            prober = multiprocessing.get_context("spawn").Process(
                target=probe, args=(topo.z_daemon, "hostile", seconds + 1.0, rtt_file)
            )
            prober.start()
            sent: dict[str, Any] = {}
            sender: subprocess.Popen[bytes] | None = None
            result = workdir / "sender.json"
            if attack:
                schemas = workdir / "schemas.json"
                schemas.write_bytes(subprocess.run([*YOUBOT_HIL, "schema"], capture_output=True, check=True).stdout)
                argv = [sys.executable, str(SENDER), "--connect", topo.z_daemon, "--robot", "hostile"]
                # niced: the sender stands for another machine on the network, not for a process that
                # takes one of this machine's two cores from the robot's own
                args = ["--schemas", str(schemas), "--fuzz", "200", "--flood", str(seconds), "--out", str(result)]
                sender = subprocess.Popen(["nice", "-n", "19", *argv, *args])
            if sender is not None:
                sender.wait(seconds + 300)
                sent = json.loads(result.read_text())
            else:
                time.sleep(seconds)
            time.sleep(1.5)
            prober.join(30)
            rtt = json.loads(rtt_file.read_text())
            fl = floor.result()
            after = tool.status()
            rss.close()
            chis = []
            while (s := states.try_recv()) is not None:
                doc = json.loads(s.payload.to_bytes())
                if doc["lifecycle"] == "active":
                    chis.append(doc["chi"])
            states.undeclare()
        alive = {n: p.alive() for n, p in procs.items()}
    finally:
        topo.stop_all()
    rt = np.asarray(rtt) / period
    chi = np.asarray(chis)
    out.update(
        {
            "alive": alive,
            "crashes": sum(not a for a in alive.values()),
            "lifecycle_after": after["lifecycle"],
            "motion_mm": float(np.max(np.linalg.norm(chi - chi[0], axis=1)) * 1e3) if len(chi) else math.nan,
            "rss_growth_mb": rss.growth(0),
            "rss_growth_after_settling_mb": rss.growth(1),
            **percentiles(rt, "status_rtt", "_periods", with_max=False),
            "status_answers": len(rt),
            "skipped_periods": after["counters"]["skipped_periods"] - before["counters"]["skipped_periods"],
            "floor_skipped_periods": fl["skipped_periods"],
            "rejected": after["counters"]["rejected"] - before["counters"]["rejected"],
            "inbound_dropped": after["counters"]["inbound_dropped"] - before["counters"]["inbound_dropped"],
            "sent": sent.get("sent", 0),
        }
    )
    return out


def _own(run: dict[str, Any]) -> int:
    return max(0, int(run["skipped_periods"]) - int(run["floor_skipped_periods"]))


class RssTrace:
    """Every process's RSS, sampled by a thread through the run.

    Point samples do not measure growth here: under the flood the recorder's RSS swings by +-6 MB
    from one second to the next (its inbox, the MCAP chunk being filled, Zenoh's buffers), and
    its buffers fill some seconds into the attack, when the sender's flood phase starts. So a
    level is the median of a quarter of the run: growth is the last quarter's against the first
    sample (everything) or against the second quarter (once the buffers have filled: a leak).
    """

    def __init__(self, pids: dict[str, int]) -> None:
        self._pids = pids
        self.samples: dict[str, list[float]] = {n: [] for n in pids}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rss", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            for name, pid in self._pids.items():
                s = procfs.sample(pid)
                if s is not None:
                    self.samples[name].append(s.rss_mb)
            if self._stop.wait(RSS_EVERY_S):
                return

    def close(self) -> None:
        """Stop sampling."""
        self._stop.set()
        self._thread.join()

    def growth(self, since_quarter: int) -> dict[str, float | None]:
        """Per process: the last quarter's median RSS less the first sample (0) or the second
        quarter's median (1), in MB; None for a process that was gone."""
        out: dict[str, float | None] = {}
        for name, v in self.samples.items():
            q = len(v) // 4
            if q < 2:
                out[name] = None
                continue
            base = v[0] if since_quarter == 0 else statistics.median(v[q : 2 * q])
            out[name] = statistics.median(v[-q:]) - base
        return out


def run(seconds: float = 60.0, workdir: Path | None = None) -> dict[str, Any]:
    """The quiet run, then the attacked one; the goals."""
    root = Path(workdir or tempfile.mkdtemp(prefix="bench-hostile-"))
    quiet = one_run(seconds, False, root / "quiet")
    attacked = one_run(seconds, True, root / "attack")
    growth = list(attacked["rss_growth_mb"].values())  # None: a process gone before its trace was long enough
    settled = list(attacked["rss_growth_after_settling_mb"].values())
    goals = {
        "no process crashed": attacked["crashes"] == 0 and attacked["lifecycle_after"] == "active",
        f"motion under {MOTION_MM:g} mm": attacked["motion_mm"] < MOTION_MM,
        # every process, buffers included (the goal), and once they are full (a leak)
        f"every process's RSS growth under {RSS_MB:g} MB": all(g is not None and g < RSS_MB for g in growth),
        f"no process grows by {RSS_MB:g} MB once its buffers are full": all(
            g is not None and g < RSS_MB for g in settled
        ),
        "status p99 within 3 periods": attacked["status_rtt_p99_periods"] <= 3.0,
        # the daemon's own share: periods it skipped beyond those the floor beside it skipped
        "skipped periods at most 2x the quiet run": _own(attacked) <= 2 * _own(quiet) + 2,
    }
    return {
        "benchmark": "hostile",
        "seconds": seconds,
        "quiet": quiet,
        "attack": attacked,
        "skipped_ratio": attacked["skipped_periods"] / max(quiet["skipped_periods"], 1),
        "goals": goals,
        "pass": all(goals.values()),
    }
