"""The EKF's failure detection on its own: IMU input checks (dead, stuck, garbage) and their
timing, no false alarm on a maneuvering flight, a bias step or an ideal sensor at rest; the
aiding status of lost fixes; the reset onto position fixes that come back after dead
reckoning. The vehicle flies on truth (the flight core with the truth pass-through, so the
failure never changes the flight); the EKF gets the same frames, tampered."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autopilot.configuration import load_config
from autopilot.control.truth_estimator import TruthEstimator
from autopilot.estimation import ErrorStateEkf
from autopilot.estimation.supervision import IMU_FAIL_SAMPLES
from autopilot.flight_core import FlightCore
from autopilot.navigation.reference import HelixReference, HoverReference
from autopilot.samples import ImuSample
from sitl.plant import Plant


def _fly(scenario: str, seconds: float, tamper=None, overrides: tuple[str, ...] = (), helix: bool = False,
         seed: int = 0):
    """(ekf, rows): rows of (t_s, nav, truth) per frame; ``tamper(k, frame) -> frame``."""
    cfg = load_config(scenario, list(overrides))
    plant = Plant(cfg, seed=seed)
    ini = cfg.scenario.initial
    ref = HelixReference() if helix else HoverReference(tuple(ini.position_m), float(ini.euler_rad[2]))
    core = FlightCore(cfg, TruthEstimator(cfg), ref)
    ekf = ErrorStateEkf(cfg)
    frame, truth = plant.initial_frame(), plant.truth()
    rows = []
    for k in range(int(round(seconds * 1e6 / plant.frame_period_us))):
        cmd = core.step(frame, truth)
        f = tamper(k, frame) if tamper is not None else frame
        nav = ekf.update(f, float(core.u[0]))
        rows.append((frame.t_us * 1e-6, nav, truth))
        frame = plant.advance(cmd.omega_rad_s)
        truth = plant.truth()
    return ekf, rows


K_FAIL = 750  # 3 s at 250 Hz


def _imu(frame, gyro, accel):
    return dataclasses.replace(frame, imu=ImuSample(frame.imu.t_us, np.asarray(gyro, float), np.asarray(accel, float)))


def test_dead_imu_is_declared_failed_in_five_samples_and_fixes_carry_the_position() -> None:
    def tamper(k, frame):
        return _imu(frame, np.zeros(3), np.zeros(3)) if k >= K_FAIL else frame

    ekf, rows = _fly("paper-nominal", 6.0, tamper)
    a = ekf.aiding()
    assert ekf.imu_failed and ekf.imu_fault == "off" and not a.imu_ok and a.imu_fault == "off"
    assert ekf.imu_fail_t_us == pytest.approx((rows[K_FAIL + IMU_FAIL_SAMPLES - 1][0]) * 1e6, abs=1)
    after = rows[K_FAIL + IMU_FAIL_SAMPLES:]
    assert not any(n.healthy for _, n, _ in after)
    assert all(np.all(n.body_rates_rad_s == 0.0) for _, n, _ in after)  # no held rate
    # position and velocity from the fixes (the vehicle hovers on truth): bounded, finite
    assert max(float(np.linalg.norm(n.pos_m - tr.pos_m)) for _, n, tr in after) < 0.2
    assert np.all(np.isfinite(ekf.covariance))
    ekf.reset()
    assert not ekf.imu_failed and ekf.aiding().imu_ok  # only a reset (reboot, calibration) clears it


def test_stuck_and_garbage_imu_are_declared_failed() -> None:
    held = {}

    def stuck(k, frame):
        if k < K_FAIL:
            return frame
        held.setdefault("s", frame.imu)
        return _imu(frame, held["s"].gyro_rad_s.copy(), held["s"].accel_m_s2.copy())

    ekf, rows = _fly("paper-nominal", 3.5, stuck)
    assert ekf.imu_failed and ekf.imu_fault == "stuck"
    # the first stuck sample is the last good one; the repeats from the next frame on count
    assert ekf.imu_fail_t_us * 1e-6 <= rows[K_FAIL + IMU_FAIL_SAMPLES][0] + 1e-9

    rng = np.random.default_rng(3)
    cfg = load_config("paper-nominal")
    g, acc = cfg.sensors.imu.gyro_range_rad_s, cfg.sensors.imu.accel_range_m_s2

    def garbage(k, frame):
        return _imu(frame, rng.uniform(-g, g, 3), rng.uniform(-acc, acc, 3)) if k >= K_FAIL else frame

    ekf, rows = _fly("paper-nominal", 3.5, garbage)
    assert ekf.imu_failed and ekf.imu_fault == "implausible"
    assert ekf.imu_fail_t_us * 1e-6 <= rows[K_FAIL + 2 * IMU_FAIL_SAMPLES][0] + 1e-9


def test_no_false_alarm_on_a_maneuvering_flight_or_a_bias_step() -> None:
    def bias_step(k, frame):
        if k < K_FAIL:
            return frame
        imu = frame.imu  # SIM_GYR_BIAS / SIM_ACC_BIAS at their limits, at once
        return _imu(frame, imu.gyro_rad_s + np.array([1.0, -1.0, 1.0]), imu.accel_m_s2 + np.array([5.0, -5.0, 5.0]))

    ekf, _ = _fly("paper-nominal", 8.0, helix=True)
    assert not ekf.imu_failed and ekf.imu_refused == 0
    ekf, _ = _fly("paper-nominal", 4.0, bias_step)
    assert not ekf.imu_failed and ekf.imu_refused == 0


def test_an_ideal_imu_at_rest_is_not_stuck() -> None:
    ideal = ("sensors.imu.gyro_noise_rad_s=0", "sensors.imu.accel_noise_m_s2=0",
             "sensors.imu.gyro_bias_initial_rad_s=0", "sensors.imu.accel_bias_initial_m_s2=0",
             "sensors.imu.gyro_bias_walk_rad_s_sqrt_s=0", "sensors.imu.accel_bias_walk_m_s2_sqrt_s=0")
    ekf, rows = _fly("ground-start", 3.0, overrides=ideal)
    assert not ekf.imu_failed and ekf.imu_refused == 0


def test_lost_fixes_in_the_aiding_status_and_the_reset_when_position_returns() -> None:
    stop, back = 750, 750 + 250 * 8  # 8 s of dead reckoning

    def tamper(k, frame):
        f = frame
        if stop <= k < back:
            # no fixes, and an accelerometer error the filter cannot see meanwhile: the dead
            # reckoning drifts by metres, far outside the gate of the first returning fix
            f = dataclasses.replace(f, position=None)
            f = _imu(f, f.imu.gyro_rad_s, f.imu.accel_m_s2 + np.array([0.3, 0.0, 0.0]))
        if k >= stop:
            f = dataclasses.replace(f, baro=None)
        return f

    cfg_over = ("sensors.baro.enabled=true",)
    ekf, rows = _fly("paper-nominal", 12.0, tamper, overrides=cfg_over)
    a = ekf.aiding()
    assert a.position_ok and a.heading_ok and not a.baro_ok and a.core_ok and a.position_lost_s == 0.0
    h = ekf.health()
    assert h.aiding == a and h.reset_count == 0 and h.position_resets >= 1
    # back on the fixes at once after the dead reckoning (no divergence reset, no rejection run)
    t_back = rows[back][0]
    assert float(np.linalg.norm(rows[back - 1][1].pos_m - rows[back - 1][2].pos_m)) > 3.0  # drifted
    err = [float(np.linalg.norm(n.pos_m - tr.pos_m)) for t, n, tr in rows if t_back + 0.05 <= t]
    assert err and max(err) < 0.1


def test_aiding_reports_position_lost_after_the_sensor_timeout() -> None:
    cfg = load_config("paper-nominal")
    timeout = cfg.estimator.sensor_timeout_s
    seen = []

    def tamper(k, frame):
        return dataclasses.replace(frame, position=None) if k >= K_FAIL else frame

    class Probe(ErrorStateEkf):
        def update(self, frame, u1, truth=None):
            nav = super().update(frame, u1, truth)
            seen.append((frame.t_us * 1e-6, self.aiding()))
            return nav

    plant = Plant(cfg, seed=0)
    ini = cfg.scenario.initial
    core = FlightCore(cfg, TruthEstimator(cfg), HoverReference(tuple(ini.position_m), float(ini.euler_rad[2])))
    ekf = Probe(cfg)
    frame, truth = plant.initial_frame(), plant.truth()
    t_fail = None
    for k in range(K_FAIL + 500):
        cmd = core.step(frame, truth)
        if k == K_FAIL:
            t_fail = frame.t_us * 1e-6
        ekf.update(tamper(k, frame), float(core.u[0]))
        frame = plant.advance(cmd.omega_rad_s)
        truth = plant.truth()
    t_lost = next(t for t, a in seen if not a.position_ok)
    # the last fix came at most one fix period (20 ms) before the failure
    assert 0.0 < t_lost - t_fail <= timeout + 0.005
    last = seen[-1][1]
    assert not last.position_ok and last.heading_ok and last.core_ok and last.imu_ok
    assert last.position_lost_s == pytest.approx(seen[-1][0] - t_fail, abs=0.025)
