"""gcs_tools helix: sampling, distance to the continuous helix, mission layout, WPL and .plan files."""

from __future__ import annotations

import json
import math
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink import mavutil, mavwp

from gcs_tools.api import MissionItem, items_equal
from gcs_tools.geodesy import latlon_to_enu
from gcs_tools.helix import main
from gcs_tools.helix_mission import DEFAULT_HOME, build_mission, load_waypoints, write_plan, write_waypoints
from gcs_tools.helix_path import (
    HELIX_SPEED_M_S,
    Helix,
    distance_to_helix,
    sample_times,
)

m = mavutil.mavlink


def test_sample_times_points_spacing_default():
    assert np.allclose(sample_times(60.0, points=5), [0, 15, 30, 45, 60])
    t = sample_times(10.0, spacing_s=3.0)
    assert np.allclose(t, [0, 3, 6, 9, 10])  # last interval shortened, end included
    assert len(sample_times(60.0)) == 61
    with pytest.raises(ValueError):
        sample_times(60.0, points=1)
    with pytest.raises(ValueError):
        sample_times(60.0, points=3, spacing_s=1.0)


def test_helix_formula_and_speed():
    h = Helix(60.0, 1.5)
    assert np.allclose(h.start_enu_m, [1.0, 0.0, 1.5])
    assert np.allclose(h.position_enu_m(2 * math.pi), [math.cos(math.pi), math.sin(math.pi), 1.5 + 2 * math.pi / 10])
    v = h.velocity_enu_m_s(np.linspace(0, 60, 7))
    assert np.allclose(np.linalg.norm(v, axis=1), HELIX_SPEED_M_S)
    assert HELIX_SPEED_M_S == pytest.approx(0.50990195, abs=1e-8)
    # finite differences agree with the velocity
    t, dt = 7.3, 1e-6
    fd = (h.position_enu_m(t + dt) - h.position_enu_m(t - dt)) / (2 * dt)
    assert np.allclose(fd, h.velocity_enu_m_s(t), atol=1e-8)


def test_distance_matches_brute_force():
    h = Helix(60.0, 1.0)
    rng = np.random.default_rng(42)
    pts = rng.uniform([-1.6, -1.6, 0.0], [1.6, 1.6, 8.5], size=(60, 3))
    d, t = distance_to_helix(pts, h)
    tg = np.linspace(0.0, 60.0, 600_001)
    hg = h.position_enu_m(tg)
    for k in range(len(pts)):
        brute = np.sqrt(((hg - pts[k]) ** 2).sum(axis=1))
        assert d[k] == pytest.approx(brute.min(), abs=1e-7)
        assert np.linalg.norm(h.position_enu_m(t[k]) - pts[k]) == pytest.approx(d[k], abs=1e-9)


def test_distance_known_cases():
    h = Helix(60.0, 1.0)
    ts = np.linspace(0.0, 60.0, 37)
    on = h.position_enu_m(ts)
    d, t = distance_to_helix(on, h)
    assert np.all(d < 1e-7) and np.allclose(t, ts, atol=1e-4)
    # radial offset outward by 3 cm: distance exactly 3 cm (the radial direction is normal)
    rad = np.stack([np.cos(ts / 2), np.sin(ts / 2), np.zeros_like(ts)], axis=1)
    d, _ = distance_to_helix(on[3:-3] + 0.03 * rad[3:-3], h)
    assert np.allclose(d, 0.03, atol=1e-9)
    # on the axis at the start height: 1 m from the helix start region
    assert distance_to_helix(np.array([0.0, 0.0, 1.0]), h)[0] == pytest.approx(1.0, abs=1e-6)
    # beyond the end: the distance is to the end point (the segment is finite)
    end = h.end_enu_m
    far = end + np.array([0.0, 0.0, 5.0])
    assert distance_to_helix(far, h)[0] == pytest.approx(5.0, abs=1e-6)
    single = distance_to_helix(on[0], h)
    assert isinstance(single[0], float)


