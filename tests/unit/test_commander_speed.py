"""MAV_CMD_DO_CHANGE_SPEED: cruise, climb (param1 = 2) and descent (param1 = 3) speeds reach the
trajectories built afterwards (takeoff, landing, RTL, missions, go-to), as ArduPilot's
WPNAV_SPEED / WPNAV_SPEED_UP / WPNAV_SPEED_DN; invalid speeds are DENIED."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from test_commander import Sim

from autopilot.commander import Result
from autopilot.navigation.mission import SpeedKind


def _climb_speed_of_takeoff(s: Sim, alt_m: float = 6.0) -> float:
    """Largest vertical speed (m/s, up) of a takeoff to ``alt_m``, from the reference."""
    assert s.c.arm().ok and s.c.takeoff(alt_m).ok
    vz = []
    for _ in range(int(12.0 / 0.02)):
        s.step()
        vz.append(float(s.c.reference.state(s.t_us * 1e-6).vel_enu_m_s[2]))
    assert s.pos[2] == pytest.approx(alt_m, abs=0.05)
    return max(vz)


def _descent_speed_of_landing(s: Sim) -> float:
    """Largest vertical speed (m/s, down) of a LAND from where the vehicle is, from the reference."""
    assert s.c.land().ok
    vz = []
    for _ in range(int(20.0 / 0.02)):
        s.step()
        vz.append(-float(s.c.reference.state(s.t_us * 1e-6).vel_enu_m_s[2]))
        if s.pos[2] <= 0.0:
            break
    return max(vz)


def test_climb_speed_applies_to_takeoff() -> None:
    default = _climb_speed_of_takeoff(Sim().boot())
    assert default == pytest.approx(1.0, abs=0.01)  # the Sim's climb_speed_m_s
    s = Sim().boot()
    assert s.c.change_speed("climb", 2.0).result == Result.ACCEPTED
    assert _climb_speed_of_takeoff(s) == pytest.approx(2.0, abs=0.01)


def test_descent_speed_applies_to_land() -> None:
    s = Sim().boot()
    _climb_speed_of_takeoff(s, 4.0)
    assert _descent_speed_of_landing(s) == pytest.approx(1.0, abs=0.01)  # the Sim's land_speed_m_s
    s = Sim().boot()
    _climb_speed_of_takeoff(s, 4.0)
    assert s.c.change_speed(SpeedKind.DESCENT, 0.4).ok
    assert _descent_speed_of_landing(s) == pytest.approx(0.4, abs=0.01)


def test_climb_and_descent_speeds_reset_and_no_change() -> None:
    s = Sim().boot()
    planner = s.c.planner
    assert s.c.change_speed("cruise", 3.0).ok and s.c.change_speed("climb", 2.0).ok
    assert s.c.change_speed("descent", 0.5).ok
    assert s.c.change_speed("climb", -1.0).ok  # -1: no change
    assert planner.speed_override(SpeedKind.CLIMB) == 2.0
    assert s.c.change_speed("climb", -2.0).ok  # -2: back to the default, this kind only
    assert planner.speed_override(SpeedKind.CLIMB) is None
    assert planner.speed_override(SpeedKind.CRUISE) == 3.0
    assert planner.speed_override(SpeedKind.DESCENT) == 0.5
    assert _climb_speed_of_takeoff(s) == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("kind", ["cruise", "climb", "descent"])
@pytest.mark.parametrize("speed", [-0.5, 0.0, math.nan, math.inf, 10.5])
def test_invalid_speeds_are_denied(kind: str, speed: float) -> None:
    s = Sim().boot()
    assert s.c.change_speed(kind, speed).result == Result.DENIED
    assert s.c.planner.speed_override(SpeedKind(kind)) is None


# ---- through the MAVLink command handler ------------------------------------------------------


class _Endpoint:
    """The endpoint surface the server's constructor and ``execute`` use; records sends."""

    system_id = 1
    component_id = 1
    _thread = object()

    def __init__(self) -> None:
        self.sent: list[object] = []

    def channels(self) -> list:
        return []

    def send(self, msg: object, link_id: int | None = None) -> None:
        self.sent.append(msg)

    def poll(self, max_messages: int = 500) -> list:
        return []

    def gcs_seen(self) -> None:
        return None

    def close(self) -> None:
        pass


def _server():
    from autopilot.commander import Commander, NavigationPlanner
    from autopilot.configuration import load_config
    from autopilot.mavlink.server import MavlinkServer
    from autopilot.geodesy import HomeGeodesy
    from autopilot.navigation.mission import MissionStore
    from autopilot.param_registry import ParameterRegistry

    cfg = load_config()
    registry = ParameterRegistry(cfg)
    frame = HomeGeodesy.from_config(cfg.home)
    nav_cfg = registry.section("navigation")
    store = MissionStore(frame, nav_cfg)
    planner = NavigationPlanner(nav_cfg)
    commander = Commander(registry.section("failsafe"), planner, store)
    server = MavlinkServer(_Endpoint(), commander, store, registry, frame, wall_clock=lambda: 0.0,
                           unix_clock=lambda: 1.7e9)
    return server, planner


def _do_change_speed(server, speed_type: float, speed: float) -> int:
    from autopilot.mavlink.commands import Command

    cmd = Command(mavlink.MAV_CMD_DO_CHANGE_SPEED, speed_type, speed, -1.0, 0.0, 0.0, 0.0, 0.0,
                  mavlink.MAV_FRAME_GLOBAL, False, 0, 0, (255, 190))
    return server.execute(cmd, 0.0).result


def test_do_change_speed_command_sets_each_speed_type() -> None:
    server, planner = _server()
    assert _do_change_speed(server, 1, 2.5) == mavlink.MAV_RESULT_ACCEPTED
    assert _do_change_speed(server, 2, 1.5) == mavlink.MAV_RESULT_ACCEPTED
    assert _do_change_speed(server, 3, 0.7) == mavlink.MAV_RESULT_ACCEPTED
    assert planner.speed_override(SpeedKind.CRUISE) == 2.5
    assert planner.speed_override(SpeedKind.CLIMB) == 1.5
    assert planner.speed_override(SpeedKind.DESCENT) == 0.7
    for speed_type in (2, 3):
        assert _do_change_speed(server, speed_type, math.nan) == mavlink.MAV_RESULT_DENIED
        assert _do_change_speed(server, speed_type, -3.0) == mavlink.MAV_RESULT_DENIED
        assert _do_change_speed(server, speed_type, planner.cfg.max_speed_m_s * 1.01) == mavlink.MAV_RESULT_DENIED
    assert planner.speed_override(SpeedKind.CLIMB) == 1.5
    # the built trajectory's climb uses it
    traj = planner.takeoff(0.0, np.zeros(3), 0.0, 10.0)
    vz = max(float(traj.state(t).vel_enu_m_s[2]) for t in np.arange(0.0, 20.0, 0.1))
    assert vz == pytest.approx(1.5, abs=0.01)
