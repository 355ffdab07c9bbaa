"""Telemetry payloads encoded on the hot path: one typed document and one encoder per wire model.

Building a pydantic model per cycle costs tens of microseconds; these write the same JSON
straight from plain values. The state, every cycle, goes through one %-format template (written by
hand because it must be fast: about 2x faster than json's C encoder, whose float repr is most of
its cost, and a third smaller) with 9 significant digits per vector component and microseconds
for times; the others through json's C encoder. tests/test_manager_units.py validates payloads
they produce against the pydantic models of protocol.messages, which stay the one definition of
the schema; the TypedDicts below name the fields for the type checker.
"""

from __future__ import annotations

import json
import math
from typing import TypedDict

import numpy as np

from youbot_hil.protocol.mecanum import Array

_dumps = json.JSONEncoder(allow_nan=False, separators=(",", ":")).encode


class StateDoc(TypedDict):
    """StateTelemetry's fields (vectors as arrays: chi, chi_d, e, s, G of 3, omega and q of 8)."""

    k: int
    t: float
    stamp: float
    lifecycle: str
    phase: str
    controller: str
    setpoint_seq: int
    traj_t: float
    chi: Array
    chi_d: Array
    e: Array
    s: Array
    G: Array
    omega: Array
    q: Array
    late_us: float
    compute_us: float
    latency_us: float
    late_cause: str | None


_VECTORS = (("chi", 3), ("chi_d", 3), ("e", 3), ("s", 3), ("G", 3), ("omega", 8), ("q", 8))
_STATE = (
    '{"k":%d,"t":%.6f,"stamp":%.6f,"lifecycle":%s,"phase":%s,"controller":%s,"setpoint_seq":%d,"traj_t":%.6f,'
    + ",".join(f'"{name}":[{",".join(["%.9g"] * n)}]' for name, n in _VECTORS)
    + ',"late_us":%.1f,"compute_us":%.1f,"latency_us":%.1f,"late_cause":%s}'
)


class EstimatorDoc(TypedDict):
    """EstimatorTelemetry's fields."""

    k: int
    t: float
    stamp: float
    estimator: str
    J: list[list[float]]
    lam: float
    trace_p: float
    innovation: list[float]
    frozen: bool
    rejected: int
    nis: float | None
    consistency: str
    nis_window: float | None
    alignment: float | None
    excitation: list[float | None]
    failing_windows: int


#: the JSON of the few strings a state carries (lifecycle, phase, controller, late cause: a handful of
#: names each), kept so that a cycle encodes none of them; bounded, should a caller pass ever new ones
_QUOTED: dict[str | None, str] = {}
_QUOTED_MAX = 256


def _quoted(text: str | None) -> str:
    q = _QUOTED.get(text)
    if q is None:
        q = _dumps(text)
        if len(_QUOTED) < _QUOTED_MAX:
            _QUOTED[text] = q
    return q


def state_json(doc: StateDoc) -> bytes:
    """StateTelemetry; ValueError on a non-finite number (which never goes on the wire)."""
    times = (doc["t"], doc["stamp"], doc["traj_t"], doc["late_us"], doc["compute_us"], doc["latency_us"])
    # the vectors as one list of floats, without numpy's concatenate and isfinite (two arrays a cycle)
    values: list[float] = []
    for name, n in _VECTORS:
        v = doc[name]  # type: ignore[literal-required]
        part = v.tolist() if isinstance(v, np.ndarray) else list(v)
        if len(part) != n:
            raise ValueError(f"state telemetry k={doc['k']}: {name} has {len(part)} values, not {n}")
        values += part
    if not (all(map(math.isfinite, values)) and all(map(math.isfinite, times))):
        raise ValueError(f"state telemetry k={doc['k']}: a non-finite value")
    return (
        _STATE
        % (
            doc["k"], doc["t"], doc["stamp"], _quoted(doc["lifecycle"]), _quoted(doc["phase"]),
            _quoted(doc["controller"]), doc["setpoint_seq"], doc["traj_t"], *values,
            doc["late_us"], doc["compute_us"], doc["latency_us"], _quoted(doc["late_cause"]),
        )
    ).encode()  # fmt: skip


def estimator_json(doc: EstimatorDoc) -> bytes:
    """EstimatorTelemetry; ValueError on a non-finite number."""
    return _dumps(doc).encode()
