"""``youbot-hil``: the daemon, the recorder and the tools, as subcommands.

Each group of subcommands lives in its own module with a ``register(subparsers)`` function;
handlers import what they need when they run, so a quick tool (status, cmd) does not pay for
matplotlib or the control stack. Exit codes: 0 success, 1 failure of the action, 2 bad usage
or an invalid config.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

Handler = Callable[[argparse.Namespace], int]

#: modules that register subcommands, in help order
GROUPS = (
    "youbot_hil.cli.core",
    "youbot_hil.cli.tools",
    "youbot_hil.cli.recording",
    "youbot_hil.cli.viewer",
    "youbot_hil.cli.demo",
    "youbot_hil.cli.ops",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    p = argparse.ArgumentParser(prog="youbot-hil", description="model-free youBot control over CANopen")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    for name in GROUPS:
        importlib.import_module(name).register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``youbot-hil`` command."""
    args = build_parser().parse_args(argv)
    func: Handler = args.func
    return func(args)


if __name__ == "__main__":
    sys.exit(main())
