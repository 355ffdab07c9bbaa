"""``firmware-sim evaluate``: an evaluation that tells estimators apart (issue 13, item 1).

Every controller (stkf, broyden, fixed_gains, frozen, oracle_nominal, oracle_true) in both modes
(paper, feedforward) on every scenario, several seeds, offline: the daemon's own ControlLoop
(youbot_hil.evaluation.offline) against the simulated youBot (sim_hardware.py), the same plant
and controller code as ``firmware-sim offline``. One run per (controller, mode, scenario, seed);
from each run three windows:

- ``transient``: the first 5 s after the setpoint was taken (its approach and the circle's start);
- ``steady``: the last lap;
- ``after_change``: the 5 s from the change on (scenarios with a change only);
- ``after_change_paired``: the same 5 s, every controller from one state: the run is the STKF's
  until HANDOVER_LEAD_S before the change, then the controller takes over (from the STKF's J_hat,
  ``TaskSpaceController.hand_over``). In ``after_change`` each controller meets the change where its
  own history has brought the redundant robot (its arm's pose, so the size and direction of a
  link or payload jump, and the direction-dependent FREN gains); here all meet the same change.
  The STKF's row is its ``after_change`` (its run is the common one).

The change comes at CHANGE_AT_S (10 s) along the circle; runs are the paper's 2 laps in 40 s
(laps_10: 10 laps in 200 s, the same speed). ``quick`` runs 1.5 laps in 30 s (steady: the last
10 s, half a lap), laps_10 unchanged. Scenarios: nominal; pose noise 0.1 and 0.5 mm
(standard deviation per axis); link_step (arm links +10 % at once); link_ramp (+10 % over 5 s);
payload (0.5 kg grasped: the tool 3 cm longer, the arm drooping 0.02 rad at joint 2, its
joints' lag 1.5x slower); wheel_slip (the base makes 90 % of the wheels' kinematic twist);
trajectory_change (a new circle, other radius, centre and height); laps_10 (ten laps, for the
base heading's drift).

Per window and seed: RMS and max of the *true* error |chi - chi_d| (the world's chi, not the
noisy measurement), recovery (after_change only: from the change until the 0.5 s moving RMS,
having left the band, is back within 1.2x its value just before the change, counted from the
end of a ramp; None when the error never comes back within the run), lambda activity (% of cycles with lambda > 1), the
median NIS of the updates (STKF: v^T S^-1 v; Broyden: its gate's v^T v / sigma2; None for the
estimators without one), the Jacobian error in the excited directions
||(J_hat - J) omega|| / ||J omega|| (omega: the command of that cycle, J: the world's now) and,
beside it, the relative Frobenius error. A row is the mean over seeds (rms_mm_sd: the sample
standard deviation of the RMS over seeds).

Seeds vary the pose noise draw, the start pose (arm joints, base position and heading) and the
probe's amplitudes, so J_hat(0) and the whole run differ from seed to seed.
"""

from __future__ import annotations

import contextlib
import gc
import math
import multiprocessing
import os
import statistics
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_sim.evaluation.offline import CIRCLE_SEQ, circle_setpoint, daemon_config
from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.kinematics import ArmGeometry, YoubotKinematics
from firmware_sim.world.plant import Plant, PlantParams
from youbot_hil.control.controller import ControllerParams
from youbot_hil.control.trajectory import Circle
from youbot_hil.evaluation import offline
from youbot_hil.evaluation.analysis import last_lap
from youbot_hil.manager.loop import ControlLoop
from youbot_hil.protocol.messages import CircleSetpoint, Setpoint

CONTROLLERS = ("stkf", "broyden", "fixed_gains", "frozen", "oracle_nominal", "oracle_true")
MODES = ("paper", "feedforward")
SCENARIOS = (
    "nominal",
    "noise_0.1mm",
    "noise_0.5mm",
    "link_step",
    "link_ramp",
    "payload",
    "wheel_slip",
    "trajectory_change",
    "laps_10",
)
CHANGES = ("link_step", "link_ramp", "payload", "wheel_slip", "trajectory_change")
WINDOWS = ("transient", "steady", "after_change", "after_change_paired")
AFTER = ("after_change", "after_change_paired")  #: the windows from the change on
FIELDS = (
    "controller",
    "mode",
    "scenario",
    "window",
    "rms_mm",
    "rms_mm_sd",
    "max_mm",
    "recovery_s",
    "lambda_active_pct",
    "nis_median",
    "j_excited_error",
)

