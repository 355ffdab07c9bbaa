"""Core subcommands: the daemon (run), configuration (config check, schema) and benchmarks."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _config_check(args: argparse.Namespace) -> int:
    from youbot_hil.infra.zenoh_session import file_problems
    from youbot_hil.system.config import ConfigError, load_daemon_config

    try:
        cfg = load_daemon_config(Path(args.file))
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    # the EDS files were loaded by the validation; the Zenoh files are read by the session only when
    # it opens, so they are read here
    problems = [] if args.no_zenoh_files else file_problems(cfg.zenoh)
    if problems:
        print("\n".join(f"{args.file}: {p}" for p in problems), file=sys.stderr)
        return 2
    summary = f"robot {cfg.robot}, {cfg.loop.rate_hz:g} Hz, bus {cfg.can.bus}, controller {cfg.controller.name}"
    print(f"{args.file}: ok ({summary})")
    return 0


def _schema(args: argparse.Namespace) -> int:
    from youbot_hil.protocol.messages import schemas
    from youbot_hil.system.config import DaemonConfig

    out = {"config": {"DaemonConfig": DaemonConfig.model_json_schema()}, "messages": schemas()}
    if args.name:
        merged = {**out["config"], **out["messages"]}
        if args.name not in merged:
            print(f"unknown schema {args.name!r}; known: {', '.join(sorted(merged))}", file=sys.stderr)
            return 2
        out = merged[args.name]
    print(json.dumps(out, indent=2))
    return 0


def _bench(args: argparse.Namespace) -> int:
    result: dict[str, Any]
    bad = [
        f"--{k} {v:g}"
        for k, v in (
            ("steps", args.steps),
            ("rate", args.rate),
            ("seconds", args.seconds),
            ("setpoints", args.setpoints),
        )
        if not v > 0
    ]
    if bad:
        print(f"youbot-hil bench: {', '.join(bad)}: must be > 0", file=sys.stderr)
        return 2
    if args.what == "step":
        from youbot_hil.bench import step

        result = step.run(steps=args.steps)
    elif args.what == "loop":
        from youbot_hil.bench import loop_timing

        result = loop_timing.run(
            rate=args.rate,
            seconds=args.seconds,
            fifo=args.fifo,
            recorder=not args.no_recorder,
            bus=args.can,
            sim_fifo=args.sim_fifo,
        )
    elif args.what == "zenoh":
        from youbot_hil.bench import zenoh_latency

        result = zenoh_latency.run(rate=args.rate, n=args.setpoints)
    elif args.what == "hostile":
        from youbot_hil.bench import hostile

        result = hostile.run(seconds=args.seconds)
    elif args.what == "scale":
        from youbot_hil.bench import scale

        if args.baseline:
            result = scale.run(args.robots, args.rate, args.seconds, scale.BASELINE_QUERY, scale.BASELINE_SIM)
        else:
            result = scale.run(args.robots, args.rate, args.seconds)
    else:
        from youbot_hil.bench import record

        result = record.run(seconds=args.seconds)
    if args.json:
        print(json.dumps(result))
    elif args.what == "scale":
        from youbot_hil.cli.report import print_rows, print_table

        rows = [{"robot": k, **v} for k, v in result["per_robot"].items()]
        print_rows("per robot: jitter against the floor", rows, ["robot", "ratio_p50", "ratio_p99", "holds"])
        print_table(f"{args.robots} robots at {args.rate:g} Hz", {k: v for k, v in result.items() if k != "per_robot"})
    else:
        from youbot_hil.cli.report import print_table

        print_table("controller step", result)
    return 0 if result["pass"] else 1


def _run(args: argparse.Namespace) -> int:
    from youbot_hil.system.daemon import run

    return run(Path(args.config) if args.config else None, args.robot)


def register(sub: Any) -> None:
    """Add this module's subcommands to the top-level subparsers."""
    r = sub.add_parser("run", help="the controller daemon (systemd Type=notify)")
    r.add_argument("--config", default=None, help="TOML config (default: embedded defaults)")
    r.add_argument("--robot", default=None, help="robot name (overrides the config)")
    r.set_defaults(func=_run)

    cfg = sub.add_parser("config", help="configuration files")
    cfg_sub = cfg.add_subparsers(dest="config_cmd", required=True)
    check = cfg_sub.add_parser(
        "check", help="validate a config file and read every file it names (EDS, Zenoh credentials, ACL)"
    )
    check.add_argument("file")
    check.add_argument(
        "--no-zenoh-files",
        action="store_true",
        help="do not read the password, dictionary, TLS and ACL files of [zenoh] (a config for another machine)",
    )
    check.set_defaults(func=_config_check)

    sch = sub.add_parser("schema", help="print the JSON schemas of the config and the wire messages")
    sch.add_argument("name", nargs="?", help="only this model")
    sch.set_defaults(func=_schema)

    b = sub.add_parser("bench", help="benchmarks against a baseline measured in the same run")
    b.add_argument("what", choices=["step", "loop", "zenoh", "record", "hostile", "scale"])
    b.add_argument("--json", action="store_true")
    b.add_argument("--steps", type=int, default=20_000, help="step: controller steps")
    b.add_argument("--rate", type=float, default=200.0, help="loop, zenoh, scale: control rate (Hz)")
    b.add_argument("--seconds", type=float, default=60.0, help="loop, record, hostile, scale: duration")
    b.add_argument("--fifo", action="store_true", help="loop: SCHED_FIFO for the daemon and the floor")
    b.add_argument("--no-recorder", action="store_true", help="loop: without the recorder")
    b.add_argument(
        "--sim-fifo", action="store_true", help="loop: the emulator SCHED_FIFO (drives a busy host never starves)"
    )
    b.add_argument("--can", default=None, help="loop: bus (default: the emulator's socketcand hub)")
    b.add_argument("--setpoints", type=int, default=200, help="zenoh: setpoints to time")
    b.add_argument("--robots", type=int, default=2, help="scale: robots (emulator + daemon each) on one router")
    b.add_argument(
        "--baseline", action="store_true", help="scale: the bus path as before (python-can's client, the old emulator)"
    )
    b.set_defaults(func=_bench)
