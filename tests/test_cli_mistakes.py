"""Every typical mistake with the command-line tools: one line on stderr, exit 1 or 2, never a traceback.

Exit 2 for a mistake in the command line itself (found before anything is opened or sent, against
the same models the daemon uses), 1 for an action that failed (a file that is not a recording, an
endpoint nobody listens on). Each case runs the installed command in a folder of its own; nothing
listens on the endpoint the cases connect to.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.writer import Writer

from tests.stack import BIN
from youbot_hil.evaluation.topology import free_port
from youbot_hil.infra.config_files import data_file

#: an endpoint nobody listens on, for the whole module
NOBODY = f"tcp/127.0.0.1:{free_port()}"

#: (id, argv, exit code, what the one line must say)
CASES: list[tuple[str, list[str], int, str]] = [
    # setpoints: the file, and the values, checked before connecting
    ("waypoints-missing-file", ["setpoint", "waypoints", "--file", "missing.json"], 2, "missing.json: No such file"),
    ("waypoints-not-json", ["setpoint", "waypoints", "--file", "bad.json"], 2, "bad.json: not JSON"),
    ("waypoints-none", ["setpoint", "waypoints"], 2, "points: List should have at least 1 item"),
    ("circle-negative-radius", ["setpoint", "circle", "--radius", "-1"], 2, "radius: Input should be greater than 0"),
    ("circle-zero-duration", ["setpoint", "circle", "--duration", "0"], 2, "duration: Input should be greater"),
    ("pose-nan", ["setpoint", "pose", "1", "2", "nan"], 2, "position.2: Input should be a finite number"),
    ("pose-negative-speed", ["setpoint", "pose", "0", "0", "0.5", "--speed", "-1"], 2, "speed"),
    ("radius-not-a-number", ["setpoint", "circle", "--radius", "x"], 2, "invalid float value: 'x'"),
    # endpoints and logins
    ("connect-no-protocol", ["setpoint", "hold", "--connect", "bogus"], 2, "'bogus' is not PROTOCOL/ADDRESS"),
    ("connect-bad-port", ["status", "--connect", "tcp/127.0.0.1:99999"], 2, "port '99999' is not a number"),
    ("cmd-nobody-listens", ["cmd", "activate", "--connect", NOBODY], 1, "no daemon or router is listening"),
    ("user-without-password", ["cmd", "activate", "--user", "viewer"], 2, "--user and --password-file go together"),
    (
        "password-file-missing",
        ["cmd", "activate", "--user", "viewer", "--password-file", "missing.pw"],
        2,
        "--password-file missing.pw: no such file",
    ),
    ("controller-without-name", ["cmd", "controller"], 2, "NAME goes with controller only"),
    ("unknown-command", ["cmd", "launch"], 2, "invalid choice: 'launch'"),
    ("timeout-zero", ["status", "--timeout", "0"], 2, "--timeout 0: must be > 0"),
    ("watch-nobody-listens", ["watch", "--connect", NOBODY, "--seconds", "1"], 1, "no daemon or router"),
    ("fleet-nobody-listens", ["fleet", "--connect", NOBODY], 1, "no daemon or router"),
    # configs
    ("config-missing", ["config", "check", "missing.toml"], 2, "missing.toml: (file): No such file"),
    ("config-syntax", ["config", "check", "bad.toml"], 2, "bad.toml: (syntax)"),
    ("config-missing-eds", ["config", "check", "eds.toml"], 2, "canopen.drive_eds: cannot read EDS /nonexistent"),
    ("config-missing-password", ["config", "check", "pw.toml"], 2, "zenoh.password_file: cannot read"),
    ("run-config-missing", ["run", "--config", "missing.toml"], 2, "missing.toml: (file)"),
    ("schema-unknown", ["schema", "Nope"], 2, "unknown schema 'Nope'"),
    # recordings
    ("inspect-not-mcap", ["inspect", "notmcap.mcap"], 1, "notmcap.mcap: not an MCAP file"),
    ("inspect-missing", ["inspect", "missing.mcap"], 1, "missing.mcap: No such file or directory"),
    ("plot-not-mcap", ["plot", "notmcap.mcap", "-o", "f.png"], 1, "not an MCAP file"),
    ("export-not-mcap", ["export", "notmcap.mcap", "-o", "x.log"], 1, "not an MCAP file"),
    ("export-unknown-suffix", ["export", "run.mcap", "-o", "out.xyz"], 2, "which format is out.xyz?"),
    ("export-nowhere", ["export", "run.mcap"], 2, "nowhere to write"),
    ("recover-not-mcap", ["mcap", "recover", "notmcap.mcap", "out.mcap"], 1, "not an MCAP file"),
    # the file is looked at before Zenoh: the line is about the file, not the endpoint
    ("replay-not-mcap", ["replay", "notmcap.mcap", "--zenoh-connect", NOBODY], 1, "notmcap.mcap: not an MCAP"),
    ("replay-nobody-listens", ["replay", "run.mcap", "--zenoh-connect", NOBODY], 1, "no daemon or router"),
    ("replay-nowhere", ["replay", "run.mcap"], 2, "nowhere to replay to"),
    ("replay-negative-rate", ["replay", "run.mcap", "--rate", "-1", "--zenoh-connect", NOBODY], 2, "--rate -1"),
    ("record-bad-endpoint", ["record", "--connect", "bogus", "-o", "x.mcap", "--no-can"], 2, "--connect 'bogus'"),
    ("record-nobody-listens", ["record", "--connect", NOBODY, "-o", "x.mcap", "--no-can"], 1, "no daemon or router"),
    ("record-zero-chunk", ["record", "--chunk-s", "0", "-o", "x.mcap"], 2, "--chunk-s must be > 0"),
    # the other processes
    ("router-config-missing", ["router", "--config", "missing.json5"], 2, "missing.json5: No such file"),
    ("router-no-config", ["router"], 2, "give --config ROUTER.json5"),
    ("router-users-exist", ["router", "--new-users", "users.txt"], 1, "users.txt: exists, not replaced"),
    ("foxglove-bad-port", ["foxglove", "--port", "70000"], 2, "--port 70000: not a port"),
    ("foxglove-bad-endpoint", ["foxglove", "--connect", "bogus"], 2, "--connect 'bogus'"),
    ("demo-negative-duration", ["demo", "--duration", "-1"], 2, "--duration -1 and --laps 2 must be > 0"),
    ("bench-negative-steps", ["bench", "step", "--steps", "-5"], 2, "--steps -5: must be > 0"),
    ("no-such-subcommand", ["launch"], 2, "invalid choice: 'launch'"),
]

SIM_CASES: list[tuple[str, list[str], int, str]] = [
    ("sim-bogus-bus", ["--can", "bogus:x"], 2, "--can bogus:x: 'bogus:x': expected socketcan:CHANNEL"),
    ("sim-config-missing", ["--config", "missing.toml"], 2, "missing.toml: (file)"),
    ("sim-offline-negative-duration", ["offline", "--duration", "-3"], 2, "must be > 0"),
    ("sim-offline-missing-value", ["offline", "--rate"], 2, "argument --rate: expected one argument"),
    ("sim-inject-nobody-listens", ["inject", "clear", "--connect", NOBODY], 2, "no emulator is listening"),
]


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A folder with the files the mistakes name."""
    d = tmp_path_factory.mktemp("mistakes")
    (d / "notmcap.mcap").write_text("not a recording\n")
    (d / "bad.json").write_text("{\n")
    (d / "bad.toml").write_text("robot = \n")
    (d / "users.txt").write_text("operator:kept\n")
    with (d / "run.mcap").open("wb") as f:  # a recording with nothing in it
        writer = Writer(f)
        writer.start()
        writer.finish()
    shipped = data_file("youbot.toml").read_text()
    (d / "eds.toml").write_text(shipped.replace('drive_eds = "youbot_drive.eds"', 'drive_eds = "/nonexistent/d.eds"'))
    (d / "pw.toml").write_text(shipped.replace("[zenoh]\n", '[zenoh]\nuser = "daemon"\npassword_file = "none.pw"\n'))
    yield d


