"""What the deployment tests share: the deploy/ tree's paths, a unit file's parser, a temporary
root that ``systemd-analyze verify`` runs in, and deploy/install.sh run into a temporary root.

One place for the tests of the units, the configs, the install script and the router
(tests/test_deploy_*.py), so each test file is about its subject and none keeps its own copy.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DEPLOY = REPO / "deploy"
UNIT_DIR = DEPLOY / "systemd"
UNITS = sorted(p.name for p in UNIT_DIR.glob("*.service"))
BENCH_DROPINS = sorted(UNIT_DIR.glob("bench/*.service.d/*.conf"))
ETC = DEPLOY / "etc"
DAEMON_TOMLS = ["youbot.toml", "youbot-bench.toml", "recorder.toml", "recorder-bench.toml"]
HOST_UNITS = Path("/usr/lib/systemd/system")

HOW_TO_ENABLE = (
    "run `bash deploy/ci-install-systemd-analyze.sh` as root (apt-get install systemd iproute2 kmod shellcheck udev)"
)


def cli_exe(name: str) -> str:
    """A console script of the venv that runs the tests (or PATH)."""
    exe = Path(sys.executable).parent / name
    if exe.exists():
        return str(exe)
    found = shutil.which(name)
    assert found, f"{name} not found next to {sys.executable} or on PATH: pip install -e . first"
    return found


def need_systemd_analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip(f"systemd-analyze not found, the units are NOT verified: {HOW_TO_ENABLE}")
    if not (HOST_UNITS / "sysinit.target").is_file():
        pytest.skip(f"{HOST_UNITS} has no sysinit.target, the units are NOT verified: {HOW_TO_ENABLE}")
    return exe


def parse_unit(path: Path) -> dict[str, list[tuple[str, str]]]:
    """A unit file as {section: [(key, value), ...]}, keeping repeated keys in order."""
    out: dict[str, list[tuple[str, str]]] = {}
    section = ""
    for raw in path.read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            out.setdefault(section, [])
            continue
        key, sep, value = line.partition("=")
        assert sep, f"{path}: not key=value: {raw!r}"
        out.setdefault(section, []).append((key.strip(), value.strip()))
    return out


def values(unit: dict[str, list[tuple[str, str]]], section: str, key: str) -> list[str]:
    return [v for k, v in unit.get(section, []) if k == key]


def one(unit: dict[str, list[tuple[str, str]]], section: str, key: str) -> str:
    vs = values(unit, section, key)
    assert len(vs) == 1, f"[{section}] {key}: expected one value, got {vs}"
    return vs[0]


def exec_binaries(path: Path) -> set[str]:
    """The absolute program paths of every Exec*= line of a unit or drop-in."""
    bins: set[str] = set()
    for section in parse_unit(path).values():
        for key, value in section:
            if key.startswith("Exec") and value:
                prog = value.split()[0].lstrip("-@:+!|")
                assert prog.startswith("/"), f"{path}: {key}={value}: use an absolute path"
                bins.add(prog)
    return bins


def stub_binaries(root: Path, files: Sequence[Path]) -> None:
    """An executable stub inside root for every Exec*= program of files that root lacks."""
    for f in files:
        for prog in exec_binaries(f):
            target = root / prog.lstrip("/")
            if target.exists():
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text("#!/bin/sh\nexit 0\n")
            target.chmod(0o755)


def make_root(root: Path, units: Sequence[Path], dropins: Sequence[Path] = ()) -> Path:
    """A temporary root for ``systemd-analyze verify --root``: host unit tree, our units, binaries."""
    (root / "usr/lib/systemd").mkdir(parents=True, exist_ok=True)
    if not (root / "usr/lib/systemd/system").exists():
        shutil.copytree(HOST_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    sysdir = root / "etc/systemd/system"
    sysdir.mkdir(parents=True, exist_ok=True)
    for u in units:
        shutil.copy(u, sysdir / u.name)
    for d in dropins:
        (sysdir / d.parent.name).mkdir(exist_ok=True)
        shutil.copy(d, sysdir / d.parent.name / d.name)
    stub_binaries(root, [*units, *dropins])
    return root


def verify(root: Path, unit: str) -> tuple[int, str]:
    """systemd-analyze verify of /etc/systemd/system/UNIT inside root: (exit code, all output)."""
    exe = need_systemd_analyze()
    r = subprocess.run(
        [exe, "verify", "--man=no", f"--root={root}", f"/etc/systemd/system/{unit}"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    return r.returncode, (r.stdout + r.stderr).strip()


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def run_install(*args: str, root: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(
        ["bash", str(DEPLOY / "install.sh"), "--root", str(root), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert r.returncode == 0, f"install.sh {' '.join(args)}: exit {r.returncode}\n{r.stdout}\n{r.stderr}"
    return r


def user_passwords(root: Path) -> dict[str, str]:
    text = (root / "etc/youbot-hil/zenoh-users.txt").read_text()
    return dict(line.split(":", 1) for line in text.splitlines())
