"""Bus time of classical CAN frames, and what one control cycle of the PDO plan costs the bus.

A frame's worst-case length (docs/architecture.md): 47 + 8n bits plus up to (34 + 8n - 1) / 4 stuff
bits for an 11-bit identifier, 67 + 8n and (54 + 8n - 1) / 4 for 29 bits, interframe space
included. The master refuses a rate the bus cannot carry (``BusBudget``); the emulator counts
the same bits for the load it reports.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case bits of one classical data frame with dlc data bytes (incl. interframe space)."""
    n = 8 * min(max(dlc, 0), 8)
    if extended:
        return 67 + n + (54 + n - 1) // 4
    return 47 + n + (34 + n - 1) // 4


def frame_bits_unstuffed(dlc: int) -> int:
    """Bits of one classical 11-bit data frame without stuff bits (the best case)."""
    return 47 + 8 * min(max(dlc, 0), 8)


@dataclass(frozen=True)
class BusBudget:
    """The bus a cycle's frames need: SYNC, every PDO, plus the heartbeats per second."""

    bits_per_cycle: int
    heartbeat_bits_per_s: float
    bitrate: int

    @classmethod
    def of(cls, cycle_dlcs: Iterable[int], heartbeats_per_s: float, bitrate: int) -> BusBudget:
        """From the data lengths of one cycle's frames and the heartbeat frames (1 byte) per second."""
        return cls(sum(frame_bits(n) for n in cycle_dlcs), heartbeats_per_s * frame_bits(1), bitrate)

    def load_pct(self, rate_hz: float) -> float:
        """Share of the bitrate at this cycle rate, heartbeats included (%)."""
        return 100.0 * (self.bits_per_cycle * rate_hz + self.heartbeat_bits_per_s) / self.bitrate

    def ceiling_hz(self, load_pct: float = 100.0) -> float:
        """The highest cycle rate that keeps the load at or below load_pct."""
        return max(0.0, (load_pct / 100.0 * self.bitrate - self.heartbeat_bits_per_s) / self.bits_per_cycle)
