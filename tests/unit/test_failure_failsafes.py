"""The failure failsafes on their own (position lost, heading, baro, IMU, saturation, wind)
against a plain view of the vehicle, and in the commander (level references, refused targets,
the blind-landing timeout): which actions each check returns, in order, once per occurrence."""

from __future__ import annotations

import dataclasses

import numpy as np

from autopilot.commander import (Commander, Disarm, DisarmReason, EnterMode, Failsafes, LinkStatus, NavigationPlanner,
                                 Say, SensorHealth, Severity)
from autopilot.commander.failsafes import (LOSS_OF_CONTROL_S, SAT_REPORT_INTERVAL_S, WIND_SUSTAIN_S, Level)
from autopilot.commander.planner import LevelTrajectory
from autopilot.commander.types import LandedState, Result
from autopilot.configuration import load_config
from autopilot.failsafe_config import POS_ACTION_ALT_HOLD, POS_ACTION_REPORT, WIND_ACTION_REPORT, FailsafeConfig
from autopilot.modes import FlightMode
from autopilot.estimator_interface import NavState
from autopilot.navigation.config import NavigationConfig
from autopilot.geodesy import HomeGeodesy
from autopilot.navigation.mission import MissionStore


@dataclasses.dataclass
class View:
    """A vehicle as the failsafes read it."""

    fs: FailsafeConfig = dataclasses.field(default_factory=FailsafeConfig)
    t_s: float = 10.0
    armed: bool = True
    flying: bool = True
    mode: FlightMode = FlightMode.GUIDED
    link: LinkStatus = dataclasses.field(default_factory=LinkStatus)
    nav: NavState | None = None
    pos_m: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 3.0]))
    ref_m: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 3.0]))

    def reference_z_now(self) -> float:
        return float(self.ref_m[2])

    def reference_pos_now(self) -> np.ndarray:
        return self.ref_m.copy()


OK = SensorHealth()
NO_POS = SensorHealth(position_ok=False)


def _nav(healthy: bool) -> NavState:
    return NavState(0, np.zeros(3), np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                    converged=True, healthy=healthy)


def _kinds(actions) -> list[type]:
    return [type(a) for a in actions]


# ---- position -------------------------------------------------------------------------------

def test_position_loss_reports_dead_reckons_then_lands_level_once() -> None:
    fs = FailsafeConfig(pos_timeout_s=5.0)
    f, v = Failsafes(), View(fs=fs)
    assert f.sensors(v, OK) == []
    actions = f.sensors(v, NO_POS)
    assert actions == [Say("EKF: position lost, dead reckoning (5 s)", Severity.WARNING)]
    v.t_s = 14.9
    assert f.sensors(v, NO_POS) == []  # dead reckoning, the reference held
    v.t_s = 15.0
    actions = f.sensors(v, NO_POS)
    assert _kinds(actions) == [Say, Level, EnterMode]
    assert "LAND (level, descending in place)" in actions[0].text and actions[0].severity == Severity.CRITICAL
    assert actions[1] == Level(True) and actions[2].mode == FlightMode.LAND
    assert f.critical and f.level
    v.t_s, v.mode = 16.0, FlightMode.LAND
    assert f.sensors(v, NO_POS) == []  # once
    actions = f.sensors(v, OK)
    assert actions == [Say("EKF: position restored (lost 6.0 s)", Severity.NOTICE), Level(False)]
    assert not f.level


def test_position_loss_alt_hold_and_report_only() -> None:
    f, v = Failsafes(), View(fs=FailsafeConfig(pos_timeout_s=1.0, pos_act=POS_ACTION_ALT_HOLD))
    f.sensors(v, OK)
    f.sensors(v, NO_POS)
    v.t_s = 11.0
    actions = f.sensors(v, NO_POS)
    assert _kinds(actions) == [Say, Level, EnterMode] and actions[2].mode == FlightMode.ALT_HOLD

    f, v = Failsafes(), View(fs=FailsafeConfig(pos_timeout_s=1.0, pos_act=POS_ACTION_REPORT))
    f.sensors(v, OK)
    f.sensors(v, NO_POS)
    v.t_s = 11.0
    actions = f.sensors(v, NO_POS)
    assert _kinds(actions) == [Say] and "report only" in actions[0].text
    v.t_s = 12.0
    assert f.sensors(v, NO_POS) == [] and not f.level and not f.critical