CHANGE_AT_S = 10.0  #: time along the circle of every scenario's change
WINDOW_S = 5.0  #: length of the transient and after-change windows
RAMP_S = 5.0  #: link_ramp: +10 % over this long
HANDOVER_LEAD_S = 1.0  #: after_change_paired: the controller takes over the STKF's run this long before the change
MOVING_RMS_S = 0.5  #: recovery: the moving RMS's window
RECOVERY_BAND = 1.2  #: recovery: back within this factor of the pre-change value
LINK_CHANGE = 1.1
PAYLOAD_KG = 0.5
PAYLOAD = PlantParams(payload_droop=0.04, payload_length=0.06)  #: per kg: 0.02 rad and 3 cm at 0.5 kg
SLIP = 0.9  #: mecanum effectiveness from the change on
NEW_CENTER, NEW_RADIUS, NEW_HEIGHT = (0.1, -0.1), 0.35, 0.5  #: trajectory_change's second circle


@dataclass(frozen=True)
class Job:
    """One run."""

    controller: str
    mode: str
    scenario: str
    seed: int
    quick: bool = False  #: 1.5 laps (30 s) instead of 2 (40 s), steady = the last half lap; laps_10 unchanged
    handover: bool = False  #: the STKF's run until HANDOVER_LEAD_S before the change, then this controller's


@dataclass
class _Trace:
    """Per cycle along the trajectory, recorded by the scenario hook."""

    t: list[float]
    err: list[float]
    lam: list[float]
    nis: list[float]  # NaN where the estimator did not update or has no NIS
    jexc: list[float]
    jfro: list[float]
    phi: list[float]


def _perturbed(job: Job, params: PlantParams) -> tuple[PlantParams, ControllerParams]:
    """The seed's start pose and probe amplitudes; the scenario's plant."""
    rng = np.random.default_rng(10_000 + job.seed)
    theta = tuple(float(v) for v in rng.normal(0.0, 0.03, 5))
    base = (float(rng.normal(0.0, 0.01)), float(rng.normal(0.0, 0.01)), float(rng.normal(0.0, 0.02)))
    plant = params.model_copy(update={"initial_theta": theta, "initial_base": base})
    p = ControllerParams.model_validate({"name": job.controller})
    amp = tuple(float(a * s) for a, s in zip(p.probe.amplitude, rng.uniform(0.85, 1.15, 8), strict=True))
    ctrl = p.model_copy(
        update={
            "smc": p.smc.model_copy(update={"mode": job.mode}),
            "probe": p.probe.model_copy(update={"amplitude": amp}),
        }
    )
    return plant, ctrl


