"""The offline closed loop on the paper's circle: the method against its baselines."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_sim.evaluation.offline import OfflineSpec, run_offline
from firmware_sim.evaluation.sim_hardware import SimulatedYoubot
from firmware_sim.world.plant import Plant
from tests.offline_loop import offline_circle
from youbot_hil.control.controller import ControllerParams
from youbot_hil.control.estimator import Array
from youbot_hil.evaluation.offline import SimClock
from youbot_hil.hardware.interface import DriveCommand
from youbot_hil.manager.loop import ControlLoop


@pytest.fixture(scope="module")
def paper_runs() -> dict[str, float]:
    return {
        name: run_offline(OfflineSpec(controller=ControllerParams(name=name))).metrics.rms_error_mm
        for name in ("stkf", "oracle_nominal", "fixed_gains")
    }


def test_stkf_within_1_5x_of_oracle_nominal(paper_runs: dict[str, float]) -> None:
    assert paper_runs["stkf"] <= 1.5 * paper_runs["oracle_nominal"]


def test_stkf_fren_below_fixed_gains(paper_runs: dict[str, float]) -> None:
    assert paper_runs["stkf"] < paper_runs["fixed_gains"]


def test_tracks_the_circle_to_millimetres(paper_runs: dict[str, float]) -> None:
    assert paper_runs["stkf"] < 8.0  # paper mode's lag, about atanh(v) eps / G


def test_feedforward_beats_paper_mode(paper_runs: dict[str, float]) -> None:
    params = ControllerParams()
    ff = params.model_copy(update={"smc": params.smc.model_copy(update={"mode": "feedforward"})})
    assert run_offline(OfflineSpec(controller=ff)).metrics.rms_error_mm < 0.5 * paper_runs["stkf"]


def _feedforward(name: str) -> float:
    p = ControllerParams(name=name)  # type: ignore[arg-type]
    ff = p.model_copy(update={"smc": p.smc.model_copy(update={"mode": "feedforward"})})
    return run_offline(OfflineSpec(controller=ff)).metrics.rms_error_mm


def test_feedforward_stkf_near_the_true_oracle_and_a_frozen_estimate_is_not() -> None:
    """Where the estimate matters (feedforward), the bound the STKF meets is one a dead estimator fails."""
    oracle, stkf, frozen = _feedforward("oracle_true"), _feedforward("stkf"), _feedforward("frozen")
    assert stkf <= 1.5 * oracle
    assert frozen > 1.5 * oracle  # J_hat(0) of the probe, never updated


def test_offline_cli_json_and_plot(tmp_path: Path) -> None:
    fig = tmp_path / "fig4.png"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "firmware_sim.cli",
            "offline",
            "--controller",
            "broyden",
            "--duration",
            "8",
            "--laps",
            "2",
            "--json",
            "--plot",
            str(fig),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    result = json.loads(out.stdout)
    for key in ("rms_error_mm", "max_error_mm", "jacobian_rel_error", "steps", "wall_s"):
        assert key in result
    assert result["controller"] == "broyden"
    assert result["steps"] > 8 * 200
    assert fig.stat().st_size > 10_000
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


class _WatchedYoubot(SimulatedYoubot):
    """The simulated youBot, noting the estimator's covariance as each command reaches the drives."""

    def __init__(self, plant: Plant, clock: SimClock, period: float, noise: float) -> None:
        super().__init__(plant, clock, period, noise)
        self.loop: ControlLoop | None = None
        self.at_write: list[tuple[int, float]] = []  # (cycle, trace P) when the cycle's command was written

    def write(self, command: DriveCommand, omega: Array) -> None:
        if self.loop is not None:
            self.at_write.append((self.loop.k, self.loop.controller.estimator.trace_p))
        super().write(command, omega)


def test_the_drives_get_their_command_before_the_estimators_covariance_step() -> None:
    """The loop settles the STKF's P(k+1) after the write (only the next cycle needs it): at the write
    P is still P(k) on every cycle the estimator took a sample, by the cycle's end it is P(k+1)."""
    after: dict[int, float] = {}
    made: list[_WatchedYoubot] = []

    def hardware(plant: Plant, clock: SimClock, period: float, noise: float) -> _WatchedYoubot:
        made.append(_WatchedYoubot(plant, clock, period, noise))
        return made[-1]

    def hook(loop: ControlLoop, t: float | None) -> None:
        made[0].loop = loop
        after[loop.k] = loop.controller.estimator.trace_p

    offline_circle(hook, duration=6.0, hardware=hardware)
    changed = [k for k, p in made[0].at_write if k in after and after[k] != p]
    # 6 s: the probe (about 2.9 s), then tracking, every cycle a sample the STKF takes
    assert len(changed) > 300, len(changed)
