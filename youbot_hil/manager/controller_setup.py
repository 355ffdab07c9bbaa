"""The parameters the loop's controller is built from, and the building.

The configured parameters, with the drives' own joint limits once bring-up has read them, and
another estimator when an operator selects one: the one place that knows what a new
TaskSpaceController is made of, so the loop only asks for one and the status tells where the
joint limits came from.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from youbot_hil.control.controller import ControllerParams, TaskSpaceController
from youbot_hil.control.estimator import Array
from youbot_hil.infra.events import EventLog

Truth = Callable[[], Array]


class ControllerSetup:
    """Builds the controller of a loop of period ``period`` (s); ``truth`` feeds the oracle estimator."""

    def __init__(self, params: ControllerParams, period: float, truth: Truth | None) -> None:
        self.params = params  #: with the drives' joint limits once read at bring-up
        self.joint_limits_from = "config"  #: or "drives (0x607D)", once read at bring-up
        self._period = period
        self._truth = truth

    def build(self, name: str | None = None) -> TaskSpaceController:
        """A controller of these parameters; with the estimator ``name`` instead of theirs when given."""
        params = self.params if name is None else self.params.model_copy(update={"name": name})
        return TaskSpaceController(params, self._period, self._truth)

    def select(self, name: str, events: EventLog) -> TaskSpaceController:
        """A controller with the estimator an operator selected (these parameters keep their own)."""
        controller = self.build(name)
        events.put("info", f"controller {name} selected", detail={"controller": name})
        return controller

    def take_joint_limits(
        self, limits: tuple[tuple[float, ...], tuple[float, ...]] | None, events: EventLog
    ) -> TaskSpaceController | None:
        """The drives' own position limits (0x607D, read at bring-up) replace the configured ones: the
        controller built with them, or None while the one running keeps its limits."""
        if limits is None:
            return None
        self.joint_limits_from = "drives (0x607D)"
        try:
            act = self.params.actuators.with_joint_limits(*limits)
        except ValueError as err:
            events.put("warning", f"drive position limits not used: {err}", detail={})
            return None
        if act == self.params.actuators:
            return None
        self.params = self.params.model_copy(update={"actuators": act})
        controller = self.build()
        deg = [[round(math.degrees(x), 1) for x in v] for v in limits]
        events.put(
            "info", "arm joint limits read from the drives (0x607D)", detail={"min_deg": deg[0], "max_deg": deg[1]}
        )
        return controller
