"""Mission model: frames and encodings, every validation error, the store, the home-row rule."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.navigation.config import NavigationConfig
from autopilot.geodesy import HomeGeodesy
from autopilot.navigation.mission import (
    CMD_DO_CHANGE_SPEED,
    CMD_NAV_LAND,
    CMD_NAV_LOITER_TIME,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    FRAME_GLOBAL,
    FRAME_GLOBAL_INT,
    FRAME_GLOBAL_RELATIVE_ALT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_LOCAL_ENU,
    FRAME_LOCAL_NED,
    FRAME_MISSION,
    MISSION_ACCEPTED,
    MISSION_TYPE_ALL,
    MISSION_TYPE_FENCE,
    MISSION_TYPE_RALLY,
    MissionItem,
    MissionStore,
    SpeedKind,
    StepKind,
    is_home_row,
    item_to_step,
    result_name,
    validate_item,
    validate_mission,
)

HOME = (47.397742, 8.545594, 488.0)
CFG = NavigationConfig()
FRAME = HomeGeodesy(*HOME)


def gint(e: float, n: float, rel_alt: float, seq: int = 0, cmd: int = CMD_NAV_WAYPOINT, **kw) -> MissionItem:
    """A MISSION_ITEM_INT item in GLOBAL_RELATIVE_ALT_INT at local (e, n) and rel_alt."""
    lat, lon, _ = FRAME.enu_to_global_int(np.array([e, n, 0.0]), relative_alt=True)
    return MissionItem(seq, FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, x=lat, y=lon, z=rel_alt, **kw)


def step(item: MissionItem):
    return item_to_step(item, FRAME, CFG)


# ---- frames and encodings ------------------------------------------------------------------------


@pytest.mark.parametrize("frame_id,relative", [(FRAME_GLOBAL, False), (FRAME_GLOBAL_INT, False),
                                               (FRAME_GLOBAL_RELATIVE_ALT, True), (FRAME_GLOBAL_RELATIVE_ALT_INT, True)])
@pytest.mark.parametrize("int_encoding", [True, False])
def test_global_frames_convert_around_home(frame_id: int, relative: bool, int_encoding: bool) -> None:
    target = np.array([12.0, -7.0, 9.0])
    g = FRAME.enu_to_global(target)
    z = 9.0 if relative else g.alt_amsl_m
    if int_encoding:
        item = MissionItem(0, frame_id, CMD_NAV_WAYPOINT, x=round(g.lat_deg * 1e7), y=round(g.lon_deg * 1e7), z=z)
        tol = 0.01
    else:
        item = MissionItem(0, frame_id, CMD_NAV_WAYPOINT, x=g.lat_deg, y=g.lon_deg, z=z, int_encoding=False)
        tol = 1e-6
    s = step(item)
    assert s.kind == StepKind.WAYPOINT
    np.testing.assert_allclose(s.pos_enu_m, target, atol=tol)


@pytest.mark.parametrize("int_encoding", [True, False])
def test_local_frames(int_encoding: bool) -> None:
    scale = 1e4 if int_encoding else 1.0
    conv = (lambda v: round(v * scale)) if int_encoding else float
    ned = MissionItem(0, FRAME_LOCAL_NED, CMD_NAV_WAYPOINT, x=conv(3.25), y=conv(-1.5), z=-4.0, int_encoding=int_encoding)
    enu = MissionItem(0, FRAME_LOCAL_ENU, CMD_NAV_WAYPOINT, x=conv(3.25), y=conv(-1.5), z=4.0, int_encoding=int_encoding)
    np.testing.assert_allclose(step(ned).pos_enu_m, [-1.5, 3.25, 4.0], atol=1e-9)
    np.testing.assert_allclose(step(enu).pos_enu_m, [3.25, -1.5, 4.0], atol=1e-9)


def test_encoding_round_trips() -> None:
    g = FRAME.enu_to_global(np.array([1.0, 2.0, 3.0]))
    f = MissionItem(4, FRAME_GLOBAL_RELATIVE_ALT, CMD_NAV_WAYPOINT, x=g.lat_deg, y=g.lon_deg, z=3.0, int_encoding=False)
    i = f.as_int_encoding()
    assert i.int_encoding and i.x == round(g.lat_deg * 1e7) and i.y == round(g.lon_deg * 1e7)
    assert i.as_float_encoding().xy_float() == pytest.approx((g.lat_deg, g.lon_deg), abs=1e-7)
    assert i.as_int_encoding() is i
    local = MissionItem(0, FRAME_LOCAL_ENU, CMD_NAV_WAYPOINT, x=1.23456, y=-2.0, int_encoding=False)
    assert (local.as_int_encoding().x, local.as_int_encoding().y) == (12346, -20000)
    nan_item = MissionItem(0, FRAME_LOCAL_ENU, CMD_NAV_LAND, x=math.nan, y=math.nan, int_encoding=False)
    assert nan_item.as_int_encoding().x == 0


def test_from_fields_reads_a_pymavlink_message() -> None:
    msg = mavlink.MAVLink_mission_item_int_message(1, 1, 3, FRAME_GLOBAL_RELATIVE_ALT_INT, CMD_NAV_WAYPOINT, 1, 1,
                                                   2.0, 0.0, 0.0, math.nan, 473977420, 85455940, 10.0, 0)
    item = MissionItem.from_fields(msg, int_encoding=True)
    assert (item.seq, item.frame, item.command, item.current, item.x, item.y, item.z) == (3, 6, 16, 1, 473977420, 85455940, 10.0)
    assert math.isnan(item.param4) and item.param1 == 2.0
    legacy = mavlink.MAVLink_mission_item_message(1, 1, 0, FRAME_GLOBAL, CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 47.39, 8.54, 490.0, 0)
    li = MissionItem.from_fields(legacy, int_encoding=False)
    assert li.x == pytest.approx(47.39, abs=1e-5) and not li.int_encoding


def test_commands_to_steps() -> None:
    assert step(MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, CMD_NAV_TAKEOFF, z=5.0)).pos_enu_m[2] == 5.0
    assert step(MissionItem(0, FRAME_GLOBAL_INT, CMD_NAV_TAKEOFF, z=HOME[2] + 6.0)).pos_enu_m[2] == pytest.approx(6.0)
    assert step(MissionItem(0, FRAME_LOCAL_NED, CMD_NAV_TAKEOFF, z=-3.0)).pos_enu_m[2] == 3.0
    land_here = step(MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, CMD_NAV_LAND))
    assert land_here.kind == StepKind.LAND and land_here.pos_enu_m is None
    assert step(MissionItem(0, FRAME_GLOBAL, CMD_NAV_LAND, x=0.0, y=0.0, int_encoding=False)).pos_enu_m is None
    assert step(MissionItem(0, FRAME_GLOBAL_INT, CMD_NAV_LOITER_TIME, param1=2.0)).pos_enu_m is None
    land_there = step(gint(3.0, 4.0, 0.0, cmd=CMD_NAV_LAND))
    np.testing.assert_allclose(land_there.pos_enu_m, [3.0, 4.0, 0.0], atol=0.01)
    loiter = step(MissionItem(0, FRAME_LOCAL_ENU, CMD_NAV_LOITER_TIME, param1=4.0, x=math.nan, y=math.nan, z=2.0, int_encoding=False))
    assert loiter.kind == StepKind.LOITER_TIME and loiter.pos_enu_m is None and loiter.hold_s == 4.0
    rtl = step(MissionItem(0, FRAME_MISSION, CMD_NAV_RETURN_TO_LAUNCH))
    assert rtl.kind == StepKind.RTL
    wp = step(gint(1.0, 1.0, 2.0, param1=3.0, param2=0.7, param4=90.0))
    assert (wp.hold_s, wp.acceptance_radius_m) == (3.0, 0.7)
    assert wp.yaw_rad == pytest.approx(0.0, abs=1e-12)  # heading 90 deg (east) is ENU psi = 0
    assert step(gint(1.0, 1.0, 2.0, param4=360.0)).yaw_rad == pytest.approx(math.pi / 2)
    assert step(gint(1.0, 1.0, 2.0, param4=0.0)).yaw_rad is None  # 0: keep the yaw
    assert step(gint(1.0, 1.0, 2.0, param4=math.nan)).yaw_rad is None
    assert step(gint(1.0, 1.0, 2.0)).acceptance_radius_m is None


def test_change_speed() -> None:
    s = step(MissionItem(0, FRAME_MISSION, CMD_DO_CHANGE_SPEED, param1=1, param2=0.51))
    assert s.kind == StepKind.CHANGE_SPEED and s.speed_m_s == 0.51 and s.speed_kind == SpeedKind.CRUISE
    assert step(MissionItem(0, FRAME_MISSION, CMD_DO_CHANGE_SPEED, param1=2, param2=0.8)).speed_kind == SpeedKind.CLIMB
    assert step(MissionItem(0, FRAME_MISSION, CMD_DO_CHANGE_SPEED, param1=3, param2=0.2)).speed_kind == SpeedKind.DESCENT
    nochange = step(MissionItem(0, FRAME_MISSION, CMD_DO_CHANGE_SPEED, param1=0, param2=-1))
    assert nochange.speed_m_s is None and not nochange.speed_reset
    assert step(MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, CMD_DO_CHANGE_SPEED, param1=0, param2=-2)).speed_reset


# ---- validation error matrix ----------------------------------------------------------------------

R = mavlink
OK_WP = dict(frame=FRAME_LOCAL_ENU, command=CMD_NAV_WAYPOINT, x=10000, y=0, z=2.0)

ERROR_CASES = [
    ("terrain frame", dict(OK_WP, frame=mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), R.MAV_MISSION_UNSUPPORTED_FRAME),
    ("local offset frame", dict(OK_WP, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED), R.MAV_MISSION_UNSUPPORTED_FRAME),
    ("body frame", dict(OK_WP, frame=mavlink.MAV_FRAME_BODY_FRD), R.MAV_MISSION_UNSUPPORTED_FRAME),
    ("waypoint in MISSION frame", dict(OK_WP, frame=FRAME_MISSION), R.MAV_MISSION_UNSUPPORTED_FRAME),
    ("takeoff in MISSION frame", dict(OK_WP, frame=FRAME_MISSION, command=CMD_NAV_TAKEOFF), R.MAV_MISSION_UNSUPPORTED_FRAME),
    ("loiter unlimited", dict(OK_WP, command=mavlink.MAV_CMD_NAV_LOITER_UNLIM), R.MAV_MISSION_UNSUPPORTED),
    ("spline waypoint", dict(OK_WP, command=mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT), R.MAV_MISSION_UNSUPPORTED),
    ("unknown command", dict(OK_WP, command=60000), R.MAV_MISSION_UNSUPPORTED),
    ("fence item", dict(OK_WP, mission_type=MISSION_TYPE_FENCE), R.MAV_MISSION_UNSUPPORTED),
    ("current 2", dict(OK_WP, current=2), R.MAV_MISSION_INVALID),
    ("autocontinue 5", dict(OK_WP, autocontinue=5), R.MAV_MISSION_INVALID),
    ("negative hold", dict(OK_WP, param1=-1.0), R.MAV_MISSION_INVALID_PARAM1),
    ("NaN hold", dict(OK_WP, param1=math.nan), R.MAV_MISSION_INVALID_PARAM1),
    ("negative acceptance radius", dict(OK_WP, param2=-0.5), R.MAV_MISSION_INVALID_PARAM2),
    ("infinite pass radius", dict(OK_WP, param3=math.inf), R.MAV_MISSION_INVALID_PARAM3),
    ("NaN pass radius", dict(OK_WP, param3=math.nan), R.MAV_MISSION_INVALID_PARAM3),
    ("infinite yaw", dict(OK_WP, param4=-math.inf), R.MAV_MISSION_INVALID_PARAM4),
    ("latitude 91", dict(OK_WP, frame=FRAME_GLOBAL_RELATIVE_ALT_INT, x=910000000, y=85455940), R.MAV_MISSION_INVALID_PARAM5_X),
    ("longitude 181", dict(OK_WP, frame=FRAME_GLOBAL_RELATIVE_ALT_INT, x=473977420, y=1810000000), R.MAV_MISSION_INVALID_PARAM6_Y),
    ("float NaN latitude", dict(OK_WP, frame=FRAME_GLOBAL, x=math.nan, y=8.5, z=500.0, int_encoding=False), R.MAV_MISSION_INVALID_PARAM5_X),
    ("far from home", dict(OK_WP, frame=FRAME_GLOBAL_RELATIVE_ALT_INT, x=0, y=0), R.MAV_MISSION_INVALID_PARAM5_X),
    ("local far", dict(OK_WP, x=20000 * 10000), R.MAV_MISSION_INVALID_PARAM5_X),
    ("local NaN x", dict(OK_WP, x=math.nan, y=1.0, int_encoding=False), R.MAV_MISSION_INVALID_PARAM5_X),
    ("local inf y", dict(OK_WP, x=1.0, y=math.inf, int_encoding=False), R.MAV_MISSION_INVALID_PARAM6_Y),
    ("NaN altitude", dict(OK_WP, z=math.nan), R.MAV_MISSION_INVALID_PARAM7),
    ("underground", dict(OK_WP, z=-3.0), R.MAV_MISSION_INVALID_PARAM7),
    ("underground AMSL", dict(OK_WP, frame=FRAME_GLOBAL_INT, x=473977420, y=85455940, z=480.0), R.MAV_MISSION_INVALID_PARAM7),
    ("too high", dict(OK_WP, z=5000.0), R.MAV_MISSION_INVALID_PARAM7),
    ("takeoff too low", dict(OK_WP, command=CMD_NAV_TAKEOFF, z=0.2), R.MAV_MISSION_INVALID_PARAM7),
    ("takeoff NaN altitude", dict(OK_WP, command=CMD_NAV_TAKEOFF, z=math.nan), R.MAV_MISSION_INVALID_PARAM7),
    ("loiter negative time", dict(OK_WP, command=CMD_NAV_LOITER_TIME, param1=-5.0), R.MAV_MISSION_INVALID_PARAM1),
    ("land far away", dict(OK_WP, command=CMD_NAV_LAND, x=90000 * 10000), R.MAV_MISSION_INVALID_PARAM5_X),
    ("speed type 7", dict(frame=FRAME_MISSION, command=CMD_DO_CHANGE_SPEED, param1=7.0, param2=1.0), R.MAV_MISSION_INVALID_PARAM1),
    ("speed type 0.5", dict(frame=FRAME_MISSION, command=CMD_DO_CHANGE_SPEED, param1=0.5, param2=1.0), R.MAV_MISSION_INVALID_PARAM1),
    ("speed zero", dict(frame=FRAME_MISSION, command=CMD_DO_CHANGE_SPEED, param1=1.0, param2=0.0), R.MAV_MISSION_INVALID_PARAM2),
    ("speed too fast", dict(frame=FRAME_MISSION, command=CMD_DO_CHANGE_SPEED, param1=1.0, param2=99.0), R.MAV_MISSION_INVALID_PARAM2),
    ("speed NaN", dict(frame=FRAME_MISSION, command=CMD_DO_CHANGE_SPEED, param1=1.0, param2=math.nan), R.MAV_MISSION_INVALID_PARAM2),
]


@pytest.mark.parametrize("name,fields,code", ERROR_CASES, ids=[c[0] for c in ERROR_CASES])
def test_every_validation_error(name: str, fields: dict, code: int) -> None:
    item = MissionItem(seq=0, **fields)
    err = validate_item(item, FRAME, CFG)
    assert err is not None, name
    assert err.result == code, f"{name}: got {err.result_name}: {err.reason}"
    assert err.seq == 0 and len(err.reason) > 5
    assert err.result_name == result_name(code) and err.result_name.startswith("MAV_MISSION_")
    assert result_name(code) in str(err)
    with pytest.raises(ValueError):
        item_to_step(item, FRAME, CFG)
    # The same item inside an upload makes the whole upload fail with that code.
    plan, errors = validate_mission([MissionItem(0, **OK_WP), dataclasses.replace(item, seq=1)], FRAME, CFG)
    assert plan is None and [e.result for e in errors] == [code] and errors[0].seq == 1


def test_sequence_errors_are_reported_per_item() -> None:
    items = [MissionItem(0, **OK_WP), MissionItem(2, **OK_WP), MissionItem(2, **OK_WP)]
    plan, errors = validate_mission(items, FRAME, CFG)
    assert plan is None
    assert [(e.seq, e.result) for e in errors] == [(2, R.MAV_MISSION_INVALID_SEQUENCE)]
    bad = [MissionItem(0, **OK_WP), MissionItem(1, **dict(OK_WP, z=-9.0)), MissionItem(2, **dict(OK_WP, frame=13))]
    _, errors = validate_mission(bad, FRAME, CFG)
    assert [e.result for e in errors] == [R.MAV_MISSION_INVALID_PARAM7, R.MAV_MISSION_UNSUPPORTED_FRAME]


def test_valid_items_pass_every_supported_frame() -> None:
    for frame_id in (FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME_GLOBAL_RELATIVE_ALT, FRAME_LOCAL_ENU, FRAME_MISSION, FRAME_GLOBAL):
        assert validate_item(MissionItem(0, frame_id, CMD_NAV_RETURN_TO_LAUNCH), FRAME, CFG) is None
        assert validate_item(MissionItem(0, frame_id, CMD_DO_CHANGE_SPEED, param1=1, param2=2.0), FRAME, CFG) is None


# ---- store -----------------------------------------------------------------------------------------


def small_mission(n: int = 3, alt: float = 3.0) -> list[MissionItem]:
    items = [MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, CMD_NAV_TAKEOFF, z=alt)]
    for k in range(1, n):
        items.append(gint(2.0 * k, 0.0, alt, seq=k))
    return items


def test_store_replace_is_atomic() -> None:
    store = MissionStore(FRAME, CFG)
    assert store.count == 0 and store.current_seq == 0 and store.opaque_id == 0
    good = small_mission(4)
    res = store.replace(good)
    assert res.accepted and res.result == MISSION_ACCEPTED and res.reason == "accepted"
    assert store.count == 4 and store.items == tuple(good) and store.generation == 1
    old_id, old_plan = store.opaque_id, store.plan
    assert old_id != 0
    store.set_current(2)
    bad = small_mission(5)
    bad[3] = dataclasses.replace(bad[3], frame=13)
    res = store.replace(bad)
    assert not res.accepted and res.result == R.MAV_MISSION_UNSUPPORTED_FRAME and "item 3" in res.reason
    assert store.plan is old_plan and store.opaque_id == old_id and store.generation == 1 and store.current_seq == 2
    assert store.item(3) == good[3]
    with pytest.raises(IndexError):
        store.item(4)


def test_store_capacity_and_types() -> None:
    cfg = dataclasses.replace(CFG, mission_capacity=3)
    store = MissionStore(FRAME, cfg)
    assert store.check_count(3) is None
    err = store.check_count(4)
    assert err is not None and err.result == R.MAV_MISSION_NO_SPACE
    res = store.replace(small_mission(4))
    assert res.result == R.MAV_MISSION_NO_SPACE and store.count == 0
    for t in (MISSION_TYPE_FENCE, MISSION_TYPE_RALLY):
        assert store.check_count(1, t).result == R.MAV_MISSION_UNSUPPORTED
        items = [dataclasses.replace(i, mission_type=t) for i in small_mission(2)]
        assert store.replace(items, mission_type=t).result == R.MAV_MISSION_UNSUPPORTED
        assert store.clear(t) == R.MAV_MISSION_UNSUPPORTED
        assert MissionStore.check_type(t) == R.MAV_MISSION_UNSUPPORTED
    mixed = small_mission(2)
    mixed[1] = dataclasses.replace(mixed[1], mission_type=MISSION_TYPE_FENCE)
    assert store.replace(mixed).result == R.MAV_MISSION_INVALID
    assert store.check_count(-1).result == R.MAV_MISSION_INVALID
    assert MissionStore.check_type(MISSION_TYPE_ALL) == R.MAV_MISSION_UNSUPPORTED
    assert MissionStore.check_type(MISSION_TYPE_ALL, for_clear=True) is None


def test_store_clear_and_set_current() -> None:
    store = MissionStore(FRAME, CFG)
    items = small_mission(4)
    items[2] = dataclasses.replace(items[2], current=1)
    store.replace(items)
    assert store.current_seq == 2  # the item uploaded with current = 1
    assert [s.seq for s in store.remaining_steps()] == [2, 3]
    assert store.set_current(1) and store.current_seq == 1
    assert not store.set_current(4) and not store.set_current(-1) and store.current_seq == 1
    assert store.clear(MISSION_TYPE_ALL) == MISSION_ACCEPTED
    assert store.count == 0 and store.current_seq == 0 and store.generation == 2
    assert not store.set_current(0)
    assert store.replace([]).accepted and store.count == 0  # an empty upload clears too


# ---- the ArduPilot / MAVProxy home row --------------------------------------------------------------


def wpl_items(text: str) -> list[MissionItem]:
    """Parse QGC WPL 110 lines as MAVProxy does and send them as MISSION_ITEM_INT (frame kept,
    int(x * 1e7) truncation)."""
    lines = text.strip().splitlines()
    assert lines[0].startswith("QGC WPL 110")
    items = []
    for line in lines[1:]:
        f = line.split()
        seq, cur, frame_id, cmd = (int(v) for v in f[:4])
        p1, p2, p3, p4, x, y, z = (float(v) for v in f[4:11])
        has_loc = cmd in (CMD_NAV_WAYPOINT, CMD_NAV_TAKEOFF, CMD_NAV_LAND, CMD_NAV_LOITER_TIME)
        xi, yi = (int(x * 1e7), int(y * 1e7)) if has_loc else (int(x), int(y))
        items.append(MissionItem(seq, frame_id, cmd, cur, int(f[11]), p1, p2, p3, p4, xi, yi, z))
    return items


def wpl_text(home_lat: float, home_lon: float, home_alt: float) -> str:
    g1 = FRAME.enu_to_global(np.array([4.0, 0.0, 0.0]))
    g2 = FRAME.enu_to_global(np.array([4.0, 4.0, 0.0]))
    return f"""QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t{home_lat:.8f}\t{home_lon:.8f}\t{home_alt:.6f}\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t5.000000\t1
