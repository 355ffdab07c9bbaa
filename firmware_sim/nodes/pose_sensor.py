"""The end-effector pose sensor, node 0x20: the world position each SYNC, as a tracker reports it.

At every SYNC it samples the true end-effector position (optionally as it was ``latency_s``
ago), adds Gaussian noise, quantises to 10 um and sends it in two TPDOs with a sample
counter and a status byte. A dropout keeps the frames coming with the last position, the
counter frozen and the valid bit cleared: stale data that the master must recognise.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

from firmware_sim.nodes.slave import SlaveNode
from firmware_sim.world.plant import Plant
from youbot_hil.protocol.canopen import SendOnlyNetwork

UNIT_M = 1e-5  #: 10 um per count (0x2103 = 10000 nm)
STATUS_VALID = 0x01
STATUS_DROPOUT = 0x02
STATUS_NOISE_SPIKE = 0x04


class PoseSensorNode(SlaveNode):
    """Samples the plant's end effector at SYNC."""

    def __init__(
        self,
        node_id: int,
        eds: Path,
        network: SendOnlyNetwork,
        plant: Plant,
        noise_m: float = 0.0,
        latency_s: float = 0.0,
        seed: int = 0,
    ) -> None:
        super().__init__(node_id, eds, network)
        self.plant = plant
        self.noise_m = noise_m
        self.latency_s = latency_s
        self.rng = np.random.default_rng(seed)
        self.dropout_until = 0.0
        self.spike_until = 0.0
        self.spike_m = 0.0
        self.counter = 0
        self.status = 0
        self.xyz = [0, 0, 0]
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=4096)
        r = self.store.readers
        r[(0x2100, 1)] = lambda: self.xyz[0]
        r[(0x2100, 2)] = lambda: self.xyz[1]
        r[(0x2100, 3)] = lambda: self.xyz[2]
        r[(0x2101, 0)] = lambda: self.counter
        r[(0x2102, 0)] = lambda: self.status

    def _truth(self, now: float) -> np.ndarray:
        chi = self.plant.chi()
        if self.latency_s <= 0.0:
            return chi
        self._history.append((now, chi))
        horizon = now - self.latency_s
        old = chi
        for t, c in self._history:
            if t > horizon:
                break
            old = c
        while len(self._history) > 1 and self._history[1][0] <= horizon:
            self._history.popleft()
        return old

    def sample(self, now: float) -> None:
        """Take this SYNC's sample into the TPDO objects."""
        if now < self.dropout_until:
            self.status = STATUS_DROPOUT
            return
        chi = self._truth(now)
        sigma = self.noise_m + (self.spike_m if now < self.spike_until else 0.0)
        if sigma > 0.0:
            chi = chi + self.rng.normal(0.0, sigma, 3)
        self.xyz = [round(float(c) / UNIT_M) for c in chi]
        self.counter = (self.counter + 1) & 0xFF
        self.status = STATUS_VALID | (STATUS_NOISE_SPIKE if now < self.spike_until else 0)
