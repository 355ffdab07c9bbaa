"""The step benchmark reports its fields and holds no growing memory (no timing asserted)."""

from __future__ import annotations

import numpy as np
import pytest

from youbot_hil.bench import step
from youbot_hil.control.controller import ControllerParams, TaskSpaceController


def test_bench_step_reports_and_does_not_grow_memory() -> None:
    r = step.run(steps=1500, block=250, asleep_steps=60)
    for key in ("median_us", "p99_us", "reference_median_us", "speedup_vs_reference", "alloc_growth_bytes"):
        assert key in r
    assert r["median_us"] > 0 and r["reference_median_us"] > 0 and r["after_sleep_median_us"] > 0
    assert r["alloc_growth_bytes"] == 0


def test_the_allocation_check_sees_a_step_that_keeps_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    kept: list[np.ndarray] = []
    plain = TaskSpaceController.step

    def leaky(self: TaskSpaceController, *args: np.ndarray) -> np.ndarray:
        kept.append(np.zeros(4))  # 32 bytes of data a step never gives back
        return plain(self, *args)

    monkeypatch.setattr(TaskSpaceController, "step", leaky)
    J, x = step._inputs(step.ALLOC_STEPS, 0)
    assert step.allocation_growth(ControllerParams(), J, x, where=__file__) >= 1500 * 32
