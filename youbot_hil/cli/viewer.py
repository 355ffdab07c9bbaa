"""The live viewer's subcommand: ``youbot-hil foxglove``, a robot's Zenoh keys in Foxglove.

A process of its own, like the recorder, and a Zenoh client of the daemon (or of the router):
Foxglove connects to its WebSocket server (Open connection, Foxglove WebSocket,
``ws://127.0.0.1:8765``), and ``configs/foxglove-layout.json`` shows the robot live as it shows a
recording. Exit codes: 0 after SIGTERM/SIGINT, 1 when Zenoh or the port failed, 2 on bad usage.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def _foxglove(args: argparse.Namespace) -> int:
    from youbot_hil.infra.zenoh_session import check_endpoint
    from youbot_hil.tools.client import DEFAULT_CONNECT

    try:
        from youbot_hil.tools.foxglove_bridge import BridgeOptions, run
    except ModuleNotFoundError as err:  # foxglove-sdk is in the tools extra
        print(f"youbot-hil foxglove needs {err.name}: pip install 'youbot-hil[tools]'", file=sys.stderr)
        return 1

    connect = args.connect or [DEFAULT_CONNECT]
    try:
        for ep in connect:
            check_endpoint(ep)
    except ValueError as err:
        print(f"youbot-hil foxglove: --connect {err}", file=sys.stderr)
        return 2
    if not 0 <= args.port <= 65535:
        print(f"youbot-hil foxglove: --port {args.port}: not a port (0 to 65535; 0: any free one)", file=sys.stderr)
        return 2
    if (args.user is None) != (args.password_file is None):
        print("youbot-hil foxglove: --user and --password-file go together", file=sys.stderr)
        return 2
    opts = BridgeOptions(
        robot=args.robot,
        connect=connect,
        host=args.host,
        port=args.port,
        user=args.user,
        password_file=args.password_file,
    )
    return run(opts)


def register(sub: Any) -> None:
    """Add foxglove."""
    f = sub.add_parser("foxglove", help="the robot live in Foxglove: its Zenoh keys on a WebSocket server, in 3D too")
    f.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free one, printed)")
    f.add_argument("--host", default="127.0.0.1", help="address to serve on (default: this machine only)")
    f.add_argument(
        "--connect",
        nargs="+",
        action="extend",
        metavar="ENDPOINT",
        help="Zenoh endpoints: the daemon's or the router's (default tcp/127.0.0.1:7447); the emulator's for sim/**",
    )
    f.add_argument("--robot", default="youbot1", help="robot name (youbot/<robot>)")
    f.add_argument("--user", default=None, help="Zenoh user (usrpwd authentication)")
    f.add_argument("--password-file", type=Path, default=None)
    f.set_defaults(func=_foxglove)
