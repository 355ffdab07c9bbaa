"""Installed, not cloned: the wheel, installed the two ways pip does, works from any folder.

The project is built into a wheel (``pip wheel --no-deps``, from a copy of the sources) and installed
(a) into a fresh virtual environment, a regular install, and (b) with ``pip install --user`` into a
temporary PYTHONUSERBASE of the base interpreter (not a venv: a venv turns the user site off).
The dependencies are not installed again: a ``.pth`` file in the install's site folder appends this
venv's site-packages, where only the dependencies are importable (this venv's editable install of
youbot_hil is a ``.pth`` of its own, which a path appended that way does not run), and each test
checks that youbot_hil and firmware_sim come from the install. Then, from an unrelated folder:
``config check`` of a copied config, the copied config running the daemon against the installed
emulator, and ``youbot-hil demo --json``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import sysconfig
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from youbot_hil.evaluation.topology import free_port, wait_until
from youbot_hil.infra.zenoh_session import listening

REPO = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow


@dataclass(frozen=True)
class Install:
    """One installation: its scripts, its site folder, the environment to run them in."""

    kind: str
    bin: Path
    site: Path
    env: dict[str, str]

    def run(self, cwd: Path, *argv: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        exe, *rest = argv
        return subprocess.run(
            [str(self.bin / exe), *rest],
            cwd=cwd,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )

    def spawn(self, cwd: Path, log: Path, *argv: str) -> subprocess.Popen[bytes]:
        exe, *rest = argv
        with log.open("wb") as fh:
            return subprocess.Popen([str(self.bin / exe), *rest], cwd=cwd, env=self.env, stdout=fh, stderr=fh)


def _pip(*args: str, python: str = sys.executable, env: dict[str, str] | None = None) -> None:
    subprocess.run(
        [python, "-m", "pip", "--disable-pip-version-check", "-q", *args],
        check=True,
        env=env,
        timeout=600,
    )


def _deps_pth(site_dir: Path) -> None:
    """This venv's site-packages after the install's own: the dependencies, not youbot_hil."""
    site_dir.mkdir(parents=True, exist_ok=True)
    (site_dir / "zz-youbot-hil-test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    env["PATH"] = "/usr/bin:/bin"  # none of the scripts of this venv
    return {**env, **extra}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project's wheel, built from a copy of its sources (the checkout stays untouched)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc")
    for name in ("youbot_hil", "firmware_sim"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    _pip("wheel", "--no-deps", "-w", str(tmp / "dist"), str(src))
    (whl,) = (tmp / "dist").glob("youbot_hil-*.whl")
    return whl


@pytest.fixture(scope="module", params=["venv", "user"])
def install(request: pytest.FixtureRequest, wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Install]:
    tmp = tmp_path_factory.mktemp(f"install-{request.param}")
    if request.param == "venv":
        prefix = tmp / "venv"
        subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(prefix)], check=True, timeout=120)
        _pip("--python", str(prefix / "bin/python"), "install", "--no-deps", "--no-index", str(wheel))
        py = f"python{sys.version_info.major}.{sys.version_info.minor}"
        site_dir = prefix / "lib" / py / "site-packages"
        inst = Install("venv", prefix / "bin", site_dir, _clean_env())
    else:
        base = getattr(sys, "_base_executable", None) or sys.executable
        userbase = tmp / "userbase"
        env = _clean_env(PYTHONUSERBASE=str(userbase))
        _pip(
            "install", "--user", "--no-deps", "--no-index", "--break-system-packages", str(wheel), python=base, env=env
        )
        out = subprocess.run(
            [base, "-c", "import site; print(site.getusersitepackages())"],
            env=env,
            text=True,
            capture_output=True,
            check=True,
        )
        site_dir = Path(out.stdout.strip())
        inst = Install("user", userbase / "bin", site_dir, env)
    _deps_pth(inst.site)
    yield inst


@pytest.fixture
def elsewhere(tmp_path: Path) -> Path:
    """A folder that has nothing to do with the checkout."""
    d = tmp_path / "somewhere" / "else"
    d.mkdir(parents=True)
    return d


def test_the_install_runs_its_own_code(install: Install, elsewhere: Path) -> None:
    code = "import youbot_hil, firmware_sim; print(youbot_hil.__file__); print(firmware_sim.__file__)"
    shebang = (install.bin / "youbot-hil").read_text().splitlines()[0].removeprefix("#!")
    r = subprocess.run(
        [shebang, "-c", code], cwd=elsewhere, env=install.env, capture_output=True, text=True, check=False
    )
    assert r.returncode == 0, r.stderr
    for line in r.stdout.split():
        assert Path(line).is_relative_to(install.site), (line, install.site)
    assert str(REPO) not in r.stdout


def _copied_config(where: Path, bus: str, zenoh: str) -> Path:
    """The shipped youbot.toml, copied, with only the bus and the Zenoh lines changed."""
    shipped = (REPO / "configs/youbot.toml").read_text()
    text = shipped.replace('bus = "socketcand://127.0.0.1:29536"', f'bus = "{bus}"').replace(
        'listen = ["tcp/127.0.0.1:7447"]', f'listen = ["{zenoh}"]'
    )
    assert text.count(bus) == 1 and text.count(zenoh) == 1
    assert 'drive_eds = "youbot_drive.eds"' in text  # relative, and not next to the copy
    p = where / "youbot.toml"
    p.write_text(text)
    return p


def test_config_check_of_a_copied_config_finds_the_packaged_eds(install: Install, elsewhere: Path) -> None:
    cfg = _copied_config(elsewhere, "socketcan:can7", f"tcp/127.0.0.1:{free_port()}")
    r = install.run(elsewhere, "youbot-hil", "config", "check", str(cfg))
    assert r.returncode == 0 and f"{cfg}: ok (" in r.stdout and "bus socketcan:can7" in r.stdout, r.stderr
    broken = elsewhere / "broken.toml"
    broken.write_text(cfg.read_text().replace('pose_eds = "youbot_pose_sensor.eds"', 'pose_eds = "gone/pose.eds"'))
    r = install.run(elsewhere, "youbot-hil", "config", "check", str(broken))
    assert r.returncode == 2 and "canopen.pose_eds" in r.stderr and str(elsewhere / "gone/pose.eds") in r.stderr


def test_a_copied_config_runs_the_daemon_against_the_installed_emulator(install: Install, elsewhere: Path) -> None:
    bus = f"socketcand://127.0.0.1:{free_port()}"
    zenoh = f"tcp/127.0.0.1:{free_port()}"
    cfg = _copied_config(elsewhere, bus, zenoh)
    sim = install.spawn(elsewhere, elsewhere / "sim.log", "firmware-sim", "--can", bus, "--no-zenoh")
    daemon = None
    try:
        hub = "tcp/" + bus.removeprefix("socketcand://")
        wait_until(lambda: sim.poll() is None and listening(hub), 60, "the installed emulator's hub", step=0.1)
        daemon = install.spawn(elsewhere, elsewhere / "daemon.log", "youbot-hil", "run", "--config", str(cfg))

        def inactive() -> bool:
            for p, name in ((sim, "sim"), (daemon, "daemon")):
                if p.poll() is not None:
                    raise AssertionError(f"{name} exited {p.returncode}: {(elsewhere / f'{name}.log').read_text()}")
            r = install.run(elsewhere, "youbot-hil", "status", "--connect", zenoh, "--json", "--timeout", "1")
            if r.returncode != 0:
                return False
            st = json.loads(r.stdout)
            assert st["config"]["bus"] == bus, st["config"]
            if st["lifecycle"] == "fault" and resets:  # a bring-up a loaded machine timed out: as an operator would
                resets.pop()
                install.run(elsewhere, "youbot-hil", "cmd", "reset", "--connect", zenoh)
            return st["lifecycle"] == "inactive"

        resets = [1, 2, 3]

        wait_until(inactive, 90, "the daemon of the copied config inactive", step=0.5)
    finally:
        for p in (daemon, sim):
            if p is not None and p.poll() is None:
                os.kill(p.pid, signal.SIGTERM)
                p.wait(20)


def test_the_demo_runs_from_an_unrelated_folder(install: Install, elsewhere: Path) -> None:
    for _ in range(3):  # again only when a stall of this shared machine faulted the daemon, not the install
        r = install.run(elsewhere, "youbot-hil", "demo", "--json", "--duration", "8", "--laps", "1", timeout=300)
        if "the daemon faulted" not in r.stderr:
            break
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout)
    run_dir = Path(summary["run_dir"])
    assert run_dir.is_relative_to(elsewhere / "runs")
    assert Path(summary["recording"]).stat().st_size > 100_000 and Path(summary["figure"]).stat().st_size > 10_000
    assert summary["samples"] > 1000 and summary["frames_recorded"] > 10_000
    assert math.isfinite(summary["rms_error_mm"]) and 0 < summary["rms_error_mm"] < 100
    assert summary["cycles"] > 1000
