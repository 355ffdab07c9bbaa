"""Recording subcommands: record, mcap recover, inspect, plot, replay and export.

``record`` is the recorder process (youbot_hil.record.recorder); the others read MCAP files
with youbot_hil.record.reader, whether the recorder finished them or was killed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

MB = 1024 * 1024


def _file_error(err: Exception) -> str:
    """One line for a file that could not be read: its name and why."""
    if isinstance(err, OSError) and err.filename is not None:
        return f"{err.filename}: {err.strerror or err}"
    return str(err)


def _record(args: argparse.Namespace) -> int:
    from youbot_hil.record.record_options import RecordOptions
    from youbot_hil.record.recorder import run
    from youbot_hil.system.config import ConfigError, load_daemon_config

    config_path = Path(args.config) if args.config else None
    try:
        cfg = load_daemon_config(config_path, args.robot)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    if not _endpoints_ok("record", "--connect", args.connect):
        return 2
    if args.chunk_s <= 0 or args.split_mb < 0 or args.split_s < 0:
        print("youbot-hil record: --chunk-s must be > 0, --split-mb and --split-s >= 0", file=sys.stderr)
        return 2
    z = cfg.zenoh
    opts = RecordOptions(
        robot=cfg.robot,
        # the daemon's own endpoints, or, when it is a client of a router, the router's
        connect=args.connect or list(z.listen or z.connect),
        user=z.user,
        password_file=z.password_file,
        can=None if args.no_can else (args.can or cfg.can.bus),
        output=Path(args.output),
        split_bytes=int(args.split_mb * MB),
        split_s=args.split_s,
        chunk_s=args.chunk_s,
        overwrite=args.overwrite,
        config=cfg,
        config_path=config_path,
    )
    return run(opts)


def _recover(args: argparse.Namespace) -> int:
    from youbot_hil.cli.report import file_progress
    from youbot_hil.record.reader import RecordingFormatError
    from youbot_hil.record.recover import recover

    try:
        with file_progress(f"recovering {args.input}") as progress:
            report = recover(Path(args.input), Path(args.output), progress)
    except (OSError, ValueError, RecordingFormatError) as err:
        print(f"youbot-hil mcap recover: {_file_error(err)}", file=sys.stderr)
        return 1
    state = "was complete" if report.complete else f"was cut short: {report.truncated or 'no summary'}"
    print(f"{report.output}: {report.messages} messages on {report.channels} channels (the input {state})")
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from youbot_hil.cli.report import file_progress
    from youbot_hil.record.inspect import inspect, summary_rows
    from youbot_hil.record.reader import RecordingFormatError

    try:
        with file_progress(f"reading {args.file}") as progress:
            report = inspect(Path(args.file), args.gap_factor, progress)
    except (OSError, RecordingFormatError) as err:
        print(f"youbot-hil inspect: {_file_error(err)}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    from youbot_hil.cli.report import print_rows, print_table

    head: dict[str, Any] = {
        k: report[k] for k in ("file", "complete", "truncated", "start", "end", "duration_s", "messages")
    }
    head["can frames"] = report["can"]["frames"]
    head["invalid payloads"] = sum(report["invalid"].values())
    for name in ("versions", "recording", "recorder_stats"):
        if name in report["metadata"]:
            head[name] = {k: v for k, v in report["metadata"][name].items() if k != "by_topic"}
    print_table(f"recording {args.file}", head)
    columns = ["topic", "schema", "count", "rate_hz", "gaps", "max_gap_s", "drops"]
    rows = summary_rows(report)
    # the robot's prefix once, in the title: the topics then fit 80 columns whole
    robot = report["metadata"].get("recording", {}).get("robot")
    prefix = f"youbot/{robot}/" if robot else ""
    if prefix:
        rows = [{**r, "topic": str(r["topic"]).removeprefix(prefix)} for r in rows]
    under = f" of {prefix}" if prefix else ""
    title = f"channels{under} (gaps: intervals > {args.gap_factor:g} x the median)"
    print_rows(title, rows, columns, whole=("topic",))
    _warn_truncated("inspect", args.file, report["complete"], report["truncated"])
    return 0


def _warn_truncated(tool: str, file: str, complete: bool, truncated: str | None) -> None:
    """One line on stderr when a recording did not end as a finished file does."""
    if truncated or not complete:
        why = truncated or "it has no footer"
        print(
            f"youbot-hil {tool}: warning: {file} is truncated ({why}): what follows its last closed chunk is "
            f"missing; youbot-hil mcap recover {file} FIXED.mcap writes a complete file of the rest",
            file=sys.stderr,
        )


def _plot(args: argparse.Namespace) -> int:
    from youbot_hil.cli.report import file_progress
    from youbot_hil.evaluation.fig4 import plot_fig4
    from youbot_hil.evaluation.history import recorded_run
    from youbot_hil.record.reader import RecordingFormatError

    try:
        with file_progress(f"reading {args.file}") as progress:
            run = recorded_run(Path(args.file), args.segment, progress)
    except (OSError, ValueError, IndexError, RecordingFormatError) as err:
        print(f"youbot-hil plot: {_file_error(err)}", file=sys.stderr)
        return 1
    title = f"{Path(args.file).name}: tracking segment {run.segment + 1} of {run.segments}"
    plot_fig4(run.history, Path(args.output), title=title)
    _warn_truncated("plot", args.file, run.complete, run.truncated)
    m = run.metrics
    summary = {
        "figure": args.output,
        "segment": f"{run.segment + 1} of {run.segments}",
        "samples": m.samples,
        "duration_s": float(run.history.t[-1] - run.history.t[0]),
        "rms_error_mm": m.rms_error_mm,
        "max_error_mm": m.max_error_mm,
        "jacobian_rel_error": m.jacobian_rel_error,
        "truncated": run.truncated or (None if run.complete else "no footer"),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        from youbot_hil.cli.report import print_table

        print_table("recorded run (metrics over the whole segment)", summary)
    return 0


def _replay(args: argparse.Namespace) -> int:
    import can

    from youbot_hil.infra.canbus import open_bus
    from youbot_hil.infra.zenoh_session import SessionError, open_session
    from youbot_hil.record.reader import Recording, RecordingFormatError
    from youbot_hil.record.recorder import connect_config
    from youbot_hil.record.replay import replay

    if not args.zenoh_connect and not args.can:
        print("youbot-hil replay: nowhere to replay to: give --zenoh-connect and/or --can", file=sys.stderr)
        return 2
    if args.rate < 0:
        print(f"youbot-hil replay: --rate {args.rate:g}: must be >= 0 (0: as fast as possible)", file=sys.stderr)
        return 2
    if not _endpoints_ok("replay", "--zenoh-connect", args.zenoh_connect):
        return 2
    try:  # the file first: nothing is connected to for a file that is not a recording
        Recording(Path(args.file)).check()
    except (OSError, RecordingFormatError) as err:
        print(f"youbot-hil replay: {_file_error(err)}", file=sys.stderr)
        return 1
    session = bus = None
    try:
        if args.zenoh_connect:
            session = open_session(connect_config(args.zenoh_connect), listen=False)
        if args.can:
            bus = open_bus(args.can)
        report = replay(
            Path(args.file),
            session=session,
            bus=bus,
            rate=args.rate,
            robot=args.robot,
            include_inbound=args.include_commands,
        )
    except (SessionError, can.CanError, OSError, ValueError, RecordingFormatError) as err:
        print(f"youbot-hil replay: {err}", file=sys.stderr)
        return 1
    finally:
        if bus is not None:
            bus.shutdown()
        if session is not None:
            session.close()
    print(f"replayed {report.zenoh} Zenoh messages and {report.can} CAN frames ({report.skipped} left out)")
    return 0


def _export(args: argparse.Namespace) -> int:
    from youbot_hil.record.export import FORMATS, SUFFIXES, export_can, format_of
    from youbot_hil.record.reader import RecordingFormatError

    def usage(problem: str) -> int:
        print(f"youbot-hil export: {problem}", file=sys.stderr)
        return 2

    fmt: str | None
    if args.candump is not None:
        if args.output is not None or args.format not in (None, "candump"):
            return usage("--candump FILE is --format candump -o FILE: give one or the other")
        fmt, out = "candump", Path(args.candump)
    elif args.output is None:
        return usage("nowhere to write: give -o FILE (or --candump FILE)")
    else:
        out = Path(args.output)
        fmt = args.format or format_of(out)
        if fmt is None:
            known = ", ".join(f"{s} ({f})" for s, f in SUFFIXES.items())
            return usage(f"which format is {out.name}? give --format ({', '.join(FORMATS)}) or a suffix: {known}")
        if fmt not in FORMATS:
            return usage(f"--format {fmt!r}: not one of {', '.join(FORMATS)}")
    from youbot_hil.cli.report import file_progress

    try:
        with file_progress(f"exporting {args.file}") as progress:
            done = export_can(Path(args.file), out, fmt, args.interface, progress)
    except (OSError, RecordingFormatError) as err:
        print(f"youbot-hil export: {_file_error(err)}", file=sys.stderr)
        return 1
    note = f" ({done.left_out} frames {fmt} cannot hold left out)" if done.left_out else ""
    print(f"{out}: {done.frames} frames, {fmt}{note}")
    return 0


def register(sub: Any) -> None:
    """Add this module's subcommands to the top-level subparsers."""
    r = sub.add_parser("record", help="record Zenoh and CAN into MCAP (a process of its own)")
    r.add_argument("--config", default=None, help="the daemon's TOML config: robot, Zenoh endpoints, CAN bus")
    r.add_argument("--robot", default=None, help="robot name (overrides the config)")
    r.add_argument(
        "--connect",
        nargs="+",
        action="extend",
        metavar="ENDPOINT",
        help="Zenoh endpoints to connect to (default: the config's listen endpoints); add the emulator's for sim/**",
    )
    r.add_argument("--can", default=None, help="CAN bus to listen on (default: the config's)")
    r.add_argument("--no-can", action="store_true", help="record Zenoh only")
    r.add_argument("-o", "--output", required=True, help="an .mcap file, or a folder for a file named by time")
    r.add_argument("--split-mb", type=float, default=0.0, help="start a new file past this size (0: never)")
    r.add_argument(
        "--split-s",
        type=float,
        default=3600.0,
        help="start a new file after this long (0: never; a file's index costs ~1 KB of memory per chunk)",
    )
    r.add_argument("--chunk-s", type=float, default=1.0, help="close a chunk at least this often: what a crash loses")
    r.add_argument("--overwrite", action="store_true", help="replace existing files")
    r.set_defaults(func=_record)

    m = sub.add_parser("mcap", help="MCAP file maintenance")
    m_sub = m.add_subparsers(dest="mcap_cmd", required=True)
    rec = m_sub.add_parser("recover", help="a complete, indexed file from a killed recording")
    rec.add_argument("input")
    rec.add_argument("output")
    rec.set_defaults(func=_recover)

    i = sub.add_parser("inspect", help="channels, counts, gaps and drops of a recording")
    i.add_argument("file")
    i.add_argument("--json", action="store_true")
    i.add_argument("--gap-factor", type=float, default=5.0, help="a gap is an interval > this x the median")
    i.set_defaults(func=_inspect)

    p = sub.add_parser("plot", help="a figure like the paper's Fig. 4 from a recording")
    p.add_argument("file")
    p.add_argument("-o", "--output", required=True, help="PNG file")
    p.add_argument("--segment", type=int, default=-1, help="which tracking segment (default: the last)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_plot)

    rp = sub.add_parser("replay", help="play a recording back onto Zenoh and a CAN bus")
    rp.add_argument("file")
    rp.add_argument("--rate", type=float, default=1.0, help="1: real time, 2: twice as fast, 0: as fast as possible")
    rp.add_argument("--zenoh-connect", nargs="+", action="extend", metavar="ENDPOINT", help="Zenoh endpoints")
    rp.add_argument("--can", default=None, help="CAN bus to put the recorded frames on")
    rp.add_argument("--robot", default=None, help="publish under youbot/<robot> instead of the recorded prefix")
    rp.add_argument("--include-commands", action="store_true", help="also replay setpoint, cmd and sim/fault")
    rp.set_defaults(func=_replay)

    e = sub.add_parser("export", help="a recording's CAN frames as a candump, ASC, BLF, TRC or CSV log")
    e.add_argument("file")
    e.add_argument("-o", "--output", default=None, help="the log file to write")
    e.add_argument(
        "--format",
        default=None,
        help="candump, asc, blf, trc or csv (default: from the suffix of -o: .log candump -L, .asc, .blf, .trc, .csv)",
    )
    e.add_argument("--candump", default=None, metavar="FILE", help="the same as --format candump -o FILE")
    e.add_argument("--interface", default="can0", help="candump: the interface name on each line")
    e.set_defaults(func=_export)


def _endpoints_ok(tool: str, flag: str, endpoints: list[str] | None) -> bool:
    """Every Zenoh endpoint given well-formed; else one line on stderr (the caller exits 2)."""
    from youbot_hil.infra.zenoh_session import check_endpoint

    try:
        for ep in endpoints or []:
            check_endpoint(ep)
    except ValueError as err:
        print(f"youbot-hil {tool}: {flag} {err}", file=sys.stderr)
        return False
    return True
