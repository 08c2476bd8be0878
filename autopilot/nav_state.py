"""The old name of :mod:`autopilot.estimator_interface` (``NavState``, the estimator interface),
kept only while ``autopilot/mavlink/telemetry.py`` still imports ``NavState`` from here; new code
imports :mod:`autopilot.estimator_interface`."""

from autopilot.estimator_interface import NavState

__all__ = ["NavState"]
