"""STKF (eqs. 4-13): convergence, covariance health, guards, and agreement with the reference."""

from __future__ import annotations

import numpy as np
import pytest

from tests.pose_noise import pose_noise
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
    noise = pose_noise(rng, 1e-3)
    f = STKF(STKFParams())
    for _ in range(3000):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w + noise())
    assert _rel(f.J, J) < 0.01


def _error_after_a_change(seed: int, q_weight: float) -> float:
    """Converge on J, then J x 3 (far outside the gate): J_hat's error 600 samples later."""
    J, rng = _linear_system(seed)
    f = STKF(STKFParams(q_weight=q_weight))
    for _ in range(1500):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w)
    for _ in range(600):
        w = rng.normal(size=8) * 0.2
        f.update(w, 3.0 * J @ w)
    return _rel(f.J, 3.0 * J)


def test_q_weight_below_one_is_what_makes_it_converge() -> None:
    """Why D8 exists: with Q = K C K^T as printed (kappa = 1), or 0.5, the gain locks after a change."""
    paper = [_error_after_a_change(seed, 1.0) for seed in range(12)]
    half = [_error_after_a_change(seed, 0.5) for seed in range(12)]
    guarded = [_error_after_a_change(seed, STKFParams().q_weight) for seed in range(12)]
    assert max(guarded) < 0.01
    assert sum(e > 0.3 for e in paper) >= 6  # 12 of 12 measured
    assert sum(e > 0.3 for e in half) >= 6  # 12 of 12 measured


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
    noise = pose_noise(rng, 1e-3)
    f = STKF(STKFParams(nis_gate=gate))
    for _ in range(1500):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w + noise())
    w = rng.normal(size=8) * 0.2
    f.update(w, J @ w + np.array([2.0, -1.5, 1.0]))  # frames of two SYNCs mixed after a stall
    worst_j, worst_p = 0.0, 0.0
    for _ in range(40):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w + noise())
        worst_j, worst_p = max(worst_j, _rel(f.J, J)), max(worst_p, f.trace_p)
    return worst_j, worst_p, f.rejected


