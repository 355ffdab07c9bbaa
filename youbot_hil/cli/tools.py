"""Operator tools over Zenoh: setpoint, cmd, status, watch, fleet.

Each connects as a Zenoh client, acts, and exits 0 on success, 1 when the daemon refused,
rejected or did not answer within the timeout, or the router refused the login or the permission
(with the reason), 2 on bad usage: endpoints, login files and setpoints are checked before anything
is sent, against the same models the daemon uses.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, get_args

from youbot_hil.protocol.messages import CommandName, ControllerChoice


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="youbot1", help="robot name (youbot/<robot>)")
    p.add_argument("--connect", action="append", default=None, help="Zenoh endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for an answer")
    p.add_argument("--user", default=None, help="Zenoh user (usrpwd authentication)")
    p.add_argument("--password-file", type=Path, default=None)


def _runs(p: argparse.ArgumentParser, fn: Callable[[argparse.Namespace], int]) -> None:
    """p, with the options every tool takes, runs fn (through _guard)."""
    _common(p)
    p.set_defaults(func=lambda a: _guard(fn, a))


def _client(a: argparse.Namespace) -> Any:
    from youbot_hil.tools.client import ToolClient

    return ToolClient(a.robot, a.connect, a.timeout, a.user, a.password_file)


def _report(answer: Any) -> int:
    if answer.accepted:
        print(f"ok: {answer.message}")
        return 0
    print(f"refused: {answer.message}: {answer.reason}", file=sys.stderr)
    return 1


class UsageError(Exception):
    """A mistake in the command line, found before anything is sent: exit 2."""


def _check_usage(a: argparse.Namespace) -> None:
    """What can be checked without the network: the endpoints, the login, the timeout."""
    from youbot_hil.infra.zenoh_session import check_endpoint

    for ep in a.connect or []:
        try:
            check_endpoint(ep)
        except ValueError as err:
            raise UsageError(f"--connect {err}") from None
    if (a.user is None) != (a.password_file is None):
        raise UsageError("--user and --password-file go together")
    if a.password_file is not None and not a.password_file.is_file():
        raise UsageError(f"--password-file {a.password_file}: no such file")
    if not a.timeout > 0:
        raise UsageError(f"--timeout {a.timeout:g}: must be > 0 s")


def _guard(fn: Any, a: argparse.Namespace) -> int:
    from youbot_hil.tools.client import ToolError

    try:
        _check_usage(a)
        code: int = fn(a)
        return code
    except UsageError as err:
        print(f"youbot-hil {a.cmd}: {err}", file=sys.stderr)
        return 2
    except ToolError as err:
        print(f"youbot-hil {a.cmd}: {err}", file=sys.stderr)
        return 1


def _waypoints(file: str) -> Any:
    try:
        return json.loads(Path(file).read_text(encoding="utf-8"))
    except OSError as err:
        raise UsageError(f"--file {file}: {err.strerror or err}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UsageError(f"--file {file}: not JSON ({err})") from None


def _checked(target: dict[str, Any]) -> dict[str, Any]:
    """target if the daemon's own model takes it (ranges, finite numbers, shapes), else UsageError with
    every problem on one line: nothing invalid is sent."""
    from pydantic import ValidationError

    from youbot_hil.protocol.messages import Setpoint

    try:
        Setpoint.model_validate({"target": target})
    except ValidationError as err:
        problems = [
            f"{'.'.join(str(p) for p in e['loc'][2:]) or 'target'}: {e['msg']}"
            for e in err.errors(include_url=False, include_input=False)
        ]
        raise UsageError(f"invalid {target['kind']} setpoint: {'; '.join(problems)}") from None
    return target


def _setpoint(a: argparse.Namespace) -> int:
    target: dict[str, Any]
    if a.kind == "circle":
        target = {
            "kind": "circle",
            "center": a.center,
            "radius": a.radius,
            "height": a.height,
            "laps": a.laps,
            "duration": a.duration,
        }
    elif a.kind == "pose":
        target = {"kind": "pose", "position": [a.x, a.y, a.z], "speed": a.speed}
    elif a.kind == "waypoints":
        points = _waypoints(a.file) if a.file else [{"t": p[0], "position": p[1:]} for p in a.point or []]
        target = {"kind": "waypoints", "points": points}
    else:
        target = {"kind": "hold"}
    target = _checked(target)
    with _client(a) as c:
        return _report(c.setpoint(target))


def _cmd(a: argparse.Namespace) -> int:
    if (a.command == "controller") != (a.name is not None):
        raise UsageError("NAME goes with controller only: cmd controller stkf|broyden|fixed")
    with _client(a) as c:
        return _report(c.command(a.command, a.name))


def _status(a: argparse.Namespace) -> int:
    with _client(a) as c:
        st = c.status()
    if a.json:
        print(json.dumps(st))
        return 0
    from youbot_hil.cli.report import print_table

    print_table(
        f"youbot/{a.robot}",
        {k: st[k] for k in ("lifecycle", "phase", "controller", "faults", "version")}
        | {"counters": st["counters"], "config": st["config"]},
    )
    return 0


def _watch(a: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.live import Live
    from rich.table import Table

    keys = [f"youbot/{a.robot}/telemetry/state", f"youbot/{a.robot}/telemetry/timing", f"youbot/{a.robot}/event"]
    latest: dict[str, dict[str, Any]] = {}
    events: list[str] = []

    def table() -> Table:
        t = Table(title=f"youbot/{a.robot}", show_header=False)
        s, tm = latest.get("state", {}), latest.get("timing", {})
        if s:
            t.add_row("lifecycle / phase", f"{s['lifecycle']} / {s['phase']} ({s['controller']})")
            t.add_row("chi (m)", " ".join(f"{v:+.4f}" for v in s["chi"]))
            if s["lifecycle"] == "active":  # else the daemon still reports the last target: stale
                t.add_row("chi_d (m)", " ".join(f"{v:+.4f}" for v in s["chi_d"]))
                t.add_row("|e| (mm)", f"{1e3 * sum(v * v for v in s['e']) ** 0.5:.2f}")
            else:
                t.add_row("chi_d, |e|", f"- (no target while {s['lifecycle']})")
            t.add_row("G", " ".join(f"{v:.3f}" for v in s["G"]))
        if tm:
            t.add_row(
                "jitter p50/p99/max (us)",
                f"{tm['jitter_p50_us']:.0f} / {tm['jitter_p99_us']:.0f} / {tm['jitter_max_us']:.0f}",
            )
            t.add_row("compute / feedback (us)", f"{tm['compute_us']:.0f} / {tm['feedback_latency_us']:.0f}")
            t.add_row("overruns / skipped", f"{tm['overruns']} / {tm['skipped_periods']}")
            missed, lost = sum(tm["missed_frames"].values()), sum(tm.get("lost_frames", {}).values())
            t.add_row("PDOs past deadline / lost", f"{missed} / {lost}")
        for e in events[-5:]:
            t.add_row("event", e)
        return t

    with _client(a) as c:
        c.require_alive()
        seen = 0
        start = time.monotonic()
        console = Console()
        with Live(table(), console=console, refresh_per_second=4, transient=not console.is_terminal) as live:
            for key, msg in c.stream(keys, a.seconds):
                seen += 1
                kind = key.rsplit("/", 1)[-1]
                if kind == "event":
                    events.append(
                        f"{msg['kind']}: {msg['message']}" + (f" ({msg['reason']})" if msg.get("reason") else "")
                    )
                else:
                    latest[kind] = msg
                live.update(table())
                if a.count and seen >= a.count:
                    break
        if not latest and time.monotonic() - start >= (a.seconds or 0):
            print(f"youbot-hil watch: no telemetry from youbot/{a.robot}", file=sys.stderr)
            return 1
        if not console.is_terminal:
            console.print(table())
    return 0


def _fleet(a: argparse.Namespace) -> int:
    from youbot_hil.tools.client import ToolError

    with _client(a) as c:
        robots = c.robots()
        if not robots:
            print(
                f"youbot-hil fleet: no robot alive via {', '.join(c.connect)} (no youbot/*/alive token)",
                file=sys.stderr,
            )
            return 1
        rows = []
        for r in robots:
            try:
                st = c.status(r)
                rows.append(
                    {
                        "robot": r,
                        "lifecycle": st["lifecycle"],
                        "phase": st["phase"],
                        "controller": st["controller"],
                        "faults": "; ".join(st["faults"]) or "-",
                    }
                )
            except ToolError:
                rows.append({"robot": r, "lifecycle": "?", "phase": "?", "controller": "?", "faults": "no status"})
    if a.json:
        print(json.dumps(rows))
    else:
        from youbot_hil.cli.report import print_rows

        print_rows("fleet", rows, ["robot", "lifecycle", "phase", "controller", "faults"])
    return 0


def register(sub: Any) -> None:
    """Add setpoint, cmd, status, watch and fleet."""
    sp = sub.add_parser("setpoint", help="send a setpoint (circle, pose, waypoints, hold)")
    kinds = sp.add_subparsers(dest="kind", required=True)
    c = kinds.add_parser("circle", help="the paper's circle (eq. 32)")
    c.add_argument("--center", type=float, nargs=2, default=[0.0, 0.0], metavar=("X", "Y"))
    c.add_argument("--radius", type=float, default=0.5)
    c.add_argument("--height", type=float, default=0.55)
    c.add_argument("--laps", type=float, default=2.0)
    c.add_argument("--duration", type=float, default=40.0)
    p = kinds.add_parser("pose", help="go to a position, no faster than --speed")
    p.add_argument("x", type=float)
    p.add_argument("y", type=float)
    p.add_argument("z", type=float)
    p.add_argument("--speed", type=float, default=0.1)
    w = kinds.add_parser("waypoints", help="time-stamped waypoints (--point T X Y Z ... or --file JSON)")
    w.add_argument("--point", type=float, nargs=4, action="append", metavar=("T", "X", "Y", "Z"))
    w.add_argument("--file", default=None, help='JSON list of {"t": s, "position": [x, y, z]}')
    kinds.add_parser("hold", help="stay where the end effector is")
    for k in (c, p, w, kinds.choices["hold"]):
        _common(k)
    sp.set_defaults(func=lambda a: _guard(_setpoint, a))

    cm = sub.add_parser("cmd", help="activate, deactivate, estop, reset, controller NAME")
    cm.add_argument("command", choices=get_args(CommandName))
    cm.add_argument("name", nargs="?", choices=get_args(ControllerChoice), help="with controller")
    _runs(cm, _cmd)

    st = sub.add_parser("status", help="the daemon's lifecycle, faults, counters and config")
    st.add_argument("--json", action="store_true")
    _runs(st, _status)

    wa = sub.add_parser("watch", help="a live table of state and timing")
    wa.add_argument("--seconds", type=float, default=None, help="stop after this long")
    wa.add_argument("--count", type=int, default=0, help="stop after this many messages")
    _runs(wa, _watch)

    fl = sub.add_parser("fleet", help="every robot alive on the network")
    fl.add_argument("--json", action="store_true")
    _runs(fl, _fleet)
