"""Every command in README.md and docs/*.md works as written.

The commands are taken from the documents' shell code blocks (continuation lines joined, comments
cut). Each is either run, because it is in the allow-list of commands that change nothing outside
a folder of their own, or named in SKIP with the reason it cannot run here (it drives a robot, it
serves until stopped, it needs an installed robot PC): a command added to the docs fails this test
until it is one or the other. The commands run in a temporary folder where ``configs/`` and
``deploy/`` are the checkout's and ``runs/circle.mcap``, ``killed.mcap`` are a demo's recording
(whole and cut short); a server command is run with ``--check`` added, which loads everything and
serves nothing.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.stack import BIN

REPO = Path(__file__).resolve().parent.parent
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
PROGRAMS = ("youbot-hil", "firmware-sim", "/opt/youbot-hil/venv/bin/youbot-hil")

#: command prefixes that are run (in order of the documents); the rest must be in SKIP
RUN = (
    "youbot-hil inspect ",
    "youbot-hil plot ",
    "youbot-hil export ",
    "youbot-hil mcap recover ",
    "youbot-hil router --new-users ",
    "youbot-hil router --config ",  # with --check: it validates the config and its files, and exits
    "firmware-sim offline ",
)
#: command prefixes that are not run here, and why
SKIP = {
    "youbot-hil cmd ": "drives a robot",
    "youbot-hil setpoint ": "drives a robot",
    "youbot-hil watch": "needs a running daemon",
    "youbot-hil status": "needs a running daemon",
    "youbot-hil fleet ": "needs running daemons",
    "youbot-hil record ": "records until stopped, from a running system",
    "youbot-hil replay ": "publishes onto a running system",
    "youbot-hil foxglove ": "serves until stopped",
    "firmware-sim inject ": "breaks a running emulator",
    "/opt/youbot-hil/venv/bin/youbot-hil ": "needs the robot PC's installation (deploy/install.sh)",
}


def doc_commands() -> list[tuple[str, str]]:
    """(document, command line) for every youbot-hil or firmware-sim command in a shell block."""
    found = []
    for doc in DOCS:
        for block in re.findall(r"```(?:sh|bash|console)\n(.*?)```", doc.read_text(), re.S):
            for raw in re.sub(r"\\\n\s*", " ", block).splitlines():
                line = raw.split(" #", 1)[0].strip()
                if line.startswith(PROGRAMS):
                    found.append((doc.name, line))
    return found


def test_every_command_is_run_or_skipped_for_a_reason() -> None:
    commands = doc_commands()
    assert len(commands) > 20  # the extraction found the blocks
    for doc, line in commands:
        assert line.startswith(RUN) or line.startswith(tuple(SKIP)), f"{doc}: {line!r} is neither run nor skipped"


@pytest.fixture(scope="module")
def folder(demo_summary: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    d = tmp_path_factory.mktemp("docs")
    for name in ("configs", "deploy"):
        (d / name).symlink_to(REPO / name)
    recording = Path(demo_summary["recording"])
    (d / "runs").mkdir()
    shutil.copy(recording, d / "runs/circle.mcap")
    (d / "killed.mcap").write_bytes(recording.read_bytes()[: recording.stat().st_size // 2])
    yield d


RUNNABLE = [(doc, line) for doc, line in doc_commands() if line.startswith(RUN)]


@pytest.mark.slow
@pytest.mark.parametrize(("doc", "line"), RUNNABLE, ids=[f"{d}:{line[:50]}" for d, line in RUNNABLE])
def test_the_documented_command_works_as_written(folder: Path, doc: str, line: str) -> None:
    program, *args = shlex.split(line)
    if line.startswith("youbot-hil router --config "):
        args.append("--check")
    r = subprocess.run(
        [str(BIN / program), *args], cwd=folder, capture_output=True, text=True, timeout=300, check=False
    )
    assert r.returncode == 0, f"{doc}: {line}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    assert "Traceback" not in r.stderr
