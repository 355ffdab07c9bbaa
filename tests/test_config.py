"""Configuration: defaults, the shipped file, and the promised error lines."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from youbot_hil.infra.settings import DATA_DIR as CONFIG_DIR
from youbot_hil.system.config import ConfigError, DaemonConfig, load_daemon_config


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "youbot_hil.cli.main", *args], check=False, capture_output=True, text=True
    )


def test_shipped_config_equals_embedded_defaults() -> None:
    assert load_daemon_config(CONFIG_DIR / "youbot.toml") == DaemonConfig()


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[loop]\nrate_hz = -5\n", "loop.rate_hz: Input should be greater than 0"),
        ("[loop]\nratehz = 200\n", "loop.ratehz: Extra inputs are not permitted"),
        ("[can]\nbus = 'udp_mc:x'\n", "can.bus: 'udp_mc:x': expected socketcan:CHANNEL"),
        (
            "[controller.stkf]\nlambda_max = 0.5\n",
            "controller.stkf.lambda_max: Input should be greater than or equal to 1",
        ),
        ("[controller.smc]\nepsilon = nan\n", "controller.smc.epsilon: Input should be a finite number"),
        (
            "[supervision]\npose_hold_s = 1.0\npose_fault_s = 0.5\n",
            "supervision: pose_fault_s must exceed",
        ),
        ("robot = 'a b'\n", "robot: String should match pattern"),
        ("[loop\n", "(syntax)"),
    ],
)
def test_invalid_file_fails_with_file_field_reason(tmp_path: Path, text: str, expected: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_daemon_config(f)
    assert f"{f}: {expected}" in str(err.value)
    res = _cli("config", "check", str(f))
    assert res.returncode == 2
    assert expected in res.stderr


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    res = _cli("config", "check", str(tmp_path / "nope.toml"))
    assert res.returncode == 2
    assert "nope.toml: (file): No such file or directory" in res.stderr


def test_relative_paths_are_relative_to_the_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    f = tmp_path / "sub" / "c.toml"
    (tmp_path / "sub" / "drive.eds").write_bytes((CONFIG_DIR / "youbot_drive.eds").read_bytes())
    f.write_text("[canopen]\ndrive_eds = 'drive.eds'\n")
    assert load_daemon_config(f).canopen.drive_eds == tmp_path / "sub" / "drive.eds"


def test_schema_cli_prints_config_and_messages() -> None:
    res = _cli("schema")
    assert res.returncode == 0
    doc = json.loads(res.stdout)
    assert "DaemonConfig" in doc["config"]
    for name in ("Setpoint", "Command", "StateTelemetry", "Event", "Status", "SimFault"):
        assert name in doc["messages"]
    one = json.loads(_cli("schema", "Command").stdout)
    assert one["title"] == "Command"


def test_an_unstable_sliding_mode_boundary_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "fast.toml"
    f.write_text("[loop]\nrate_hz = 200.0\n[controller.smc]\nepsilon = 0.005\n")  # Ts / eps = 1: unstable
    with pytest.raises(ConfigError) as err:
        load_daemon_config(f)
    assert "unstable at 200 Hz (Ts / eps = 1.00 > 0.5): use epsilon >= 0.01" in str(err.value)
    f.write_text("[loop]\nrate_hz = 100.0\n[controller.smc]\nepsilon = 0.02\n")
    assert load_daemon_config(f).controller.smc.epsilon == 0.02
