"""The system's processes on one machine: emulator, daemon, recorder, started and stopped.

The demo, the benchmarks and the test suite all need the real topology: separate processes
talking over a CAN bus (the emulator's socketcand hub on a free loopback port, or a SocketCAN
interface such as vcan0) and Zenoh on loopback. Topology writes each process's TOML config,
starts it (``firmware-sim``, ``youbot-hil run``, ``youbot-hil record``), waits until it is up,
and stops every process it started, by pid. It starts the emulator as a command, never
imports it: the controller stays model-free.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from youbot_hil.infra.canbus import parse_bus_spec

if TYPE_CHECKING:
    from youbot_hil.tools.client import ToolClient

#: the commands, as this interpreter runs them: wherever pip put the scripts (a venv, --user, a
#: system prefix), ``python -m`` finds the same installation
YOUBOT_HIL = [sys.executable, "-m", "youbot_hil.cli.main"]
FIRMWARE_SIM = [sys.executable, "-m", "firmware_sim.cli"]
#: an endpoint's connect retries (zenoh's default waits 1 s, doubling to 4 s, which misses a bring-up)
RETRY_FAST = "retry_period_init_ms=50;retry_period_max_ms=100;retry_period_increase_factor=1"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on (bound and released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(pred: Callable[[], Any], timeout: float, what: str, step: float = 0.02) -> Any:
    """Poll pred until truthy; TimeoutError naming what did not happen."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")


def to_toml(doc: dict[str, Any]) -> str:
    """TOML for the two-level (top keys, then [section] tables) configs of this project."""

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


def vcan_available(name: str = "vcan0") -> bool:
    """A SocketCAN interface of that name exists and is up (the kernel has CAN)."""
    try:
        state = Path(f"/sys/class/net/{name}/operstate").read_text().strip()
    except OSError:
        return False
    return state in ("up", "unknown")


