"""The consistency monitor: quiet on a good estimate, firing on a wrong or dead one, and what the daemon does then."""

from __future__ import annotations

import numpy as np
import pytest

from tests.offline_loop import offline_circle
from tests.pose_noise import pose_noise
from youbot_hil.control.consistency import FAILING, ConsistencyMonitor, ConsistencyParams, chi2_mean_bounds
from youbot_hil.control.stkf import STKF, STKFParams
from youbot_hil.manager.loop import ControlLoop

SIGMA_Y = 1e-3  # noise on y = Delta chi / Ts of the linear test systems (m/s)


def test_chi2_bounds_hold_the_mean_of_chi2_samples() -> None:
    lo, hi = chi2_mean_bounds(3, 200)
    assert lo < 3.0 < hi
    means = np.random.default_rng(0).chisquare(3, size=(2000, 200)).mean(axis=1)
    outside = np.mean((means < lo) | (means > hi))
    assert outside < 0.01  # two-sided 1e-3 by construction; Wilson-Hilferty is a few per cent off


def _filter(q_floor: float = 1e-5) -> STKF:
    ts = 0.005
    sigma = SIGMA_Y * ts / np.sqrt(2.0)
    return STKF(STKFParams(pose_sigma_m=sigma, pose_resolution_m=0.0, q_floor=q_floor), ts=ts)


def _watch(f: STKF, J_world: np.ndarray, steps: int, rng: np.random.Generator, *, dead: bool = False,
           shown: np.ndarray | None = None) -> ConsistencyMonitor:  # fmt: skip
    """Feed the estimator and the monitor as the controller does: the prediction before the update."""
    m = ConsistencyMonitor(ConsistencyParams(window=200))
    noise = pose_noise(rng, SIGMA_Y)
    for _ in range(steps):
        w = rng.normal(size=8) * 0.2
        y = J_world @ w + noise()
        J_used = shown if shown is not None else f.J
        predicted = J_used @ w
        J_before = f.J.copy()
        f.update(w, y)
        if dead:  # an estimator whose update never reaches J_hat
            f.J[...] = J_before
        m.observe(w, y, predicted, f.nis, f.lam)
    return m


def test_quiet_on_a_good_estimate() -> None:
    rng = np.random.default_rng(1)
    J = rng.normal(size=(3, 8))
    f = _filter(q_floor=1e-9)  # a constant J: tuned for it (the default floor is for a moving robot's)
    _watch(f, J, 3000, rng)  # converge
    m = _watch(f, J, 2000, rng)
    assert m.verdict == "ok"
    assert m.failing_windows == 0
    assert 0.95 < m.alignment < 1.05
    lo, hi = m.nis_bounds
    assert lo < m.nis_window < hi


def test_fires_on_a_wrong_jacobian() -> None:
    """J_hat pointing the wrong way (J J_hat^+ not positive definite): misaligned, sustained."""
    rng = np.random.default_rng(2)
    J = rng.normal(size=(3, 8))
    f = _filter()
    _watch(f, J, 3000, rng)
    m = _watch(f, J, 600, rng, shown=-J)  # the controller acts on -J: the tool goes the wrong way
    assert m.verdict == "misaligned"
    assert m.sustained


def test_fires_on_a_dead_estimator() -> None:
    """The robot changes, the estimate does not follow: the innovations stay beyond what P explains.

    D10's lambda inflates P while they are biased; either lambda > 1 on most samples (fading) or,
    between its bursts, the NIS over its bound (nis_high, as measured) fails every window."""
    rng = np.random.default_rng(3)
    J = rng.normal(size=(3, 8))
    f = _filter()
    _watch(f, J, 3000, rng)
    live = _watch(f, 1.3 * J, 1200, rng)
    dead_f = _filter()
    _watch(dead_f, J, 3000, np.random.default_rng(3))
    dead = _watch(dead_f, 1.3 * J, 1200, rng, dead=True)
    assert dead.verdict in ("fading", "nis_high") and dead.sustained
    assert not live.sustained  # the live filter followed the same change


