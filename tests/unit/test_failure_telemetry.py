"""Failures in telemetry: the SYS_STATUS sensor health bits and the ESTIMATOR_STATUS flags of a
lost position, heading, baro, a failed IMU and saturated motors; and the flight core's
SensorHealth (the estimator's aiding over the process's view)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander import SensorHealth
from autopilot.estimation.health import AidingStatus
from autopilot.mavlink.telemetry import SENSOR_BITS, HealthFlags, TelemetryBuilder, VehicleSnapshot
from autopilot.estimator_interface import NavState

B = SENSOR_BITS
HORIZ = (mavlink.ESTIMATOR_POS_HORIZ_REL | mavlink.ESTIMATOR_POS_HORIZ_ABS | mavlink.ESTIMATOR_PRED_POS_HORIZ_REL
         | mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS | mavlink.ESTIMATOR_VELOCITY_HORIZ)


def _nav(healthy: bool = True, converged: bool = True) -> NavState:
    return NavState(0, np.zeros(3), np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                    converged=converged, healthy=healthy)


def _snap(healthy: bool = True, **health) -> VehicleSnapshot:
    return VehicleSnapshot(t_us=1, armed=True, nav=_nav(healthy), health=HealthFlags(**health))


@pytest.mark.parametrize("flag, bits", [
    ("position_ok", B["gps"]), ("heading_ok", B["mag"]), ("imu_ok", B["gyro"] | B["accel"]),
    ("motors_ok", B["motors"]),
])
def test_a_failed_sensor_clears_only_its_health_bits(flag: str, bits: int) -> None:
    present, enabled, health = TelemetryBuilder.sensor_bits(None, _snap(**{flag: False}))
    _, _, all_ok = TelemetryBuilder.sensor_bits(None, _snap())
    assert present & bits == bits and enabled & bits == bits  # still there, enabled
    assert health & bits == 0
    assert all_ok & ~health == bits  # nothing else cleared


def test_baro_health_bit_when_present() -> None:
    present, enabled, health = TelemetryBuilder.sensor_bits(None, _snap(baro_present=True, baro_ok=False))
    assert present & B["baro"] and enabled & B["baro"] and not health & B["baro"]
    _, _, health = TelemetryBuilder.sensor_bits(None, _snap(baro_present=True))
    assert health & B["baro"]


def test_estimator_flags_without_position_have_no_horizontal_bits() -> None:
    ok = TelemetryBuilder.estimator_flags(_snap())
    assert ok & mavlink.ESTIMATOR_POS_HORIZ_ABS and not ok & mavlink.ESTIMATOR_ACCEL_ERROR
    lost = TelemetryBuilder.estimator_flags(_snap(healthy=False, position_ok=False))
    assert lost & HORIZ == 0
    assert lost & mavlink.ESTIMATOR_ATTITUDE and lost & mavlink.ESTIMATOR_CONST_POS_MODE
    assert not lost & mavlink.ESTIMATOR_ACCEL_ERROR and not lost & mavlink.ESTIMATOR_POS_VERT_ABS
    with_baro = TelemetryBuilder.estimator_flags(_snap(healthy=False, position_ok=False, baro_present=True))
    assert with_baro & mavlink.ESTIMATOR_POS_VERT_ABS and with_baro & mavlink.ESTIMATOR_VELOCITY_VERT
    assert with_baro & HORIZ == 0


def test_estimator_flags_heading_lost_keeps_position_and_imu_failed_is_an_error() -> None:
    head = TelemetryBuilder.estimator_flags(_snap(healthy=False, heading_ok=False))
    assert head & mavlink.ESTIMATOR_POS_HORIZ_ABS and not head & mavlink.ESTIMATOR_ACCEL_ERROR
    imu = TelemetryBuilder.estimator_flags(_snap(healthy=False, imu_ok=False))
    assert imu & mavlink.ESTIMATOR_ACCEL_ERROR and not imu & mavlink.ESTIMATOR_ATTITUDE
    other = TelemetryBuilder.estimator_flags(_snap(healthy=False))
    assert other == mavlink.ESTIMATOR_ACCEL_ERROR  # unhealthy with every sensor fine: as before


def test_estimator_status_message_carries_the_flags() -> None:
    b = TelemetryBuilder.__new__(TelemetryBuilder)
    b.mav = mavlink.MAVLink(None)
    msg = b.build("ESTIMATOR_STATUS", _snap(healthy=False, position_ok=False))
    assert msg.flags == TelemetryBuilder.estimator_flags(_snap(healthy=False, position_ok=False))


class _Est:
    def __init__(self, aiding: AidingStatus) -> None:
        self._a = aiding

    def aiding(self) -> AidingStatus:
        return self._a

    def reset(self) -> None:
        """Nothing to reset."""


def test_flight_core_sensor_health_combines_the_estimator_and_the_process_view() -> None:
    from autopilot.configuration import load_config
    from autopilot.flight_core import FlightCore
    from autopilot.navigation.reference import HoverReference

    cfg = load_config("paper-nominal")
    core = FlightCore(cfg, _Est(AidingStatus()), HoverReference((0.0, 0.0, 0.0)))
    core.aiding = AidingStatus(position_ok=True, heading_ok=False, baro_ok=False, imu_ok=False,
                               imu_fault="off", core_ok=True)
    core.mixer_saturated = True
    s = core.sensor_health(SensorHealth(position_ok=False))
    assert (s.position_ok, s.heading_ok, s.baro_ok, s.imu_ok) == (False, False, False, False)
    assert s.imu_fault == "off" and s.estimator_ok is True
    assert s.mixer_saturated and s.control_saturated
    core.aiding = None  # an estimator that reports nothing (truth): the process's view only
    s = core.sensor_health(SensorHealth(heading_ok=False))
    assert s.position_ok and not s.heading_ok and s.estimator_ok is None and s.mixer_saturated
