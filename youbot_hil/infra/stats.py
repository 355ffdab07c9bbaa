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


def _linear(a: np.ndarray, qs: Sequence[float]) -> list[float]:
    """``np.percentile(a, qs)`` (its default, linear method), bit for bit: written out because the loop
    summarises its timing window (3 x 2000 samples) in a cycle, and np.percentile's generality costs 7x
    what one ``np.partition`` at the needed ranks and numpy's own interpolation formula do."""
    n = a.size
    if any(not 0.0 <= q <= 100.0 for q in qs):
        raise ValueError("percentiles must be in the range [0, 100]")
    if np.isnan(a).any():  # numpy's answer (nan) and its warnings, unchanged
        return [float(v) for v in np.percentile(a, list(qs))]
    pos = [q / 100.0 * (n - 1) for q in qs]  # numpy's virtual index for the linear method
    lo = [min(math.floor(x), n - 1) for x in pos]
    s = np.partition(a, sorted({*lo, *(min(i + 1, n - 1) for i in lo)}))
    out = []
    for x, i in zip(pos, lo, strict=True):
        below, above, t = float(s[i]), float(s[min(i + 1, n - 1)]), x - i
        d = above - below
        out.append(above - d * (1.0 - t) if t >= 0.5 else below + d * t)  # numpy's _lerp
    return out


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
    for q, v in zip(qs, _linear(a, qs), strict=True):
        out[key(name, _p(q), unit)] = v
    if with_max:
        out[key(name, "max", unit)] = float(a.max())
    return out
