"""WindowSum: the sum of the last N samples, across resets and laps of its ring."""

from __future__ import annotations

import numpy as np

from youbot_hil.control.window_sum import WindowSum


def test_sum_of_the_last_n_samples_across_resets_and_laps() -> None:
    rng = np.random.default_rng(0)
    w = WindowSum(4, (3,))
    for _ in range(6):
        w.push(rng.normal(size=3))
    w.reset()  # mid-lap: the ring keeps stale entries, which must never count
    xs = [rng.normal(size=3) for _ in range(11)]
    for k, x in enumerate(xs):
        w.push(x)
        last = xs[max(0, k - 3) : k + 1]
        assert w.n == len(last)
        np.testing.assert_allclose(w.sum, np.sum(last, axis=0), rtol=0, atol=1e-12)
