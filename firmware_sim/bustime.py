"""Bus time of classical CAN frames, and the bus load they add up to.

vcan and the socketcand hub have no bit timing, so the emulator models it: every frame on the
bus is counted with its worst-case length (ARCHITECTURE.md: 47 + 8n bits plus up to
(34 + 8n - 1) / 4 stuff bits for an 11-bit ID; 67 + 8n and (54 + 8n - 1) / 4 for 29 bits),
and the load is the share of a sliding window those bits occupy at the configured bitrate.
"""

from __future__ import annotations

from collections import deque


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case bits of one classical data frame with dlc data bytes (incl. interframe space)."""
    n = 8 * min(max(dlc, 0), 8)
    if extended:
        return 67 + n + (54 + n - 1) // 4
    return 47 + n + (34 + n - 1) // 4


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
        self._events.append((t, bits))
        self._bits_in_window += bits
        self.frames += 1
        self.total_bits += bits
        self._expire(t)
        return bits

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
