"""Deployment: systemd units, production configs, the Zenoh router and deploy/install.sh.

- Every unit (and the bench drop-ins) passes ``systemd-analyze verify`` in a temporary root:
  the host's own unit tree copied in (verify needs sysinit.target and friends), our units under
  /etc/systemd/system, and the ExecStart binaries present (stubs, or in the slow test the real
  console scripts of a venv that deploy/install.sh made). No systemd as PID 1 is needed. Where
  systemd-analyze is missing the tests skip and say how to install it.
- Every shipped TOML passes ``youbot-hil config check`` (the emulator's: load_emulator_config),
  and the production limits are tighter than the bench defaults.
- ``youbot-hil router`` runs the shipped router config on a free loopback port with the
  credentials deploy/install.sh generated: the operator's setpoints reach the daemon's
  subscriber through it, a viewer's never do, telemetry stays readable, and a client without
  valid credentials cannot connect.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from youbot_hil.infra.settings import data_file

REPO = Path(__file__).resolve().parent.parent
DEPLOY = REPO / "deploy"
UNIT_DIR = DEPLOY / "systemd"
UNITS = sorted(p.name for p in UNIT_DIR.glob("*.service"))
BENCH_DROPINS = sorted(UNIT_DIR.glob("bench/*.service.d/*.conf"))
ETC = DEPLOY / "etc"
DAEMON_TOMLS = ["youbot.toml", "youbot-bench.toml", "recorder.toml", "recorder-bench.toml"]
HOST_UNITS = Path("/usr/lib/systemd/system")
NETWORKD_BIN = Path("/usr/lib/systemd/systemd-networkd")
UDEV_BINS = [Path("/usr/bin/udevadm"), Path("/bin/udevadm"), Path("/usr/lib/systemd/systemd-udevd")]
LIVENESS_S = 20.0  # how long a condition may take to become true before the test fails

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


# ---------------------------------------------------------------- unit files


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


@pytest.mark.parametrize("unit", UNITS)
def test_unit_passes_systemd_analyze_verify(tmp_path: Path, unit: str) -> None:
    root = make_root(tmp_path, [UNIT_DIR / u for u in UNITS])
    code, out = verify(root, unit)
    # verify exits 0 on mere warnings (unknown keys, bad values are "ignoring"): no output at all is the bar
    assert code == 0 and out == "", f"systemd-analyze verify {unit}: exit {code}\n{out}"


@pytest.mark.parametrize("unit", sorted({d.parent.name.removesuffix(".d") for d in BENCH_DROPINS}))
def test_bench_dropins_pass_systemd_analyze_verify(tmp_path: Path, unit: str) -> None:
    bench_units = [UNIT_DIR / u for u in UNITS if u != "youbot-hil-can0.service"]  # the bench layout
    root = make_root(tmp_path, bench_units, BENCH_DROPINS)
    code, out = verify(root, unit)
    assert code == 0 and out == "", f"systemd-analyze verify {unit} + bench drop-in: exit {code}\n{out}"


def test_verify_harness_catches_errors(tmp_path: Path) -> None:
    """The check above is not vacuous: a typo and a missing binary are both reported."""
    bad = tmp_path / "src" / "bad.service"
    bad.parent.mkdir()
    bad.write_text("[Service]\nType=notify\nExecStart=/opt/nothing/here run\nRestrictAddressFamilies=AF_CAN AF_BOGUS\n")
    root = make_root(tmp_path / "root", [bad])
    code, out = verify(root, "bad.service")
    assert code == 0 and "AF_BOGUS" in out, out  # a warning only: exit 0, which is why output must be empty
    (root / "opt/nothing/here").unlink()
    code, out = verify(root, "bad.service")
    assert code != 0 and "not executable" in out, out


def test_daemon_unit_contract() -> None:
    u = parse_unit(UNIT_DIR / "youbot-hil.service")
    assert one(u, "Service", "Type") == "notify"
    assert one(u, "Service", "NotifyAccess") == "main"
    assert one(u, "Service", "Restart") == "on-failure"
    assert one(u, "Service", "WatchdogSec").endswith("s")
    assert one(u, "Service", "TimeoutStartSec").endswith("s")
    assert one(u, "Service", "ExecStart") == (
        "/opt/youbot-hil/venv/bin/youbot-hil run --config /etc/youbot-hil/youbot.toml"
    )
    assert one(u, "Service", "User") == "youbot-hil"
    # real time: the daemon sets SCHED_FIFO on its loop thread itself; systemd must not do it process-wide
    assert not values(u, "Service", "CPUSchedulingPolicy")
    assert "CAP_SYS_NICE" in one(u, "Service", "AmbientCapabilities").split()
    assert one(u, "Service", "LimitMEMLOCK") == "infinity"
    prod = tomllib.loads((ETC / "youbot.toml").read_text())
    assert int(one(u, "Service", "LimitRTPRIO")) >= prod["loop"]["rt_priority"]
    assert values(u, "Service", "RestrictRealtime") in ([], ["no"])
    # hardening that keeps CAN sockets (and sd_notify, Zenoh) working
    families = one(u, "Service", "RestrictAddressFamilies").split()
    assert {"AF_CAN", "AF_UNIX", "AF_INET", "AF_INET6"} <= set(families)
    assert not values(u, "Service", "PrivateNetwork")
    assert "youbot-hil-can0.service" in " ".join(values(u, "Unit", "Wants"))
    assert "youbot-hil-can0.service" in " ".join(values(u, "Unit", "After"))


@pytest.mark.parametrize("unit", UNITS)
def test_every_unit_names_shipped_configs_and_keeps_can_sockets(unit: str) -> None:
    u = parse_unit(UNIT_DIR / unit)
    for exec_line in values(u, "Service", "ExecStart"):
        for conf in re.findall(r"/etc/youbot-hil/([\w.-]+)", exec_line):
            assert (ETC / conf).is_file(), f"{unit} runs with /etc/youbot-hil/{conf}, which deploy/etc lacks"
    families = " ".join(values(u, "Service", "RestrictAddressFamilies")).split()
    uses_can = unit in ("youbot-hil.service", "youbot-hil-record.service", "youbot-hil-sim.service")
    if uses_can:
        assert "AF_CAN" in families, f"{unit}: RestrictAddressFamilies must allow AF_CAN"
    if one(u, "Service", "Type") == "notify":
        assert "AF_UNIX" in families, f"{unit}: sd_notify needs AF_UNIX"


def test_can_bring_up_units() -> None:
    can0 = " ".join(values(parse_unit(UNIT_DIR / "youbot-hil-can0.service"), "Service", "ExecStart"))
    assert "type can bitrate 1000000" in can0 and can0.endswith("can0 up")
    vcan = values(parse_unit(UNIT_DIR / "youbot-hil-vcan0.service"), "Service", "ExecStart")
    assert vcan[0] == "/usr/sbin/modprobe vcan" and vcan[-1] == "/usr/sbin/ip link set dev vcan0 up"


def test_system_binaries_are_where_the_units_say() -> None:
    """The units name /usr/sbin/ip and /usr/sbin/modprobe: true on Debian 12 (merged /usr)."""
    every = {b for u in UNITS for b in exec_binaries(UNIT_DIR / u)}
    system = sorted(b for b in every if not b.startswith("/opt/youbot-hil/"))
    assert system == ["/usr/sbin/ip", "/usr/sbin/modprobe"]
    missing = [b for b in system if not os.access(b, os.X_OK)]
    if missing:
        pytest.skip(f"{missing} not on this machine (packages iproute2, kmod): {HOW_TO_ENABLE}")


def table_keys(binary: Path) -> bytes:
    return binary.read_bytes()


@pytest.mark.parametrize("path", sorted((DEPLOY / "networkd").iterdir()), ids=lambda p: p.name)
def test_networkd_files_use_keys_systemd_knows(path: Path) -> None:
    """systemd-analyze cannot verify .network/.netdev/.link files: check each Section.Key
    against the parser table compiled into systemd-networkd (udev for .link)."""
    if path.suffix == ".link":
        binary = next((b for b in UDEV_BINS if b.exists()), None)
        if binary is None:
            pytest.skip(f"{path.name} NOT checked: no udevadm here: {HOW_TO_ENABLE}")
    else:
        binary = NETWORKD_BIN
        if not binary.exists():
            pytest.skip(f"{path.name} NOT checked: no {NETWORKD_BIN}: {HOW_TO_ENABLE}")
    table = table_keys(binary)
    unit = parse_unit(path)
    assert unit, f"{path}: empty"
    for section, entries in unit.items():
        for key, _ in entries:
            assert b"\0" + f"{section}.{key}".encode() + b"\0" in table, f"{path.name}: unknown key [{section}] {key}"
    if path.name == "80-youbot-can0.network":
        assert one(unit, "CAN", "BitRate") == "1000000"
    if path.suffix == ".netdev":
        assert one(unit, "NetDev", "Kind") == "vcan"


# ---------------------------------------------------------------- configs


@pytest.mark.parametrize("name", DAEMON_TOMLS)
def test_daemon_tomls_pass_config_check(name: str) -> None:
    r = subprocess.run(
        # the credentials it names are made by install.sh on the robot, not here
        [cli_exe("youbot-hil"), "config", "check", "--no-zenoh-files", str(ETC / name)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0 and ": ok (" in r.stdout, r.stdout + r.stderr


def test_every_shipped_toml_is_checked() -> None:
    assert sorted(p.name for p in ETC.glob("*.toml")) == sorted([*DAEMON_TOMLS, "firmware-sim.toml"])


def test_production_config_is_tighter_than_the_bench_default() -> None:
    from youbot_hil.system.config import load_daemon_config

    prod = load_daemon_config(ETC / "youbot.toml")
    bench = load_daemon_config(REPO / "configs" / "youbot.toml")
    assert prod.can.bus == "socketcan:can0" and prod.can.bitrate == 1_000_000
    assert 100 <= prod.canopen.node_heartbeat_timeout_ms <= 150
    assert 100 <= prod.canopen.drive_master_timeout_ms <= 150
    assert prod.supervision.pose_fault_s <= 0.2
    assert prod.canopen.node_heartbeat_timeout_ms < bench.canopen.node_heartbeat_timeout_ms
    assert prod.canopen.drive_master_timeout_ms < bench.canopen.drive_master_timeout_ms
    assert prod.supervision.pdo_missing_cycles < bench.supervision.pdo_missing_cycles
    assert prod.supervision.pose_fault_s < bench.supervision.pose_fault_s
    assert prod.supervision.pose_hold_s < bench.supervision.pose_hold_s
    assert prod.supervision.watchdog_late_periods < bench.supervision.watchdog_late_periods
    assert "PREEMPT_RT" in (ETC / "youbot.toml").read_text()


def test_shipped_configs_keep_zenoh_local_and_name_installed_eds() -> None:
    from firmware_sim.config import load_emulator_config
    from youbot_hil.system.config import load_daemon_config

    sim = load_emulator_config(ETC / "firmware-sim.toml")
    assert sim.can.bus == "socketcan:vcan0"
    cfgs = [load_daemon_config(ETC / n) for n in DAEMON_TOMLS]
    for cfg in [*cfgs, sim]:
        z = cfg.zenoh
        assert z.multicast_scouting is False
        assert all("127.0.0.1" in ep for ep in [*z.listen, *z.connect]), (z.listen, z.connect)
    for cfg in cfgs:
        assert cfg.zenoh.mode == "client" and cfg.zenoh.listen == [] and cfg.zenoh.user in ("daemon", "recorder")
    eds = [p for c in cfgs[:2] for p in (c.canopen.drive_eds, c.canopen.pose_eds)] + [sim.drive_eds, sim.pose_eds]
    for p in eds:  # the package's own EDS files, wherever pip put them
        assert p == data_file(p.name) and p.read_bytes() == (REPO / "configs" / p.name).read_bytes(), p


# ---------------------------------------------------------------- router config


def recipe_acl() -> dict[str, Any]:
    """The working ACL of docs/notes/zenoh-recipes.md section 3, parsed by Zenoh itself."""
    import zenoh

    text = (REPO / "docs/notes/zenoh-recipes.md").read_text(encoding="utf-8")
    block = re.search(r"```json5\n(.*?)```", text, re.S)
    assert block, "no json5 block in docs/notes/zenoh-recipes.md"
    acl: dict[str, Any] = json.loads(zenoh.Config.from_json5(block.group(1)).get_json("access_control"))
    return acl


def test_shipped_router_acl_is_the_recipe_allow_list() -> None:
    import zenoh

    cfg = zenoh.Config.from_file(str(ETC / "zenoh-router.json5"))
    acl = json.loads(cfg.get_json("access_control"))
    ref = recipe_acl()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    for r in ref["rules"]:
        mine = rules[r["id"]]
        assert (mine["permission"], mine["flows"], mine["messages"]) == (r["permission"], r["flows"], r["messages"])
        assert set(r["key_exprs"]) <= set(mine["key_exprs"]), r["id"]
    policies = {p["id"]: p for p in acl["policies"]}
    for p in ref["policies"]:
        assert policies[p["id"]]["rules"] == p["rules"] and policies[p["id"]]["subjects"] == p["subjects"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert "tcp/127.0.0.1:7447" in json.loads(cfg.get_json("listen/endpoints"))
    assert json.loads(cfg.get_json("mode")) == "router"


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_router_config_rules(tmp_path: Path) -> None:
    from youbot_hil.system.router import RouterConfigError, load_router_config

    users = write(tmp_path / "users.txt", "operator:x\n")
    bare = load_router_config(write(tmp_path / "a.json5", '{ mode: "peer" }'))
    assert bare.multicast_scouting is False and json.loads(bare.config.get_json("scouting/multicast/enabled")) is False
    assert bare.listen == ["tcp/127.0.0.1:7447"]  # never Zenoh's default of every interface
    assert json.loads(bare.config.get_json("mode")) == "router"
    assert any("mode" in w for w in bare.warnings) and any("access control is off" in w for w in bare.warnings)
    assert any("multicast scouting forced off" in n for n in bare.notes)

    on = load_router_config(write(tmp_path / "b.json5", "{ scouting: { multicast: { enabled: true } } }"))
    assert on.multicast_scouting is True and any("ENABLED" in w for w in on.warnings)  # honoured, loudly; never opened

    rel = load_router_config(
        write(tmp_path / "c.json5", '{ transport: { auth: { usrpwd: { dictionary_file: "users.txt" } } } }'),
        listen=["tcp/127.0.0.1:1"],
    )
    assert rel.usrpwd_dictionary == str(users) and rel.listen == ["tcp/127.0.0.1:1"]
    with pytest.raises(RouterConfigError, match="no such file"):
        load_router_config(ETC / "zenoh-router.json5", usrpwd_dictionary=tmp_path / "absent.txt")
    with pytest.raises(RouterConfigError):
        load_router_config(write(tmp_path / "d.json5", "{ mode: "))


# ---------------------------------------------------------------- install.sh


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


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def user_passwords(root: Path) -> dict[str, str]:
    text = (root / "etc/youbot-hil/zenoh-users.txt").read_text()
    return dict(line.split(":", 1) for line in text.splitlines())


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dry install (no venv) into a temporary root."""
    root = tmp_path_factory.mktemp("root")
    run_install("--no-venv", root=root)
    return root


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


