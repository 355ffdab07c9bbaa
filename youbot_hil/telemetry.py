"""Telemetry payloads encoded on the hot path, one function per wire model.

Building a pydantic model per cycle costs tens of microseconds; these write the same JSON
straight from the loop's arrays (json.dumps in C). tests/test_telemetry.py validates every
payload they produce against the pydantic model, which stays the one definition of the schema.
"""

from __future__ import annotations

import json
import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
_dumps = json.JSONEncoder(allow_nan=False, separators=(",", ":")).encode


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def state_json(
    k: int,
    t: float,
    stamp: float,
    lifecycle: str,
    phase: str,
    controller: str,
    setpoint_seq: int,
    traj_t: float,
    chi: Array,
    chi_d: Array,
    e: Array,
    s: Array,
    G: Array,
    omega: Array,
    q: Array,
    late_us: float,
    compute_us: float,
    latency_us: float,
) -> bytes:
    """StateTelemetry."""
    return _dumps(
        {
            "k": k,
            "t": t,
            "stamp": stamp,
            "lifecycle": lifecycle,
            "phase": phase,
            "controller": controller,
            "setpoint_seq": setpoint_seq,
            "traj_t": traj_t,
            "chi": chi.tolist(),
            "chi_d": chi_d.tolist(),
            "e": e.tolist(),
            "s": s.tolist(),
            "G": G.tolist(),
            "omega": omega.tolist(),
            "q": q.tolist(),
            "late_us": late_us,
            "compute_us": compute_us,
            "latency_us": latency_us,
        }
    ).encode()


def estimator_json(
    k: int,
    t: float,
    stamp: float,
    estimator: str,
    J: Array,
    lam: float,
    trace_p: float,
    innovation: Array,
    hk_eig: tuple[float, float],
    frozen: bool,
    rejected: int,
) -> bytes:
    """EstimatorTelemetry."""
    return _dumps(
        {
            "k": k,
            "t": t,
            "stamp": stamp,
            "estimator": estimator,
            "J": J.tolist(),
            "lam": lam,
            "trace_p": trace_p,
            "innovation": innovation.tolist(),
            "hk_eig": [_finite(hk_eig[0]), _finite(hk_eig[1])],
            "frozen": frozen,
            "rejected": rejected,
        }
    ).encode()
