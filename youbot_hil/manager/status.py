"""The loop's state as the world sees it: the telemetry of a cycle and the status queryable's answer.

Read-only views of the loop (``LoopView``: what of it these read): which numbers go into
``…/telemetry/state`` (every cycle), ``…/telemetry/estimator`` and ``…/telemetry/timing``
(decimated) and ``…/status``. Kept apart from the loop so that the loop reads as read, update, write.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from youbot_hil import __version__
from youbot_hil.control.controller import TaskSpaceController
from youbot_hil.control.tracking import Tracker
from youbot_hil.hardware.interface import Hardware, NodeIdentity
from youbot_hil.infra.sdnotify import SdNotifier
from youbot_hil.manager.collector import Collector
from youbot_hil.manager.controller_setup import ControllerSetup
from youbot_hil.manager.inputs import Inputs
from youbot_hil.manager.lifecycle import Lifecycle, State
from youbot_hil.manager.reporter import Outbound, Reporter
from youbot_hil.manager.settings import Clock, ManagerSettings
from youbot_hil.manager.timing import LoopStats
from youbot_hil.protocol.messages import Status, TimingTelemetry
from youbot_hil.protocol.telemetry import estimator_json, state_json


@dataclass
class Counters:
    """What the status reports besides the lifecycle."""

    cycles: int = 0
    faults: int = 0
    bringups: int = 0
    status_queries: int = 0
    telemetry_not_finite: int = 0  #: telemetry samples not published: they held a non-finite value


class LoopView(Protocol):
    """What telemetry and status read of the loop (ControlLoop has these)."""

    s: ManagerSettings
    k: int
    period: float
    clock: Clock
    lifecycle: Lifecycle
    controller: TaskSpaceController
    tracker: Tracker
    hw: Hardware
    stats: LoopStats
    inputs: Inputs
    out: Outbound
    reporter: Reporter
    counters: Counters
    notifier: SdNotifier
    collector: Collector
    identities: tuple[NodeIdentity, ...]
    setup: ControllerSetup


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def publish_telemetry(loop: LoopView, now: float) -> None:
    """This cycle's state telemetry, and the estimator's and the timing's when their turn comes."""
    tel, k, st = loop.s.telemetry, loop.k, loop.lifecycle.state
    if st is State.UNCONFIGURED:
        return
    stamp = loop.clock.wall()
    ctrl, tr, fb, stats = loop.controller, loop.tracker, loop.hw.feedback, loop.stats
    if k % tel.state_decimation == 0:
        try:  # a non-finite value never goes on the wire; the supervisor faults on it with the reason
            state = state_json(
                {
                    "k": k,
                    "t": now,
                    "stamp": stamp,
                    "lifecycle": st.value,
                    "phase": tr.phase,
                    "controller": ctrl.name,
                    "setpoint_seq": tr.seq,
                    "traj_t": tr.t,
                    "chi": fb.chi,
                    "chi_d": tr.chi_d,
                    "e": ctrl.e,
                    "s": ctrl.smc.s,
                    "G": ctrl.gains.G,
                    "omega": tr.omega,
                    "q": fb.q,
                    "late_us": stats.last_jitter_us,
                    "compute_us": stats.last_compute_us,
                    "latency_us": stats.last_latency_us,
                    "late_cause": stats.late_cause,
                }
            )
        except ValueError:
            loop.counters.telemetry_not_finite += 1
        else:
            loop.out.state(state)
        stats.late_cause = None  # said once
    if k % tel.estimator_decimation == 0:
        est, mon = ctrl.estimator, ctrl.monitor
        try:
            doc = estimator_json(
                {
                    "k": k,
                    "t": now,
                    "stamp": stamp,
                    "estimator": est.name,
                    "J": est.J.tolist(),
                    "lam": est.lam,
                    "trace_p": est.trace_p,
                    "innovation": est.innovation.tolist(),
                    "frozen": est.frozen,
                    "rejected": est.rejected,
                    "nis": _finite(est.nis),
                    "consistency": mon.verdict,
                    "nis_window": _finite(mon.nis_window),
                    "alignment": _finite(mon.alignment),
                    "excitation": [_finite(mon.excitation[0]), _finite(mon.excitation[1])],
                    "failing_windows": mon.failing_windows,
                }
            )
        except ValueError:
            loop.counters.telemetry_not_finite += 1
        else:
            loop.out.estimator(doc)
    if k % tel.timing_decimation == 0:
        s = stats.summary()
        inbound = loop.inputs.inbound
        timing = TimingTelemetry(
            k=k,
            t=now,
            stamp=stamp,
            rate_hz=loop.s.loop.rate_hz,
            period_us=loop.period * 1e6,
            jitter_p50_us=s.jitter_p50_us,
            jitter_p99_us=s.jitter_p99_us,
            jitter_max_us=s.jitter_max_us,
            compute_us=stats.last_compute_us,
            compute_p99_us=s.compute_p99_us,
            feedback_latency_us=s.latency_p50_us,
            overruns=stats.overruns,
            skipped_periods=stats.skipped,
            missed_frames={str(n): c for n, c in loop.hw.missed_frames().items()},
            lost_frames={str(n): c for n, c in loop.hw.lost_frames().items()},
            tx_errors=fb.tx_error_cycles,
            inbound_dropped=inbound.dropped,
            inbound_ring_full=inbound.ring_full,
            overruns_by_cause={c: n for c, n in stats.overruns_by_cause.items() if n},
            skipped_by_cause={c: n for c, n in stats.skipped_by_cause.items() if n},
            gc_collections=tuple(loop.collector.collections),
        )
        loop.out.timing(timing.model_dump_json().encode())


