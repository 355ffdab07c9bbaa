"""One more participant on a CAN bus that timestamps every frame it sees.

Tests and benchmarks use it to see what really went over the bus and when (the monotonic
clock is shared by every process on the machine): a quick stop after a fault, the first RPDO
after a setpoint.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import can

from youbot_hil.infra.canbus import open_bus


@dataclass
class Frame:
    """A frame the observer saw, with the observer's monotonic receive time."""

    t: float
    id: int
    data: bytes


class BusObserver:
    """One more participant on the bus, recording every frame with its receive time."""

    def __init__(self, spec: str) -> None:
        self.bus = open_bus(spec)
        self.frames: list[Frame] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="bus-observer", daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.bus.recv(0.05)
            except (can.CanError, OSError):
                return
            if m is not None:
                self.frames.append(Frame(time.monotonic(), m.arbitration_id, bytes(m.data)))

    def since(self, t: float) -> list[Frame]:
        return [f for f in list(self.frames) if f.t >= t]

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        self.bus.shutdown()
