"""The shipped configs of deploy/etc: every TOML passes ``youbot-hil config check`` (the emulator's:
load_emulator_config), the production limits are tighter than the bench defaults, Zenoh stays on
loopback, and the router's config is the access-control recipe of docs/notes/zenoh-recipes.md,
with the rules ``youbot-hil router`` applies to any config.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.deploy_helpers import DAEMON_TOMLS, ETC, REPO, cli_exe, write
from youbot_hil.infra.config_files import data_file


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
