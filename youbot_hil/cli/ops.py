"""Operations subcommands: ``router``, the Zenoh router of a robot PC (systemd Type=notify)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any


def _router(args: argparse.Namespace) -> int:
    from youbot_hil.infra import logs
    from youbot_hil.system.router import RouterConfigError, load_router_config, new_users, serve

    if args.new_users:
        try:
            written = new_users(Path(args.new_users))
        except OSError as err:
            print(f"youbot-hil router: {err.filename}: {err.strerror}", file=sys.stderr)
            return 1
        print(f"{written[0]}: users {', '.join(p.stem for p in written[1:])} with random passwords (mode 0600)")
        print(f"{', '.join(str(p) for p in written[1:])}: each user's password, for --password-file")
        return 0
    if args.config is None:
        print("youbot-hil router: give --config ROUTER.json5 (or --new-users FILE)", file=sys.stderr)
        return 2
    try:
        rc = load_router_config(
            Path(args.config),
            listen=args.listen or None,
            usrpwd_dictionary=Path(args.usrpwd_dictionary) if args.usrpwd_dictionary else None,
        )
    except RouterConfigError as err:
        print(f"youbot-hil router: {err}", file=sys.stderr)
        return 2
    if args.check:
        print(json.dumps({**rc.summary(), "notes": rc.notes, "warnings": rc.warnings}, indent=2))
        return 0
    logs.configure(args.log_level, args.log_format)
    if args.zenoh_log or os.environ.get("RUST_LOG"):
        import zenoh

        # zenoh's own (Rust) log lines, on stdout; RUST_LOG wins, e.g. the ACL's decisions with
        # RUST_LOG=zenoh::net::routing::interceptor::access_control=trace
        zenoh.init_log_from_env_or(args.zenoh_log or "warn")
    return serve(rc)


def register(sub: Any) -> None:
    """Add this module's subcommands to the top-level subparsers."""
    r = sub.add_parser(
        "router",
        help="the Zenoh router of a robot PC: auth and access control for every tool (systemd Type=notify)",
        description="Run a Zenoh router from a JSON5 config until SIGTERM/SIGINT. Multicast scouting is forced "
        "off unless the file explicitly enables it; with no listen endpoint it listens on 127.0.0.1:7447 only.",
    )
    r.add_argument("--config", help="Zenoh router config (JSON5), e.g. /etc/youbot-hil/zenoh-router.json5")
    r.add_argument(
        "--new-users",
        metavar="FILE",
        default=None,
        help="write a user:password dictionary for the shipped ACL's users (operator, viewer, daemon, recorder) "
        "with random passwords, and USER.password files beside it, then exit; never overwrites",
    )
    r.add_argument("--listen", action="append", metavar="EP", help="listen endpoint, replaces the file's (repeatable)")
    r.add_argument(
        "--usrpwd-dictionary",
        metavar="FILE",
        default=None,
        help="user:password file, replaces transport.auth.usrpwd.dictionary_file",
    )
    r.add_argument("--check", action="store_true", help="validate the config, print the effective summary, exit")
    r.add_argument("--log-level", choices=["debug", "info", "warning", "error"], default="info")
    r.add_argument("--log-format", choices=["auto", "json", "console"], default="auto")
    r.add_argument(
        "--zenoh-log",
        default=None,
        metavar="LEVEL",
        help="also print zenoh's own log at this level (error|warn|info|debug|trace; RUST_LOG wins)",
    )
    r.set_defaults(func=_router)