def test_outlier_gate_keeps_one_glitch_out_of_the_estimate() -> None:
    """Why D9 exists: without the gate one glitch enters C (eq. 9), Q_k blows P up, J_hat jumps."""
    gated_j, gated_p, rejected = _glitch_damage(STKFParams().nis_gate)
    open_j, open_p, _ = _glitch_damage(1e300)
    assert rejected == 1
    assert gated_j < 0.01
    assert open_j > 3 * gated_j  # with kappa = 0.1 (D8) one glitch moves J_hat less than P:
    assert open_p > 300 * gated_p  # 890x measured: its blow-up of P is what leaves the filter open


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
    noise = pose_noise(rng, 1e-3)
    f = STKF(STKFParams())
    lam_min = np.inf
    for k in range(100_000):
        idle = (k // 5000) % 2 == 1  # long stretches of omega = 0
        w = np.zeros(8) if idle else rng.normal(size=8) * 0.2
        f.update(w, J @ w + noise())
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


def test_lambda_capped() -> None:
    J, rng = _linear_system(8)
    f = STKF(STKFParams(lambda_max=1.3, nis_gate=1e300))  # D3 alone: no outlier gate
    lams = []
    for _ in range(200):
        w = rng.normal(size=8) * 0.2
        f.update(w, J @ w + rng.normal(size=3) * 10.0)  # wild innovations
        lams.append(f.lam)
    assert min(lams) >= 1.0
    assert max(lams) == 1.3  # the cap is reached, not only respected


def test_covariance_ceiling_reached_and_held() -> None:
    """D7: excitation in two directions only; lambda and Q grow P elsewhere until the ceiling holds it."""
    J, rng = _linear_system(10)
    p = STKFParams(p_max_trace=5.0, nis_gate=1e300)
    f = STKF(p)
    basis = np.eye(8)[:2]
    traces = []
    for _ in range(3000):
        w = rng.normal(size=2) @ basis * 0.2
        f.update(w, J @ w + rng.normal(size=3) * 0.3)  # noisy: lambda > 1 often
        traces.append(f.trace_p)
    assert max(traces) == pytest.approx(p.p_max_trace)
    assert max(traces) <= p.p_max_trace * (1 + 1e-12)
    assert f.trace_p == pytest.approx(float(np.trace(f.P)), rel=1e-12)


def _sensor_filter(sigma_y: float, spec_factor: float = 1.0, **params: float) -> STKF:
    """An STKF told (spec_factor x) the pose noise that gives sigma_y on y = Delta chi / Ts."""
    ts = 0.005
    sigma_pose = spec_factor * sigma_y * ts / np.sqrt(2.0)
    return STKF(STKFParams(pose_sigma_m=sigma_pose, pose_resolution_m=0.0, **params), ts=ts)


def test_r_starts_from_the_sensor_spec() -> None:
    """D1: R = 2 (sigma^2 + q^2 / 12) / Ts^2 for a pose with noise sigma and quantum q."""
    f = STKF(STKFParams(pose_sigma_m=1e-4, pose_resolution_m=1e-5), ts=0.01)
    assert f.r == pytest.approx(2.0 * (1e-8 + 1e-10 / 12.0) / 1e-4)
    assert f.r_spec == f.r


@pytest.mark.parametrize("spec_factor", [0.2, 5.0])
def test_r_follows_the_true_noise_when_the_spec_is_wrong(spec_factor: float) -> None:
    """D1, Sage-Husa: a sensor 5x better or worse than specified; R ends near the truth, in bounds."""
    J, rng = _linear_system(11)
    sigma_y = 0.05
    noise = pose_noise(rng, sigma_y)
    f = _sensor_filter(sigma_y, spec_factor)
    fixed = _sensor_filter(sigma_y, spec_factor, r_adapt=0.0)
    for _ in range(8000):
        w = rng.normal(size=8) * 0.2
        y = J @ w + noise()
        f.update(w, y)
        fixed.update(w, y)
    assert f.r / (f.params.r_margin * sigma_y**2) == pytest.approx(1.0, rel=0.35)
    lo, hi = f.params.r_bounds
    assert lo * f.r_spec <= f.r <= hi * f.r_spec
    assert fixed.r == fixed.r_spec  # d = 0: R stays as specified


SLOW_Q = 1e-7  #: a D4 floor far below the ramp's change: what follows it is strong tracking, not Q


def test_lambda_one_in_steady_state_and_acting_on_a_ramp() -> None:
    """D10: lambda stays 1 on >= 99 % of steady steps and acts within a few steps of a ramp."""
    for seed in range(3):
        J, rng = _linear_system(seed)
        sigma_y = 1e-3
        noise = pose_noise(rng, sigma_y)
        f = _sensor_filter(sigma_y, q_floor=SLOW_Q)
        steady = []
        for k in range(6000):
            w = rng.normal(size=8) * 0.2
            f.update(w, J @ w + noise())
            if k >= 1000:
                steady.append(f.lam > 1.0)
        assert np.mean(steady) <= 0.01  # 0 measured
        D = rng.normal(size=J.shape)
        first = None
        for k in range(400):
            Jk = J + 0.5 * min(1.0, k / 200) * D  # a smooth ramp over 200 steps, then held
            w = rng.normal(size=8) * 0.2
            f.update(w, Jk @ w + noise())
            if first is None and f.lam > 1.0:
                first = k
        assert first is not None and first <= 20  # 5-12 measured
        assert _rel(f.J, Jk) < 0.01  # and the estimate followed


def test_without_fading_the_ramp_is_followed_later() -> None:
    """What lambda buys: the same ramp with lambda_max = 1 (no strong tracking) lags far behind."""

    def lag(lambda_max: float) -> float:
        J, rng = _linear_system(3)
        noise = pose_noise(rng, 1e-3)
        f = _sensor_filter(1e-3, lambda_max=lambda_max, q_floor=SLOW_Q)
        for _ in range(3000):
            w = rng.normal(size=8) * 0.2
            f.update(w, J @ w + noise())
        D = rng.normal(size=J.shape)
        errs = []
        for k in range(200):
            Jk = J + 0.5 * (k / 200) * D
            w = rng.normal(size=8) * 0.2
            f.update(w, Jk @ w + noise())
            errs.append(_rel(f.J, Jk))
        return float(np.mean(errs))

    assert lag(2.0) < 0.4 * lag(1.0)  # 0.24 measured


def _smooth_omega(k: int, phase: np.ndarray) -> np.ndarray:
    """Joint speeds as a tracking controller commands them: smooth from one cycle to the next."""
    return 0.2 * np.sin(2.0 * np.pi * 0.3 * k * 0.005 + phase)


@pytest.mark.parametrize("error", ["start", "drift"])
def test_r_sample_leaves_a_model_error_out(error: str) -> None:
    """D1: with a model error 50x the noise in the innovations, R stays near the sensor's noise.

    ``start``: J_hat(0) 30 % off; ``drift``: the tool moves at 12 mm/s that no J omega explains.
    """
    J, rng = _linear_system(12)
    sigma_y = 1e-3
    noise = pose_noise(rng, sigma_y)
    f = _sensor_filter(sigma_y)
    f.reset(0.7 * J if error == "start" else J)
    c = np.array([1.0, -0.5, 0.5]) * (1e-2 if error == "drift" else 0.0)
    phase = rng.uniform(0.0, 2.0 * np.pi, 8)
    rs, power = [], []
    for k in range(1000):
        w = _smooth_omega(k, phase)
        f.update(w, J @ w + c + noise())
        rs.append(f.r / (f.params.r_margin * sigma_y**2))
        power.append(float(f.innovation @ f.innovation) / 3.0 / sigma_y**2)
    assert max(power[:20]) > 30.0  # the model error is there: 49-57x the noise's power
    settled = rs[100:]  # R rises from the specified noise to r_margin x it within tens of samples
    assert min(settled) > 0.5 and max(settled) < 1.5  # 1.04-1.22 measured; v.v / 3 as the sample: 1.7-2.1


@pytest.mark.parametrize("spec_factor", [0.04, 25.0])
def test_r_rises_within_tens_of_samples_and_falls_slowly(spec_factor: float) -> None:
    """D1: a sensor 25x noisier than specified is found within 100 samples; a quieter one only slowly."""
    J, rng = _linear_system(13)
    sigma_y = 1e-3
    noise = pose_noise(rng, sigma_y)
    f = _sensor_filter(sigma_y, spec_factor)
    phase = rng.uniform(0.0, 2.0 * np.pi, 8)
    for k in range(100):
        w = _smooth_omega(k, phase)
        f.update(w, J @ w + noise())
    if spec_factor < 1.0:  # specified 25x too quiet (variance 625x): R must rise to the truth fast
        assert 0.5 < f.r / (f.params.r_margin * sigma_y**2) < 2.0
    else:  # specified 25x too noisy: R falls at d = r_adapt, a 2.5 s time constant (cautious)
        decay = (1.0 - f.params.r_adapt) ** 100
        assert f.r == pytest.approx(f.r_spec * decay, rel=0.05)


def test_r_uses_only_samples_that_follow_each_other() -> None:
    """D1's lag product needs consecutive samples: with a break before every sample R never moves."""
    J, rng = _linear_system(14)
    noise = pose_noise(rng, 1e-2)
    broken, joined = _sensor_filter(1e-3), _sensor_filter(1e-3)
    for _ in range(200):
        w = rng.normal(size=8) * 0.2
        y = J @ w + noise()
        broken.update(w, y, follows=False)
        joined.update(w, y)
    assert broken.r == broken.r_spec
    assert joined.r > 10.0 * joined.r_spec  # the sensor is 10x noisier than specified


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


def test_a_covariance_step_left_for_later_gives_the_same_filter_bit_for_bit() -> None:
    """settle_later: J_hat, lambda, R and the NIS at once, P(k+1) at settle() or at the next update,
    and every figure as from a whole update (with a change, so that lambda > 1 and the gate act)."""
    J, rng = _linear_system(5)
    noise = pose_noise(rng, 1e-3)
    whole, split = STKF(STKFParams()), STKF(STKFParams())
    deferred = faded = 0
    lazy = False  # the last sample's covariance step was left to this update
    for k in range(2000):
        Jk = J if k < 1200 else 1.5 * J
        w = rng.normal(size=8) * 0.2
        y = Jk @ w + noise()
        whole.update(w, y)
        faded += whole.lam > 1.0
        P_before = split.P.copy()
        split.update(w, y, settle_later=True)
        for field in ("J", "innovation"):
            assert np.array_equal(getattr(split, field), getattr(whole, field)), (k, field)
        assert (split.lam, split.r, split.nis, split.rejected) == (whole.lam, whole.r, whole.nis, whole.rejected)
        if not lazy and not whole.frozen and not np.array_equal(whole.P, P_before):
            assert np.array_equal(split.P, P_before), k  # the covariance step is really left to later
            deferred += 1
        lazy = k % 3 == 0  # the loop settles after its command; on every third sample the next update does
        if not lazy:
            split.settle()
            assert np.array_equal(split.P, whole.P) and split.trace_p == whole.trace_p, k
    split.settle()
    assert np.array_equal(split.P, whole.P)
    assert deferred > 1000
    assert faded > 0 and whole.rejected > 0  # lambda > 1 (P scaled) and the gate's refusals went through too