def _one_line(r: subprocess.CompletedProcess[str]) -> str:
    assert "Traceback" not in r.stderr and ".rs:" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.parametrize(("argv", "code", "says"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_mistake_is_one_line_and_a_nonzero_exit(folder: Path, argv: list[str], code: int, says: str) -> None:
    r = subprocess.run(
        [str(BIN / "youbot-hil"), *argv], cwd=folder, capture_output=True, text=True, timeout=60, check=False
    )
    line = _one_line(r)
    assert r.returncode == code, (r.returncode, line)
    assert says in line, line
    assert (folder / "users.txt").read_text() == "operator:kept\n"  # no mistake replaces a file


@pytest.mark.parametrize(("argv", "code", "says"), [c[1:] for c in SIM_CASES], ids=[c[0] for c in SIM_CASES])
def test_an_emulator_mistake_is_one_line_and_a_nonzero_exit(
    folder: Path, argv: list[str], code: int, says: str
) -> None:
    r = subprocess.run(
        [str(BIN / "firmware-sim"), *argv], cwd=folder, capture_output=True, text=True, timeout=60, check=False
    )
    line = _one_line(r)
    assert r.returncode == code, (r.returncode, line)
    assert says in line, line


def test_a_reader_that_goes_away_ends_the_output_quietly(folder: Path) -> None:
    """``youbot-hil schema | head -1``: the pipe closes after one line; no traceback, exit 1."""
    with subprocess.Popen(
        [str(BIN / "youbot-hil"), "schema"], cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    ) as p:
        assert p.stdout is not None and p.stderr is not None
        assert p.stdout.readline() == b"{\n"
        p.stdout.close()  # what head does after its line
        err = p.stderr.read().decode()
        assert p.wait(60) == 1
    assert err == "", err
