"""Shared fixtures: the process stack of tests/stack.py."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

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
