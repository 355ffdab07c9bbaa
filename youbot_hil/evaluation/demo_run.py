"""``youbot-hil demo``: the whole system on this machine, running the paper's circle.

It starts the emulator, the recorder and the daemon as separate processes (on vcan0 when the
kernel has it, else on the emulator's socketcand hub on loopback), the recorder before the daemon,
so that the recording holds the bring-up, the states before ``activate`` and the command itself;
waits until the recorder has recorded the daemon, activates the robot, sends
the paper's circle (eq. 32) with a progress bar, and prints a summary: RMS and max error over
the second lap, cycles, overruns, jitter, bus load, transport. It leaves the recording and a
figure like the paper's Fig. 4 in runs/<time>/, and stops every process it started, also on
Ctrl-C. Errors and the figure come from the recording itself, so a broken recording shows.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from youbot_hil.evaluation.circle_run import CircleRun, run
from youbot_hil.evaluation.topology import vcan_available


def demo(out_root: Path, duration: float = 40.0, laps: float = 2.0, progress: bool = True) -> dict[str, Any]:
    """Run the demo; the summary (also written to runs/<time>/summary.json)."""
    from rich.progress import Progress

    from youbot_hil.evaluation.fig4 import plot_fig4
    from youbot_hil.evaluation.history import history_from_mcap

    run_dir = out_root.resolve() / datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")  # the summary's paths absolute
    spec = CircleRun(run_dir, laps=laps, duration=duration, bus="socketcan:vcan0" if vcan_available() else None)
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("bring-up and probe", total=duration)

        def step(what: str, t: float) -> None:
            lap = min(laps, 1 + t // (duration / laps))
            bar.update(task, completed=t, description="approach" if what == "approach" else f"circle, lap {lap:.0f}")

        summary = run(spec, step)
    summary["run_dir"] = str(run_dir)
    figure = plot_fig4(
        history_from_mcap(Path(summary["recording"])),
        run_dir / "fig4.png",
        title="youbot-hil demo: STKF + FREN-SMC on the paper's circle, over CAN",
    )
    summary["figure"] = str(figure)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
