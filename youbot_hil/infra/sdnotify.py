"""systemd's notification protocol (sd_notify) without libsystemd.

A datagram to the AF_UNIX socket named by $NOTIFY_SOCKET ("@" means the abstract
namespace): READY=1, STATUS=..., WATCHDOG=1, STOPPING=1. Outside systemd (no
$NOTIFY_SOCKET) every call is a no-op. The watchdog interval is half of $WATCHDOG_USEC.
"""

from __future__ import annotations

import math
import os
import socket
from collections.abc import Mapping


class SdNotifier:
    """Sends notifications to systemd (or to a test's socket)."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        addr = env.get("NOTIFY_SOCKET", "")
        self._addr = ("\0" + addr[1:]) if addr.startswith("@") else addr
        self._sock: socket.socket | None = None
        if self._addr:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        self.watchdog_interval_s: float | None = int(usec) / 2e6 if usec.isdigit() and int(usec) > 0 and mine else None
        self.sent = 0
        self.errors = 0
        self.pings = 0
        self._pinged_at = -math.inf

    @property
    def enabled(self) -> bool:
        """A notify socket is configured."""
        return self._sock is not None

    def notify(self, *assignments: str) -> None:
        """Send one datagram of newline-separated VAR=value assignments (never raises)."""
        if self._sock is None:
            return
        try:
            self._sock.sendto("\n".join(assignments).encode(), self._addr)
            self.sent += 1
        except OSError:
            self.errors += 1

    def ready(self, status: str) -> None:
        """READY=1 with a status line."""
        self.notify("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        """STATUS=..."""
        self.notify(f"STATUS={status}")

    def watchdog(self, now: float, on_time: bool) -> None:
        """WATCHDOG=1 at half systemd's interval, only while the caller keeps time: a loop that does
        not is left for systemd to see."""
        if self.watchdog_interval_s is None or not on_time or now - self._pinged_at < self.watchdog_interval_s:
            return
        self._pinged_at = now
        self.pings += 1
        self.notify("WATCHDOG=1")

    def stopping(self) -> None:
        """STOPPING=1."""
        self.notify("STOPPING=1", "STATUS=stopping")

    def close(self) -> None:
        """Close the socket."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
