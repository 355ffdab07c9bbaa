"""``firmware-sim``: serve the simulated youBot on a CAN bus, or run it offline.

``firmware-sim [--can BUS] [--config FILE] [--robot NAME]`` serves the bus;
``firmware-sim offline ...`` runs the controller against the model with no bus;
``firmware-sim evaluate ...`` runs every controller, mode and scenario offline over seeds (issue 13);
``firmware-sim inject FAULT ...`` breaks a running emulator on purpose;
``firmware-sim bench ...`` measures the emulator against a minimal SYNC/RPDO driver.
"""

from __future__ import annotations

import argparse
import json
import sys
import typing
from collections.abc import Sequence
from pathlib import Path

from youbot_hil.cli.main import Parser


def _offline(argv: Sequence[str]) -> int:
    from youbot_hil.control.controller import ControllerName
    from youbot_hil.system.config import ConfigError, load_daemon_config

    p = Parser(prog="firmware-sim offline", description="the closed loop against the model, no bus")
    p.add_argument("--controller", choices=list(typing.get_args(ControllerName)), default="stkf")
    p.add_argument("--mode", choices=["paper", "feedforward"], default="paper")
    p.add_argument("--rate", type=float, default=200.0, help="control rate (Hz)")
    p.add_argument("--laps", type=float, default=2.0)
    p.add_argument("--duration", type=float, default=40.0, help="seconds for all laps")
    p.add_argument("--radius", type=float, default=0.5)
    p.add_argument("--height", type=float, default=0.55)
    p.add_argument("--noise-mm", type=float, default=0.0, help="pose sensor noise, standard deviation (mm)")
    p.add_argument("--link-change", type=float, default=1.0, help="scale the arm links by this factor ...")
    p.add_argument("--link-change-at", type=float, default=None, help="... at this trajectory time (s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", type=Path, default=None, help="daemon config whose [controller] to use")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=Path, default=None, help="write a figure like the paper's Fig. 4")
    a = p.parse_args(argv)
    try:
        cfg = load_daemon_config(a.config)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2

    import math

    from firmware_sim.evaluation.offline import OfflineSpec, run_offline
    from youbot_hil.control.trajectory import Circle

    ctrl = cfg.controller.model_copy(
        update={"name": a.controller, "smc": cfg.controller.smc.model_copy(update={"mode": a.mode})}
    )
    try:
        circle = Circle(radius=a.radius, height=a.height, laps=a.laps, duration=a.duration)
    except ValueError as err:
        print(f"firmware-sim offline: {err}", file=sys.stderr)
        return 2
    spec = OfflineSpec(
        controller=ctrl,
        rate_hz=a.rate,
        circle=circle,
        pose_noise_m=a.noise_mm * 1e-3,
        link_change=a.link_change,
        link_change_at_s=a.link_change_at
        if a.link_change_at is not None
        else (a.duration / 4 if a.link_change != 1.0 else math.inf),
        seed=a.seed,
    )
    report = run_offline(spec)
    summary = report.summary()
    if a.plot:
        from youbot_hil.evaluation.fig4 import plot_fig4

        plot_fig4(report.history, a.plot, title=f"offline: {a.controller}, {a.mode} mode, {a.rate:g} Hz")
        summary["plot"] = str(a.plot)
    if a.json:
        print(json.dumps(summary))
    else:
        from youbot_hil.cli.report import print_table

        print_table("offline closed loop (metrics over the last lap)", summary)
    return 0


