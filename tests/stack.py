"""The real process topology for tests: firmware-sim and youbot-hil run as separate processes.

A Stack writes configs with free loopback ports, starts the emulator (serving the socketcand
hub, or attached to vcan0) and the daemon, and gives the test a Zenoh peer session connected
to both, a bus observer (one more client on the bus that timestamps every frame), and helpers
to send commands, inject faults and wait for events. Every process it started is stopped by
its pid at the end. Supervision limits are sized for VMs that stall for tens of ms (>= 300 ms).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import zenoh

from youbot_hil.hardware.bus import open_bus
from youbot_hil.transport.keys import Keys

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def free_port() -> int:
    """A TCP port on 127.0.0.1 nobody listens on (bound and released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(pred: Callable[[], Any], timeout: float, what: str, step: float = 0.02) -> Any:
    """Poll pred until truthy; AssertionError naming what did not happen."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def toml(doc: dict[str, Any]) -> str:
    """A minimal TOML writer for the flat two-level configs the tests need."""

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {val(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {val(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """a updated by b, one level deep per section."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in a.items()}
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k].update(v)
        else:
            out[k] = v
    return out


@dataclass
class Proc:
    """A process this test started."""

    name: str
    popen: subprocess.Popen[bytes]
    log: Path

    def alive(self) -> bool:
        return self.popen.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.popen.pid, sig)

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL if it does not exit; the exit code."""
        if self.alive():
            self.signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        return self.popen.returncode

    def text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


@dataclass
class Frame:
    """A frame the observer saw, with the observer's monotonic receive time."""

    t: float
    id: int
    data: bytes


class BusObserver:
    """One more participant on the bus, recording every frame with its receive time."""

    def __init__(self, spec: str) -> None:
        self.bus = open_bus(spec)
        self.frames: list[Frame] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="bus-observer", daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.bus.recv(0.05)
            except (can.CanError, OSError):
                return
            if m is not None:
                self.frames.append(Frame(time.monotonic(), m.arbitration_id, bytes(m.data)))

    def since(self, t: float) -> list[Frame]:
        return [f for f in list(self.frames) if f.t >= t]

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        self.bus.shutdown()