@pytest.mark.parametrize("frame", ["global-rel", "local-ned", "local-enu"])
def test_mission_layout(frame):
    h = Helix(20.0, 1.0)
    mis = build_mission(h, DEFAULT_HOME, frame, points=11)
    cmds = [it.command for it in mis.items]
    assert cmds[0] == m.MAV_CMD_DO_CHANGE_SPEED
    assert mis.items[0].param2 == pytest.approx(HELIX_SPEED_M_S)
    assert mis.items[0].param1 == 1.0  # ground speed
    assert cmds[1] == m.MAV_CMD_NAV_TAKEOFF
    assert cmds[2:-1] == [m.MAV_CMD_NAV_WAYPOINT] * 11
    assert cmds[-1] == m.MAV_CMD_NAV_LAND
    assert (mis.first_helix_seq, mis.last_helix_seq, mis.end_seq) == (2, 12, 13)
    first = mis.items[2]
    if frame == "global-rel":
        assert first.frame == m.MAV_FRAME_GLOBAL_RELATIVE_ALT
        e, n = latlon_to_enu(first.x, first.y, DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg, DEFAULT_HOME.alt_amsl_m)
        assert (float(e), float(n), first.z) == pytest.approx((1.0, 0.0, 1.0), abs=1e-9)
    elif frame == "local-ned":
        assert first.frame == m.MAV_FRAME_LOCAL_NED
        assert (first.x, first.y, first.z) == pytest.approx((0.0, 1.0, -1.0))
    else:
        assert first.frame == m.MAV_FRAME_LOCAL_ENU
        assert (first.x, first.y, first.z) == pytest.approx((1.0, 0.0, 1.0))
    no_to = build_mission(h, DEFAULT_HOME, frame, points=11, takeoff_item=False, end="rtl")
    assert no_to.items[1].command == m.MAV_CMD_NAV_WAYPOINT
    assert no_to.items[-1].command == m.MAV_CMD_NAV_RETURN_TO_LAUNCH


@pytest.mark.parametrize("frame", ["global-rel", "local-ned"])
def test_waypoints_file_loads_with_mavwp(tmp_path, frame):
    h = Helix(60.0, 1.0)
    mis = build_mission(h, DEFAULT_HOME, frame, spacing_s=2.0)
    path = write_waypoints(tmp_path / "helix.waypoints", mis)
    assert path.read_text().splitlines()[0] == "QGC WPL 110"
    loader = mavwp.MAVWPLoader()
    n = loader.load(str(path))
    assert n == len(mis.items) + 1
    home = loader.wp(0)
    assert (home.seq, home.frame, home.command, home.current) == (0, m.MAV_FRAME_GLOBAL, m.MAV_CMD_NAV_WAYPOINT, 1)
    assert (home.x, home.y, home.z) == pytest.approx((DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg, 488.0))
    frames = {loader.wp(i).frame for i in range(1, n)}
    want = m.MAV_FRAME_GLOBAL_RELATIVE_ALT if frame == "global-rel" else m.MAV_FRAME_LOCAL_NED
    assert frames == {m.MAV_FRAME_MISSION, want}
    assert [loader.wp(i).seq for i in range(n)] == list(range(n))
    # round trip through the loader keeps every item exactly as MAVLink would send it
    h0, items = load_waypoints(path)
    assert h0 is not None and h0.alt_amsl_m == pytest.approx(488.0)
    assert len(items) == len(mis.items)
    for a, b in zip(mis.items, items):
        assert items_equal(a, b) is None


def test_plan_json(tmp_path):
    mis = build_mission(Helix(30.0, 2.0), DEFAULT_HOME, "global-rel", points=16)
    path = write_plan(tmp_path / "helix.plan", mis)
    plan = json.loads(path.read_text())  # strict: NaN would have been rejected on writing
    assert plan["fileType"] == "Plan" and plan["version"] == 1
    ms = plan["mission"]
    assert ms["version"] == 2
    assert ms["plannedHomePosition"] == pytest.approx([DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg, 488.0])
    assert len(ms["items"]) == len(mis.items)
    assert [it["doJumpId"] for it in ms["items"]] == list(range(1, len(mis.items) + 1))
    for it, src in zip(ms["items"], mis.items):
        assert it["type"] == "SimpleItem" and it["command"] == src.command and len(it["params"]) == 7
    wp = ms["items"][2]
    assert wp["params"][3] is None  # NaN yaw -> null
    assert wp["params"][6] == pytest.approx(2.0) and wp["AltitudeMode"] == 1


def test_cli_no_fly_writes_files(tmp_path, capsys):
    rc = main(["--no-fly", "--out", str(tmp_path), "--points", "9", "--frame", "local-enu", "--start-alt", "2"])
    assert rc == 0
    for name in ("helix.waypoints", "helix.plan", "helix.json"):
        assert (tmp_path / name).is_file()
    meta = json.loads((tmp_path / "helix.json").read_text())
    assert meta["helix"] == {"duration_s": 60.0, "start_alt_m": 2.0, "formula": meta["helix"]["formula"]}
    assert meta["seq"] == {"first_helix": 2, "last_helix": 10, "end": 11, "count": 12}


def test_mission_item_int_encoding():
    g = MissionItem(command=16, frame=m.MAV_FRAME_GLOBAL_RELATIVE_ALT, x=47.3977421, y=8.5455941, z=1.0)
    assert g.int_xy() == (473977421, 85455941)
    loc = MissionItem(command=16, frame=m.MAV_FRAME_LOCAL_NED, x=0.1234, y=-1.0, z=-1.0)
    assert loc.int_xy() == (1234, -10000)  # metres * 1e4
    msg = loc.to_mavlink(3, 1, 1)
    back = MissionItem.from_mavlink(msg)
    assert back.x == pytest.approx(0.1234) and back.y == pytest.approx(-1.0)