# ---------------------------------------------------------------- the router, end to end


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_until(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + LIVENESS_S
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"never happened: {what}")
        time.sleep(0.01)


class LogReader:
    """Collects a child's stderr lines in a thread."""

    def __init__(self, stream: Any) -> None:
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._t.start()

    def _read(self, stream: Any) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def events(self) -> list[dict[str, Any]]:
        out = []
        for line in list(self.lines):
            with contextlib.suppress(ValueError):
                out.append(json.loads(line))
        return out

    def has(self, event: str) -> bool:
        return any(e.get("event") == event for e in self.events())


@contextlib.contextmanager
def router_process(
    root: Path, port: int, notify_socket: str = "", config: Path | None = None
) -> Iterator[tuple[subprocess.Popen[str], LogReader]]:
    env = {**os.environ, "NOTIFY_SOCKET": notify_socket}
    env.pop("WATCHDOG_USEC", None)
    proc = subprocess.Popen(
        [
            cli_exe("youbot-hil"),
            "router",
            "--config",
            str(config or root / "etc/youbot-hil/zenoh-router.json5"),
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--usrpwd-dictionary",
            str(root / "etc/youbot-hil/zenoh-users.txt"),
            "--log-format",
            "json",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    log = LogReader(proc.stderr)
    try:
        yield proc, log
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def client(port: int, user: str | None = None, password: str | None = None) -> Any:
    import zenoh

    doc: dict[str, Any] = {
        "mode": "client",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0},
        "listen": {"endpoints": []},
        "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
    }
    if user is not None:
        doc["transport"] = {"auth": {"usrpwd": {"user": user, "password": password}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))


def drain(sub: Any) -> list[tuple[str, bytes]]:
    out = []
    while (s := sub.try_recv()) is not None:
        out.append((str(s.key_expr), s.payload.to_bytes()))
    return out


def test_router_enforces_credentials_and_access_control(installed: Path, tmp_path: Path) -> None:
    import zenoh

    pw = user_passwords(installed)
    port = free_port()
    notify_path = str(tmp_path / "notify.sock")
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(notify_path)
    notify.settimeout(LIVENESS_S)
    sessions: list[Any] = []
    ring = zenoh.handlers.RingChannel
    with contextlib.ExitStack() as stack:
        stack.callback(notify.close)
        proc, log = stack.enter_context(router_process(installed, port, notify_path))
        assert b"READY=1" in notify.recv(4096), "no READY=1 from the router"
        wait_until(lambda: log.has("router started"), "router started in the log")
        started = next(e for e in log.events() if e.get("event") == "router started")
        assert started["multicast_scouting"] is False and started["access_control"] is True

        def session(user: str | None, password: str | None = None) -> Any:
            s = client(port, user, password)
            sessions.append(s)
            return s

        try:
            # --- authentication: no credentials, a wrong password, an unknown user: open() fails
            for user, password in [(None, None), ("operator", "wrong"), ("intruder", pw["operator"])]:
                with pytest.raises(zenoh.ZError):
                    session(user, password)

            daemon = session("daemon", (installed / "etc/youbot-hil/daemon.password").read_text().strip())
            operator = session("operator", pw["operator"])
            viewer = session("viewer", pw["viewer"])  # tries to command
            watcher = session("viewer", pw["viewer"])  # only watches (a put is delivered in its own session)
            recorder = session("recorder", (installed / "etc/youbot-hil/recorder.password").read_text().strip())

            inbox = daemon.declare_subscriber("youbot/r1/setpoint", ring(256))
            cmd_inbox = daemon.declare_subscriber("youbot/r1/cmd", ring(256))
            tel_pub = daemon.declare_publisher("youbot/r1/telemetry/state")
            ev_pub = daemon.declare_publisher("youbot/r1/event")
            watch = watcher.declare_subscriber("youbot/r1/telemetry/**", ring(256))
            watch_ev = watcher.declare_subscriber("youbot/r1/event", ring(256))
            rec = recorder.declare_subscriber("youbot/r1/**", ring(1024))

            op_pub = operator.declare_publisher("youbot/r1/setpoint")
            op_cmd = operator.declare_publisher("youbot/r1/cmd")
            wait_until(lambda: op_pub.matching_status.matching, "operator's setpoint publisher matches the daemon")
            wait_until(lambda: op_cmd.matching_status.matching, "operator's cmd publisher matches the daemon")
            wait_until(lambda: tel_pub.matching_status.matching, "daemon's telemetry matches the viewer")

            # --- the viewer: every way of putting a setpoint or a command; none may arrive
            v_pub = viewer.declare_publisher("youbot/r1/setpoint")
            v_pub.put(b"viewer-publisher")
            viewer.put("youbot/r1/setpoint", b"viewer-session-put")
            viewer.put("youbot/r1/cmd", b"viewer-cmd")
            viewer.put("youbot/*/setpoint", b"viewer-wildcard")
            viewer.put("youbot/**", b"viewer-everything")
            viewer.delete("youbot/r1/setpoint")

            # --- the operator's setpoint and command, and the daemon's telemetry and event
            op_pub.put(b"operator-setpoint")
            op_cmd.put(b'{"cmd": "estop"}')
            tel_pub.put(b"telemetry-1")
            ev_pub.put(b"event-1")

            got: list[tuple[str, bytes]] = []
            got_cmd: list[tuple[str, bytes]] = []
            seen: list[tuple[str, bytes]] = []
            seen_ev: list[tuple[str, bytes]] = []
            recorded: list[tuple[str, bytes]] = []

            def collect() -> bool:
                got.extend(drain(inbox))
                got_cmd.extend(drain(cmd_inbox))
                seen.extend(drain(watch))
                seen_ev.extend(drain(watch_ev))
                recorded.extend(drain(rec))
                return (
                    (("youbot/r1/setpoint", b"operator-setpoint") in got)
                    and bool(got_cmd)
                    and bool(seen)
                    and bool(seen_ev)
                    and {b"operator-setpoint", b"telemetry-1"} <= {p for _, p in recorded}
                )

            wait_until(collect, "operator setpoint at the daemon, telemetry at the viewer and the recorder")
            # the viewer's puts went out before the operator's; give them as long again to (not) arrive
            time.sleep(1.0)
            collect()
            assert got == [("youbot/r1/setpoint", b"operator-setpoint")], got
            assert got_cmd == [("youbot/r1/cmd", b'{"cmd": "estop"}')], got_cmd
            assert seen == [("youbot/r1/telemetry/state", b"telemetry-1")]
            assert seen_ev == [("youbot/r1/event", b"event-1")]
            assert not v_pub.matching_status.matching  # the daemon's subscriber is hidden from the viewer
            assert not any(p.startswith(b"viewer") for _, p in recorded), recorded

            # the recorder may only listen: its put never reaches the daemon
            recorder.put("youbot/r1/setpoint", b"recorder-put")
            op_pub.put(b"operator-2")

            def second() -> bool:
                got.extend(drain(inbox))
                return len(got) >= 2

            wait_until(second, "the operator's second setpoint")
            time.sleep(0.5)
            got.extend(drain(inbox))
            assert [p for _, p in got] == [b"operator-setpoint", b"operator-2"], got
            wait_until(lambda: log.has("link up"), "the router logs the links")
        finally:
            for s in sessions:
                with contextlib.suppress(zenoh.ZError):
                    s.close()

        # --- SIGTERM: STOPPING=1, exit 0
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=LIVENESS_S) == 0
        msgs = []
        with contextlib.suppress(TimeoutError):
            notify.settimeout(1.0)
            while True:
                msgs.append(notify.recv(4096))
        assert any(b"STOPPING=1" in m for m in msgs), msgs
        wait_until(lambda: log.has("router stopped"), "router stopped in the log")