def test_unexcited_is_no_verdict() -> None:
    rng = np.random.default_rng(4)
    J = rng.normal(size=(3, 8))
    m = ConsistencyMonitor(ConsistencyParams(window=50))
    for _ in range(200):
        w = rng.normal(size=8) * 1e-4
        m.observe(w, J @ w, -J @ w, 50.0)  # wrong and inconsistent, but nothing moves
    assert m.verdict == "unexcited"
    assert m.failing_windows == 0


@pytest.mark.parametrize(("mode", "noise"), [("paper", 0.0), ("feedforward", 0.0), ("feedforward", 5e-4)])
def test_no_false_alarm_on_the_paper_circle(mode: str, noise: float) -> None:
    """Nothing fails on a good run, also with a pose 25x noisier than the default sensor spec."""
    verdicts: list[str] = []
    last_n = [0]

    def hook(loop: ControlLoop, t: float | None) -> None:
        m = loop.controller.monitor
        if t is not None and m._n < last_n[0]:  # a window just closed
            verdicts.append(m.verdict)
        last_n[0] = m._n

    res = offline_circle(hook, mode, noise=noise)
    assert len(verdicts) >= 15
    failing = [v for v in verdicts if v in FAILING]
    # noiseless: no window fails; at 0.5 mm a slow window's gain is noisy: one may, never three in a row
    assert len(failing) <= (0 if noise == 0.0 else 2), verdicts
    assert verdicts[-10:] == ["ok"] * 10  # consistent once the approach is over
    assert not [e for e in res.events if e.get("reason") == "reprobe"]


def test_wrong_estimate_in_the_loop_reprobes_and_holds() -> None:
    """J_hat spoiled mid-run (sign flipped) and its update dead: the monitor fires, the daemon probes
    again and holds where it is, no fault. (A live STKF recovers from the flip by itself: see below.)"""
    spoiled: list[float] = []

    def hook(loop: ControlLoop, t: float | None) -> None:
        if t is not None and t >= 8.0 and not spoiled:
            est = loop.controller.estimator
            est.J[...] = -est.J
            live = est.update

            def dead(omega: np.ndarray, y: np.ndarray, follows: bool = True, settle_later: bool = False) -> None:
                J = est.J.copy()
                live(omega, y, follows, settle_later)
                est.J[...] = J

            est.update = dead  # type: ignore[method-assign]
            spoiled.append(t)

    res = offline_circle(hook, "feedforward", duration=20.0)
    reprobes = [e for e in res.events if e.get("reason") == "reprobe"]
    assert len(reprobes) == 1, [e["message"] for e in res.events]
    assert reprobes[0]["detail"]["verdict"] in FAILING
    assert not [e for e in res.events if e["kind"] == "fault"]
    after = [s for s in res.states if s["phase"] == "tracking" and s["setpoint_seq"] == 0 and s["k"] > 0]
    assert len(after) > 200, "tracking (holding) after the re-probe"
    held = np.array([s["chi"] for s in after[-200:]])
    assert np.ptp(held, axis=0).max() < 0.002  # it holds where it re-probed, within 2 mm


def test_a_live_stkf_recovers_from_a_flipped_estimate_without_a_reprobe() -> None:
    flipped: list[float] = []

    def hook(loop: ControlLoop, t: float | None) -> None:
        if t is not None and t >= 8.0 and not flipped:
            loop.controller.estimator.J[...] *= -1.0
            flipped.append(t)

    res = offline_circle(hook, "feedforward", duration=14.0)
    assert not [e for e in res.events if e.get("reason") == "reprobe"]
    e_end = np.linalg.norm(np.array([s["e"] for s in res.states[-200:]]), axis=1)
    assert e_end.max() < 0.001  # tracking again to a millimetre
