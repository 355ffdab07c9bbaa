"""The architecture's promises, checked on running code rather than on import statements alone.

- The offline figures come from the daemon's own cycle: the offline runner drives
  ``ControlLoop`` (every cycle of it), and what only the loop does (supervision, lifecycle,
  events) happens offline as it does over the bus.
- The daemon's process, started as a user starts it, never loads the viewer's and the
  harness's libraries (matplotlib, rich, foxglove-sdk): they are an extra it does not need.
  One exception, not ours: structlog imports rich by itself where rich is installed (for
  tracebacks on a terminal); with the base install it is not there at all.
"""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path
from typing import Any

import pytest

from firmware_sim.evaluation.offline import OfflineSpec, run_offline
from tests.stack import Stack
from youbot_hil.control.trajectory import Circle
from youbot_hil.hardware.interface import Feedback
from youbot_hil.manager.loop import ControlLoop

SHORT = Circle(radius=0.3, height=0.55, laps=0.25, duration=4.0)


def test_the_offline_runner_runs_the_daemons_cycle(monkeypatch: pytest.MonkeyPatch) -> None:
    cycles: list[int] = []
    cycle = ControlLoop._cycle

    def counted(self: ControlLoop, *args: Any) -> None:
        cycles.append(self.k)
        cycle(self, *args)

    monkeypatch.setattr(ControlLoop, "_cycle", counted)
    report = run_offline(OfflineSpec(circle=SHORT))
    assert report.faults == []
    assert len(cycles) == report.steps > 800  # bring-up, probe, approach, a quarter lap at 200 Hz
    assert report.metrics.rms_error_mm < 10.0


def test_offline_the_supervisor_holds_then_faults_on_a_stale_pose(monkeypatch: pytest.MonkeyPatch) -> None:
    """The stale-pose rule lives in the loop's supervisor only: offline it acts as over the bus."""
    from firmware_sim.evaluation import sim_hardware

    read = sim_hardware.SimulatedYoubot.read
    stale_after = {"cycles": 1200}  # well into tracking

    def read_then_go_stale(self: sim_hardware.SimulatedYoubot, deadline: float) -> Feedback:
        fb = read(self, deadline)
        stale_after["cycles"] -= 1
        if stale_after["cycles"] < 0:
            fb.pose_fresh = False
        return fb

    monkeypatch.setattr(sim_hardware.SimulatedYoubot, "read", read_then_go_stale)
    report = run_offline(OfflineSpec(circle=Circle(radius=0.3, height=0.55, laps=1.0, duration=20.0)))
    assert len(report.faults) == 1 and report.faults[0].startswith("pose stale or missing for 5"), report.faults
    hold = report.history.omega[-3:]  # the last cycles before the fault: held, zero velocity
    assert (hold == 0.0).all()


#: run as the daemon's main: records every import statement of the extras' packages, and who ran it
# (builtins.__import__ sees each statement, also of a module already loaded), then runs the CLI
IMPORT_WATCH = """
import atexit, builtins, json, runpy, sys
seen = set()
real = builtins.__import__
def watch(name, globals=None, locals=None, fromlist=(), level=0):
    if level == 0 and name.split(".")[0] in ("matplotlib", "rich", "foxglove", "youbot_hil"):
        seen.add(((globals or {}).get("__name__", "?"), name))
    return real(name, globals, locals, fromlist, level)
builtins.__import__ = watch
out = sys.argv.pop(1)
atexit.register(lambda: open(out, "w").write(json.dumps(sorted(seen))))
sys.argv[0] = "youbot-hil"
runpy.run_module("youbot_hil.cli.main", run_name="__main__", alter_sys=True)
"""


def test_the_daemon_process_never_imports_matplotlib_rich_or_foxglove(tmp_path: Path) -> None:
    stack = Stack(tmp_path)
    seen_file = tmp_path / "imports.json"
    try:
        stack.start_sim()
        daemon = stack.topo.spawn(
            "daemon",
            [sys.executable, "-c", IMPORT_WATCH, str(seen_file), "run", "--config", str(stack.topo.daemon_config())],
        )
        stack.topo.daemon = daemon
        stack.connect()
        stack.wait_lifecycle("inactive", 30)
        stack.activate_and_track()
        daemon.signal(signal.SIGTERM)
        assert daemon.popen.wait(10) == 0
    finally:
        stack.close()
    seen = [tuple(x) for x in json.loads(seen_file.read_text())]
    assert ("youbot_hil.manager.loop", "youbot_hil.manager.status") in seen  # the watch saw the daemon's imports
    extra = ("matplotlib", "rich", "foxglove")
    by_others = [(who, name) for who, name in seen if name.startswith(extra) and not who.startswith(extra)]
    assert by_others, "the watch saw no import of rich at all: is rich installed (the tools extra)?"
    assert all(who.startswith("structlog") and name.startswith("rich") for who, name in by_others), by_others
