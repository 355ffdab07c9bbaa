"""``firmware-sim evaluate`` tells the variants apart; its pieces: recovery, Broyden's gate, frozen, later setpoints."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from firmware_sim.evaluation import evaluate as ev
from firmware_sim.evaluation.offline import CIRCLE_SEQ, circle_setpoint, daemon_config
from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.plant import Plant
from youbot_hil.control.broyden import Broyden, BroydenParams
from youbot_hil.control.controller import ControllerParams, TaskSpaceController
from youbot_hil.control.frozen import Frozen
from youbot_hil.control.trajectory import Circle
from youbot_hil.evaluation import offline
from youbot_hil.protocol.messages import CircleSetpoint, Setpoint


@pytest.fixture(scope="module")
def link_step_rows() -> list[dict[str, object]]:
    """frozen and oracle_true, feedforward, links +10 % at once, one seed, the quick runs (both cores)."""
    out = subprocess.run(
        [
            *(sys.executable, "-m", "firmware_sim.cli", "evaluate", "--quick", "--paired", "--seeds", "1", "--json"),
            *("--controller", "frozen", "--controller", "oracle_true", "--mode", "feedforward"),
            *("--scenario", "link_step"),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    rows: list[dict[str, object]] = json.loads(out.stdout)
    return rows


def _row(rows: list[dict[str, object]], controller: str, window: str) -> dict[str, object]:
    (row,) = [r for r in rows if r["controller"] == controller and r["window"] == window]
    return row


def test_the_rows_have_exactly_the_fields(link_step_rows: list[dict[str, object]]) -> None:
    assert len(link_step_rows) == 2 * 4  # two controllers, four windows (after_change twice: own and paired)
    for r in link_step_rows:
        assert tuple(r) == ev.FIELDS
        assert r["mode"] == "feedforward" and r["scenario"] == "link_step"


def test_frozen_is_worse_than_the_true_oracle_after_a_link_change(link_step_rows: list[dict[str, object]]) -> None:
    frozen, oracle = _row(link_step_rows, "frozen", "steady"), _row(link_step_rows, "oracle_true", "steady")
    assert isinstance(frozen["rms_mm"], float) and isinstance(oracle["rms_mm"], float)
    assert frozen["rms_mm"] > 5.0 * oracle["rms_mm"]
    # the base, which a link change does not touch, carries much of the motion: about 1 % in the excited directions
    assert isinstance(frozen["j_excited_error"], float) and frozen["j_excited_error"] > 0.004
    assert oracle["j_excited_error"] == pytest.approx(0.0, abs=1e-9)


def test_the_true_oracle_recovers(link_step_rows: list[dict[str, object]]) -> None:
    after = _row(link_step_rows, "oracle_true", "after_change")
    assert isinstance(after["recovery_s"], float) and 0.0 < after["recovery_s"] < 5.0
    assert _row(link_step_rows, "oracle_true", "steady")["recovery_s"] is None  # only after a change


def test_recovery_time() -> None:
    t = np.arange(0.0, 20.0, 0.005)
    base = np.full_like(t, 1e-4)
    spike = base + np.where((t > 10.0) & (t < 12.0), 1e-2, 0.0)
    assert ev.recovery_time(t, base, 10.0) == 0.0  # never left the band
    assert ev.recovery_time(t, spike, 10.0) == pytest.approx(2.5, abs=0.02)  # the 0.5 s window clears at 12.5 s
    assert ev.recovery_time(t, base + np.where(t > 10.0, 1e-2, 0.0), 10.0) is None  # never back
    # a ramp is counted from its end: back at 12.5 s is 0.5 s after a ramp that ended at 12 s, 0 after one at 13 s
    assert ev.recovery_time(t, spike, 10.0, 12.0) == pytest.approx(0.5, abs=0.02)
    assert ev.recovery_time(t, spike, 10.0, 13.0) == 0.0


def test_without_the_paired_runs_there_is_no_paired_window() -> None:
    """--quick's default: no hand-over runs, and no row of the STKF alone in the paired window."""
    todo = ev.jobs(1, ("stkf", "frozen"), ("paper",), ("link_step",), quick=True)
    assert [(j.controller, j.handover) for j in todo] == [("stkf", False), ("frozen", False)]
    assert sum(j.handover for j in ev.jobs(1, ("stkf", "frozen"), ("paper",), ("link_step",), True, True)) == 1
    window = {"rms_mm": 1.0, "max_mm": 2.0, "recovery_s": 0.5, "lambda_active_pct": 0.0, "nis_median": None,
              "j_excited_error": 0.01, "j_frobenius_error": 0.02}  # fmt: skip
    own = {"transient": window, "steady": window, "after_change": window}
    results = [
        {"job": todo[0], "windows": own | {"after_change_paired": window}, "faults": [], "heading_drift_deg": 0.0},
        {"job": todo[1], "windows": own, "faults": [], "heading_drift_deg": 0.0},
    ]
    rows, _ = ev.aggregate(results)
    assert {r["window"] for r in rows} == {"transient", "steady", "after_change"} and len(rows) == 6
    handed = ev.Job("frozen", "paper", "link_step", 0, True, handover=True)
    rows, _ = ev.aggregate([*results, {"job": handed, "windows": {"after_change_paired": window}, "faults": []}])
    assert sorted(r["controller"] for r in rows if r["window"] == "after_change_paired") == ["frozen", "stkf"]