def test_router_without_acl_lets_the_viewer_command(installed: Path, tmp_path: Path) -> None:
    """The control for the test above: the same viewer put, through a router whose config has no
    access control, does arrive within the same grace period. So its absence above is the ACL's doing."""
    import zenoh

    pw = user_passwords(installed)
    port = free_port()
    users = installed / "etc/youbot-hil/zenoh-users.txt"
    open_cfg = write(
        tmp_path / "open.json5", f'{{ transport: {{ auth: {{ usrpwd: {{ dictionary_file: "{users}" }} }} }} }}'
    )
    sessions: list[Any] = []
    with router_process(installed, port, config=open_cfg) as (proc, log):
        try:
            wait_until(lambda: log.has("router started"), "router started in the log")
            assert any("access control is off" in e.get("detail", "") for e in log.events())
            daemon = client(port, "daemon", pw["daemon"])
            sessions.append(daemon)
            viewer = client(port, "viewer", pw["viewer"])
            sessions.append(viewer)
            inbox = daemon.declare_subscriber("youbot/r1/setpoint", zenoh.handlers.RingChannel(16))
            v_pub = viewer.declare_publisher("youbot/r1/setpoint")
            wait_until(lambda: v_pub.matching_status.matching, "the viewer sees the daemon's subscriber")
            v_pub.put(b"viewer-publisher")
            got: list[tuple[str, bytes]] = []

            def arrived() -> bool:
                got.extend(drain(inbox))
                return bool(got)

            wait_until(arrived, "the viewer's put at the daemon, with no ACL")
            assert got == [("youbot/r1/setpoint", b"viewer-publisher")]
        finally:
            for s in sessions:
                with contextlib.suppress(zenoh.ZError):
                    s.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=LIVENESS_S) == 0