2\t0\t3\t16\t0\t0\t0\t0\t{g1.lat_deg:.8f}\t{g1.lon_deg:.8f}\t5.000000\t1
3\t0\t3\t16\t0\t0\t0\t0\t{g2.lat_deg:.8f}\t{g2.lon_deg:.8f}\t5.000000\t1
4\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""


def test_mavproxy_home_row_is_not_flown_but_is_stored() -> None:
    items = wpl_items(wpl_text(*HOME))
    assert is_home_row(items[0], FRAME, CFG)
    store = MissionStore(FRAME, CFG)
    assert store.replace(items).accepted
    assert store.plan.home_row_dropped
    assert store.count == 5 and store.items == tuple(items)  # download returns it as stored
    assert [s.seq for s in store.plan.steps] == [1, 2, 3, 4]
    assert [s.kind for s in store.plan.steps] == [StepKind.TAKEOFF, StepKind.WAYPOINT, StepKind.WAYPOINT, StepKind.RTL]
    assert store.current_seq == 1  # current = 1 on the home row selects the first flown item
    assert store.set_current(0) and store.current_seq == 1
    assert [s.seq for s in store.remaining_steps()] == [1, 2, 3, 4]


@pytest.mark.parametrize("d_north_m,d_alt_m", [(0.0, 0.0), (4.0, 0.9), (-3.0, -0.9)])
def test_home_row_tolerances(d_north_m: float, d_alt_m: float) -> None:
    g = FRAME.enu_to_global(np.array([0.0, d_north_m, d_alt_m]))
    items = wpl_items(wpl_text(g.lat_deg, g.lon_deg, g.alt_amsl_m))
    assert is_home_row(items[0], FRAME, CFG)


