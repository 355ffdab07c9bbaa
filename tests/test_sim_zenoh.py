"""The emulator on Zenoh: ground truth out, scripted and remote fault injections, their events."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.faults import load_scenario
from tests.stack import BIN, Stack, wait_until
from youbot_hil.infra.config_files import DATA_DIR as CONFIG_DIR

pytestmark = pytest.mark.slow


def test_the_shipped_scenario_file_parses() -> None:
    sc = load_scenario(CONFIG_DIR / "scenarios" / "bench-faults.toml")
    assert [f.fault for f in sc.faults] == ["pose_noise_spike", "frame_loss", "link_change"]
    assert all(f.at_s is not None for f in sc.faults)


def test_scripted_faults_happen_on_time_and_are_published(stack_factory: type[Stack], tmp_path: Path) -> None:
    scenario = tmp_path / "faults.toml"
    scenario.write_text(
        '[[faults]]\nat_s = 4.0\nfault = "payload"\nvalue = 0.5\nduration_s = 0.5\n'
        '[[faults]]\nat_s = 5.0\nfault = "pose_noise_spike"\nvalue = 0.001\nduration_s = 0.2\n'
    )
    st = stack_factory(sim_cfg={"scenario": str(scenario), "truth_decimation": 1})
    st.start_sim()  # the script's clock starts now; the first fault is 4 s away
    st.connect()
    st.drain()

    def sim_events() -> list[dict[str, object]]:
        st.drain()
        return st.received["sim/event"]

    wait_until(lambda: len(sim_events()) >= 4, 15, "the scripted faults and their ends")
    ev = sim_events()
    reasons = [e["reason"] for e in ev]
    assert reasons == ["fault_injected", "fault_ended", "fault_injected", "fault_ended"]  # time-limited ones end too
    assert "payload 0.5 kg" in str(ev[0]["message"]) and "noise" in str(ev[2]["message"])
    assert all(e["source"] == "sim" for e in ev)
    assert 0.4 < float(ev[1]["stamp"]) - float(ev[0]["stamp"]) < 0.5 + 0.5  # duration_s, plus a stall
    assert float(ev[2]["stamp"]) - float(ev[0]["stamp"]) > 0.5  # the second fault came later, on its time


def test_ground_truth_is_published_and_bad_injections_are_rejected(stack_factory: type[Stack]) -> None:
    st = stack_factory()
    st.connect()
    st.start_sim()
    # ground truth comes with every SYNC: a daemon makes them, so bring one up
    st.start_daemon()
    st.wait_lifecycle("inactive", 30)
    truth = wait_until(lambda: st.drain() is None and st.received["sim/truth"], 5, "ground truth")[-1]
    J = np.asarray(truth["J"])
    assert J.shape == (3, 8) and np.allclose(J[:, 7], 0.0)  # joint 5 turns the tool about its own axis
    assert math.dist(truth["chi"], [0.198, 0.0, 0.648]) < 1e-3  # the home pose
    state = st.last_state()
    assert state is not None and math.dist(state["chi"], truth["chi"]) < 1e-3  # the pose sensor agrees
    assert truth["bus_load_pct"] > 10.0
    before = len(st.received["sim/event"])
    st.put("sim/fault", {"fault": "teleport"})
    st.put("sim/fault", {"fault": "kill_node", "node": 99})
    st.put("sim/fault", b"{not json")
    wait_until(lambda: st.drain() is None and len(st.received["sim/event"]) >= before + 3, 5, "three rejections")
    rejected = st.received["sim/event"][before:]
    assert all(e["reason"] == "rejected" for e in rejected)
    assert any("kill_node needs node in" in str(e["message"]) for e in rejected)


def test_the_inject_command_reports_what_the_emulator_did(stack_factory: type[Stack]) -> None:
    st = stack_factory()
    st.start_sim()
    st.connect()  # after the emulator listens: connected at open, so no event is missed

    def inject(*args: str, robot: str = st.robot) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [str(BIN / "firmware-sim"), "inject", *args, "--robot", robot, "--connect", st.z_sim],
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        )

    ok = inject("payload", "--value", "0.5", "--duration", "0.3")
    assert ok.returncode == 0 and "injected: payload 0.5 kg" in ok.stdout, ok.stderr
    wait_until(
        lambda: st.drain() is None and [e["reason"] for e in st.received["sim/event"]][-1:] == ["fault_ended"],
        5,
        "the payload's end",
    )
    bad = inject("link_change", "--value", "7")
    assert bad.returncode == 1 and "link_change value is a scale" in bad.stderr
    invalid = inject("frame_loss", "--node", "300")
    assert invalid.returncode == 2 and "node" in invalid.stderr  # pydantic refuses it before anything is sent
    nobody = inject("clear", robot="ghost")
    assert nobody.returncode == 2 and "no emulator for robot 'ghost'" in nobody.stderr