def test_the_broyden_gate_refuses_a_glitch_and_takes_a_change() -> None:
    rng = np.random.default_rng(3)
    J = rng.normal(size=(3, 8))
    b = Broyden(BroydenParams(), J.copy())
    for _ in range(300):  # a consistent stream: the gate's statistic sits near chi-square(3)
        w = rng.normal(size=8)
        b.update(w, J @ w + rng.normal(0.0, 1e-3, 3))
    nis = []
    for _ in range(200):
        w = rng.normal(size=8)
        b.update(w, J @ w + rng.normal(0.0, 1e-3, 3))
        nis.append(b.nis)
    assert 1.0 < float(np.median(nis)) < 4.0
    before = b.J.copy()
    w = rng.normal(size=8)
    b.update(w, J @ w + 1.0)  # one glitch
    assert b.rejected == 1 and np.array_equal(b.J, before)
    b.update(w, J @ w)  # back to normal: the run of refused samples ends
    before = b.J.copy()
    J2 = 1.2 * J  # a real change persists: taken from the nis_persist-th sample on
    for _ in range(b.params.nis_persist):
        w = rng.normal(size=8)
        b.update(w, J2 @ w)
    assert b.rejected == b.params.nis_persist  # the glitch and the change's first nis_persist - 1 samples
    assert not np.array_equal(b.J, before)


def test_in_the_paired_window_frozen_does_worse_than_the_true_oracle(
    link_step_rows: list[dict[str, object]],
) -> None:
    frozen = _row(link_step_rows, "frozen", "after_change_paired")
    oracle = _row(link_step_rows, "oracle_true", "after_change_paired")
    assert isinstance(frozen["rms_mm"], float) and isinstance(oracle["rms_mm"], float)
    assert frozen["rms_mm"] > 1.1 * oracle["rms_mm"]
    # frozen at the STKF's J_hat of 1 s before the change: right before it, 10 % off after it
    assert isinstance(frozen["j_excited_error"], float) and frozen["j_excited_error"] > 0.004


def test_a_hand_over_keeps_the_estimate_and_changes_the_variant() -> None:
    ctrl = TaskSpaceController(ControllerParams(name="stkf"), 0.005)
    J = np.arange(24.0).reshape(3, 8) / 24.0
    ctrl.estimator.reset(J)
    stkf = ctrl.estimator
    ctrl.hand_over(ControllerParams(name="fixed_gains"))
    assert ctrl.estimator is stkf and ctrl.gains.name == "fixed" and ctrl.name == "fixed_gains"  # STKF kept
    ctrl.hand_over(ControllerParams(name="frozen"))
    assert isinstance(ctrl.estimator, Frozen) and np.array_equal(ctrl.estimator.J, J) and ctrl.gains.name == "fren"
    ctrl.hand_over(ControllerParams(name="broyden"))
    assert isinstance(ctrl.estimator, Broyden) and np.array_equal(ctrl.estimator.J, J)
    truth = np.ones((3, 8))
    ctrl.hand_over(ControllerParams(name="oracle_true"), lambda: truth)
    assert np.array_equal(ctrl.estimator.J, truth)  # the oracle knows: it takes no estimate over


def test_frozen_never_moves_its_estimate() -> None:
    J0 = np.arange(24.0).reshape(3, 8)
    f = Frozen(J0)
    f.update(np.ones(8), np.zeros(3))
    assert np.array_equal(f.J, J0) and np.allclose(f.innovation, -J0.sum(axis=1))
    ctrl = TaskSpaceController(ControllerParams(name="frozen"), 0.005)
    assert isinstance(ctrl.estimator, Frozen)


def test_the_offline_runner_follows_a_later_setpoint() -> None:
    first = Circle(radius=0.3, height=0.55, laps=0.5, duration=8.0)
    cfg = daemon_config(ControllerParams(), 200.0)
    clock = offline.SimClock()
    hw = SimulatedYoubot(Plant(), clock, cfg.period)
    new = CircleSetpoint(center=(0.1, -0.1), radius=0.2, height=0.5, laps=0.5, duration=8.0)
    res = offline.run(
        cfg.manager(), hw, clock, circle_setpoint(first), 8.0, later=[(2.0, Setpoint(seq=CIRCLE_SEQ + 1, target=new))]
    )
    t, chi_d = res.history.t, res.history.chi_d
    assert t[-1] >= 8.0 and np.all(np.diff(t) > 0.0)  # one time axis through both setpoints
    end = chi_d[-1]
    assert np.hypot(end[0] - 0.1, end[1] + 0.1) == pytest.approx(0.2, abs=1e-3) and end[2] == pytest.approx(
        0.5, abs=1e-3
    )
    assert res.states[-1]["setpoint_seq"] == CIRCLE_SEQ + 1
