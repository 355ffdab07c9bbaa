"""The real process topology for tests: firmware-sim and youbot-hil run as separate processes.

A Stack writes configs with free loopback ports, starts the emulator (serving the socketcand
hub, or attached to vcan0) and the daemon, and gives the test a Zenoh peer session connected
to both, a bus observer (one more client on the bus that timestamps every frame), and helpers
to send commands, inject faults and wait for events. Every process it started is stopped by
its pid at the end. Supervision limits are sized for VMs that stall for tens of ms (>= 300 ms).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from youbot_hil.bench.bus_observer import BusObserver, Frame
from youbot_hil.evaluation.topology import Proc, Topology, wait_until
from youbot_hil.protocol.keys import Keys

__all__ = ["BIN", "Frame", "Proc", "Stack", "wait_until"]

BIN = Path(sys.executable).parent  #: the venv's scripts, as a user runs them


#: supervision limits for VMs that stall for tens of ms (>= 300 ms), real-time off (2 shared cores)
TEST_DAEMON = {
    "loop": {"sched_fifo": False, "mlockall": False},
    "canopen": {"node_heartbeat_timeout_ms": 400, "drive_master_timeout_ms": 400},
    "supervision": {"pose_hold_s": 0.05, "pose_fault_s": 0.5},
}


@dataclass
class Stack:
    """A Topology plus what tests need: a Zenoh peer, a bus observer, event and telemetry waits."""

    tmp: Path
    robot: str = "r1"
    bus: str | None = None
    daemon_cfg: dict[str, Any] = field(default_factory=dict)
    sim_cfg: dict[str, Any] = field(default_factory=dict)
    router: str | None = None  # every process a client of this router (with these credentials)
    user: str | None = None
    password_file: Path | None = None
    login: tuple[str, Path] | None = None  # the test session's user and password file at the router

    def __post_init__(self) -> None:
        from youbot_hil.evaluation.topology import merge

        self.topo = Topology(
            self.tmp,
            self.robot,
            self.bus,
            merge(TEST_DAEMON, self.daemon_cfg),
            self.sim_cfg,
            router=self.router,
            user=self.user,
            password_file=self.password_file,
        )
        self.bus = self.topo.bus
        self.keys = Keys(self.robot)
        self.z_daemon, self.z_sim = self.topo.z_daemon, self.topo.z_sim
        self.session: zenoh.Session | None = None
        self.observer: BusObserver | None = None
        self._subs: dict[str, Any] = {}
        self.received: dict[str, list[dict[str, Any]]] = {}

    @property
    def daemon(self) -> Proc | None:
        return self.topo.daemon

    @property
    def sim(self) -> Proc | None:
        return self.topo.sim

    def start_sim(self, timeout: float = 30.0) -> Proc:
        return self.topo.start_sim(timeout)

    def start_daemon(self, env: dict[str, str] | None = None, timeout: float = 30.0) -> Proc:
        return self.topo.start_daemon(env, timeout)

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
        if self.router is None:
            cfg: dict[str, Any] = {
                "mode": "peer",
                "scouting": {"multicast": {"enabled": False}, "delay": 0},
                "listen": {"endpoints": []},
                "connect": {"endpoints": [self.z_daemon, self.z_sim]},
            }
            self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
        else:
            from youbot_hil.infra.zenoh_session import open_session, tool_config

            user, pw = self.login or (None, None)
            self.session = open_session(tool_config([self.router], user=user, password_file=pw), listen=False)
        for key in ("event", "telemetry/state", "telemetry/timing", "telemetry/estimator", "sim/event", "sim/truth"):
            self._subs[key] = self.session.declare_subscriber(
                f"{self.keys.root}/{key}", zenoh.handlers.RingChannel(200_000)
            )
            self.received[key] = []

    def close(self) -> None:
        if self.observer is not None:
            self.observer.close()
        self.topo.stop_all()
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
        except TimeoutError as err:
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

    def status_or_none(self, timeout: float = 3.0) -> dict[str, Any] | None:
        """The status, or None while no daemon answers (for waiting loops)."""
        try:
            return self.status(timeout)
        except AssertionError:
            return None

    def activate_and_track(self, timeout: float = 20.0) -> None:
        """activate, then wait for the probe to finish (phase tracking) in a cycle after the activate.

        Only states of cycles after the put count: a test process that lags behind the telemetry
        (a VM) may still be reading the states of an activation before this one.
        """
        t0 = self.cmd("activate")

        def tracking() -> bool:
            return any(s["lifecycle"] == "active" and s["phase"] == "tracking" for s in self.states_since(t0))

        wait_until(tracking, timeout, "phase tracking after the probe")
