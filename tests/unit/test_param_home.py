"""HOME_LAT / HOME_LON / HOME_ALT: a change re-homes everything that uses home, or is refused.

Through the real objects: an AutopilotProcess built in-process (param_rig) answering PARAM_SET
from a fake ground-station link, fed frames by the simulated plant.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from param_rig import Rig
from pymavlink.dialects.v20 import common as mavlink

from autopilot.geodesy import HomeGeodesy
from autopilot.navigation.mission import FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME_LOCAL_NED, MissionItem

DLAT = 0.001  # ~111 m north


def _mission(home) -> list[MissionItem]:
    """A waypoint 50 m north of home (lat/lon) and one 10 m east of home (local NED)."""
    north = HomeGeodesy(home.lat_deg, home.lon_deg, home.alt_m).enu_to_global_rel(np.array([0.0, 50.0, 0.0]))
    return [
        MissionItem(0, FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT,
                    x=int(round(north[0] * 1e7)), y=int(round(north[1] * 1e7)), z=10.0),
        MissionItem(1, FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT, x=0, y=int(10 * 1e4), z=-10.0),
    ]


@pytest.fixture()
def rig() -> Rig:
    r = Rig()
    r.step(3)
    return r


def test_home_change_while_disarmed_rehomes_telemetry_missions_and_targets(rig: Rig) -> None:
    proc = rig.proc
    home = rig.config.home
    assert proc.store.replace(_mission(home)).accepted
    item0_before = proc.store.item(0)
    steps_before = proc.store.plan.steps
    generation = proc.store.generation
    new_lat = home.lat_deg + DLAT

    value, texts = rig.param_set("HOME_LAT", new_lat)

    assert value.param_value == pytest.approx(new_lat, abs=1e-5)
    assert proc.registry.config.home.lat_deg == pytest.approx(new_lat, abs=1e-5)
    # one frame for the whole vehicle: the server, its telemetry and the mission store
    for frame in (proc.server.geodesy, proc.server.builder.geodesy, proc.store.geodesy, proc.geodesy):
        assert frame.home.lat_deg == pytest.approx(new_lat, abs=1e-5)
    # HOME_POSITION goes out at once with the new home
    hp = rig.ep.of_type("HOME_POSITION")[-1]
    assert hp.latitude == round(proc.registry.config.home.lat_deg * 1e7)
    # the stored item keeps its lat/lon (a download returns it unchanged) ...
    assert proc.store.item(0) == item0_before
    # ... so its local position moved ~111 m south; the local-frame item kept its offset
    dn = steps_before[0].pos_enu_m[1] - proc.store.plan.steps[0].pos_enu_m[1]
    assert dn == pytest.approx(DLAT * 111_200, rel=0.01)
    assert proc.store.plan.steps[1].pos_enu_m == pytest.approx(steps_before[1].pos_enu_m)
    assert proc.store.generation == generation + 1  # a changed plan is a new mission for the commander
    # GLOBAL_POSITION_INT streamed afterwards reports the vehicle (still at the local origin)
    # at the new home
    n_before = len(rig.ep.of_type("GLOBAL_POSITION_INT"))
    rig.step(60)
    gpi = rig.ep.of_type("GLOBAL_POSITION_INT")[n_before:]
    assert gpi, "no GLOBAL_POSITION_INT streamed"
    # (the home in force is new_lat as REAL32: ~0.4 m resolution at this latitude)
    assert gpi[-1].lat == pytest.approx(proc.registry.config.home.lat_deg * 1e7, abs=20)  # 20e-7 deg ~ 0.2 m


def test_home_change_while_armed_is_refused_and_nothing_moves(rig: Rig) -> None:
    proc = rig.proc
    rig.arm()
    lat0 = proc.registry.config.home.lat_deg
    value, texts = rig.param_set("HOME_LAT", lat0 + DLAT)
    assert value.param_value == pytest.approx(lat0, abs=1e-5)  # the unchanged value is re-sent
    assert any("armed" in t for t in texts), texts
    assert proc.registry.config.home.lat_deg == lat0
    assert proc.server.geodesy.home.lat_deg == lat0 and proc.store.geodesy.home.lat_deg == lat0
    rig.disarm()
    value, _ = rig.param_set("HOME_LAT", lat0 + DLAT)  # disarmed: accepted
    assert value.param_value == pytest.approx(lat0 + DLAT, abs=1e-5)


def test_home_that_puts_the_stored_mission_out_of_range_is_refused() -> None:
    rig = Rig(["navigation.max_distance_m=100"])
    rig.step(2)
    proc = rig.proc
    home = rig.config.home
    assert proc.store.replace(_mission(home)).accepted
    value, texts = rig.param_set("HOME_LAT", home.lat_deg + 0.002)  # the waypoint would be ~170 m away
    assert value.param_value == pytest.approx(home.lat_deg, abs=1e-5)
    assert any("mission" in t for t in texts), texts
    assert proc.server.geodesy.home.lat_deg == home.lat_deg and proc.store.geodesy.home.lat_deg == home.lat_deg
    proc.store.clear()
    value, _ = rig.param_set("HOME_LAT", home.lat_deg + 0.002)  # no mission: accepted
    assert value.param_value == pytest.approx(home.lat_deg + 0.002, abs=1e-5)


def test_home_at_a_pole_is_refused_without_crashing(rig: Rig) -> None:
    lat0 = rig.proc.registry.config.home.lat_deg
    value, texts = rig.param_set("HOME_LAT", 89.95)  # within the parameter range, no local frame there
    assert value.param_value == pytest.approx(lat0, abs=1e-5)
    assert any("pole" in t for t in texts), texts
    rig.step(5)  # the loop carries on
    assert math.isclose(rig.proc.server.geodesy.home.lat_deg, lat0)


def test_home_altitude_moves_amsl_reports_not_local_heights(rig: Rig) -> None:
    proc = rig.proc
    alt0 = rig.config.home.alt_m
    value, _ = rig.param_set("HOME_ALT", alt0 + 100.0)
    assert value.param_value == pytest.approx(alt0 + 100.0)
    hp = rig.ep.of_type("HOME_POSITION")[-1]
    assert hp.altitude == round((alt0 + 100.0) * 1000)
    n = len(rig.ep.of_type("GLOBAL_POSITION_INT"))
    rig.step(60)
    gpi = rig.ep.of_type("GLOBAL_POSITION_INT")[n:][-1]
    assert gpi.alt == pytest.approx((alt0 + 100.0) * 1000, abs=300)  # on the ground at home
    assert abs(gpi.relative_alt) < 300
    assert proc.commander.pos_m[2] == pytest.approx(0.0, abs=0.3)  # the local frame is untouched
