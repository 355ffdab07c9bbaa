"""``youbot-hil``: the daemon, the recorder and the tools, as subcommands.

Each group of subcommands lives in its own module with a ``register(subparsers)`` function;
handlers import what they need when they run, so a quick tool (status, cmd) does not pay for
matplotlib or the control stack. Exit codes: 0 success, 1 failure of the action, 2 bad usage
or an invalid config.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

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


class Parser(argparse.ArgumentParser):
    """argparse with a usage mistake on one line (the usage itself is one --help away); exit 2."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: MESSAGE (PROG --help)`` on stderr and exit 2."""
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    p = Parser(prog="youbot-hil", description="model-free youBot control over CANopen")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    for name in GROUPS:
        importlib.import_module(name).register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``youbot-hil`` command.

    A reader that goes away (``youbot-hil schema | head -1``) ends the command quietly, Ctrl-C with one
    line, a file the command could not open or write with one line naming it: never a traceback.
    """
    args = build_parser().parse_args(argv)
    func: Handler = args.func
    try:
        return func(args)
    except BrokenPipeError:
        # the rest of the output has nowhere to go: point stdout at /dev/null so that the interpreter's
        # final flush does not fail again, and stop as `head` expects
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except KeyboardInterrupt:
        print(f"youbot-hil {args.cmd}: interrupted", file=sys.stderr)
        return 130
    except OSError as err:
        where = f"{err.filename}: " if err.filename else ""
        print(f"youbot-hil {args.cmd}: {where}{err.strerror or err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
