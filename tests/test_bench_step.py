"""The step benchmark reports its fields and holds no growing memory (no timing asserted)."""

from __future__ import annotations

from youbot_hil.bench import step


def test_bench_step_reports_and_does_not_grow_memory() -> None:
    r = step.run(steps=1500, block=250)
    for key in ("median_us", "p99_us", "reference_median_us", "speedup_vs_reference", "alloc_growth_bytes"):
        assert key in r
    assert r["median_us"] > 0 and r["reference_median_us"] > 0
    assert r["alloc_growth_bytes"] == 0