@pytest.mark.parametrize("case", ["far", "high", "relative frame", "not seq 0", "takeoff", "disabled", "float legacy"])
def test_home_row_rule_does_not_fire_on_real_items(case: str) -> None:
    row = wpl_items(wpl_text(*HOME))[0]
    cfg = CFG
    expect = False
    if case == "far":
        g = FRAME.enu_to_global(np.array([0.0, 8.0, 0.0]))
        row = dataclasses.replace(row, x=int(g.lat_deg * 1e7))
    elif case == "high":
        row = dataclasses.replace(row, z=HOME[2] + 3.0)
    elif case == "relative frame":
        row = dataclasses.replace(row, frame=FRAME_GLOBAL_RELATIVE_ALT_INT, z=0.0)
    elif case == "not seq 0":
        row = dataclasses.replace(row, seq=1)
    elif case == "takeoff":
        row = dataclasses.replace(row, command=CMD_NAV_TAKEOFF)
    elif case == "disabled":
        cfg = dataclasses.replace(CFG, home_row_detect=False)
    elif case == "float legacy":  # a legacy MISSION_ITEM home row is recognised too
        row = row.as_float_encoding()
        expect = True
    assert is_home_row(row, FRAME, cfg) is expect


def test_home_row_of_another_site_is_an_ordinary_item() -> None:
    items = wpl_items(wpl_text(-35.363261, 149.165230, 584.0))  # ArduPilot's CMAC site
    store = MissionStore(FRAME, CFG)
    res = store.replace(items)
    assert not res.accepted and res.errors[0].seq == 0 and res.result == R.MAV_MISSION_INVALID_PARAM5_X