def test_position_never_seen_or_lost_on_the_ground_is_only_reported() -> None:
    f, v = Failsafes(), View(armed=False, flying=False)
    assert f.sensors(v, NO_POS) == []  # booting: nothing lost
    f.sensors(v, OK)
    assert f.sensors(v, NO_POS) == [Say("EKF: position lost", Severity.WARNING)]
    v.t_s = 100.0
    assert f.sensors(v, NO_POS) == []


def test_heading_and_baro_losses_are_reported_without_a_failsafe() -> None:
    f, v = Failsafes(), View()
    f.sensors(v, OK)
    assert f.sensors(v, SensorHealth(heading_ok=False)) == [Say("EKF: heading lost, yaw from the gyro", Severity.WARNING)]
    v.t_s = 100.0
    assert f.sensors(v, SensorHealth(heading_ok=False)) == []
    assert f.sensors(v, OK) == [Say("EKF: heading restored", Severity.NOTICE)]
    assert f.sensors(v, SensorHealth(baro_ok=False)) == [
        Say("EKF: barometer lost, altitude from the position fixes", Severity.WARNING)]
    assert f.sensors(v, OK) == [Say("EKF: barometer restored", Severity.NOTICE)]
    assert not f.critical


# ---- IMU ------------------------------------------------------------------------------------

def test_imu_failure_lands_in_flight_disarms_on_the_ground() -> None:
    bad = SensorHealth(imu_ok=False, imu_fault="stuck")
    f, v = Failsafes(), View()
    actions = f.sensors(v, bad)
    assert _kinds(actions) == [Say, Say, EnterMode]
    assert actions[0] == Say("EKF: IMU failed (stuck)", Severity.CRITICAL)
    assert actions[2] == EnterMode(FlightMode.LAND, "IMU failsafe")
    assert f.sensors(v, bad) == [] and f.critical
    assert f.sensors(v, OK) == [Say("EKF: IMU restored", Severity.NOTICE)]

    f, v = Failsafes(), View(flying=False)
    actions = f.sensors(v, bad)
    assert _kinds(actions) == [Say, Disarm] and actions[1].reason == DisarmReason.IMU_FAILED
    f, v = Failsafes(), View(armed=False, flying=False)
    assert _kinds(f.sensors(v, bad)) == [Say]
    f, v = Failsafes(), View(mode=FlightMode.LAND, ref_m=np.array([0.0, 0.0, -1.0]))
    assert _kinds(f.sensors(v, bad)) == [Say, Say]  # already coming down


def test_estimator_failsafe_leaves_lost_fixes_and_the_imu_to_their_own() -> None:
    fs = FailsafeConfig(estimator_timeout_s=0.5)
    f, v = Failsafes(), View(fs=fs)
    sick = _nav(False)
    for t in (10.0, 11.0):
        v.t_s = t
        assert f.estimator(v, sick, SensorHealth(position_ok=False, estimator_ok=True)) == []
        assert f.estimator(v, sick, SensorHealth(heading_ok=False)) == []  # not known: attributed
        assert f.estimator(v, sick, SensorHealth(imu_ok=False, estimator_ok=False)) == []
    v.t_s = 12.0
    assert f.estimator(v, sick, SensorHealth(estimator_ok=False)) == []
    v.t_s = 12.6
    actions = f.estimator(v, sick, SensorHealth(position_ok=False, estimator_ok=False))
    assert _kinds(actions) == [Say, Level, EnterMode]  # no position: LAND level
    f, v = Failsafes(), View(fs=fs)
    f.estimator(v, sick, OK)
    v.t_s = 10.6
    assert _kinds(f.estimator(v, sick, OK)) == [Say, EnterMode]  # unchanged without sensor facts


