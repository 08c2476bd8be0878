"""Commander: flight modes, arming, takeoff/land, missions, GUIDED targets and failsafes.

Pure logic (no I/O, no clock reads), one concept per module:

* ``types``: MAVLink-mirroring enums (Result, Severity, LandedState, SystemState,
  MissionState), decisions, events, link facts, and the Trajectory / Planner / MissionSource
  interfaces.
* ``arming``: the arming checks.
* ``land_detector``: the land detector (:class:`LandDetector`).
* ``failsafes``: the failsafes (:class:`Failsafes`): plant link (lost, lockstep pause, plant
  gone), estimator, sensors (position, heading and baro lost, IMU failed), control saturation
  (motor saturation, loss of attitude control, wind beyond limits, crash check), geofence, GCS
  link and control-loop overrun.
* ``mission_run``: the running mission (item progress, reached/current reports, its references).
* ``planner``: the navigation package behind the Planner interface (:class:`NavigationPlanner`).
* ``state_machine``: the :class:`Commander` that runs them (behaviour in its docstring).
"""

from autopilot.commander.arming import ArmingCheck, ArmingFailure, first_failed_check
from autopilot.commander.failsafes import (
    LANDING_MODES,
    OVERRUN_REPORT_INTERVAL_S,
    Disarm,
    EnterMode,
    FailsafeAction,
    FailsafeLatch,
    Failsafes,
    Say,
    fence_breached,
)
from autopilot.commander.land_detector import LandDetector, LandInputs, LandUpdate
from autopilot.commander.planner import NavigationPlanner, NavTrajectory
from autopilot.commander.state_machine import Commander
from autopilot.commander.types import (
    ACCEPT,
    FLYING_STATES,
    Decision,
    DisarmReason,
    Event,
    EventKind,
    LandedState,
    LinkStatus,
    MissionSource,
    MissionState,
    Planner,
    Result,
    SensorHealth,
    Severity,
    SystemState,
    Trajectory,
    TrajectoryEvent,
    TrajectoryEventKind,
    TrajectoryKind,
    VehicleStatus,
)

__all__ = [
    "ACCEPT", "FLYING_STATES", "LANDING_MODES", "OVERRUN_REPORT_INTERVAL_S",
    "ArmingCheck", "ArmingFailure", "Commander", "Decision", "Disarm", "DisarmReason", "EnterMode", "Event",
    "EventKind", "FailsafeAction", "FailsafeLatch", "Failsafes", "LandDetector", "LandInputs", "LandUpdate",
    "LandedState", "LinkStatus", "MissionSource", "MissionState", "NavTrajectory", "NavigationPlanner", "Planner",
    "Result", "Say", "SensorHealth", "Severity", "SystemState", "Trajectory", "TrajectoryEvent",
    "TrajectoryEventKind", "TrajectoryKind", "VehicleStatus", "fence_breached", "first_failed_check",
]
