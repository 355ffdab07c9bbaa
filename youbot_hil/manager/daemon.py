"""``youbot-hil run``: the controller daemon as a process (systemd Type=notify).

It loads and validates the config (an invalid file: one line per problem, exit 2, nothing
starts), sets up structlog, opens the Zenoh session, builds the driver and the loop, turns
SIGTERM and SIGINT into an orderly stop, and runs the loop in the main thread. The robot
always comes up inactive: nothing moves until an explicit activate.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from types import FrameType

import structlog

from youbot_hil import __version__, logs
from youbot_hil.config import ConfigError, load_daemon_config
from youbot_hil.hardware.canopen_master import BringUpError
from youbot_hil.hardware.driver import YoubotCanDriver
from youbot_hil.manager.loop import ControlLoop
from youbot_hil.manager.sdnotify import SdNotifier
from youbot_hil.transport.keys import Keys
from youbot_hil.transport.session import SessionError, open_session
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
    try:
        driver = YoubotCanDriver(cfg)
    except BringUpError as err:
        print(f"youbot-hil run: {err}", file=sys.stderr)
        return 2
    try:
        session = open_session(cfg.zenoh)
    except SessionError as err:
        print(f"youbot-hil run: {err}", file=sys.stderr)
        return 1
    keys = Keys(cfg.robot)
    inbound = ZenohInbound(session, keys, cfg.setpoints.queue_capacity)
    outbound = ZenohOutbound(session, keys)
    notifier = SdNotifier()
    loop = ControlLoop(cfg, driver, inbound, outbound, notifier)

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