def run_job(job: Job) -> dict[str, Any]:
    """One run: per window the figures of this seed, and the base heading's drift."""
    cpu0 = time.process_time()
    laps, duration = (10.0, 200.0) if job.scenario == "laps_10" else (1.5, 30.0) if job.quick else (2.0, 40.0)
    circle = Circle(radius=0.5, height=0.55, laps=laps, duration=duration)
    plant_params, ctrl = _perturbed(job, PAYLOAD if job.scenario == "payload" else PlantParams())
    noise = {"noise_0.1mm": 1e-4, "noise_0.5mm": 5e-4}.get(job.scenario, 0.0)
    cfg = daemon_config(ctrl.model_copy(update={"name": "stkf"}) if job.handover else ctrl, 200.0)
    clock = offline.SimClock()
    plant = Plant(plant_params, YoubotKinematics())
    hw = SimulatedYoubot(plant, clock, cfg.period, noise, 1e-5, job.seed)
    truth = {"oracle_nominal": hw.nominal_jacobian, "oracle_true": hw.true_jacobian}.get(job.controller)
    nominal = ArmGeometry()
    tr = _Trace([], [], [], [], [], [], [])
    state = {"changed": False, "scale": 1.0, "handed_over": not job.handover}
    windows = _windows(job, duration, laps)  # the transient's start is the first cycle's t, added then
    everywhere = job.scenario in CHANGES  # the recovery follows the error past its window

    def hook(loop: ControlLoop, t: float | None) -> None:
        if t is None:
            return
        if not job.handover and "transient" not in windows:
            windows["transient"] = (t, t + WINDOW_S)
        if not state["handed_over"] and t >= CHANGE_AT_S - HANDOVER_LEAD_S:
            loop.controller.hand_over(ctrl, truth)
            state["handed_over"] = True
        s = job.scenario
        if s == "link_ramp" and t >= CHANGE_AT_S:
            scale = 1.0 + (LINK_CHANGE - 1.0) * min(1.0, (t - CHANGE_AT_S) / RAMP_S)
            if scale != state["scale"]:
                plant.kinematics = YoubotKinematics(nominal.scaled(scale))
                state["scale"] = scale
        elif not state["changed"] and t >= CHANGE_AT_S:
            state["changed"] = True
            if s == "link_step":
                plant.kinematics = YoubotKinematics(nominal.scaled(LINK_CHANGE))
            elif s == "payload":
                plant.set_payload(PAYLOAD_KG)
            elif s == "wheel_slip":
                plant.mecanum_effectiveness = SLIP
        tr.t.append(t)
        tr.phi.append(float(plant.state.base[2]))
        inside = any(a <= t <= b for a, b in windows.values())
        if inside or everywhere:
            e = plant.chi() - loop.tracker.chi_d
            tr.err.append(math.sqrt(float(e @ e)))
        else:
            tr.err.append(math.nan)
        if not inside:  # what only a window reads: not worked out between them (a third of a laps_10 run)
            tr.lam.append(math.nan)
            tr.nis.append(math.nan)
            tr.jexc.append(math.nan)
            tr.jfro.append(math.nan)
            return
        est = loop.controller.estimator
        J = hw.true_jacobian()
        w = loop.controller.omega
        Jw = J @ w
        n = math.sqrt(float(Jw @ Jw))
        dJw = est.J @ w - Jw
        dJ = (est.J - J).ravel()
        tr.lam.append(float(est.lam))
        nis = getattr(est, "nis", None)
        tr.nis.append(float(nis) if nis is not None and not est.frozen else math.nan)
        tr.jexc.append(math.sqrt(float(dJw @ dJw)) / n if n > 1e-6 else math.nan)
        tr.jfro.append(math.sqrt(float(dJ @ dJ)) / max(math.sqrt(float(np.vdot(J, J))), 1e-12))

    later: list[tuple[float, Setpoint]] = []
    if job.scenario == "trajectory_change":
        target = CircleSetpoint(center=NEW_CENTER, radius=NEW_RADIUS, height=NEW_HEIGHT, laps=laps, duration=duration)
        later.append((CHANGE_AT_S, Setpoint(seq=CIRCLE_SEQ + 1, target=target)))
    res = offline.run(
        cfg.manager(), hw, clock, circle_setpoint(circle), duration, truth=truth, on_cycle=hook, later=later
    )
    faults = [e["reason"] for e in res.events if e["kind"] == "fault"]
    if not job.handover:
        windows.setdefault("transient", (0.0, WINDOW_S))  # a run that never got onto its trajectory
    t = np.array(tr.t)
    err = np.array(tr.err)
    change_end = CHANGE_AT_S + (RAMP_S if job.scenario == "link_ramp" else 0.0)
    out: dict[str, Any] = {"job": job, "faults": faults, "wall_s": res.wall_s, "windows": {}}
    out["cpu_s"] = time.process_time() - cpu0
    for name, (a, b) in windows.items():
        m = (t >= a) & (t <= b)
        if not m.any() or faults:
            out["windows"][name] = None
            continue
        e = err[m]
        nis = np.array(tr.nis)[m]
        jexc = np.array(tr.jexc)[m]
        out["windows"][name] = {
            "rms_mm": float(np.sqrt(np.mean(e * e)) * 1e3),
            "max_mm": float(e.max() * 1e3),
            "recovery_s": recovery_time(t, err, CHANGE_AT_S, change_end) if name in AFTER else None,
            "lambda_active_pct": float(np.mean(np.array(tr.lam)[m] > 1.0) * 100.0),
            "nis_median": float(np.median(nis[np.isfinite(nis)])) if np.isfinite(nis).any() else None,
            "j_excited_error": float(np.mean(jexc[np.isfinite(jexc)])) if np.isfinite(jexc).any() else None,
            "j_frobenius_error": float(np.mean(np.array(tr.jfro)[m])),
        }
    out["heading_drift_deg"] = math.degrees(tr.phi[-1] - tr.phi[0]) if tr.phi else None
    del res
    gc.collect()  # the loop's cyclic garbage: the next run's gc.freeze would keep it (a worker runs many)
    return out