@dataclass
class Proc:
    """A process the topology started."""

    name: str
    popen: subprocess.Popen[bytes]
    log: Path

    @property
    def pid(self) -> int:
        """Its process id."""
        return self.popen.pid

    def alive(self) -> bool:
        """Still running."""
        return self.popen.poll() is None

    def signal(self, sig: int) -> None:
        """Send sig if it is still running."""
        if self.alive():
            os.kill(self.popen.pid, sig)

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL if it does not exit in time; its exit code."""
        if self.alive():
            self.signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        return self.popen.returncode

    def text(self) -> str:
        """What it wrote to stdout and stderr so far."""
        return self.log.read_text(errors="replace") if self.log.exists() else ""


@dataclass
class Topology:
    """Emulator + daemon (+ recorder) of one robot; configs and logs go to workdir."""

    workdir: Path
    robot: str = "youbot1"
    bus: str | None = None  # None: the emulator's socketcand hub on a free loopback port
    daemon_cfg: dict[str, Any] = field(default_factory=dict)
    sim_cfg: dict[str, Any] = field(default_factory=dict)
    procs: list[Proc] = field(default_factory=list)
    #: every process a client of this Zenoh router (the deployed layout), logging in with these
    router: str | None = None
    user: str | None = None
    password_file: Path | None = None
    #: nice values by process name ("sim", "daemon", "record"), as a deployment's units set them
    nice: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.workdir = self.workdir.resolve()
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.bus = self.bus or f"socketcand://127.0.0.1:{free_port()}"
        self.z_daemon = f"tcp/127.0.0.1:{free_port()}"
        self.z_sim = f"tcp/127.0.0.1:{free_port()}"
        self.daemon: Proc | None = None
        self.sim: Proc | None = None
        self.recorder: Proc | None = None

    @property
    def transport(self) -> str:
        """What carries the CAN frames, for reports."""
        assert self.bus is not None
        return "socketcand hub (loopback TCP)" if self.bus.startswith("socketcand://") else self.bus

    # ------------------------------------------------------------------ configs

    def daemon_config(self) -> Path:
        """Write the daemon's config: loopback Zenoh, connected to the emulator's session."""
        base = {
            "robot": self.robot,
            "can": {"bus": self.bus},
            "zenoh": self._zenoh([self.z_daemon], [self.z_sim]),
            "logging": {"format": "json", "level": "info"},
        }
        p = self.workdir / f"daemon-{len(self.procs)}.toml"
        p.write_text(to_toml(merge(base, self.daemon_cfg)))
        return p

    def sim_config(self) -> Path:
        """Write the emulator's config."""
        base = {
            "robot": self.robot,
            "can": {"bus": self.bus},
            "zenoh": self._zenoh([self.z_sim], []),
            "logging": {"format": "json"},
        }
        p = self.workdir / f"sim-{len(self.procs)}.toml"
        p.write_text(to_toml(merge(base, self.sim_cfg)))
        return p

    def _zenoh(self, listen: list[str], connect: list[str]) -> dict[str, Any]:
        """A process's [zenoh] section: peers on loopback, or clients of the router."""
        if self.router is None:
            return {"listen": listen, "connect": connect}
        z: dict[str, Any] = {"mode": "client", "listen": [], "connect": [self.router]}
        if self.user is not None:
            z.update(user=self.user, password_file=str(self.password_file))
        return z

    # ------------------------------------------------------------------ processes

    def spawn(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Proc:
        """Start a process with its output in workdir/NAME-N.log."""
        log = self.workdir / f"{name}-{len(self.procs)}.log"
        if name in self.nice:  # every thread inherits it, also those that the libraries start
            argv = ["nice", "-n", str(self.nice[name]), *argv]
        with log.open("wb") as fh:
            popen = subprocess.Popen(
                argv,
                stdout=fh,
                stderr=subprocess.STDOUT,
                cwd=None,  # the caller's folder: every path handed to a process is absolute
                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            )
        proc = Proc(name, popen, log)
        self.procs.append(proc)
        return proc

    def start_sim(self, timeout: float = 30.0) -> Proc:
        """Start the emulator; with the hub, wait until it accepts connections."""
        self.sim = self.spawn("sim", [*FIRMWARE_SIM, "--config", str(self.sim_config())])
        assert self.bus is not None
        spec = parse_bus_spec(self.bus)
        if spec.kind == "socketcand":

            def listening() -> bool:
                if not self.sim or not self.sim.alive():
                    raise RuntimeError(f"firmware-sim exited:\n{self.sim.text() if self.sim else ''}")
                try:
                    with socket.create_connection((spec.host, spec.port), timeout=0.2):
                        return True
                except OSError:
                    return False

            wait_until(listening, timeout, f"the emulator's hub on {self.bus}")
        else:
            wait_until(lambda: '"serving"' in self.sim.text() if self.sim else False, timeout, "the emulator")
        return self.sim

    def start_daemon(self, env: dict[str, str] | None = None, timeout: float = 30.0) -> Proc:
        """Start the controller daemon; wait until its Zenoh session is up."""
        self.daemon = daemon = self.spawn("daemon", [*YOUBOT_HIL, "run", "--config", str(self.daemon_config())], env)
        host, port = self.z_daemon.removeprefix("tcp/").rsplit(":", 1)

        def up() -> bool:
            if not daemon.alive():
                raise RuntimeError(f"youbot-hil run exited:\n{daemon.text()}")
            if self.router is not None:  # it listens nowhere: its session is open once it says so
                return '"daemon starting"' in daemon.text()
            try:
                with socket.create_connection((host, int(port)), timeout=0.2):
                    return True
            except OSError:
                return False

        wait_until(up, timeout, f"the daemon's Zenoh session ({self.router or self.z_daemon})")
        return daemon

    def start_recorder(self, out: Path, extra: list[str] | None = None) -> Proc:
        """Start the recorder on this robot's keys and bus, writing into out."""
        assert self.bus is not None
        self.recorder = self.spawn(
            "record",
            [
                *YOUBOT_HIL,
                "record",
                "--robot",
                self.robot,
                "--connect",
                # the daemon's endpoint is retried every 50 ms: the recorder may start before the daemon
                *([self.router] if self.router else [f"{self.z_daemon}#{RETRY_FAST}", self.z_sim]),
                "--can",
                self.bus,
                "-o",
                str(out),
                *(extra or []),
            ],
        )
        return self.recorder

    def wait_recorder(self, timeout: float = 30.0, topic: str | None = None) -> dict[str, Any]:
        """Wait until the recorder answers its status (it has subscribed to the robot's keys and opened
        the bus), and, with topic, until it has recorded a message on that topic; its status.

        Asked through the emulator's session, which is up before the daemon's (so the recorder can be
        started first), or through the router.
        """
        from youbot_hil.tools.client import ToolClient

        rec = self.recorder
        assert rec is not None, "start_recorder first"
        login = (self.user, self.password_file) if self.router else (None, None)
        with ToolClient(self.robot, [self.router or self.z_sim], 1.0, *login) as tool:

            def ready() -> dict[str, Any] | None:
                if not rec.alive():
                    raise RuntimeError(f"youbot-hil record exited:\n{rec.text()}")
                st = tool.recorder_status()
                return st if st is not None and (topic is None or st["by_topic"].get(topic, 0) > 0) else None

            status: dict[str, Any] = wait_until(ready, timeout, f"the recorder ({topic or 'subscribed'})", step=0.05)
            return status

    def stop_all(self) -> None:
        """Stop every process started here, last first (recorder after the daemon: it records the end)."""
        order = [p for p in reversed(self.procs) if p.name != "record"] + [p for p in self.procs if p.name == "record"]
        for p in order:
            p.stop()


def start_tracking(tool: ToolClient, setpoint: dict[str, Any] | None = None, timeout: float = 60.0) -> None:
    """The benches' start: the daemon inactive, activate, the setpoint if any, then the probe done."""
    wait_until(lambda: tool.status_field("lifecycle") == "inactive", timeout, "the daemon inactive")
    tool.command("activate")
    if setpoint is not None:
        tool.setpoint(setpoint)
    wait_until(lambda: tool.status_field("phase") == "tracking", timeout, "tracking")