def status(loop: LoopView) -> Status:
    """What the status queryable answers."""
    inputs, frames = loop.inputs, loop.hw.frame_counts()
    return Status(
        robot=loop.s.robot,
        stamp=loop.clock.wall(),
        lifecycle=loop.lifecycle.state.value,
        phase=loop.tracker.phase,
        controller=loop.controller.name,
        faults=list(loop.lifecycle.faults),
        counters={
            **loop.counters.__dict__,
            "watchdog_pings": loop.notifier.pings,
            "estops": inputs.estops,
            "setpoints_accepted": inputs.setpoints_accepted,
            "commands_accepted": inputs.commands_accepted,
            "rejected": inputs.rejected,
            "rejections_summed": loop.reporter.rejections_summed,
            "inbound_dropped": inputs.inbound.dropped,
            "inbound_ring_full": inputs.inbound.ring_full,
            "events_dropped": loop.out.events_dropped,
            "telemetry_dropped": loop.out.telemetry_dropped,
            "overruns": loop.stats.overruns,
            "skipped_periods": loop.stats.skipped,
            **{f"overruns_{c}": n for c, n in loop.stats.overruns_by_cause.items()},
            **{f"skipped_{c}": n for c, n in loop.stats.skipped_by_cause.items()},
            "frames_rx": frames[0],
            "frames_tx": frames[1],
        },
        config={
            **loop.s.summary,
            "identities": [
                {
                    "node": n.node_id,
                    "name": n.name,
                    "vendor": f"0x{n.vendor:08X}",
                    "product": f"0x{n.product:08X}",
                    "revision": f"0x{n.revision:08X}",
                    "serial": f"0x{n.serial:08X}",
                }
                for n in loop.identities
            ],
            "joint_limits": {
                "from": loop.setup.joint_limits_from,
                "min_deg": [round(math.degrees(x), 3) for x in loop.controller.params.actuators.joint_min],
                "max_deg": [round(math.degrees(x), 3) for x in loop.controller.params.actuators.joint_max],
            },
        },
        version=__version__,
    )


def status_json(loop: LoopView) -> bytes:
    """The status, encoded."""
    return status(loop).model_dump_json().encode()
