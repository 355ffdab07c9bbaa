"""The recorder's allocator setting: a freed big block leaves RSS, with it and only with it."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

PROBE = """
import sys
from youbot_hil.infra.allocator import return_big_blocks
def rss_kb():
    return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS"))
if sys.argv[1] == "fixed":
    assert return_big_blocks()
before = rss_kb()
keep = []
for _ in range(8):
    big = bytearray(4 << 20)
    big[:] = b"x" * len(big)  # touched: resident
    keep.append(bytes(range(256)) * 3)  # a small block after it: the heap's top cannot be trimmed
    del big
print(rss_kb() - before)
"""

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")


def _retained_kb(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    return int(out.stdout)


def test_freed_big_blocks_leave_the_process_with_a_fixed_threshold() -> None:
    assert _retained_kb("fixed") < 1024


def test_without_it_a_freed_big_block_stays_resident() -> None:
    """The probe can tell: glibc's own dynamic threshold keeps the 4 MiB hole in the heap."""
    assert _retained_kb("default") >= 4096
