"""The Zenoh key space of one robot, under ``youbot/<robot>`` (docs/architecture.md, docs/api.md)."""

from __future__ import annotations

from dataclasses import dataclass

PREFIX = "youbot"


@dataclass(frozen=True)
class Keys:
    """Every key a robot uses."""

    robot: str

    @property
    def root(self) -> str:
        """youbot/<robot>."""
        return f"{PREFIX}/{self.robot}"

    @property
    def setpoint(self) -> str:
        """Inbound setpoints."""
        return f"{self.root}/setpoint"

    @property
    def cmd(self) -> str:
        """Inbound commands."""
        return f"{self.root}/cmd"

    @property
    def state(self) -> str:
        """Per-cycle state telemetry."""
        return f"{self.root}/telemetry/state"

    @property
    def estimator(self) -> str:
        """Estimator telemetry."""
        return f"{self.root}/telemetry/estimator"

    @property
    def timing(self) -> str:
        """Timing telemetry."""
        return f"{self.root}/telemetry/timing"

    @property
    def event(self) -> str:
        """Events: transitions, faults, rejections."""
        return f"{self.root}/event"

    @property
    def status(self) -> str:
        """The status queryable."""
        return f"{self.root}/status"

    @property
    def alive(self) -> str:
        """The liveliness token."""
        return f"{self.root}/alive"

    @property
    def sim(self) -> str:
        """The emulator's subtree."""
        return f"{self.root}/sim"

    @property
    def sim_truth(self) -> str:
        """Ground truth of the emulator."""
        return f"{self.sim}/truth"

    @property
    def sim_fault(self) -> str:
        """Fault injection into the emulator."""
        return f"{self.sim}/fault"

    @property
    def sim_event(self) -> str:
        """The emulator's events (injected faults)."""
        return f"{self.sim}/event"


ALIVE_ALL = f"{PREFIX}/*/alive"


def robot_of(key: str) -> str | None:
    """The robot name in a key youbot/<robot>/..., else None."""
    parts = key.split("/")
    return parts[1] if len(parts) >= 2 and parts[0] == PREFIX else None
