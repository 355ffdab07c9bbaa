"""The bus load the emulator reports: the bits of every frame over a sliding window.

vcan and the socketcand hub have no bit timing, so the emulator models it: every frame on the
bus is counted with its worst-case length (youbot_hil.protocol.bus_time, the formula the master's
bus budget uses too), and the load is the share of a sliding window those bits occupy at the
configured bitrate.
"""

from __future__ import annotations

from collections import deque

from youbot_hil.protocol.bus_time import frame_bits


class BusLoadMeter:
    """Bits per second over a sliding window, as a share of the bitrate."""

    def __init__(self, bitrate: int = 1_000_000, window_s: float = 1.0) -> None:
        self.bitrate = bitrate
        self.window_s = window_s
        self._events: deque[tuple[float, int]] = deque()
        self._bits_in_window = 0
        self.frames = 0
        self.total_bits = 0

    def add(self, t: float, dlc: int, extended: bool = False) -> int:
        """Count one frame seen at time t; returns its bits."""
        bits = frame_bits(dlc, extended)
        self._count(t, bits, 1)
        return bits

    def add_batch(self, t: float, dlcs: list[int]) -> None:
        """Count frames of standard IDs all seen at time t (a burst the emulator sends): one window entry."""
        self._count(t, sum([frame_bits(n) for n in dlcs]), len(dlcs))

    def _count(self, t: float, bits: int, frames: int) -> None:
        self._events.append((t, bits))
        self._bits_in_window += bits
        self.frames += frames
        self.total_bits += bits
        self._expire(t)

    def _expire(self, now: float) -> None:
        ev = self._events
        horizon = now - self.window_s
        while ev and ev[0][0] < horizon:
            self._bits_in_window -= ev.popleft()[1]

    def load_pct(self, now: float) -> float:
        """Bus load over the last window, percent of the bitrate."""
        self._expire(now)
        return 100.0 * self._bits_in_window / (self.bitrate * self.window_s)

    def transmit_s(self, dlc: int, extended: bool = False) -> float:
        """Time one frame occupies the bus."""
        return frame_bits(dlc, extended) / self.bitrate
