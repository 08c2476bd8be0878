"""Failures in closed loop: sitl.Plant + FlightCore (EKF) + Commander in one process, stepped as
``autopilot.process`` steps them (flight core, command out, commander on the frame time with
``FlightCore.sensor_health`` over the process's own view of the fixes). A sensor fails by editing
the frames before the autopilot sees them (no position, no heading, no baro; IMU zeros, a frozen
sample, garbage); a motor by scaling its commanded speed before the plant applies it; wind
beyond the limits through the plant's SIM settings. Each flight takes off from the ground
(``ground-start``, seed 0), hovers, fails, and runs until disarmed.

What is checked: the detection time, the report (STATUSTEXT), the failsafe mode and the outcome
in truth (no fly-away: horizontal drift, tilt, landed and disarmed). Thresholds from measurement
(seed 0, the commit that added this file) with margin:

- position lost at 2 m: "EKF: position lost" 0.30 s after the last fix (EKF_SENS_TIMEOUT);
  LAND level FS_POS_TIMEOUT (5 s) later; measured horizontal drift over the dead reckoning and
  the landing 1.75 m (threshold 2.5 m), tilt 0.02 rad; disarmed by the landing timeout (no
  altitude aid to see the touchdown), measured 18.1 s after the loss.
- heading lost: reported 0.30 s after the last fix; hover held (drift 0.03 m, threshold 0.15 m).
- IMU off / stuck / garbage: "EKF: IMU failed" 16-20 ms after the failure (threshold 40 ms);
  LAND with zero torques at <= 0.75 hover thrust: on the ground ~2 s later, measured drift
  1.1-1.35 m (threshold 2.5 m), tilt 0.28-0.35 rad (threshold 0.6 rad), disarmed by the land
  detector.
- motor off: "Motor saturation" within 0.75 s; the vehicle falls (physics), disarmed on the
  ground. Motor at 70 % speed: held (drift 0.03 m, threshold 0.15 m), no failsafe.
- wind beyond limits: see the test.

Wall-clock limits never appear here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np
import pytest

from autopilot.commander import Commander, LinkStatus, NavigationPlanner, SensorHealth
from autopilot.commander.types import Event, EventKind, LandedState
from autopilot.configuration import load_config
from autopilot.estimation import make_estimator
from autopilot.flight_core import FlightCore
from autopilot.geodesy import LocalFrame
from autopilot.navigation.mission import MissionStore
from autopilot.samples import ImuSample, SensorFrame
from sitl.plant import Plant

#: The process's own view of the fixes (``autopilot.plant_session.SENSOR_STALE_S``).
SENSOR_STALE_S = 0.5


@dataclasses.dataclass
class Sample:
    """One frame of the record (truth and what the vehicle did)."""

    t_s: float
    pos_m: np.ndarray
    euler_rad: np.ndarray
    est_pos_m: np.ndarray
    omega_rad_s: np.ndarray
    mode: str
    armed: bool
    landed: LandedState


class FailureRig:
    """See the module docstring. ``frame_hook(t_s, frame) -> frame`` and
    ``omega_hook(t_s, omega) -> omega`` are applied from ``fail_at_s`` on."""

    def __init__(self, scenario: str = "ground-start", overrides: tuple[str, ...] = (), seed: int = 0) -> None:
        cfg = load_config(scenario, list(overrides))
        self.cfg = cfg
        self.plant = Plant(cfg, seed=seed)
        self.planner = NavigationPlanner(cfg.navigation)
        self.store = MissionStore(LocalFrame.from_config(cfg.home), cfg.navigation)
        ini = cfg.scenario.initial
        self.commander = Commander(cfg.failsafe, self.planner, self.store, initial_pos_m=ini.position_m,
                                   initial_yaw_rad=ini.euler_rad[2])
        self.core = FlightCore(cfg, make_estimator(cfg), self.commander.reference)
        self.core.cut_motors()
        self.frame = self.plant.initial_frame()
        self.fail_at_s = math.inf
        self.frame_hook: Callable[[float, SensorFrame], SensorFrame] | None = None
        self.omega_hook: Callable[[float, np.ndarray], np.ndarray] | None = None
        self.events: list[tuple[float, Event]] = []
        self.record: list[Sample] = []
        self.health: list[tuple[float, SensorHealth]] = []
        self._last_pos_us: int | None = None
        self._last_head_us: int | None = None
        self._was_armed = False
        self.max_command_rad_s = 0.0

    @property
    def t_s(self) -> float:
        return self.frame.t_us * 1e-6

    def _process_view(self, frame: SensorFrame) -> SensorHealth:
        if frame.position is not None:
            self._last_pos_us = frame.t_us
        if frame.heading is not None:
            self._last_head_us = frame.t_us

        def fresh(last: int | None) -> bool:
            return last is not None and (frame.t_us - last) * 1e-6 <= SENSOR_STALE_S

        return SensorHealth(position_ok=fresh(self._last_pos_us), heading_ok=fresh(self._last_head_us))

    def step(self) -> None:
        c, core = self.commander, self.core
        t_s = self.t_s
        failing = t_s >= self.fail_at_s
        frame = self.frame
        if failing and self.frame_hook is not None:
            frame = self.frame_hook(t_s, frame)
        core.reference = c.reference
        core.set_status(c.vehicle_status)
        core.step(frame)
        omega = np.asarray(core.omega_rad_s, float).copy() if c.motors_enabled else np.zeros(4)
        base = self._process_view(frame)
        health = core.sensor_health(base)
        c.step(frame.t_us, core.nav, LinkStatus(0.0, None), health, thrust_ratio=core.thrust_ratio)
        self.health.append((t_s, health))
        self._was_armed = c.armed
        if not c.motors_enabled:
            core.cut_motors()
        for ev in c.drain_events():
            self.events.append((t_s, ev))
        self.max_command_rad_s = max(self.max_command_rad_s, float(np.max(np.abs(omega))))
        applied = omega
        if failing and self.omega_hook is not None:
            applied = self.omega_hook(t_s, omega.copy())
        self.frame = self.plant.advance(applied)
        tr = self.plant.truth()
        nav = core.nav
        self.record.append(Sample(tr.t_us * 1e-6, np.asarray(tr.pos_m, float).copy(),
                                  np.asarray(tr.euler_rad, float).copy(),
                                  np.asarray(nav.pos_m, float).copy() if nav is not None else np.full(3, np.nan),
                                  applied, c.mode.name, c.armed, c.landed_state))

    def run_for(self, seconds: float) -> None:
        end = self.t_s + seconds
        while self.t_s < end:
            self.step()

    def run_until(self, cond: Callable[[], bool], max_s: float) -> bool:
        end = self.t_s + max_s
        while self.t_s < end:
            self.step()
            if cond():
                return True
        return False

    def take_off_and_hover(self, alt_m: float = 3.0, settle_s: float = 4.0) -> None:
        """Align, arm, take off to ``alt_m`` and hover ``settle_s`` (raises if it cannot)."""
        c = self.commander
        assert self.run_until(lambda: c.arming_check() is None, 10.0), c.arming_check()
        assert c.arm().ok
        assert c.takeoff(alt_m).ok
        assert self.run_until(lambda: c.landed_state == LandedState.IN_AIR, 20.0)
        self.run_for(settle_s)

    def texts(self, since_s: float = 0.0) -> list[tuple[float, str]]:
        return [(t, ev.text) for t, ev in self.events if ev.kind == EventKind.STATUSTEXT and t >= since_s]

    def first_text(self, needle: str, since_s: float = 0.0) -> float | None:
        """Time of the first STATUSTEXT containing ``needle`` at or after ``since_s``."""
        return next((t for t, text in self.texts(since_s) if needle in text), None)

    def truth_since(self, t_s: float) -> list[Sample]:
        return [r for r in self.record if r.t_s >= t_s]


def drop_position(_t: float, frame: SensorFrame) -> SensorFrame:
    return dataclasses.replace(frame, position=None)


def drop_heading(_t: float, frame: SensorFrame) -> SensorFrame:
    return dataclasses.replace(frame, heading=None)


def drop_baro(_t: float, frame: SensorFrame) -> SensorFrame:
    return dataclasses.replace(frame, baro=None)


def imu_off(_t: float, frame: SensorFrame) -> SensorFrame:
    imu = frame.imu
    return dataclasses.replace(frame, imu=ImuSample(imu.t_us, np.zeros(3), np.zeros(3)))


class ImuStuck:
    """The last sample before the failure, repeated."""

    def __init__(self) -> None:
        self.held: ImuSample | None = None

    def __call__(self, _t: float, frame: SensorFrame) -> SensorFrame:
        if self.held is None:
            self.held = frame.imu
        return dataclasses.replace(frame, imu=ImuSample(frame.imu.t_us, self.held.gyro_rad_s.copy(),
                                                        self.held.accel_m_s2.copy()))


class ImuGarbage:
    """Uniform random within the sensor ranges (the plant's SIM_IMU_FAIL 3)."""

    def __init__(self, gyro_range: float, accel_range: float, seed: int = 7) -> None:
        self.rng = np.random.default_rng(seed)
        self.g, self.a = gyro_range, accel_range

    def __call__(self, _t: float, frame: SensorFrame) -> SensorFrame:
        return dataclasses.replace(frame, imu=ImuSample(frame.imu.t_us, self.rng.uniform(-self.g, self.g, 3),
                                                        self.rng.uniform(-self.a, self.a, 3)))


def scale_motor(index: int, factor: float) -> Callable[[float, np.ndarray], np.ndarray]:
    """Rotor ``index`` (0-based) turns at ``factor`` of its command (thrust ~ factor^2)."""
    def hook(_t: float, omega: np.ndarray) -> np.ndarray:
        omega[index] *= factor
        return omega
    return hook


# ---- the flights -------------------------------------------------------------------------------

def _fly_failure(hook_frame=None, hook_omega=None, alt_m: float = 2.0, overrides: tuple[str, ...] = (),
                 max_s: float = 40.0, after=None) -> tuple[FailureRig, float]:
    rig = FailureRig(overrides=overrides)
    rig.take_off_and_hover(alt_m, 3.0)
    t_fail = rig.t_s
    rig.fail_at_s = t_fail
    rig.frame_hook, rig.omega_hook = hook_frame, hook_omega
    if after is not None:
        after(rig)
    rig.run_until(lambda: not rig.commander.armed, max_s)
    rig.run_for(1.0)  # what the vehicle does once the motors stop
    return rig, t_fail


def _horizontal_drift(rig: FailureRig, t_s: float) -> float:
    rec = rig.truth_since(t_s)
    p0 = rec[0].pos_m
    return max(math.hypot(*(s.pos_m[:2] - p0[:2])) for s in rec)


def _max_tilt(rig: FailureRig, t_s: float) -> float:
    return max(max(abs(s.euler_rad[0]), abs(s.euler_rad[1])) for s in rig.truth_since(t_s))


def _no_text(rig: FailureRig, needle: str, since_s: float) -> bool:
    return rig.first_text(needle, since_s) is None


@pytest.fixture(scope="module")
def gps_loss():
    return _fly_failure(drop_position)


def test_position_loss_is_reported_at_the_sensor_timeout(gps_loss) -> None:
    rig, t0 = gps_loss
    timeout = rig.cfg.estimator.sensor_timeout_s
    t_lost = rig.first_text("EKF: position lost", t0)
    assert t_lost is not None and 0.0 < t_lost - t0 <= timeout + 0.02
    # the vehicle's view: GPS health bit (SensorHealth.position_ok) cleared from then on
    after = [h for t, h in rig.health if t >= t_lost]
    assert after and not any(h.position_ok for h in after)
    # the estimate stayed sound otherwise: no estimator failsafe on top of the position one
    assert _no_text(rig, "estimator unhealthy", t0)


def test_position_loss_dead_reckons_then_lands_level_in_place(gps_loss) -> None:
    rig, t0 = gps_loss
    fs = rig.cfg.failsafe
    t_lost = rig.first_text("EKF: position lost", t0)
    t_land = rig.first_text("Failsafe: position lost -> LAND", t0)
    assert t_land is not None and t_land - t_lost == pytest.approx(fs.pos_timeout_s, abs=0.02)
    # dead reckoning: the reference held (GUIDED hover) until the failsafe
    assert all(s.mode == "GUIDED" for s in rig.truth_since(t0) if s.t_s < t_land)
    assert any(s.mode == "LAND" for s in rig.truth_since(t_land))
    assert rig.core.level_flight or not rig.commander.armed
    # no fly-away: bounded drift, level, on the ground and disarmed
    assert _horizontal_drift(rig, t0) < 2.5
    assert _max_tilt(rig, t0) < 0.1
    assert not rig.commander.armed and rig.commander.landed_state == LandedState.ON_GROUND
    assert rig.record[-1].pos_m[2] < 0.05
    # nothing measured the altitude: the landing could not see its touchdown and timed out
    assert rig.first_text("Disarmed (landing timeout)", t0) is not None


def test_position_loss_alt_hold_then_restored() -> None:
    """FS_POS_ACT = 2 with a barometer: level, altitude held on the baro; the fixes come back:
    reported, position control again (the estimate reset onto the fixes), no landing."""
    restore_s = 12.0

    def restore(rig: FailureRig) -> None:
        t_back = rig.fail_at_s + restore_s
        rig.frame_hook = lambda t, f: drop_position(t, f) if t < t_back else f

    rig = FailureRig(overrides=("failsafe.pos_act=2", "sensors.baro.enabled=true"))
    rig.take_off_and_hover(2.0, 3.0)
    t0 = rig.fail_at_s = rig.t_s
    restore(rig)
    rig.run_for(restore_s + 6.0)
    t_act = rig.first_text("Failsafe: position lost -> ALT_HOLD", t0)
    assert t_act is not None
    held = [s for s in rig.truth_since(t_act + 1.0) if s.t_s < t0 + restore_s]
    assert held and all(s.mode == "ALT_HOLD" for s in held)
    assert max(abs(s.pos_m[2] - 2.0) for s in held) < 0.15  # measured 0.04 m (baro)
    assert max(max(abs(s.euler_rad[0]), abs(s.euler_rad[1])) for s in held) < 0.1
    t_back = rig.first_text("EKF: position restored", t0)
    assert t_back is not None and t_back >= t0 + restore_s
    assert not rig.commander.level and not rig.core.level_flight
    assert rig.commander.armed and rig.commander.mode.name == "ALT_HOLD"
    late = rig.truth_since(t_back + 3.0)
    assert max(float(np.linalg.norm(s.est_pos_m - s.pos_m)) for s in late) < 0.1
    assert max(float(np.linalg.norm(s.pos_m - late[0].pos_m)) for s in late) < 0.2


def test_heading_loss_is_reported_and_flown_through() -> None:
    rig = FailureRig()
    rig.take_off_and_hover(2.0, 3.0)
    t0 = rig.fail_at_s = rig.t_s
    rig.frame_hook = drop_heading
    p0 = rig.record[-1].pos_m.copy()
    rig.run_for(10.0)
    t_lost = rig.first_text("EKF: heading lost", t0)
    assert t_lost is not None and t_lost - t0 <= rig.cfg.estimator.sensor_timeout_s + 0.02
    assert not rig.health[-1][1].heading_ok
    assert rig.commander.mode.name == "GUIDED" and rig.commander.armed
    assert _no_text(rig, "Failsafe", t0)
    assert max(float(np.linalg.norm(s.pos_m - p0)) for s in rig.truth_since(t0)) < 0.15


def test_baro_loss_is_reported() -> None:
    rig = FailureRig(overrides=("sensors.baro.enabled=true",))
    rig.take_off_and_hover(2.0, 3.0)
    t0 = rig.fail_at_s = rig.t_s
    rig.frame_hook = drop_baro
    rig.run_for(3.0)
    t_lost = rig.first_text("EKF: barometer lost", t0)
    assert t_lost is not None and t_lost - t0 <= rig.cfg.estimator.sensor_timeout_s + 0.06
    assert not rig.health[-1][1].baro_ok and rig.health[-1][1].position_ok
    assert rig.commander.mode.name == "GUIDED" and _no_text(rig, "Failsafe", t0)


@pytest.mark.parametrize("kind", ["off", "stuck", "garbage"])
def test_imu_failure_lands_without_wild_commands(kind: str) -> None:
    imu = load_config("ground-start").sensors.imu
    hook = {"off": imu_off, "stuck": ImuStuck(),
            "garbage": ImuGarbage(imu.gyro_range_rad_s, imu.accel_range_m_s2)}[kind]
    rig, t0 = _fly_failure(hook)
    t_det = rig.first_text("EKF: IMU failed", t0)
    assert t_det is not None and t_det - t0 <= 0.04, t_det
    expected = {"off": "(off)", "stuck": "(stuck)", "garbage": "(implausible)"}[kind]
    assert rig.first_text(expected, t0) == t_det
    assert rig.first_text("Failsafe: IMU failed -> LAND", t0) == t_det
    assert not any(h.imu_ok for t, h in rig.health if t >= t_det)
    # no wild commands: rotor speeds within the limit, the MPC inputs within theirs
    assert rig.max_command_rad_s <= rig.cfg.vehicle.omega_max_rad_s + 1e-6
    assert rig.core.counters.input_violations == 0
    # landed where it was and disarmed by the land detector
    assert _horizontal_drift(rig, t0) < 2.5
    assert _max_tilt(rig, t0) < 0.6
    assert not rig.commander.armed and rig.commander.landed_state == LandedState.ON_GROUND
    assert rig.first_text("Disarmed (landed)", t0) is not None


def test_motor_off_is_reported_and_lands() -> None:
    rig, t0 = _fly_failure(hook_omega=scale_motor(0, 0.0), max_s=20.0)
    t_sat = rig.first_text("Motor saturation", t0)
    assert t_sat is not None and t_sat - t0 <= 0.75
    # physics decides (a quadrotor does not fly on three rotors); the vehicle ends disarmed
    assert not rig.commander.armed
    assert rig.record[-1].pos_m[2] < 0.05


def test_degraded_motor_is_absorbed() -> None:
    rig, t0 = _fly_failure(hook_omega=scale_motor(0, 0.7), max_s=10.0)
    assert rig.commander.armed and rig.commander.mode.name == "GUIDED"
    assert _no_text(rig, "Failsafe", t0)
    assert _horizontal_drift(rig, t0) < 0.15


def test_wind_beyond_limits_is_reported_and_lands_drifting_not_climbing() -> None:
    """12 m/s of wind on 1 N s/m of linear drag: 12 N against the 6.4 N the rotors hold
    horizontally at the 45 deg tilt limit. The outer MPC saturates at the tilt limit and the
    position error grows (and the thrust it adds climbs): "Wind beyond limits" (measured 1.8 s
    after the wind), FS_WIND_ACT 1 -> LAND flown level without fighting the wind: it descends
    drifting downwind (physics: it cannot do better) and never climbs again."""
    def wind(rig: FailureRig) -> None:
        assert rig.plant.set_sim("SIM_DRAG_LIN", 1.0) is None
        assert rig.plant.set_sim("SIM_WIND_SPD", 12.0) is None

    rig, t0 = _fly_failure(after=wind, max_s=60.0)
    t_wind = rig.first_text("Wind beyond limits", t0)
    assert t_wind is not None and t_wind - t0 <= 3.0
    assert rig.first_text("Mode LAND (wind failsafe)", t0) == t_wind
    after = rig.truth_since(t_wind + 1.0)
    z_at = rig.truth_since(t_wind)[0].pos_m[2]
    assert max(s.pos_m[2] for s in after) <= z_at + 0.5
    assert max(max(abs(s.euler_rad[0]), abs(s.euler_rad[1])) for s in after if s.armed) < 0.1
    assert not rig.commander.armed and rig.commander.landed_state == LandedState.ON_GROUND
