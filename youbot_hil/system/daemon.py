"""``youbot-hil run``: the controller daemon as a process (systemd Type=notify).

It loads and validates the config (an invalid file: one line per problem, exit 2, nothing opened),
sets up structlog, opens the Zenoh session, builds the hardware (the youBot over CANopen), the
transport and the control loop, turns SIGTERM and SIGINT into an orderly stop, applies the
real-time settings to the main thread and runs the loop in it. The robot always comes up
inactive: nothing moves until an explicit activate.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from types import FrameType

import structlog

from youbot_hil import __version__
from youbot_hil.hardware.youbot_can import YoubotCanHardware
from youbot_hil.infra import logs, realtime
from youbot_hil.infra.sdnotify import SdNotifier
from youbot_hil.infra.zenoh_session import SessionError, open_session
from youbot_hil.manager.loop import ControlLoop
from youbot_hil.protocol.keys import Keys
from youbot_hil.system.config import ConfigError, load_daemon_config
from youbot_hil.transport.admission import Admission
from youbot_hil.transport.zenoh_io import ZenohInbound, ZenohOutbound


def run(config: Path | None, robot: str | None) -> int:
    """Run the daemon until SIGTERM/SIGINT; returns the exit code."""
    try:
        cfg = load_daemon_config(config, robot)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    logs.configure(cfg.logging.level, cfg.logging.format)
    log = structlog.get_logger("youbot_hil.daemon")
    hardware = YoubotCanHardware(cfg.can, cfg.canopen, cfg.drives, cfg.period)
    try:
        session = open_session(cfg.zenoh)
    except SessionError as err:
        print(f"youbot-hil run: {err}", file=sys.stderr)
        return 1
    keys = Keys(cfg.robot)
    admission = Admission(cfg.setpoints, cfg.limits)
    sp = cfg.setpoints
    inbound = ZenohInbound(session, keys, admission, sp.queue_capacity, sp.max_per_cycle)
    outbound = ZenohOutbound(session, keys)
    notifier = SdNotifier()
    loop = ControlLoop(cfg.manager(), hardware, inbound, outbound, notifier)
    lc = cfg.loop
    applied, warnings = realtime.apply(lc.sched_fifo, lc.rt_priority, lc.mlockall, lc.cpu_affinity)
    for w in warnings:
        log.warning("realtime", detail=w)
    if applied:
        log.info("realtime", applied=applied)

    def stop(signum: int, frame: FrameType | None) -> None:
        loop.request_stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    log.info(
        "daemon starting",
        version=__version__,
        robot=cfg.robot,
        bus=cfg.can.bus,
        rate_hz=cfg.loop.rate_hz,
        controller=cfg.controller.name,
        zenoh_listen=cfg.zenoh.listen,
        config=str(config) if config else None,
    )
    try:
        code = loop.run()
    finally:
        inbound.close()
        outbound.close()
        session.close()
        notifier.close()
    log.info("daemon stopped", exit_code=code)
    return code
