"""Shared fixtures: the process stack of tests/stack.py, and a dry install for the deployment tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.deploy_helpers import run_install
from tests.stack import Stack


@pytest.fixture
def stack_factory(tmp_path: Path) -> Iterator[type[Stack]]:
    """Make Stacks that are always torn down (processes stopped by pid, sessions closed)."""
    made: list[Stack] = []

    def make(**kw: object) -> Stack:
        s = Stack(tmp_path, **kw)  # type: ignore[arg-type]
        made.append(s)
        return s

    yield make  # type: ignore[misc]
    for s in made:
        s.close()


@pytest.fixture(scope="session")
def demo_summary(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """One short demo (one lap in 8 s) for the session: its summary, with its recording and figure."""
    from youbot_hil.evaluation.demo_run import demo

    for _ in range(2):  # once more only when a stall of this shared machine faulted the daemon
        try:
            return demo(tmp_path_factory.mktemp("demo"), duration=8.0, laps=1.0, progress=False)
        except RuntimeError as err:
            if "the daemon faulted" not in str(err):
                raise
    return demo(tmp_path_factory.mktemp("demo"), duration=8.0, laps=1.0, progress=False)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dry install (no venv) into a temporary root."""
    root = tmp_path_factory.mktemp("root")
    run_install("--no-venv", root=root)
    return root
