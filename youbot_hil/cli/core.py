"""Core subcommands: the daemon (run), configuration (config check, schema) and benchmarks."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _config_check(args: argparse.Namespace) -> int:
    from youbot_hil.config import ConfigError, load_daemon_config

    try:
        cfg = load_daemon_config(Path(args.file))
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    summary = f"robot {cfg.robot}, {cfg.loop.rate_hz:g} Hz, bus {cfg.can.bus}, controller {cfg.controller.name}"
    print(f"{args.file}: ok ({summary})")
    return 0


def _schema(args: argparse.Namespace) -> int:
    from youbot_hil.config import DaemonConfig
    from youbot_hil.messages import schemas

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
    from youbot_hil.bench import step

    if args.what != "step":
        print(f"bench {args.what}: not available in this build", file=sys.stderr)
        return 2
    result = step.run(steps=args.steps)
    if args.json:
        print(json.dumps(result))
    else:
        from youbot_hil.cli.report import print_table

        print_table("controller step", result)
    return 0 if result["pass"] else 1


def _run(args: argparse.Namespace) -> int:
    from youbot_hil.manager.daemon import run

    return run(Path(args.config) if args.config else None, args.robot)


def register(sub: Any) -> None:
    """Add this module's subcommands to the top-level subparsers."""
    r = sub.add_parser("run", help="the controller daemon (systemd Type=notify)")
    r.add_argument("--config", default=None, help="TOML config (default: embedded defaults)")
    r.add_argument("--robot", default=None, help="robot name (overrides the config)")
    r.set_defaults(func=_run)

    cfg = sub.add_parser("config", help="configuration files")
    cfg_sub = cfg.add_subparsers(dest="config_cmd", required=True)
    check = cfg_sub.add_parser("check", help="validate a config file")
    check.add_argument("file")
    check.set_defaults(func=_config_check)

    sch = sub.add_parser("schema", help="print the JSON schemas of the config and the wire messages")
    sch.add_argument("name", nargs="?", help="only this model")
    sch.set_defaults(func=_schema)

    b = sub.add_parser("bench", help="benchmarks against a baseline measured in the same run")
    b.add_argument("what", choices=["step"])
    b.add_argument("--json", action="store_true")
    b.add_argument("--steps", type=int, default=20_000)
    b.set_defaults(func=_bench)
