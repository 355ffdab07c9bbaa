"""STKF (eqs. 4-13): convergence, covariance health, guards, and agreement with the reference."""

from __future__ import annotations

import numpy as np
import pytest

from youbot_hil.bench.reference_step import ReferenceStep
from youbot_hil.control.controller import ControllerParams, TaskSpaceController
from youbot_hil.control.stkf import STKF, STKFParams


def _linear_system(seed: int) -> tuple[np.ndarray, np.random.Generator]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(3, 8)), rng


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_converges_to_true_jacobian_from_zero(seed: int) -> None:
    J, rng = _linear_system(seed)
    f = STKF(STKFParams())
    for _ in range(3000):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w + rng.normal(size=3) * 1e-3)
    assert _rel(f.J, J) < 0.01


def _final_error(seed: int, q_weight: float) -> float:
    J, rng = _linear_system(seed)
    f = STKF(STKFParams(q_weight=q_weight))
    for _ in range(3000):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w + rng.normal(size=3) * 1e-3)
    return _rel(f.J, J)


def test_q_weight_below_one_is_what_makes_it_converge() -> None:
    """Why D8 exists: with Q = K C K^T exactly as printed, some random systems never converge."""
    paper = [_final_error(seed, 1.0) for seed in range(12)]
    guarded = [_final_error(seed, 0.5) for seed in range(12)]
    assert max(guarded) < 0.01
    assert sum(e > 0.3 for e in paper) >= 1


def test_tracks_a_jacobian_change_with_fading() -> None:
    J, rng = _linear_system(4)
    f = STKF(STKFParams())
    for _ in range(1500):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w)
    J2 = 1.2 * J + 0.3 * rng.normal(size=J.shape)
    lams = []
    for _ in range(300):
        w = rng.normal(size=8) * 0.2
        f.update(w, J2 @ w)
        lams.append(f.lam)
    assert max(lams) > 1.0  # the fading factor reacted
    assert _rel(f.J, J2) < 0.01


def _glitch_damage(gate: float) -> tuple[float, float, int]:
    """Converge, feed one inconsistent sample, go on: worst J error and trace P after it."""
    J, rng = _linear_system(8)
    f = STKF(STKFParams(nis_gate=gate))
    for _ in range(1500):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w + rng.normal(size=3) * 1e-3)
    w = rng.normal(size=8) * 0.2
    f.update(w, J @ w + np.array([2.0, -1.5, 1.0]))  # frames of two SYNCs mixed after a stall
    worst_j, worst_p = 0.0, 0.0
    for _ in range(40):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w + rng.normal(size=3) * 1e-3)
        worst_j, worst_p = max(worst_j, _rel(f.J, J)), max(worst_p, f.trace_p)
    return worst_j, worst_p, f.rejected


def test_outlier_gate_keeps_one_glitch_out_of_the_estimate() -> None:
    """Why D9 exists: without the gate one glitch enters C (eq. 9), Q_k blows P up, J_hat jumps."""
    gated_j, gated_p, rejected = _glitch_damage(STKFParams().nis_gate)
    open_j, open_p, _ = _glitch_damage(1e300)
    assert rejected == 1
    assert gated_j < 0.01
    assert open_j > 10 * gated_j
    assert open_p > 10 * gated_p


def test_outlier_gate_lets_a_persistent_change_through() -> None:
    J, rng = _linear_system(9)
    p = STKFParams()
    f = STKF(p)
    for _ in range(1500):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w)
    J2 = 3.0 * J  # far outside the gate: every sample of the new system is an "outlier" at first
    for _ in range(600):
        w = rng.normal(size=8) * 0.2
        f.update(w, J2 @ w)
    assert p.nis_persist - 1 <= f.rejected < 50
    assert _rel(f.J, J2) < 0.01


def test_covariance_symmetric_positive_definite_finite_over_1e5_steps() -> None:
    J, rng = _linear_system(5)
    f = STKF(STKFParams())
    lam_min = np.inf
    for k in range(100_000):
        idle = (k // 5000) % 2 == 1  # long stretches of omega = 0
        w = np.zeros(8) if idle else rng.normal(size=8) * 0.2
        f.update(w, J @ w + rng.normal(size=3) * 1e-3)
        lam_min = min(lam_min, f.lam)
        if k % 10_000 == 9_999:
            P = f.P
            assert np.all(np.isfinite(P))
            assert np.array_equal(P, P.T)
            assert np.linalg.eigvalsh(P).min() > 0.0
    assert lam_min >= 1.0
    assert np.all(np.isfinite(f.J))
    assert _rel(f.J, J) < 0.01
    assert abs(f.trace_p - np.trace(f.P)) < 1e-9 * max(1.0, f.trace_p)


def test_freeze_below_excitation_changes_nothing() -> None:
    J, rng = _linear_system(6)
    f = STKF(STKFParams(omega_min=1e-3))
    for _ in range(50):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w)
    J_before, P_before = f.J.copy(), f.P.copy()
    f.update(np.full(8, 1e-5), np.ones(3))
    assert f.frozen
    assert np.array_equal(f.J, J_before)
    assert np.array_equal(f.P, P_before)


def test_eq25_condition_reported_inside_0_2() -> None:
    J, rng = _linear_system(7)
    f = STKF(STKFParams())
    for _ in range(200):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w)
        lo, hi = f.hk_eig
        assert 0.0 <= lo <= hi < 2.0
        HK = np.kron(np.eye(3), w[None, :]) @ f._K
        eig = np.sort(np.linalg.eigvals(HK).real)
        assert lo == pytest.approx(eig[0], abs=1e-9)
        assert hi == pytest.approx(eig[-1], abs=1e-9)


def test_lambda_capped() -> None:
    J, rng = _linear_system(8)
    f = STKF(STKFParams(lambda_max=1.3, nis_gate=1e300))  # D3 alone: no outlier gate
    for _ in range(200):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w + rng.normal(size=3) * 10.0)  # wild innovations
        assert 1.0 <= f.lam <= 1.3


def test_fast_step_equals_line_by_line_reference() -> None:
    params = ControllerParams()
    rng = np.random.default_rng(9)
    J0 = rng.normal(size=(3, 8)) * 0.5
    J_true = J0 + 0.2 * rng.normal(size=(3, 8))
    fast = TaskSpaceController(params, 0.005)
    fast.has_estimate = True
    fast.start()
    fast.estimator.reset(J0)
    ref = ReferenceStep(params, J0)
    chi = np.zeros(3)
    fast.step(chi, np.zeros(8), np.zeros(3), np.zeros(3))
    ref.e_prev = chi - np.zeros(3)
    worst = 0.0
    for k in range(3000):
        w = rng.normal(size=8) * 0.1 if k % 400 < 300 else np.zeros(8)
        new = chi + J_true @ w * 0.005 + rng.normal(size=3) * 1e-5
        if k in (1000, 2000):  # a pose spike of one sample: two outliers for D9, in and out
            new = new + 0.01
        if k in (1001, 2001):
            new = new - 0.01
        d = np.array([np.sin(k * 0.01), np.cos(k * 0.01), 0.5]) * 0.01
        a = fast.step(new, w, d, np.zeros(3)).copy()
        b = ref.step(new, chi, w, d, np.zeros(3), 0.005)
        worst = max(worst, float(np.abs(a - b).max()))
        chi = new
    assert worst < 1e-9
    assert np.allclose(fast.estimator.J, ref.Jv.reshape(3, 8), atol=1e-9)
    assert fast.estimator.rejected == 4  # both spikes, in and out, were refused by both
