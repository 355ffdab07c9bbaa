"""``youbot-hil demo``: the embedded default, the whole system on this machine."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _demo(a: argparse.Namespace) -> int:
    from youbot_hil.evaluation.demo_run import demo
    from youbot_hil.tools.client import ToolError

    if not (a.duration > 0 and a.laps > 0):
        print(f"youbot-hil demo: --duration {a.duration:g} and --laps {a.laps:g} must be > 0", file=sys.stderr)
        return 2
    try:
        summary = demo(Path(a.out), duration=a.duration, laps=a.laps, progress=not a.json)
    except KeyboardInterrupt:
        print("demo interrupted: every process it started was stopped", file=sys.stderr)
        return 130
    except (RuntimeError, TimeoutError, ToolError) as err:
        print(f"youbot-hil demo: {err}", file=sys.stderr)
        return 1
    if a.json:
        print(json.dumps(summary))
    else:
        from youbot_hil.cli.report import print_table

        print_table("youbot-hil demo: the paper's circle over the bus (metrics over the last lap)", summary)
    return 0


def register(sub: Any) -> None:
    """Add demo."""
    d = sub.add_parser("demo", help="emulator + daemon + recorder on this machine, running the paper's circle")
    d.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    d.add_argument("--out", default="runs", help="where runs/<time>/ goes")
    d.add_argument("--duration", type=float, default=40.0, help="seconds for all laps")
    d.add_argument("--laps", type=float, default=2.0)
    d.set_defaults(func=_demo)