def _windows(job: Job, duration: float, laps: float) -> dict[str, tuple[float, float]]:
    """The run's windows (name: (start, end) in time along the trajectory), but the transient's,
    which starts at the run's first cycle on it."""
    windows: dict[str, tuple[float, float]] = {}
    if not job.handover:
        quick_steady = job.quick and job.scenario != "laps_10"
        windows["steady"] = (duration - 10.0, duration) if quick_steady else last_lap(duration, laps)
    after = (CHANGE_AT_S, CHANGE_AT_S + WINDOW_S)
    if job.scenario in CHANGES:
        if job.handover:
            windows["after_change_paired"] = after
        else:
            windows["after_change"] = after
            if job.controller == "stkf":  # the paired runs' common history is this run
                windows["after_change_paired"] = after
    return windows


def moving_rms(t: np.ndarray, err: np.ndarray, window_s: float = MOVING_RMS_S) -> np.ndarray:
    """sqrt of the mean of err^2 over the samples in (t_i - window_s, t_i], for every i."""
    c = np.concatenate(([0.0], np.cumsum(err * err)))
    lo = np.searchsorted(t, t - window_s, side="right")
    n = np.arange(1, t.size + 1) - lo
    out: np.ndarray = np.sqrt((c[1:] - c[lo]) / np.maximum(n, 1))
    return out


def recovery_time(t: np.ndarray, err: np.ndarray, t_change: float, t_done: float | None = None) -> float | None:
    """From the change's end t_done (default: t_change, a step) until the moving RMS, once it left
    RECOVERY_BAND x its value at t_change, is back.

    A ramp is counted from its end: while the links grow, chi moves by their growth itself, which no
    controller sees coming, so counted from the ramp's start even the true-model oracle needs the
    ramp's length. 0.0 when it never left the band or was back before the change ended; None when
    it never came back before the run ended.
    """
    m = moving_rms(t, err)
    before = np.nonzero(t <= t_change)[0]
    if before.size == 0:
        return None
    band = RECOVERY_BAND * float(m[before[-1]])
    after = np.nonzero(t > t_change)[0]
    out_idx = after[m[after] > band]
    if out_idx.size == 0:
        return 0.0
    back = after[(after > out_idx[0]) & (m[after] <= band)]
    if back.size == 0:
        return None
    return max(0.0, float(t[back[0]]) - (t_change if t_done is None else t_done))


def jobs(
    seeds: int,
    controllers: Sequence[str] = CONTROLLERS,
    modes: Sequence[str] = MODES,
    scenarios: Sequence[str] = SCENARIOS,
    quick: bool = False,
    paired: bool | None = None,
) -> list[Job]:
    """Every run, longest first (so that two workers finish together); ``paired``: with the runs of the
    after_change_paired window (None: unless quick)."""
    out = [Job(c, m, s, seed, quick) for s in scenarios for c in controllers for m in modes for seed in range(seeds)]
    if paired is None:
        paired = not quick
    if paired:
        out += [
            Job(c, m, s, seed, quick, handover=True)
            for s in scenarios
            if s in CHANGES
            for c in controllers
            if c != "stkf"
            for m in modes
            for seed in range(seeds)
        ]
    out.sort(key=lambda j: j.scenario != "laps_10")
    return out


def run_all(todo: Sequence[Job], workers: int | None = None, progress: bool = False) -> list[dict[str, Any]]:
    """Run the jobs over the machine's cores (a process each); ``progress``: a line per run on stderr."""
    n = max(1, min(workers or os.cpu_count() or 1, len(todo)))
    out: list[dict[str, Any]] = []
    with contextlib.ExitStack() as stack:
        if n == 1:
            done: Iterable[dict[str, Any]] = map(run_job, todo)
        else:
            pool = stack.enter_context(multiprocessing.get_context("spawn").Pool(n))
            done = pool.imap_unordered(run_job, todo, chunksize=1)
        for r in done:
            out.append(r)
            if progress:
                j = r["job"]
                print(
                    f"{len(out)}/{len(todo)} {j.controller}{' (paired)' if j.handover else ''} {j.mode} {j.scenario} "
                    f"seed {j.seed}: "
                    f"{r['cpu_s']:.1f} s CPU{' FAULT ' + '; '.join(r['faults']) if r['faults'] else ''}",
                    file=sys.stderr,
                    flush=True,
                )
    return out


def _mean(xs: Iterable[float | None]) -> float | None:
    vals = list(xs)
    if not vals or any(v is None for v in vals):
        return None
    return float(statistics.fmean(v for v in vals if v is not None))


