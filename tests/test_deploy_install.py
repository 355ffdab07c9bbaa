"""deploy/install.sh into a temporary root: every file in place, idempotent, a local config never
overwritten, the bench and networkd layouts, the scripts shellcheck-clean, and (slow) the full
install with a venv, whose real console scripts every unit is then verified against.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

from tests.deploy_helpers import (
    BENCH_DROPINS,
    DEPLOY,
    ETC,
    HOW_TO_ENABLE,
    REPO,
    UNIT_DIR,
    UNITS,
    exec_binaries,
    make_root,
    need_systemd_analyze,
    run_install,
    stub_binaries,
    user_passwords,
    verify,
)


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_install_puts_every_file_in_place(installed: Path) -> None:
    root = installed
    for unit in UNITS:
        assert (root / "etc/systemd/system" / unit).read_bytes() == (UNIT_DIR / unit).read_bytes()
    assert not list((root / "etc/systemd/system").glob("*.d"))  # no bench drop-ins on a robot
    for conf in ETC.iterdir():
        assert (root / "etc/youbot-hil" / conf.name).read_bytes() == conf.read_bytes()
    for eds in (REPO / "configs").glob("*.eds"):
        assert (root / "opt/youbot-hil/share/eds" / eds.name).read_bytes() == eds.read_bytes()
    assert (root / "etc/sysusers.d/youbot-hil.conf").is_file()
    if shutil.which("systemd-sysusers"):
        assert re.search(r"^youbot-hil:x:\d+:\d+:", (root / "etc/passwd").read_text(), re.M)
    pw = user_passwords(root)
    assert sorted(pw) == ["daemon", "operator", "recorder", "viewer"]
    assert len(set(pw.values())) == 4 and all(len(p) >= 24 for p in pw.values())
    assert stat.S_IMODE((root / "etc/youbot-hil/zenoh-users.txt").stat().st_mode) == 0o600
    for u in ("daemon", "recorder"):
        f = root / f"etc/youbot-hil/{u}.password"
        assert f.read_text().strip() == pw[u]
        assert stat.S_IMODE(f.stat().st_mode) == 0o640


def test_install_is_idempotent_and_never_overwrites_a_config(tmp_path: Path) -> None:
    root = tmp_path / "root"
    run_install("--no-venv", root=root)
    before = snapshot(root)
    again = run_install("--no-venv", root=root)
    assert snapshot(root) == before, "a second install changed files"
    assert "already up to date" in again.stdout

    local = root / "etc/youbot-hil/youbot.toml"
    local.write_text(local.read_text() + "# changed on this robot\n")
    users_before = (root / "etc/youbot-hil/zenoh-users.txt").read_bytes()
    r = run_install("--no-venv", root=root)
    assert local.read_text().endswith("# changed on this robot\n")
    assert (root / "etc/youbot-hil/youbot.toml.dist").read_bytes() == (ETC / "youbot.toml").read_bytes()
    assert "youbot.toml.dist" in r.stderr
    assert (root / "etc/youbot-hil/zenoh-users.txt").read_bytes() == users_before  # passwords made once

    bench = run_install("--no-venv", "--bench", root=root)
    sysdir = root / "etc/systemd/system"
    assert not (sysdir / "youbot-hil-can0.service").exists()
    for d in BENCH_DROPINS:
        assert (sysdir / d.parent.name / d.name).read_bytes() == d.read_bytes()
    assert "youbot-hil-sim" in bench.stdout and "youbot-bench.toml" in bench.stdout
    run_install("--no-venv", root=root)  # back to the robot layout
    assert (sysdir / "youbot-hil-can0.service").is_file()
    assert not list(sysdir.glob("*.d"))

    run_install("--no-venv", "--networkd", root=root)
    assert not (sysdir / "youbot-hil-can0.service").exists()
    for f in (DEPLOY / "networkd").iterdir():
        assert (root / "etc/systemd/network" / f.name).read_bytes() == f.read_bytes()


def test_deploy_scripts_are_shellcheck_clean() -> None:
    exe = shutil.which("shellcheck")
    if exe is None:
        pytest.skip(f"shellcheck not found, deploy/*.sh NOT checked: {HOW_TO_ENABLE}")
    scripts = sorted(str(p) for p in DEPLOY.glob("*.sh"))
    r = subprocess.run([exe, *scripts], capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.slow
def test_install_with_venv_then_verify_with_the_real_binaries(tmp_path: Path) -> None:
    """The full install path: a venv with the project's console scripts, then every unit verified
    against them (only /usr/sbin/ip and modprobe are stubs). pip fetches the build backend from
    the package index, as any install does; --no-deps keeps the test from fetching the rest."""
    need_systemd_analyze()
    src = tmp_path / "src"  # a copy, so the build leaves nothing in the work tree
    src.mkdir()
    for name in ("pyproject.toml", "youbot_hil", "firmware_sim", "configs", "deploy", "docs"):
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        elif p.exists():
            shutil.copy(p, src / name)
    root = tmp_path / "root"
    r = subprocess.run(
        ["bash", str(src / "deploy/install.sh"), "--root", str(root), "--pip-arg=--no-deps"],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    venv_bin = root / "opt/youbot-hil/venv/bin"
    for exe in ("youbot-hil", "firmware-sim"):
        assert os.access(venv_bin / exe, os.X_OK), exe
    installed_units = [root / "etc/systemd/system" / u for u in UNITS]
    for prog in {b for u in installed_units for b in exec_binaries(u) if b.startswith("/opt/")}:
        assert (root / prog.lstrip("/")).read_text().startswith(f"#!{venv_bin}/python"), prog
    make_root(root, [])  # the host's unit tree
    stub_binaries(root, installed_units)  # /usr/sbin/ip and modprobe only: the /opt binaries exist
    for unit in UNITS:
        code, out = verify(root, unit)
        assert code == 0 and out == "", f"{unit}: exit {code}\n{out}"
