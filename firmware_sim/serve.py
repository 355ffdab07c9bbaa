"""``firmware-sim`` serving the bus: the emulator, its Zenoh link, signals, until stopped."""

from __future__ import annotations

import signal
import sys
import threading
import time
from types import FrameType

import can
import structlog

from firmware_sim.config import EmulatorConfig
from firmware_sim.emulator import Emulator
from firmware_sim.faults import FaultError, load_scenario
from firmware_sim.link import SimLink
from youbot_hil.infra import realtime
from youbot_hil.infra.zenoh_session import SessionError, open_session
from youbot_hil.protocol.keys import Keys

log = structlog.get_logger("firmware_sim.serve")


def serve(cfg: EmulatorConfig, with_zenoh: bool = True) -> int:
    """Serve cfg.can.bus until SIGTERM/SIGINT; exit code."""
    from firmware_sim.bus.attach import serve_emulator_bus

    session = None
    if with_zenoh:  # before SCHED_FIFO: Zenoh's threads stay normal, so what a sender floods them
        try:  # with never runs at the drives' priority
            session = open_session(cfg.zenoh)
        except SessionError as err:
            print(f"firmware-sim: {err}", file=sys.stderr)
            return 1
    if cfg.sched_fifo:  # before the bus: a hub I/O thread (hub_io = "thread") inherits it
        _, warnings = realtime.apply(True, cfg.rt_priority, False, None)
        for w in warnings:
            log.warning("realtime", detail=w)
    try:
        bus, close_bus, hub = serve_emulator_bus(cfg)
    except (can.CanError, OSError, ValueError) as err:
        if session is not None:
            session.close()
        print(f"firmware-sim: cannot serve {cfg.can.bus}: {err}", file=sys.stderr)
        return 1
    link = SimLink(session, Keys(cfg.robot)) if session is not None else None
    emu = Emulator(cfg, bus, on_event=link.event if link else None, on_truth=link.truth if link else None)
    if cfg.scenario is not None:
        try:
            emu.faults.load(load_scenario(cfg.scenario), emu.clock())
        except (OSError, ValueError) as err:
            close_bus()
            print(f"firmware-sim: scenario {cfg.scenario}: {err}", file=sys.stderr)
            return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    emu.start()
    log.info(
        "serving",
        bus=cfg.can.bus,
        robot=cfg.robot,
        hub=hub is not None,
        zenoh=cfg.zenoh.listen if link else None,
    )
    try:
        while not stop.is_set():
            emu.poll(0.01)  # frames, due replies and node timers wake it earlier; faults wait at most 10 ms
            if link is not None:
                now = time.monotonic()
                for f in link.faults():
                    if isinstance(f, str):
                        link.rejected(f, {}, now)
                        continue
                    try:
                        emu.inject(f)
                    except FaultError as err:
                        link.rejected(str(err), f.model_dump(exclude_none=True), now)
                    except Exception as err:  # last resort: a fault injection never ends the emulator
                        log.exception("fault injection failed", fault=f.fault)
                        link.rejected(f"fault injection failed: {type(err).__name__}", {"fault": f.fault}, now)
                link.flush(now)
    finally:
        s = emu.stats
        log.info(
            "stopping", frames_rx=s.frames_rx, frames_tx=s.frames_tx, syncs=s.syncs, dropped=s.dropped,
            sdo_requests=s.sdo_requests, malformed=s.malformed, tx_errors=s.tx_errors,
        )  # fmt: skip
        if link is not None:
            link.close()
        if session is not None:
            session.close()
        close_bus()
    return 0
