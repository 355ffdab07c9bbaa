"""``youbot-hil bench step``: one controller step, against the line-by-line reference.

Both implementations are fed the same input stream (a random 3x8 linear plant under random
excitation, so the estimator always updates) and timed in interleaved blocks in the same
process, so machine noise hits both alike; medians and the ratio are what to quote. A second
pass under tracemalloc checks that steps do not allocate memory that stays.
"""

from __future__ import annotations

import gc
import itertools
import time
import tracemalloc
from dataclasses import dataclass
from typing import Any

import numpy as np

from youbot_hil.bench.reference_step import ReferenceStep
from youbot_hil.control.controller import ControllerParams, TaskSpaceController
from youbot_hil.infra.stats import percentiles

TS = 0.005
ALLOC_STEPS = 6500  #: steps the allocation check runs: a warm-up and four windows


@dataclass
class _Inputs:
    chi: np.ndarray
    omega: np.ndarray
    chi_d: np.ndarray
    chi_d_dot: np.ndarray


def _inputs(n: int, seed: int) -> tuple[np.ndarray, _Inputs]:
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(3, 8)) * 0.5
    omega = rng.normal(size=(n, 8)) * 0.1
    chi = np.cumsum(omega @ J.T * TS + rng.normal(size=(n, 3)) * 1e-5, axis=0)
    t = np.arange(n) * TS
    chi_d = np.stack([0.01 * np.sin(t), 0.01 * np.cos(t), np.zeros(n)], axis=1)
    return J, _Inputs(chi, omega, chi_d, np.zeros((n, 3)))


def _fast(params: ControllerParams, J0: np.ndarray) -> TaskSpaceController:
    c = TaskSpaceController(params, TS)
    c.has_estimate = True
    c.start()
    c.estimator.reset(J0)
    return c


def after_sleep_ns(params: ControllerParams, J0: np.ndarray, x: _Inputs, steps: int) -> list[int]:
    """The fast step timed as the loop runs it: after sleeping one period before each step.

    On these virtual machines a thread that slept finds its caches cold: the same step costs 2-4x what
    it costs back to back (a spin-wait in place of the sleep, 1.5x; one that streams 64 MB through the
    caches, as much as the sleep), and that, not the warm figure, is what a 200 Hz process pays each
    cycle for every line it runs.
    """
    c = _fast(params, J0)
    c.step(x.chi[0], x.omega[0], x.chi_d[0], x.chi_d_dot[0])
    clock, sleep = time.perf_counter_ns, time.sleep
    out: list[int] = []
    for k in range(1, steps + 1):
        sleep(TS)
        t0 = clock()
        c.step(x.chi[k], x.omega[k], x.chi_d[k], x.chi_d_dot[k])
        out.append(clock() - t0)
    return out


def run(steps: int = 20_000, block: int = 500, seed: int = 0, asleep_steps: int = 1000) -> dict[str, Any]:
    """Time both implementations, and the fast one after a period asleep; returns the JSON fields."""
    params = ControllerParams()
    J, x = _inputs(steps + 1, seed)
    J0 = J + 0.1 * np.random.default_rng(seed + 1).normal(size=J.shape)
    fast, ref = _fast(params, J0), ReferenceStep(params, J0)
    fast.step(x.chi[0], x.omega[0], x.chi_d[0], x.chi_d_dot[0])  # first step sets chi_prev
    fast_ns: list[int] = []
    ref_ns: list[int] = []
    clock = time.perf_counter_ns
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for start in range(1, steps + 1, block):
            end = min(start + block, steps + 1)
            for k in range(start, end):  # the fast step, one block
                a, w, d, dd = x.chi[k], x.omega[k], x.chi_d[k], x.chi_d_dot[k]
                t0 = clock()
                fast.step(a, w, d, dd)
                fast_ns.append(clock() - t0)
            for k in range(start, end):  # the reference, the same block
                t0 = clock()
                ref.step(x.chi[k], x.chi[k - 1], x.omega[k], x.chi_d[k], x.chi_d_dot[k], TS)
                ref_ns.append(clock() - t0)
        asleep = np.asarray(after_sleep_ns(params, J0, x, min(asleep_steps, steps))[20:]) / 1e3
    finally:
        if gc_was:
            gc.enable()
    f = np.asarray(fast_ns[100:]) / 1e3
    r = np.asarray(ref_ns[100:]) / 1e3
    growth = allocation_growth(params, J0, _inputs(ALLOC_STEPS, seed)[1])
    median = float(np.median(f))
    ref_median = float(np.median(r))
    return {
        "benchmark": "step",
        "steps": steps,
        "median_us": median,
        **percentiles(f, "", "_us", (99,), with_max=False),
        "reference_median_us": ref_median,
        **percentiles(r, "reference", "_us", (99,), with_max=False),
        "speedup_vs_reference": ref_median / median,
        "after_sleep_median_us": float(np.median(asleep)),
        "after_sleep_ratio": float(np.median(asleep)) / median,
        "period_us": TS * 1e6,
        "median_pct_of_period": 100.0 * median / (TS * 1e6),
        "alloc_growth_bytes": growth,
        "goal": {"speedup_min": 2.0, "median_max_us": 50.0, "alloc_growth_max_bytes": 0},
        "pass": ref_median / median >= 2.0 and median <= 50.0 and growth <= 0,
    }


def allocation_growth(
    params: ControllerParams, J0: np.ndarray, x: _Inputs, where: str = "*/youbot_hil/control/*"
) -> int:
    """Growth of memory held by the control code between equal windows of steps.

    Only allocations made from ``where`` (the control package) count, so the measurement's own
    objects do not; comparing windows cancels the constant set of live scalars a step replaces. CPython's
    float free list keeps a freed float's block (and its allocation site) alive, so one window
    may show a float more than the last, and which one depends on what ran before in the process
    (seen: one float more in two windows in a row after other tests): a leak grows in every window,
    so the smallest of three consecutive growths is reported.
    """
    c = _fast(params, J0)
    if len(x.chi) < ALLOC_STEPS:
        raise ValueError(f"the allocation check needs {ALLOC_STEPS} steps of input")
    only_control = [tracemalloc.Filter(True, where)]

    def steps(a: int, b: int) -> tracemalloc.Snapshot:
        for k in range(a, b):
            c.step(x.chi[k], x.omega[k], x.chi_d[k], x.chi_d_dot[k])
        gc.collect()
        return tracemalloc.take_snapshot().filter_traces(only_control)

    tracemalloc.start()
    try:
        steps(0, 500)
        windows = [steps(500 + i * 1500, 2000 + i * 1500) for i in range(4)]
    finally:
        tracemalloc.stop()
    growth = [sum(s.size_diff for s in b.compare_to(a, "filename")) for a, b in itertools.pairwise(windows)]
    return max(0, min(growth))
