"""``youbot-hil inspect``: what a recording holds and where it has holes.

Per channel: count, rate, the median interval between messages and the gaps longer than a
factor times it (on publish_time, the sources' own clocks, so the recorder's scheduling does
not show up as a gap). Drops: telemetry carries the cycle counter k and events a sequence
number per source, so a missing message shows as a hole in the sequence. CAN frames are
counted per identifier, and gaps are looked for per identifier (a cyclic PDO's period),
since the bus as a whole is bursty. Also the metadata: versions, recording and recorder stats.
Memory grows with the number of messages (8 bytes each), not with their size.
"""

from __future__ import annotations

from array import array
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from youbot_hil.record.reader import Progress, Recording
from youbot_hil.record.schemas import CAN_TOPIC, INVALID_TOPIC

MIN_FOR_GAPS = 10  #: fewer messages than this: too few for a typical interval


def _holes(values: array[int], step: int | None) -> dict[str, int]:
    """Values missing from a counter that rises by step (None: its median rise); resets: falls."""
    d = np.diff(np.frombuffer(values, dtype=np.int64))
    rising = d[d > 0]
    resets = int((d <= 0).sum())
    if rising.size == 0:
        return {"drops": 0, "resets": resets}
    step = step or int(np.median(rising.astype(np.float64)))
    return {"drops": int((rising // step - 1)[rising > step].sum()), "resets": resets}


def _gaps(times_ns: array[int], factor: float) -> dict[str, Any]:
    t = np.sort(np.frombuffer(times_ns, dtype=np.int64))
    if t.size < MIN_FOR_GAPS:
        return {"median_interval_ms": None, "gaps": 0, "max_gap_s": None}
    dt = np.diff(t)
    med = float(np.median(dt))
    big = dt > factor * med if med > 0 else np.zeros(dt.shape, dtype=bool)
    return {"median_interval_ms": med / 1e6, "gaps": int(big.sum()), "max_gap_s": float(dt.max()) / 1e9}


def _iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, UTC).isoformat(timespec="milliseconds")


def inspect(path: Path, gap_factor: float = 5.0, progress: Progress | None = None) -> dict[str, Any]:
    """The report of a recording, as a JSON-ready dict."""
    rec = Recording(path, progress)
    schema_of: dict[str, str] = {}
    log_first: dict[str, int] = {}
    log_last: dict[str, int] = {}
    counts: dict[str, int] = {}
    pub: dict[str, array[int]] = {}
    k_seq: dict[str, array[int]] = {}
    event_seq: dict[tuple[str, str], array[int]] = {}
    can_times: dict[int, array[int]] = {}
    can_error = can_extended = 0
    invalid: dict[str, int] = {}
    for m in rec.messages():
        topic = m.topic
        if topic not in counts:
            counts[topic] = 0
            schema_of[topic] = m.schema
            log_first[topic] = m.log_time
            pub[topic] = array("q")
        counts[topic] += 1
        log_last[topic] = m.log_time
        if topic == CAN_TOPIC:
            frame = m.json()
            can_times.setdefault(frame["id"], array("q")).append(m.publish_time)
            can_error += frame["error"]
            can_extended += frame["extended"]
            continue
        pub[topic].append(m.publish_time)
        doc = m.json()
        if not isinstance(doc, dict):
            continue
        if topic == INVALID_TOPIC:
            invalid[doc["key"]] = invalid.get(doc["key"], 0) + 1
        elif isinstance(doc.get("k"), int):
            k_seq.setdefault(topic, array("q")).append(doc["k"])
        elif isinstance(doc.get("seq"), int) and isinstance(doc.get("source"), str):
            event_seq.setdefault((topic, doc["source"]), array("q")).append(doc["seq"])
    channels = []
    for topic, n in counts.items():
        span = (log_last[topic] - log_first[topic]) / 1e9
        row: dict[str, Any] = {
            "topic": topic,
            "schema": schema_of[topic],
            "count": n,
            "rate_hz": (n - 1) / span if span > 0 else None,
        }
        if topic == CAN_TOPIC:
            per_id = {i: _gaps(t, gap_factor) for i, t in can_times.items()}
            row["gaps"] = sum(g["gaps"] for g in per_id.values())
            worst = [g["max_gap_s"] for g in per_id.values() if g["max_gap_s"] is not None]
            row["max_gap_s"] = max(worst) if worst else None
            row["median_interval_ms"] = None
        else:
            row.update(_gaps(pub[topic], gap_factor))
        if topic in k_seq:
            row.update(_holes(k_seq[topic], None))
        sources = {src: _holes(seq, 1) for (t, src), seq in event_seq.items() if t == topic}
        if sources:
            row["drops"] = sum(r["drops"] for r in sources.values())
            row["drops_by_source"] = {src: r["drops"] for src, r in sources.items()}
        channels.append(row)
    first = min(log_first.values(), default=0)
    last = max(log_last.values(), default=0)
    ids = sorted(can_times, key=lambda i: -len(can_times[i]))
    meta = {name: value for name, value in rec.metadata.items() if name != "config"}
    if "config" in rec.metadata:
        meta["config"] = {"path": rec.metadata["config"].get("path", "")}
    return {
        "file": str(path),
        "complete": rec.complete,
        "truncated": rec.truncated,
        "start": _iso(first) if counts else None,
        "end": _iso(last) if counts else None,
        "duration_s": (last - first) / 1e9,
        "messages": sum(counts.values()),
        "gap_factor": gap_factor,
        "channels": channels,
        "can": {
            "frames": counts.get(CAN_TOPIC, 0),
            "identifiers": len(can_times),
            "error_frames": can_error,
            "extended": can_extended,
            "by_id": {f"0x{i:03X}": len(can_times[i]) for i in ids},
        },
        "invalid": invalid,
        "metadata": meta,
    }


def summary_rows(report: dict[str, Any]) -> list[dict[str, Any]]:
    """One table row per channel, for the terminal."""
    return [
        {
            "topic": c["topic"],
            "schema": c["schema"],
            "count": c["count"],
            "rate_hz": c["rate_hz"] if c["rate_hz"] is not None else "",
            "gaps": c["gaps"],
            "max_gap_s": c["max_gap_s"] if c["max_gap_s"] is not None else "",
            "drops": c.get("drops", ""),
        }
        for c in report["channels"]
    ]
