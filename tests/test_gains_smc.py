"""FREN gains (eq. 31, Table 1) and the sliding-mode law (eqs. 26-29)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbot_hil.control.gains import FREN, TABLE1_BETA, FixedGains, FRENParams
from youbot_hil.control.smc import SlidingModeLaw, SMCParams

errors = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=3, max_size=3)


@given(errors)
@settings(max_examples=300, deadline=None)
def test_memberships_sum_to_one_and_gains_stay_in_table1_range(e: list[float]) -> None:
    f = FREN()
    mu = f.memberships(np.array(e))
    assert mu.shape == (3, 5)
    assert np.all(mu >= 0.0) and np.all(mu <= 1.0)
    assert np.allclose(mu.sum(axis=1), 1.0)
    G = f.update(np.array(e)).copy()
    for axis in range(3):
        assert min(TABLE1_BETA[axis]) <= G[axis] <= max(TABLE1_BETA[axis])
    assert np.allclose(G, (mu * np.array(TABLE1_BETA)).sum(axis=1))  # eq. 31 from the memberships


def test_linguistic_labels_follow_table1() -> None:
    a = 0.01
    f = FREN(FRENParams(width=(a, a, a)))
    # rows of Table 1 are PL, PS (printed beta_NL), Ze, NS, NL
    cases = {"PL": (3 * a, 4), "PS": (a, 3), "Ze": (0.0, 2), "NS": (-a, 1), "NL": (-3 * a, 0)}
    for label, (e, col) in cases.items():
        G = f.update(np.full(3, e))
        assert np.allclose(G, [row[col] for row in TABLE1_BETA]), label
    # PS of G_x is 0.85 and NL of G_x is 0.15: the printed second row label beta_NL is beta_PS
    assert f.update(np.array([a, 0.0, 0.0]))[0] == 0.85


def test_fixed_gains_ignore_error() -> None:
    g = FixedGains()
    assert np.array_equal(g.update(np.array([1.0, -1.0, 0.3])), g.update(np.zeros(3)))


@given(errors, errors)
@settings(max_examples=200, deadline=None)
def test_nu_bounded_per_axis_in_paper_mode(e: list[float], e2: list[float]) -> None:
    params = SMCParams(mode="paper", epsilon=0.005)
    law = SlidingModeLaw(params, np.full(8, 10.0))
    J = np.random.default_rng(0).normal(size=(3, 8))
    law.step(np.array(e), np.full(3, 1.25), J, np.zeros(3))
    law.step(np.array(e2), np.full(3, 1.25), J, np.zeros(3))
    assert np.all(np.abs(law.nu) <= 1.0)
    assert np.allclose(law.nu, -np.tanh((np.array(e2) - np.array(e) + 1.25 * np.array(e2)) / params.epsilon))


def test_pseudo_inverse_realises_nu_and_limits_keep_direction() -> None:
    rng = np.random.default_rng(1)
    J = rng.normal(size=(3, 8))
    params = SMCParams(damping=1e-4, epsilon=0.005)
    law = SlidingModeLaw(params, np.full(8, 100.0))
    om = law.step(np.array([0.001, -0.002, 0.0005]), np.ones(3), J, np.zeros(3)).copy()
    assert np.allclose(J @ om, law.nu, atol=1e-6)  # eq. 29: J J^+ nu = nu for full row rank
    limits = np.full(8, 0.05)
    tight = SlidingModeLaw(params, limits)
    om2 = tight.step(np.array([0.001, -0.002, 0.0005]), np.ones(3), J, np.zeros(3)).copy()
    assert np.all(np.abs(om2) <= limits + 1e-12)
    assert tight.scale < 1.0
    assert np.allclose(om2 / np.linalg.norm(om2), om / np.linalg.norm(om))  # same direction


def test_feedforward_adds_desired_velocity() -> None:
    J = np.random.default_rng(2).normal(size=(3, 8))
    v = np.array([0.1, -0.05, 0.02])
    paper = SlidingModeLaw(SMCParams(mode="paper"), np.full(8, 100.0))
    ff = SlidingModeLaw(SMCParams(mode="feedforward"), np.full(8, 100.0))
    paper.step(np.zeros(3), np.ones(3), J, v)
    ff.step(np.zeros(3), np.ones(3), J, v)
    assert np.allclose(paper.nu, 0.0)
    assert np.allclose(ff.nu, v)


def test_variable_damping_grows_towards_a_singularity() -> None:
    """Away from a singularity delta is `damping`; at one (rank 2) it is `damping_max`; in between it grows."""
    p = SMCParams(damping=0.02, damping_max=0.1, singular_threshold=0.1)
    law = SlidingModeLaw(p, np.full(8, 100.0))
    U = np.linalg.qr(np.random.default_rng(3).normal(size=(8, 3)))[0].T  # orthonormal rows
    deltas = []
    for sigma_min in (1.0, 0.1, 0.05, 0.0):
        J = np.diag([1.0, 0.8, sigma_min]) @ U  # singular values 1, 0.8, sigma_min
        law.step(np.array([0.001, 0.0, 0.001]), np.ones(3), J, np.zeros(3))
        deltas.append(law.damping2)
    assert deltas[0] == pytest.approx(p.damping**2)
    assert deltas[1] == pytest.approx(p.damping**2, rel=1e-6)  # at the threshold: not yet
    assert deltas[1] < deltas[2] < deltas[3]
    assert deltas[3] == pytest.approx(p.damping_max**2)
    J = np.diag([1.0, 0.8, 0.0]) @ U
    om = law.step(np.array([0.0, 0.0, 0.01]), np.ones(3), J, np.zeros(3))
    # bounded at the singularity: a damped least-squares step never exceeds |nu| / (2 delta)
    assert np.linalg.norm(om) <= np.linalg.norm(law.nu) / (2.0 * p.damping_max) + 1e-12
