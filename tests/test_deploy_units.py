"""The systemd units, the bench drop-ins and the networkd/udev files of deploy/.

Every unit (and the bench drop-ins) passes ``systemd-analyze verify`` in a temporary root: the
host's own unit tree copied in (verify needs sysinit.target and friends), our units under
/etc/systemd/system, and the ExecStart binaries present (stubs here; tests/test_deploy_install.py
verifies again against the real console scripts of a venv that deploy/install.sh made). No
systemd as PID 1 is needed. Where systemd-analyze is missing the tests skip and say how to
install it. The .network/.netdev/.link files are checked against the keys systemd-networkd and
udev know.
"""

from __future__ import annotations

import os
import re
import tomllib
from pathlib import Path

import pytest

from tests.deploy_helpers import (
    BENCH_DROPINS,
    DEPLOY,
    ETC,
    HOW_TO_ENABLE,
    UNIT_DIR,
    UNITS,
    exec_binaries,
    make_root,
    one,
    parse_unit,
    values,
    verify,
)

NETWORKD_BIN = Path("/usr/lib/systemd/systemd-networkd")
UDEV_BINS = [Path("/usr/bin/udevadm"), Path("/bin/udevadm"), Path("/usr/lib/systemd/systemd-udevd")]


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