def test_px4_style_mission_keeps_seq0() -> None:
    items = [gint(0.0, 0.0, 5.0, seq=0, current=1), gint(5.0, 0.0, 5.0, seq=1)]
    store = MissionStore(FRAME, CFG)
    assert store.replace(items).accepted
    assert not store.plan.home_row_dropped and [s.seq for s in store.plan.steps] == [0, 1]
    assert store.current_seq == 0


# ---- home and navigation settings change under a stored mission ---------------------------------


def _home_row_item() -> MissionItem:
    lat, lon, alt = FRAME.enu_to_global_int(np.array([0.0, 0.0, 0.0]), relative_alt=False)
    return MissionItem(0, FRAME_GLOBAL_INT, CMD_NAV_WAYPOINT, current=1, x=lat, y=lon, z=alt)


def test_rehoming_keeps_global_items_at_their_lat_lon_and_local_items_at_their_offset() -> None:
    store = MissionStore(FRAME, CFG)
    local = MissionItem(1, FRAME_LOCAL_ENU, CMD_NAV_WAYPOINT, x=int(5 * 1e4), y=int(7 * 1e4), z=3.0)
    assert store.replace([gint(30.0, 40.0, 10.0), local]).accepted
    items, gen = store.items, store.generation
    new_frame = HomeGeodesy(HOME[0] + 0.0005, HOME[1] - 0.0005, HOME[2] + 20.0)
    assert store.check_settings(geodesy=new_frame) is None
    assert store.apply_settings(geodesy=new_frame) is True
    assert store.geodesy is new_frame and store.items == items and store.generation == gen + 1
    # the global item is where its lat/lon is, seen from the new home
    lat, lon = items[0].xy_float()
    expect = new_frame.global_rel_to_enu(lat, lon, 10.0)
    assert store.plan.steps[0].pos_enu_m == pytest.approx(tuple(expect), abs=1e-6)
    assert store.plan.steps[0].pos_enu_m[2] == pytest.approx(10.0)  # relative altitude: above the new home
    assert store.plan.steps[1].pos_enu_m == pytest.approx((5.0, 7.0, 3.0))


