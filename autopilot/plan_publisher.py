"""Publishes the flight core's controller plan on the zenoh key ``<prefix>/<I>/plan`` at
``link.plan_rate_hz`` of simulated time (glue: the plan is the core's, the encoding
``autopilot.control.plan_codec``'s, the key the plant link's)."""

from __future__ import annotations

import logging
from typing import Callable, Protocol

from autopilot.control.plan import ControllerPlan
from autopilot.control.plan_codec import encode_plan

log = logging.getLogger("autopilot")


class PlanSink(Protocol):
    """Where encoded plans go (``autopilot.plant_link.PlantLinkClient.publish_plan``)."""

    def publish_plan(self, payload: bytes) -> None: ...


class PlanPublisher:
    """At most one plan per ``1 / rate_hz`` of simulated time, and never the same plan twice.

    Args:
        rate_hz: publications per simulated second (0: off).
        instance: the vehicle instance written into each message.
    """

    def __init__(self, rate_hz: float, instance: int = 0) -> None:
        self.period_us = int(round(1e6 / rate_hz)) if rate_hz > 0.0 else 0
        self.instance = int(instance)
        self.published = 0
        self.failed = 0
        self._next_us: int | None = None
        self._last_key: int | None = None  # outer step of the plan published last

    def maybe_publish(self, t_us: int, plan_of: Callable[[], ControllerPlan | None], sink: PlanSink | None) -> bool:
        """Publish ``plan_of()`` on ``sink`` if one is due at simulated time ``t_us``; True if
        published. A sink that fails is logged once and counted; the loop goes on."""
        if not self.period_us or sink is None or (self._next_us is not None and t_us < self._next_us):
            return False
        plan = plan_of()
        if plan is None:
            return False
        key = plan.outer_t_us
        if key == self._last_key:
            return False
        # on a fixed grid of simulated time (no drift); after a gap, from now
        self._next_us = (t_us if self._next_us is None else self._next_us) + self.period_us
        if self._next_us <= t_us:
            self._next_us = t_us + self.period_us
        self._last_key = key
        try:
            sink.publish_plan(encode_plan(plan, self.instance))
        except Exception as exc:  # a closed or broken session must not stop the control loop
            self.failed += 1
            if self.failed == 1:
                log.warning("controller plan not published: %s", exc)
            return False
        self.published += 1
        return True
