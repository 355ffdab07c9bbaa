"""bench zenoh's setpoints: at stratified phases of the daemon's deadline grid, not at random ones."""

from __future__ import annotations

import random

import pytest

from youbot_hil.bench.zenoh_latency import at_phase, stratified_phases


def test_every_nth_of_the_period_gets_one_phase_in_a_shuffled_order() -> None:
    phases = stratified_phases(200, random.Random(1))
    assert sorted(int(p * 200) for p in phases) == list(range(200))
    assert phases != sorted(phases)


@pytest.mark.parametrize("phase", [0.0, 0.25, 0.999])
def test_a_put_lands_at_its_phase_of_the_grid_and_never_before_it_is_due(phase: float) -> None:
    t_grid, period = 1234.5678, 0.005
    rng = random.Random(2)
    for _ in range(500):
        not_before = t_grid + rng.uniform(-1.0, 10.0)
        t = at_phase(t_grid, period, not_before, phase)
        assert not_before - 1e-9 <= t < not_before + period
        k = (t - t_grid) / period
        assert k - phase == pytest.approx(round(k - phase), abs=1e-6)
