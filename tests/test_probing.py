"""The probe's J_hat(0): one joint at a time and back, and exact on a linear robot even with pairs lost."""

from __future__ import annotations

import numpy as np

from youbot_hil.control.probing import ProbeParams, Prober

TS = 0.005


def _probe(J: np.ndarray, skip: frozenset[int] = frozenset()) -> tuple[Prober, np.ndarray]:
    """The probe's plan on a linear robot chi = J q whose drives lag 20 ms (measured != commanded);
    the probe, having recorded every pair but ``skip``'s, and the commands it gave."""
    p = Prober(ProbeParams(), TS)
    q, w = np.zeros(8), np.zeros(8)
    commands = []
    chi_prev = J @ q
    for k in range(p.steps):
        commands.append(p.command().copy())
        w += (commands[-1] - w) * (TS / 0.02)
        q += w * TS
        chi = J @ q
        if k not in skip:  # a lost frame or a stale pose: the pair is not recorded
            p.record(w.copy(), (chi - chi_prev) / TS)
        chi_prev = chi
    return p, np.array(commands)


def _robot(seed: int) -> np.ndarray:
    J = np.random.default_rng(seed).normal(0.0, 0.3, (3, 8))
    J[:, :2] = [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]  # the base's vx, vy move the tool one to one
    return J


def test_the_probe_moves_one_joint_at_a_time_and_back_to_where_it_was() -> None:
    p, commands = _probe(_robot(1))
    assert p.done
    assert np.array_equal(p.command(), np.zeros(8))  # nothing after the plan
    assert np.all(np.count_nonzero(commands, axis=1) <= 1)
    assert np.allclose(commands.sum(axis=0), 0.0)  # +a then -a for as long: the commanded excursion is 0
    for j, a in enumerate(ProbeParams().amplitude):
        assert np.isclose(commands[:, j].max(), a) and np.isclose(commands[:, j].min(), -a)


def test_the_probe_fits_a_linear_robot_exactly_even_with_pairs_missing() -> None:
    J = _robot(2)
    p, _ = _probe(J, skip=frozenset({3, 40, 41, 200, 333}))
    assert np.allclose(p.fit(), J, atol=1e-9)


def test_a_joint_that_does_not_move_the_tool_gets_a_zero_column() -> None:
    J = _robot(3)
    J[:, 5] = 0.0
    p, _ = _probe(J)
    J0 = p.fit()
    assert np.allclose(J0[:, 5], 0.0, atol=1e-9)
    assert np.allclose(J0, J, atol=1e-9)
