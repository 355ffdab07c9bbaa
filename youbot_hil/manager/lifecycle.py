"""The daemon's lifecycle: which states exist, which transitions are allowed, who hears of them.

unconfigured -> configuring (NMT reset, boot-up, SDO configuration, PDO mapping) -> inactive
(SYNC running, drives Switched On, zero velocity) -> active (Operation Enabled, control law
running) -> fault (quick stop; needs an explicit reset, which configures again). An estop
quick-stops and returns to inactive. Every transition is reported to a listener (events,
logs, systemd status).
"""

from __future__ import annotations

import enum
from collections.abc import Callable


class State(enum.Enum):
    """Lifecycle states (their values are the wire names)."""

    UNCONFIGURED = "unconfigured"
    CONFIGURING = "configuring"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"
    FINALIZED = "finalized"


#: configured, so SYNC and the PDOs run: the states in which the loop reads and writes the drives
SYNC_STATES: tuple[State, ...] = (State.INACTIVE, State.ACTIVE, State.FAULT)

ALLOWED: dict[State, frozenset[State]] = {
    State.UNCONFIGURED: frozenset({State.CONFIGURING, State.FINALIZED}),
    State.CONFIGURING: frozenset({State.INACTIVE, State.FAULT, State.FINALIZED}),
    State.INACTIVE: frozenset({State.ACTIVE, State.CONFIGURING, State.FAULT, State.FINALIZED}),
    State.ACTIVE: frozenset({State.INACTIVE, State.FAULT, State.FINALIZED}),
    State.FAULT: frozenset({State.CONFIGURING, State.FINALIZED}),
    State.FINALIZED: frozenset(),
}

Listener = Callable[[State, State, str], None]


class TransitionError(ValueError):
    """A transition the lifecycle does not allow."""


class Lifecycle:
    """Current state and the faults that led to the fault state."""

    def __init__(self, listener: Listener) -> None:
        self.state = State.UNCONFIGURED
        self.faults: list[str] = []
        self._listener = listener
        self.transitions = 0

    def to(self, new: State, reason: str) -> None:
        """Go to new (TransitionError if not allowed from here); the listener hears of it."""
        old = self.state
        if new not in ALLOWED[old]:
            raise TransitionError(f"{old.value} -> {new.value} is not a lifecycle transition")
        self.state = new
        self.transitions += 1
        if new is State.FAULT:
            self.faults.append(reason)
        elif new is State.CONFIGURING:
            self.faults.clear()
        self._listener(old, new, reason)

    def can(self, new: State) -> bool:
        """Whether new is reachable from the current state."""
        return new in ALLOWED[self.state]
