"""Percentile summaries: one helper, so the timing telemetry and every benchmark name and compute
them alike (``<name>_p50<unit>``, ``_p99``, ``_p999`` for 99.9, ``_max``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike


def key(name: str, what: str, unit: str = "") -> str:
    """``jitter_p99_us`` for ("jitter", "p99", "_us"); ``p99_us`` without a name."""
    return f"{name}_{what}{unit}" if name else f"{what}{unit}"


def _p(q: float) -> str:
    return "p" + f"{q:g}".replace(".", "")  # 99.9 -> p999


def percentiles(
    values: ArrayLike,
    name: str,
    unit: str = "",
    qs: Sequence[float] = (50, 99),
    with_max: bool = True,
    empty: float = math.nan,
) -> dict[str, float]:
    """The percentiles qs (and the maximum) of values under their keys; ``empty`` for each if there are none."""
    a = np.asarray(values, dtype=float).ravel()
    out = {key(name, _p(q), unit): empty for q in qs}
    if with_max:
        out[key(name, "max", unit)] = empty
    if a.size == 0:
        return out
    for q, v in zip(qs, np.percentile(a, list(qs)), strict=True):
        out[key(name, _p(q), unit)] = float(v)
    if with_max:
        out[key(name, "max", unit)] = float(a.max())
    return out
