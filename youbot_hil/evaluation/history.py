"""``youbot-hil plot``: a run's RunHistory rebuilt from a recording, and its Fig. 4.

The samples are the ``telemetry/state`` messages of one trajectory: one setpoint followed while
active (holds for a stale pose included), so a recording may hold several segments (the last
one is used unless told otherwise). When the emulator's ground truth was recorded, the Jacobian
error of each estimator sample is taken against the truth sample nearest in stamp, and each
state sample gets the error of the estimator sample nearest in stamp.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from youbot_hil.evaluation.analysis import Array, RunHistory, TrackingMetrics, jacobian_rel_error, tracking_metrics
from youbot_hil.protocol.messages import EstimatorTelemetry, SimTruth, StateTelemetry
from youbot_hil.record.reader import Progress, Recording
from youbot_hil.record.schemas import schema_name

STATE, ESTIMATOR, TRUTH = schema_name(StateTelemetry), schema_name(EstimatorTelemetry), schema_name(SimTruth)


@dataclass(frozen=True)
class RecordedRun:
    """One tracking segment of a recording."""

    history: RunHistory
    stamps: Array  #: wall-clock stamp (s) of each sample
    segment: int
    segments: int
    metrics: TrackingMetrics
    complete: bool = True  #: the file ended as a finished recording does (its footer read)
    truncated: str | None = None  #: where and why reading stopped early, for a killed recording


def _nearest(sorted_t: Array, t: Array) -> NDArray[np.intp]:
    """Index into sorted_t (not empty) of the element nearest to each t."""
    if len(sorted_t) == 1:
        return np.zeros(len(t), dtype=np.intp)
    i = np.clip(np.searchsorted(sorted_t, t), 1, len(sorted_t) - 1)
    nearest: NDArray[np.intp] = np.where(t - sorted_t[i - 1] <= sorted_t[i] - t, i - 1, i)
    return nearest


def _by_stamp(stamps: list[float], values: list[Array]) -> tuple[Array, Array]:
    order = np.argsort(stamps, kind="stable")
    return np.asarray(stamps)[order], np.asarray(values)[order]


def recorded_run(path: Path, segment: int = -1, progress: Progress | None = None) -> RecordedRun:
    """The RunHistory of one trajectory (segment -1: the last); ValueError if the recording has none.

    A segment is one setpoint followed while active: it ends when a new setpoint starts, the
    robot leaves active, or its trajectory clock restarts. Holds for a stale pose stay inside.
    """
    rec = Recording(path, progress)
    rows: list[list[tuple[float, float, StateTelemetry]]] = []
    est_t: list[float] = []
    est_j: list[Array] = []
    truth_t: list[float] = []
    truth_j: list[Array] = []
    last: tuple[int, float] | None = None  # (setpoint seq, traj_t) of the previous sample kept
    for m in rec.messages():
        if m.schema == STATE:
            s = StateTelemetry.model_validate_json(m.data)
            if s.lifecycle != "active" or s.phase not in ("tracking", "holding"):
                last = None  # holding for a stale pose is part of the trajectory; anything else ends it
                continue
            if last is None or s.setpoint_seq != last[0] or s.traj_t < last[1]:  # a new trajectory
                rows.append([])
            last = (s.setpoint_seq, s.traj_t)
            rows[-1].append((s.stamp, s.traj_t, s))
        elif m.schema == ESTIMATOR:
            e = EstimatorTelemetry.model_validate_json(m.data)
            est_t.append(e.stamp)
            est_j.append(np.asarray(e.J, dtype=float))
        elif m.schema == TRUTH:
            tr = SimTruth.model_validate_json(m.data)
            truth_t.append(tr.stamp)
            truth_j.append(np.asarray(tr.J, dtype=float))
    if not rows:
        raise ValueError(f"{path}: no telemetry/state in phase tracking")
    seg = rows[segment]
    stamps = np.array([r[0] for r in seg])
    history = RunHistory(
        t=np.array([r[1] for r in seg]),
        chi=np.array([r[2].chi for r in seg]),
        chi_d=np.array([r[2].chi_d for r in seg]),
        G=np.array([r[2].G for r in seg]),
        omega=np.array([r[2].omega for r in seg]),
    )
    if est_t and truth_t:
        et, ej = _by_stamp(est_t, est_j)
        tt, tj = _by_stamp(truth_t, truth_j)
        truth_of = _nearest(tt, et)
        err = np.array([jacobian_rel_error(ej[i], tj[truth_of[i]]) for i in range(len(et))])
        history.jacobian_error = err[_nearest(et, stamps)]
    metrics = tracking_metrics(history, float(history.t[0]), float(history.t[-1]))
    return RecordedRun(history, stamps, segment % len(rows), len(rows), metrics, rec.complete, rec.truncated)


def history_from_mcap(path: Path, segment: int = -1) -> RunHistory:
    """Just the RunHistory of recorded_run."""
    return recorded_run(path, segment).history
