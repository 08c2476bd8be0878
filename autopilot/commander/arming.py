"""Arming checks (pure): which check fails first, with the message the refusal names.

In order: plant link up, estimator converged, estimator healthy, sensors healthy (IMU,
position, heading), control loop keeping up (as PX4's CPU-load pre-arm check: do not take off
on a loop that is late), mode can be armed in (AUTO needs a valid mission; STABILIZE is
refused). Force-arm (param2 21196) skips every check except the plant link (no sensors, no
vehicle): ``ArmingCheck.forceable``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from autopilot.commander.types import Result, SensorHealth
from autopilot.loop_timing import OverrunStatus
from autopilot.modes import SUPPORTED_MODES, FlightMode
from autopilot.estimator_interface import NavState


class ArmingCheck(enum.Enum):
    """The arming checks, in the order they are made."""

    PLANT_LINK = enum.auto()
    ESTIMATOR_CONVERGED = enum.auto()
    ESTIMATOR_HEALTHY = enum.auto()
    IMU = enum.auto()
    POSITION_SENSOR = enum.auto()
    HEADING_SENSOR = enum.auto()
    CONTROL_LOOP = enum.auto()
    MODE = enum.auto()
    MISSION = enum.auto()

    @property
    def forceable(self) -> bool:
        """Force-arm (param2 21196) skips the check (never the plant link: no vehicle)."""
        return self is not ArmingCheck.PLANT_LINK

    @property
    def result(self) -> Result:
        """The COMMAND_ACK result of a refusal: FAILED when there is no vehicle to arm."""
        return Result.FAILED if self is ArmingCheck.PLANT_LINK else Result.DENIED


@dataclass(frozen=True, slots=True)
class ArmingFailure:
    """The first failed arming check and its message (sent as "Arm: <message>")."""

    check: ArmingCheck
    message: str


def first_failed_check(*, plant_ok: bool, nav: NavState | None, sensors: SensorHealth, loop_ok: bool,
                       loop_status: OverrunStatus | None, mode: FlightMode, mission_valid: bool) -> ArmingFailure | None:
    """The first arming check that fails for arming in ``mode``, or None if the vehicle may arm."""
    if not plant_ok:
        return ArmingFailure(ArmingCheck.PLANT_LINK, "plant link down (no sensor data)")
    if nav is None or not nav.converged:
        return ArmingFailure(ArmingCheck.ESTIMATOR_CONVERGED, "estimator not converged")
    if not nav.healthy:
        return ArmingFailure(ArmingCheck.ESTIMATOR_HEALTHY, "estimator unhealthy")
    if not sensors.imu_ok:
        return ArmingFailure(ArmingCheck.IMU, "IMU unhealthy")
    if not sensors.position_ok:
        return ArmingFailure(ArmingCheck.POSITION_SENSOR, "position sensor unhealthy")
    if not sensors.heading_ok:
        return ArmingFailure(ArmingCheck.HEADING_SENSOR, "heading sensor unhealthy")
    if not loop_ok:
        frac = loop_status.window_fraction if loop_status is not None else 0.0
        return ArmingFailure(ArmingCheck.CONTROL_LOOP, f"control loop overrunning ({100.0 * frac:.0f} % of frames skipped)")
    if mode not in SUPPORTED_MODES:
        return ArmingFailure(ArmingCheck.MODE, f"mode {mode.name} cannot be armed")
    if mode == FlightMode.AUTO and not mission_valid:
        return ArmingFailure(ArmingCheck.MISSION, "AUTO needs a valid mission")
    return None