# ---- saturation and wind --------------------------------------------------------------------

def _run(f: Failsafes, v: View, s: SensorHealth, seconds: float, dt: float = 0.02) -> list:
    out = []
    for _ in range(int(round(seconds / dt))):
        v.t_s += dt
        out += f.saturation(v, s)
    return out


def test_mixer_saturation_is_reported_rate_limited_and_clears() -> None:
    f, v = Failsafes(), View()
    assert _run(f, v, OK, 1.0) == [] and f.motors_ok
    sat = SensorHealth(mixer_saturated=True, control_saturated=True)
    actions = _run(f, v, sat, 1.0)
    assert len(actions) == 1 and actions[0].text.startswith("Motor saturation") and not f.motors_ok
    actions = _run(f, v, sat, SAT_REPORT_INTERVAL_S + 0.1)
    assert len(actions) == 1  # again after the interval, not every step
    _run(f, v, OK, 3.0)
    assert f.motors_ok


def test_saturation_with_a_runaway_attitude_lands() -> None:
    f, v = Failsafes(), View()
    lost = SensorHealth(mixer_saturated=True, control_saturated=True, attitude_error_rad=0.8)
    actions = _run(f, v, lost, 0.5 + LOSS_OF_CONTROL_S + 0.1)
    texts = [a.text for a in actions if isinstance(a, Say)]
    assert any("loss of attitude control" in t for t in texts)
    assert EnterMode(FlightMode.LAND, "loss of control") in actions
    assert EnterMode(FlightMode.LAND, "loss of control") not in _run(f, v, lost, 1.0)  # once


def _drifting(f: Failsafes, v: View, seconds: float, speed_m_s: float = 1.0, dt: float = 0.02) -> list:
    sat = SensorHealth(control_saturated=True)
    out = []
    for _ in range(int(round(seconds / dt))):
        v.t_s += dt
        v.pos_m = v.pos_m + np.array([speed_m_s * dt, 0.0, 0.0])
        out += f.saturation(v, sat)
    return out


def test_wind_beyond_limits_lands_without_fighting_it() -> None:
    f, v = Failsafes(), View()
    v.pos_m = np.array([2.5, 0.0, 3.0])  # already off the reference
    actions = _drifting(f, v, 0.5 + WIND_SUSTAIN_S + 0.2)
    say = [a for a in actions if isinstance(a, Say)]
    assert len(say) == 1 and "Wind beyond limits" in say[0].text and say[0].text.endswith("-> LAND")
    assert Level(True, trim=False) in actions and EnterMode(FlightMode.LAND, "wind failsafe") in actions
    assert f.critical
    # saturated but not drifting away: nothing
    f, v = Failsafes(), View()
    v.pos_m = np.array([2.5, 0.0, 3.0])
    assert _drifting(f, v, 4.0, speed_m_s=0.0) == []


def test_wind_report_only() -> None:
    f, v = Failsafes(), View(fs=FailsafeConfig(wind_act=WIND_ACTION_REPORT))
    v.pos_m = np.array([2.5, 0.0, 3.0])
    actions = _drifting(f, v, 0.5 + WIND_SUSTAIN_S + 0.2)
    assert _kinds(actions) == [Say] and not actions[0].text.endswith("LAND") and not f.critical


# ---- in the commander -----------------------------------------------------------------------

FRAME = HomeGeodesy.from_config(load_config("ground-start").home)
DT_US = 20000