@dataclass
class Stack:
    """Emulator + daemon + a Zenoh session + a bus observer."""

    tmp: Path
    robot: str = "r1"
    bus: str | None = None  # None: the socketcand hub on a free port
    daemon_cfg: dict[str, Any] = field(default_factory=dict)
    sim_cfg: dict[str, Any] = field(default_factory=dict)
    procs: list[Proc] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.keys = Keys(self.robot)
        self.bus = self.bus or f"socketcand://127.0.0.1:{free_port()}"
        self.z_daemon = f"tcp/127.0.0.1:{free_port()}"
        self.z_sim = f"tcp/127.0.0.1:{free_port()}"
        self.daemon: Proc | None = None
        self.sim: Proc | None = None
        self.session: zenoh.Session | None = None
        self.observer: BusObserver | None = None
        self._subs: dict[str, Any] = {}
        self.received: dict[str, list[dict[str, Any]]] = {}

    # ------------------------------------------------------------------ configs

    def daemon_config(self) -> Path:
        base = {
            "robot": self.robot,
            "loop": {"sched_fifo": False, "mlockall": False},
            "can": {"bus": self.bus},
            "canopen": {"node_heartbeat_timeout_ms": 400, "drive_master_timeout_ms": 400},
            "supervision": {"pose_hold_s": 0.05, "pose_fault_s": 0.5},
            "zenoh": {"listen": [self.z_daemon], "connect": [self.z_sim]},
            "logging": {"format": "json", "level": "info"},
        }
        p = self.tmp / f"daemon-{len(self.procs)}.toml"
        p.write_text(toml(merge(base, self.daemon_cfg)))
        return p

    def sim_config(self) -> Path:
        base = {
            "robot": self.robot,
            "can": {"bus": self.bus},
            "zenoh": {"listen": [self.z_sim]},
            "logging": {"format": "json"},
        }
        p = self.tmp / f"sim-{len(self.procs)}.toml"
        p.write_text(toml(merge(base, self.sim_cfg)))
        return p

    # ------------------------------------------------------------------ processes

    def _spawn(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Proc:
        log = self.tmp / f"{name}-{len(self.procs)}.log"
        fh = log.open("wb")
        e = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        popen = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=e, cwd=REPO)
        fh.close()
        proc = Proc(name, popen, log)
        self.procs.append(proc)
        return proc

    def start_sim(self) -> Proc:
        self.sim = self._spawn("sim", [str(BIN / "firmware-sim"), "--config", str(self.sim_config())])
        if self.bus and self.bus.startswith("socketcand://"):
            host, port = self.bus.removeprefix("socketcand://").rsplit(":", 1)

            def listening() -> bool:
                try:
                    with socket.create_connection((host, int(port)), timeout=0.2):
                        return True
                except OSError:
                    return False

            wait_until(listening, 20, f"the emulator's hub on {self.bus}\n{self.sim.text()}")
        return self.sim

    def start_daemon(self, env: dict[str, str] | None = None) -> Proc:
        self.daemon = self._spawn(
            "daemon", [str(BIN / "youbot-hil"), "run", "--config", str(self.daemon_config())], env
        )
        return self.daemon

    def up(self, observe: bool = True) -> Stack:
        """Start everything and wait for the daemon to be inactive."""
        self.start_sim()
        self.connect()
        if observe:
            self.observer = BusObserver(self.bus or "")
        self.start_daemon()
        self.wait_lifecycle("inactive", 30)
        return self

    def connect(self) -> None:
        cfg = {
            "mode": "peer",
            "scouting": {"multicast": {"enabled": False}, "delay": 0},
            "listen": {"endpoints": []},
            "connect": {"endpoints": [self.z_daemon, self.z_sim]},
        }
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
        for key in ("event", "telemetry/state", "telemetry/timing", "telemetry/estimator", "sim/event", "sim/truth"):
            self._subs[key] = self.session.declare_subscriber(
                f"{self.keys.root}/{key}", zenoh.handlers.RingChannel(200_000)
            )
            self.received[key] = []

    def close(self) -> None:
        if self.observer is not None:
            self.observer.close()
        for p in reversed(self.procs):
            p.stop()
        if self.session is not None:
            for s in self._subs.values():
                s.undeclare()
            self.session.close()

    # ------------------------------------------------------------------ Zenoh helpers

    def drain(self) -> None:
        for key, sub in self._subs.items():
            while (s := sub.try_recv()) is not None:
                self.received[key].append(json.loads(s.payload.to_bytes()))

    def events(self, since_seq: int = 0) -> list[dict[str, Any]]:
        self.drain()
        return [e for e in self.received["event"] if e["seq"] > since_seq]

    def last_state(self) -> dict[str, Any] | None:
        self.drain()
        st = self.received["telemetry/state"]
        return st[-1] if st else None

    def states_since(self, t: float) -> list[dict[str, Any]]:
        """State telemetry of cycles at or after monotonic time t (same clock: same machine)."""
        self.drain()
        return [s for s in self.received["telemetry/state"] if s["t"] >= t]

    def wait_lifecycle(self, state: str, timeout: float) -> dict[str, Any]:
        def reached() -> dict[str, Any] | None:
            s = self.last_state()
            return s if s is not None and s["lifecycle"] == state else None

        daemon_log = self.daemon.text if self.daemon else (lambda: "")
        try:
            return wait_until(reached, timeout, f"lifecycle {state}")  # type: ignore[no-any-return]
        except AssertionError as err:
            raise AssertionError(f"{err}\n--- daemon log ---\n{daemon_log()[-4000:]}") from None

    def event_seq(self) -> int:
        """The daemon's event sequence number seen last (wait_event(after=...) looks past it)."""
        ev = [e["seq"] for e in self.events() if e.get("source", "daemon") == "daemon"]
        return max(ev, default=0)

    def wait_event(
        self, pred: Callable[[dict[str, Any]], bool], timeout: float, what: str, after: int = 0
    ) -> dict[str, Any]:
        def found() -> dict[str, Any] | None:
            return next((e for e in self.events(after) if pred(e)), None)

        return wait_until(found, timeout, what)  # type: ignore[no-any-return]

    def put(self, suffix: str, payload: bytes | str | dict[str, Any]) -> float:
        """Put on youbot/<robot>/<suffix>; returns the monotonic time of the put."""
        assert self.session is not None
        if isinstance(payload, dict):
            payload = json.dumps(payload)
        t = time.monotonic()
        self.session.put(f"{self.keys.root}/{suffix}", payload)
        return t

    def cmd(self, command: str, **kw: Any) -> float:
        return self.put("cmd", {"command": command, **kw})

    def inject(self, fault: str, **kw: Any) -> float:
        return self.put("sim/fault", {"fault": fault, **kw})

    def status(self, timeout: float = 3.0) -> dict[str, Any]:
        assert self.session is not None
        for reply in self.session.get(self.keys.status, timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())  # type: ignore[no-any-return]
        raise AssertionError("no status reply")

    def activate_and_track(self, timeout: float = 20.0) -> None:
        """activate, then wait for the probe to finish (phase tracking)."""
        self.cmd("activate")
        self.wait_lifecycle("active", 5)

        def tracking() -> bool:
            s = self.last_state()
            return s is not None and s["phase"] == "tracking"

        wait_until(tracking, timeout, "phase tracking after the probe")
