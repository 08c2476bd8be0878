"""Mode numbers as pymavlink names them, and both DO_SET_MODE encodings."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.telemetry import heartbeat_base_mode
from autopilot.modes import (
    MODE_ACTION,
    REFUSAL_REASON,
    SUPPORTED_MODES,
    FlightMode,
    ModeAction,
    ModeEncoding,
    decode_arducopter,
    decode_do_set_mode,
    mode_from_name,
    mode_name,
    px4_custom_mode,
)


def _heartbeat(mode: FlightMode, armed: bool) -> object:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC,
                               heartbeat_base_mode(armed, mode), int(mode), mavlink.MAV_STATE_STANDBY, 3)
    # Round trip through the wire so the test sees what a GCS decodes.
    return mavlink.MAVLink(None).parse_char(msg.pack(mav))


@pytest.mark.parametrize("mode", list(FlightMode))
def test_pymavlink_names_every_mode_from_the_heartbeat(mode: FlightMode) -> None:
    hb = _heartbeat(mode, armed=False)
    assert mavutil.mode_string_v10(hb) == mode.name == mode_name(int(mode))
    # and the number pymavlink's set_mode('NAME') would send back is ours
    assert mavutil.mode_mapping_byname(mavlink.MAV_TYPE_QUADROTOR)[mode.name] == int(mode)


def test_armed_flag_and_custom_mode_flag() -> None:
    hb = _heartbeat(FlightMode.GUIDED, armed=True)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not _heartbeat(FlightMode.GUIDED, armed=False).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_arducopter_encoding_param3_zero() -> None:
    # pymavlink 2.4 set_mode_apm: param1 = CUSTOM_MODE_ENABLED, param2 = number, param3 = 0
    for mode in FlightMode:
        req = decode_do_set_mode(1, int(mode), 0)
        assert req.mode == mode and req.source == "arducopter" and not req.takeoff


@pytest.mark.parametrize(
    "main_sub, expected, takeoff",
    [((4, 4), FlightMode.AUTO, False), ((4, 3), FlightMode.LOITER, False), ((4, 5), FlightMode.RTL, False),
     ((4, 6), FlightMode.LAND, False), ((4, 2), FlightMode.GUIDED, True)],
)
def test_px4_main_sub_modes_from_mavsdk(main_sub: tuple[int, int], expected: FlightMode, takeoff: bool) -> None:
    # MAVSDK: param1 = CUSTOM_MODE_ENABLED (| SAFETY_ARMED when armed)
    for base in (1, 1 | 128):
        req = decode_do_set_mode(base, *main_sub)
        assert req.mode == expected and req.takeoff == takeoff and req.source == "px4"


def test_collision_rule_param3_zero_is_arducopter() -> None:
    # PX4 OFFBOARD (6, 0) collides with ArduCopter RTL 6: read as ArduCopter (documented)
    assert decode_do_set_mode(1, 6, 0).mode == FlightMode.RTL
    assert decode_do_set_mode(1, 3, 0).mode == FlightMode.AUTO


def test_unknown_and_malformed_requests_are_refused_with_a_reason() -> None:
    for req in (decode_do_set_mode(1, 7, 0), decode_do_set_mode(1, 4, 8), decode_do_set_mode(0, 4, 0),
                decode_arducopter(2.5), decode_arducopter(-1), decode_do_set_mode(1, 99, 0)):
        assert req.mode is None and req.reason


def test_names_and_px4_words() -> None:
    assert mode_from_name("guided") is FlightMode.GUIDED
    assert mode_from_name("nope") is None
    assert mode_name(42) == "Mode(42)"
    hb_auto = px4_custom_mode(FlightMode.AUTO)
    assert (hb_auto >> 16) & 0xFF == 4 and (hb_auto >> 24) & 0xFF == 4


def test_every_mode_is_flown_by_an_action_or_refused_with_a_reason() -> None:
    assert SUPPORTED_MODES == frozenset(MODE_ACTION)
    for mode in FlightMode:
        assert (mode in MODE_ACTION) != (mode in REFUSAL_REASON), mode
    assert set(MODE_ACTION.values()) == set(ModeAction)
    assert MODE_ACTION[FlightMode.BRAKE] is ModeAction.HOLD_HERE and MODE_ACTION[FlightMode.AUTO] is ModeAction.MISSION


def test_mode_encoding_compares_as_its_wire_name() -> None:
    assert decode_do_set_mode(1, 4, 4).source is ModeEncoding.PX4 == "px4"
    assert decode_arducopter(5).source is ModeEncoding.ARDUCOPTER == "arducopter"
