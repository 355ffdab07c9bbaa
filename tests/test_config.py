"""Configuration: defaults, the shipped file, and the promised error lines."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from youbot_hil.infra.config_files import DATA_DIR as CONFIG_DIR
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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("drive_eds = 'garbage.eds'", "canopen.drive_eds: cannot read EDS {dir}/garbage.eds: File contains"),
        ("pose_eds = '/nowhere/pose.eds'", "canopen.pose_eds: cannot read EDS /nowhere/pose.eds: No such file"),
        ("drive_eds = 'empty.eds'", "canopen.drive_eds: EDS {dir}/empty.eds lacks object(s) 0x1000"),
        ("listen = ['tcp/127.0.0.1']", "zenoh.listen: 'tcp/127.0.0.1': expected tcp/HOST:PORT"),
        ("connect = ['bogus']", "zenoh.connect: 'bogus' is not PROTOCOL/ADDRESS"),
        ("listen = ['tcp/127.0.0.1:99999']", "zenoh.listen: 'tcp/127.0.0.1:99999': port '99999' is not a number"),
        ("rate_hz = 1000.0", "loop.rate_hz: 1000 Hz needs 342 % of the 1000 kbit/s bus"),
    ],
)
def test_bad_files_and_endpoints_are_config_errors_and_nothing_opens(tmp_path: Path, text: str, expected: str) -> None:
    (tmp_path / "garbage.eds").write_text("not an EDS\n[[[\n")
    (tmp_path / "empty.eds").write_text("")
    port = _free_port()
    f = tmp_path / "bad.toml"
    section = expected.split(".", 1)[0]  # the error names the section the bad line is in
    listen = "" if section == "zenoh" else f"[zenoh]\nlisten = ['tcp/127.0.0.1:{port}']\n"
    f.write_text(f"{listen}[{section}]\n{text}\n")
    want = f"{f}: {expected.format(dir=tmp_path)}"
    res = _cli("config", "check", str(f))
    assert res.returncode == 2 and want in res.stderr, res.stderr
    run = _cli("run", "--config", str(f))  # the daemon: the same line, exit 2, no traceback, no port
    assert run.returncode == 2 and want in run.stderr and "Traceback" not in run.stderr, run.stderr
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # nobody listened on it


def test_the_bus_budget_names_the_ceiling_and_can_be_waived_for_a_hub(tmp_path: Path) -> None:
    f = tmp_path / "fast.toml"
    f.write_text("[loop]\nrate_hz = 300.0\n")
    with pytest.raises(ConfigError) as err:
        load_daemon_config(f)
    assert "the ceiling is 289 Hz (80 % load at 230 Hz)" in str(err.value)
    f.write_text("[loop]\nrate_hz = 300.0\n[can]\nignore_bus_budget = true\n")
    assert load_daemon_config(f).loop.rate_hz == 300.0
    f.write_text("[loop]\nrate_hz = 280.0\n")  # under the ceiling
    assert load_daemon_config(f).loop.rate_hz == 280.0


@pytest.mark.parametrize("eds", ["missing", "garbage"])
def test_the_emulator_with_a_bad_eds_exits_2_before_it_opens_anything(tmp_path: Path, eds: str) -> None:
    port, zport = _free_port(), _free_port()
    path = tmp_path / "drive.eds"
    if eds == "garbage":
        path.write_bytes(b"\x00\xff garbage")
    f = tmp_path / "sim.toml"
    bus = f"socketcand://127.0.0.1:{port}"
    f.write_text(f"drive_eds = '{path}'\n[can]\nbus = '{bus}'\n[zenoh]\nlisten = ['tcp/127.0.0.1:{zport}']\n")
    res = subprocess.run(
        [sys.executable, "-m", "firmware_sim.cli", "--config", str(f)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 2 and f"{f}: drive_eds: " in res.stderr and "Traceback" not in res.stderr, res.stderr
    for p in (port, zport):
        with socket.socket() as s:
            s.bind(("127.0.0.1", p))
