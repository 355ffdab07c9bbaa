"""Absolute deadlines on CLOCK_MONOTONIC.

time.sleep() takes a relative interval, so a loop that computes "deadline - now" drifts by
whatever happens between the two calls; clock_nanosleep(TIMER_ABSTIME) does not. Called
through ctypes (libc), by hand because the standard library has no absolute sleep.
The floor process of the loop benchmark uses the same call, so the two are comparable.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import time
from typing import Any

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_clock_nanosleep: Any = None
try:
    _libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    _clock_nanosleep = _libc.clock_nanosleep
    _clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p]
    _clock_nanosleep.restype = ctypes.c_int
except (OSError, AttributeError):  # not Linux/glibc: fall back to a relative sleep
    _clock_nanosleep = None

monotonic = time.monotonic  #: CLOCK_MONOTONIC on Linux, in seconds


def sleep_until(deadline: float) -> None:
    """Sleep until the monotonic time deadline (s); returns at once if it has passed."""
    if _clock_nanosleep is None:
        left = deadline - time.monotonic()
        if left > 0.0:
            time.sleep(left)
        return
    sec = int(deadline)
    ts = _Timespec(sec, int((deadline - sec) * 1e9))
    while True:
        rc = _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None)
        if rc != errno.EINTR:
            return


class SystemClock:
    """The clocks of a process that runs in real time: CLOCK_MONOTONIC, the wall clock, absolute sleep.

    The loop takes its time from a clock object, so that the offline runner can drive the very
    same loop on simulated time.
    """

    real_time = True
    monotonic = staticmethod(time.monotonic)
    wall = staticmethod(time.time)
    sleep_until = staticmethod(sleep_until)
