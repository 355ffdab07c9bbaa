"""The C allocator told to give big blocks back to the OS when they are freed.

glibc raises its mmap threshold to the size of the largest block freed (up to 32 MiB), so once a
process has freed one large buffer, later ones come from the heap arenas and stay resident after
they are freed. Under a flood the recorder's inbox payloads and MCAP chunk buffers did exactly
that: RSS rose by 25 MB in the first seconds and stayed there. A fixed threshold (mallopt, which
also fixes the trim threshold) keeps every block above it in a mapping of its own, unmapped on
free. No effect (and no error) where the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Final

M_MMAP_THRESHOLD: Final = -3  #: glibc's mallopt parameter (malloc.h)
BIG_BLOCK: Final = 256 << 10  #: blocks from this size up get their own mapping (glibc's default start: 128 KiB)


def return_big_blocks(threshold: int = BIG_BLOCK) -> bool:
    """Fix glibc's mmap threshold at threshold bytes; True if the C library took it."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # no C library to load, or one without mallopt (musl, macOS)
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, threshold))
