"""``youbot-hil watch`` against a real robot: what it shows while inactive and while active.

One stack for the module (emulator and daemon as processes); every test leaves the robot inactive.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest

from tests.stack import BIN, Stack


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    st = Stack(tmp_path_factory.mktemp("api"))
    try:
        yield st.up()
    finally:
        st.close()


@pytest.mark.slow
def test_watch_shows_the_target_and_the_error_only_while_active(stack: Stack) -> None:
    def watch() -> str:
        r = subprocess.run(
            [str(BIN / "youbot-hil"), "watch", "--count", "30", "--robot", stack.robot, "--connect", stack.z_daemon],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert r.returncode == 0, r.stderr
        return r.stdout

    inactive = watch()
    assert "no target while inactive" in inactive and "chi_d (m)" not in inactive and "|e| (mm)" not in inactive
    stack.activate_and_track()
    active = watch()
    assert "chi_d (m)" in active and "|e| (mm)" in active and "no target" not in active
    stack.cmd("deactivate")
    stack.wait_lifecycle("inactive", 10)