def aggregate(results: Sequence[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The rows (FIELDS, means over seeds) and the extras (Frobenius J error, heading drift, faults)."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in results:
        j = r["job"]
        groups.setdefault((j.controller, j.mode, j.scenario), []).append(r)
    rows, extras = [], []
    paired = any(r["job"].handover for r in results)  # else the STKF's own after_change_paired is all there is
    order = {n: i for i, n in enumerate(CONTROLLERS + MODES + SCENARIOS + WINDOWS)}
    for (c, m, s), runs in sorted(groups.items(), key=lambda kv: [order[k] for k in kv[0]]):
        own = [r for r in runs if not r["job"].handover]
        for w in WINDOWS:
            if (w in AFTER and s not in CHANGES) or (w == "after_change_paired" and not paired):
                continue
            got = [r["windows"][w] for r in runs if w in r["windows"]]
            ok = [g for g in got if g is not None]
            rms = [g["rms_mm"] for g in ok]
            row: dict[str, Any] = {"controller": c, "mode": m, "scenario": s, "window": w}
            row["rms_mm"] = float(statistics.fmean(rms)) if rms else None
            row["rms_mm_sd"] = float(statistics.stdev(rms)) if len(rms) > 1 else 0.0 if rms else None
            row["max_mm"] = float(statistics.fmean(g["max_mm"] for g in ok)) if ok else None
            row["recovery_s"] = _mean(g["recovery_s"] for g in ok) if w in AFTER and ok else None
            row["lambda_active_pct"] = float(statistics.fmean(g["lambda_active_pct"] for g in ok)) if ok else None
            row["nis_median"] = _mean(g["nis_median"] for g in ok) if ok else None
            row["j_excited_error"] = _mean(g["j_excited_error"] for g in ok) if ok else None
            rows.append(row)
            recovered = sum(1 for g in ok if g["recovery_s"] is not None) if w in AFTER else None
            extras.append(
                {
                    "controller": c,
                    "mode": m,
                    "scenario": s,
                    "window": w,
                    "j_frobenius_error": _mean(g["j_frobenius_error"] for g in ok) if ok else None,
                    "seeds": len(ok),
                    "failed_runs": len(got) - len(ok),
                    "faults": sorted({f for r in runs for f in r["faults"]}),
                    "heading_drift_deg": _mean(r["heading_drift_deg"] for r in own),
                    "recovered_seeds": recovered,
                }
            )
    return rows, extras


def evaluate(
    seeds: int,
    controllers: Sequence[str] = CONTROLLERS,
    modes: Sequence[str] = MODES,
    scenarios: Sequence[str] = SCENARIOS,
    workers: int | None = None,
    quick: bool = False,
    progress: bool = False,
    paired: bool | None = None,
) -> dict[str, Any]:
    """The whole evaluation: rows, extras, and how long it took (wall, and CPU summed over the runs)."""
    t0 = time.perf_counter()
    results = run_all(jobs(seeds, controllers, modes, scenarios, quick, paired), workers, progress)
    rows, extras = aggregate(results)
    return {
        "rows": rows,
        "extras": extras,
        "seeds": seeds,
        "quick": quick,
        "paired": any(r["job"].handover for r in results),
        "runs": len(results),
        "wall_s": time.perf_counter() - t0,
        "cpu_s": sum(r["cpu_s"] for r in results),
    }


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def markdown_table(doc: dict[str, Any]) -> str:
    """The rows as a markdown table, with the Frobenius J error, heading drift and failures beside them."""
    head = (
        "| controller | mode | scenario | window | RMS (mm) | sd | max (mm) | recovery (s) | lambda>1 % | NIS median "
        "| J err excited | J err Frobenius | heading drift (deg) | seeds ok |"
    )
    lines = [head, "|" + "---|" * 14]
    for r, x in zip(doc["rows"], doc["extras"], strict=True):
        rec = _fmt(r["recovery_s"], 2)
        if r["window"] in AFTER and r["recovery_s"] is None and x["seeds"]:
            rec = f"not all ({x['recovered_seeds']}/{x['seeds']})"
        lines.append(
            "| "
            + " | ".join(
                [
                    r["controller"],
                    r["mode"],
                    r["scenario"],
                    r["window"],
                    _fmt(r["rms_mm"]),
                    _fmt(r["rms_mm_sd"]),
                    _fmt(r["max_mm"]),
                    rec,
                    _fmt(r["lambda_active_pct"], 1),
                    _fmt(r["nis_median"]),
                    _fmt(r["j_excited_error"]),
                    _fmt(x["j_frobenius_error"]),
                    _fmt(x["heading_drift_deg"], 1),
                    f"{x['seeds']}/{x['seeds'] + x['failed_runs']}",
                ]
            )
            + " |"
        )
    return "\n".join(lines)
