"""Telemetry payloads encoded on the hot path: one typed document and one encoder per wire model.

Building a pydantic model per cycle costs tens of microseconds; these write the same JSON
straight from plain values (json's C encoder). tests/test_manager_units.py validates payloads they
produce against the pydantic models of protocol.messages, which stay the one definition of the
schema; the TypedDicts below name the fields for the type checker.
"""

from __future__ import annotations

import json
from typing import TypedDict

_dumps = json.JSONEncoder(allow_nan=False, separators=(",", ":")).encode


class StateDoc(TypedDict):
    """StateTelemetry's fields."""

    k: int
    t: float
    stamp: float
    lifecycle: str
    phase: str
    controller: str
    setpoint_seq: int
    traj_t: float
    chi: list[float]
    chi_d: list[float]
    e: list[float]
    s: list[float]
    G: list[float]
    omega: list[float]
    q: list[float]
    late_us: float
    compute_us: float
    latency_us: float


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
    hk_eig: list[float | None]
    frozen: bool
    rejected: int


def state_json(doc: StateDoc) -> bytes:
    """StateTelemetry; ValueError on a non-finite number (which never goes on the wire)."""
    return _dumps(doc).encode()


def estimator_json(doc: EstimatorDoc) -> bytes:
    """EstimatorTelemetry; ValueError on a non-finite number."""
    return _dumps(doc).encode()