class Rig:
    """The commander on an ideal vehicle that flies its reference (as tests/unit/test_commander.py)."""

    def __init__(self, fs: FailsafeConfig) -> None:
        nav_cfg = NavigationConfig(climb_speed_m_s=1.0, land_speed_m_s=1.0, cruise_speed_m_s=2.0, accel_m_s2=2.0)
        self.c = Commander(fs, NavigationPlanner(nav_cfg), MissionStore(FRAME, nav_cfg))
        self.t_us = 0
        self.pos = np.zeros(3)
        self.sensors = SensorHealth()
        self.ground_z = 0.0  # where the ideal vehicle stops descending (true ground)
        self.estimate_sink = False  # the estimate keeps sinking after touchdown (no altitude aid)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.t_us += DT_US
            c = self.c
            if c.motors_enabled and not c.ground_contact:
                ref = c.reference.preview(self.t_us * 1e-6, 0.0, 1)[0]
                z = max(float(ref[2]), self.ground_z)
                if self.estimate_sink:  # the dead-reckoned estimate sinks on below the ground
                    z = min(float(ref[2]), float(self.pos[2]) - 1.0 * DT_US * 1e-6)
                new = np.array([ref[0], ref[1], z])
            else:
                new = self.pos.copy()
            vel = (new - self.pos) / (DT_US * 1e-6)
            self.pos = new
            nav = NavState(self.t_us, self.pos.copy(), vel, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                           converged=True, healthy=self.sensors.position_ok)
            c.step(self.t_us, nav, LinkStatus(), self.sensors)

    def texts(self) -> list[str]:
        return [e.text for e in self.c.drain_events() if e.kind == "statustext"]


def _flying(fs: FailsafeConfig) -> Rig:
    r = Rig(fs)
    r.step(5)
    assert r.c.arm().ok and r.c.takeoff(3.0).ok
    for _ in range(1000):
        r.step()
        if r.c.landed_state == LandedState.IN_AIR:
            break
    r.step(20)
    return r


def test_commander_flies_level_references_and_refuses_targets_without_position() -> None:
    r = _flying(FailsafeConfig(pos_timeout_s=1.0))
    r.sensors = SensorHealth(position_ok=False, estimator_ok=True)
    r.step(int(1.0e6 / DT_US) + 2)
    assert r.c.mode == FlightMode.LAND and r.c.level
    assert isinstance(r.c.reference, LevelTrajectory) and r.c.reference.level_attitude
    assert r.c.reference.trim_disturbance
    assert r.c.guided_target([5.0, 0.0, 3.0]).result == Result.DENIED
    # another failsafe's new reference is level too, and its RTL comes down here instead
    r.c._apply([EnterMode(FlightMode.RTL, "fence")])
    assert r.c.mode == FlightMode.LAND and isinstance(r.c.reference, LevelTrajectory)
    texts = r.texts()
    assert any("position lost, dead reckoning" in t for t in texts)
    assert any("Failsafe: position lost -> LAND" in t for t in texts)
    assert r.c.system_state.name == "CRITICAL"
    # fixes back: position control again, the landing re-planned from here
    r.sensors = SensorHealth()
    r.step()
    assert not r.c.level and not isinstance(r.c.reference, LevelTrajectory)
    assert r.c.mode == FlightMode.LAND and any("position restored" in t for t in r.texts())


def test_blind_landing_disarms_at_the_timeout() -> None:
    """No position and no altitude aid: the estimate cannot see the touchdown (it keeps sinking
    with the reference); the landing disarms once its reference has waited at the floor."""
    from autopilot.commander.state_machine import BLIND_LAND_WAIT_S

    r = _flying(FailsafeConfig(pos_timeout_s=0.5))
    r.sensors = SensorHealth(position_ok=False, estimator_ok=True)
    r.estimate_sink = True
    disarmed_at = None
    for _ in range(int(30e6 / DT_US)):
        r.step()
        if not r.c.armed:
            disarmed_at = r.t_us * 1e-6
            break
    assert disarmed_at is not None
    texts = r.texts()
    assert "Disarmed (landing timeout)" in texts, " | ".join(texts)
    assert r.c.landed_state == LandedState.ON_GROUND
    floor = r.c.planner.cfg.land_floor_m
    # the estimate sank on below the floor for the wait (1 m/s here) before the disarm
    assert float(r.pos[2]) < floor - BLIND_LAND_WAIT_S * 0.9