def _evaluate(argv: Sequence[str]) -> int:
    from firmware_sim.evaluation import evaluate as ev

    p = Parser(
        prog="firmware-sim evaluate",
        description="every controller x mode x scenario offline over seeds: RMS, max, recovery, lambda, NIS and "
        "the Jacobian error in the excited directions, per window (transient: first 5 s of the setpoint; steady: "
        "last lap; after_change: 5 s from the change at t = 10 s). Runs use both cores (one process each).",
    )
    p.add_argument("--seeds", type=int, default=None, help="seeds per row (default 5; --quick: 2)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="2 seeds and shorter runs: 1.5 laps in 30 s instead of 2 in 40 s (steady window: the last 10 s, "
        "half a lap); laps_10 keeps its 10 laps; without the after_change_paired window (--paired for it). "
        "About 5 minutes on an idle 2-core machine (about 540 s of CPU; 6 minutes with --paired; much longer "
        "when others share the cores).",
    )
    p.add_argument(
        "--paired",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the after_change_paired window: every controller taking over the STKF's run 1 s before the change "
        "(default: on, off with --quick)",
    )
    p.add_argument("--controller", action="append", choices=ev.CONTROLLERS, help="only these (repeatable)")
    p.add_argument("--mode", action="append", choices=ev.MODES, help="only these (repeatable)")
    p.add_argument("--scenario", action="append", choices=ev.SCENARIOS, help="only these (repeatable)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
    p.add_argument("--json", action="store_true", help="print the list of rows as JSON")
    p.add_argument("--out", type=Path, default=None, help="also write rows, extras and timing to this JSON file")
    p.add_argument("--no-progress", action="store_true", help="no line per finished run on stderr")
    a = p.parse_args(argv)
    seeds = a.seeds if a.seeds is not None else 2 if a.quick else 5
    if seeds < 1:
        print("firmware-sim evaluate: --seeds must be >= 1", file=sys.stderr)
        return 2
    doc = ev.evaluate(
        seeds,
        a.controller or ev.CONTROLLERS,
        a.mode or ev.MODES,
        a.scenario or ev.SCENARIOS,
        workers=a.workers,
        quick=a.quick,
        progress=not a.no_progress,
        paired=a.paired,
    )
    if a.out:
        a.out.write_text(json.dumps(doc, indent=1) + "\n")
    if a.json:
        print(json.dumps(doc["rows"]))
    else:
        print(ev.markdown_table(doc))
    return 0


def _serve(argv: Sequence[str]) -> int:
    from pydantic import ValidationError

    from firmware_sim.config import load_emulator_config
    from firmware_sim.serve import serve
    from youbot_hil.infra import logs
    from youbot_hil.infra.config_files import ConfigError

    p = Parser(prog="firmware-sim", description="serve the simulated youBot on a CAN bus")
    p.add_argument("--can", default=None, help="socketcan:CHANNEL | socketcand://HOST:PORT | virtual:NAME")
    p.add_argument("--config", type=Path, default=None, help="emulator config (TOML)")
    p.add_argument("--robot", default=None, help="robot name (Zenoh prefix youbot/<robot>)")
    p.add_argument("--no-zenoh", action="store_true", help="no ground truth, no fault injection over Zenoh")
    a = p.parse_args(argv)
    try:
        cfg = load_emulator_config(a.config, robot=a.robot, bus=a.can)
    except ValidationError as err:  # the --can override, validated as the config's [can] bus would be
        reasons = "; ".join(e["msg"].removeprefix("Value error, ") for e in err.errors(include_url=False))
        print(f"firmware-sim: --can {a.can}: {reasons}", file=sys.stderr)
        return 2
    except (ConfigError, ValueError) as err:
        print(err, file=sys.stderr)
        return 2
    logs.configure(cfg.logging.level, cfg.logging.format)
    return serve(cfg, with_zenoh=not a.no_zenoh)


def _inject(argv: Sequence[str]) -> int:
    from pydantic import ValidationError

    from firmware_sim.config import EmulatorConfig
    from firmware_sim.inject import InjectError, inject
    from youbot_hil.protocol.messages import FaultName, SimFault

    p = Parser(prog="firmware-sim inject", description="inject one fault into a running emulator")
    p.add_argument("fault", choices=list(typing.get_args(FaultName)))
    p.add_argument("--node", type=int, default=None, help="node ID (drives 1-9, pose sensor 32)")
    p.add_argument("--value", type=float, default=None, help="probability, seconds, metres, scale or kg, by fault")
    p.add_argument("--code", type=lambda s: int(s, 0), default=None, help="EMCY error code, e.g. 0x8611")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: until cleared)")
    defaults = EmulatorConfig()
    p.add_argument("--robot", default=defaults.robot)
    p.add_argument("--connect", action="append", default=None, help="the emulator's Zenoh endpoint")
    a = p.parse_args(argv)
    try:
        fault = SimFault(fault=a.fault, node=a.node, code=a.code, duration_s=a.duration, value=a.value)
        ok, message = inject(fault, a.robot, a.connect or defaults.zenoh.listen)
    except (ValidationError, InjectError) as err:
        print(f"firmware-sim inject: {err}", file=sys.stderr)
        return 2
    print(("injected: " if ok else "rejected: ") + message, file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


def _bench(argv: Sequence[str]) -> int:
    from firmware_sim.evaluation.bench import main as bench_main

    return bench_main(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``firmware-sim`` command."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "offline":
        return _offline(args[1:])
    if args and args[0] == "evaluate":
        return _evaluate(args[1:])
    if args and args[0] == "inject":
        return _inject(args[1:])
    if args and args[0] == "bench":
        return _bench(args[1:])
    return _serve(args)


if __name__ == "__main__":
    sys.exit(main())