def test_settings_under_which_the_mission_is_invalid_are_refused_and_change_nothing() -> None:
    store = MissionStore(FRAME, CFG)
    assert store.replace([gint(0.0, 900.0, 10.0)]).accepted
    plan = store.plan
    tight = dataclasses.replace(CFG, max_distance_m=500.0)
    why = store.check_settings(cfg=tight)
    assert why is not None and "max_distance_m" in why
    with pytest.raises(ValueError):
        store.apply_settings(cfg=tight)
    assert store.cfg is CFG and store.plan is plan
    far_home = HomeGeodesy(HOME[0] + 0.01, HOME[1], HOME[2])  # ~1.1 km north: the item is 210 m away
    assert store.check_settings(geodesy=far_home, cfg=tight) is None


def test_home_row_rule_change_re_derives_the_plan() -> None:
    store = MissionStore(FRAME, CFG)
    assert store.replace([_home_row_item(), gint(0.0, 10.0, 5.0, seq=1)]).accepted
    assert store.plan.home_row_dropped and len(store.plan.steps) == 1
    gen = store.generation
    off = dataclasses.replace(CFG, home_row_detect=False)
    assert store.check_settings(cfg=off, allow_plan_change=False) is not None  # a mission is being flown
    assert store.apply_settings(cfg=off) is True
    assert not store.plan.home_row_dropped and len(store.plan.steps) == 2 and store.generation == gen + 1
    # a setting that does not touch the steps is not a new mission
    assert store.apply_settings(cfg=dataclasses.replace(off, cruise_speed_m_s=2.0)) is False
    assert store.generation == gen + 1


def test_the_store_owns_its_registry_sections() -> None:
    from autopilot.configuration import load_config
    from autopilot.param_registry import ParameterError, ParameterRegistry

    cfg = load_config()
    reg = ParameterRegistry(cfg)
    store = MissionStore(HomeGeodesy.from_config(cfg.home), reg.section("navigation"))
    changed = []
    store.subscribe(reg, on_plan_changed=lambda: changed.append(store.generation))
    assert store.replace([gint(0.0, 300.0, 10.0)]).accepted
    reg.set("NAV_CRUISE_SPEED", 2.0)
    assert store.cfg.cruise_speed_m_s == 2.0 and not changed
    with pytest.raises(ParameterError) as e:
        reg.set("NAV_MAX_DISTANCE", 100.0)
    assert e.value.reason == "refused" and store.cfg.max_distance_m == cfg.navigation.max_distance_m
    reg.set("HOME_LAT", cfg.home.lat_deg + 0.001)
    assert store.geodesy.home.lat_deg == reg.config.home.lat_deg and changed == [store.generation]
