"""Error-state EKF on the plant's simulated sensors (sitl.Plant): consistency, convergence,
biases, gating, sensor loss, non-finite input, divergence reset, alignment, disturbance.

The plant is flown by a small geometric PD controller on *truth* (defined here), so the vehicle
trajectory does not depend on the filter under test (except where a test says otherwise).
Its reference is a slow climbing circle with a yawing heading, enough to excite the attitude
and make the accelerometer bias observable.

Stated bounds (measured with the default configuration, seeds 0-7; margins ~1.5-3x):
- consistency: Monte Carlo (8 seeds x 10 s, paper-nominal): the 8-run average NEES of position,
  velocity and attitude inside the chi-square 95 % band at >= 80 % of the checked instants and
  its time average inside the band; the NIS of position and heading (white, so pooled over all
  samples) inside the pooled chi-square 95 % band.
- wrong initial state (1 m position, 0.3 rad attitude): position error < 5 cm and attitude error
  < 0.02 rad after 3 s.
- biases (30 s, yawing): gyro bias error < 1e-3 rad/s per axis, accel bias error < 0.03 m/s^2
  per axis, and each within 4 sigma of the filter's covariance.
- disturbance after 5 s of settling: RMS error against the true value < 0.15 m/s^2 (paper-wind,
  true |d| ~ 0.8-1.9 m/s^2 with the gust) and < 0.3 m/s^2 (paper-disturbed, |d| ~ 13 m/s^2).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from scipy.stats import chi2

from autopilot.configuration import load_config
from autopilot.control.mixer import Mixer
from autopilot.estimation import ErrorStateEkf
from autopilot.estimation.alignment import air_start
from autopilot.frames import (
    euler_to_quat,
    quat_conj,
    quat_exp,
    quat_log,
    quat_multiply,
    quat_to_euler,
    quat_to_rotation,
)
from autopilot.samples import HeadingSample, ImuSample, PositionSample, SensorFrame
from sitl.plant import Plant

E3 = np.array([0.0, 0.0, 1.0])


# ---- a truth-feedback test pilot ---------------------------------------------------------------


class PdPilot:
    """Geometric PD position + attitude controller (Lee et al. style), test use only."""

    def __init__(self, cfg, yaw_rate_rad_s: float = 0.0, yaw0_rad: float = 0.5) -> None:
        v = cfg.vehicle
        self.v = v
        self.mixer = Mixer(v.thrust_coeff_n_s2, v.drag_coeff_nm_s2, v.arm_length_m, v.omega_max_rad_s)
        self.inertia = np.array(v.inertia_diag_kg_m2)
        self.yaw_rate = yaw_rate_rad_s
        self.yaw0 = yaw0_rad
        self.p0 = np.array(cfg.scenario.initial.position_m)

    def reference(self, t: float):
        w = 0.5
        p = self.p0 + np.array([0.5 * math.sin(w * t), 0.5 * (1 - math.cos(w * t)), 0.1 * t])
        v = np.array([0.5 * w * math.cos(w * t), 0.5 * w * math.sin(w * t), 0.1])
        a = np.array([-0.5 * w * w * math.sin(w * t), 0.5 * w * w * math.cos(w * t), 0.0])
        psi = self.yaw0 + self.yaw_rate * t + 0.3 * math.sin(0.3 * t)
        return p, v, a, psi

    def command(self, t, pos, vel, R, rates, d_est=None, thrust_gain=1.0):
        """Rotor speeds and U1; with ``d_est`` the estimated disturbance is cancelled and U1 is
        scaled by the estimated thrust gain (NavState: a = gain R e3 U1 / m + d - g e3)."""
        p_r, v_r, a_r, psi = self.reference(t)
        a_d = a_r + 4.0 * (p_r - pos) + 2.8 * (v_r - vel) + self.v.gravity_m_s2 * E3
        if d_est is not None:
            a_d = a_d - d_est
        zb = a_d / np.linalg.norm(a_d)
        xc = np.array([math.cos(psi), math.sin(psi), 0.0])
        yb = np.cross(zb, xc)
        yb /= np.linalg.norm(yb)
        Rd = np.column_stack([np.cross(yb, zb), yb, zb])
        u1 = self.v.mass_kg * float(a_d @ R[:, 2]) / thrust_gain
        E = Rd.T @ R - R.T @ Rd
        e_r = 0.5 * np.array([E[2, 1], E[0, 2], E[1, 0]])
        tau = self.inertia * (-225.0 * e_r - 30.0 * rates)
        omega, _ = self.mixer.mix(np.array([u1, *tau]))
        return omega, u1


@dataclass
class Flight:
    cfg: object
    plant: Plant
    ekf: ErrorStateEkf
    t: np.ndarray
    pos_err: np.ndarray
    vel_err: np.ndarray
    att_err: np.ndarray            # local: R_true = R_est Exp(att_err)
    P: list = field(default_factory=list)        # every 5th frame: (index, P)
    navs: list = field(default_factory=list)
    truths: list = field(default_factory=list)
    d_true: np.ndarray | None = None
    track_err: np.ndarray | None = None


def fly(scenario="paper-nominal", seed=0, duration=10.0, overrides=(), tamper=None,
        known_pose=None, start=None, yaw_rate=0.0, yaw0=0.5, compensate=False, log_innovations=True,
        keep_states=False, command_hook=None, ekf_hook=None) -> Flight:
    cfg = load_config(scenario, overrides=list(overrides))
    plant = Plant(cfg, seed)
    ekf = ErrorStateEkf(cfg, start=start, known_pose=known_pose)
    if log_innovations:
        ekf.innovation_log = []
    pilot = PdPilot(cfg, yaw_rate, yaw0)
    frame = plant.initial_frame()
    u1 = cfg.vehicle.mass_kg * cfg.vehicle.gravity_m_s2
    pv = plant.vehicle
    n = int(round(duration * 1e6 / plant.frame_period_us))
    t, ep, ev, ea, dtr, trk = [], [], [], [], [], []
    fl = Flight(cfg, plant, ekf, None, None, None, None)
    for k in range(n):
        tr = plant.truth()
        if tamper is not None:
            frame = tamper(k, frame)
        if ekf_hook is not None:
            ekf_hook(k, ekf)
        nav = ekf.update(frame, u1)
        t.append(tr.t_us * 1e-6)
        ep.append(nav.pos_m - tr.pos_m)
        ev.append(nav.vel_m_s - tr.vel_m_s)
        ea.append(quat_log(quat_multiply(quat_conj(nav.quat_wxyz), tr.quat_wxyz)))
        if k % 5 == 0:
            fl.P.append((k, ekf.covariance))
        if keep_states:
            fl.navs.append(nav)
            fl.truths.append(tr)
        # true disturbance by the NavState definition: a = gain R e3 U1/m_nom - g e3 + d (with
        # the estimated thrust gain: d is what the gain does not explain)
        Rt = quat_to_rotation(tr.quat_wxyz)
        thrust = pv.thrust_coeff_n_s2 * float(np.sum(tr.omega_rad_s ** 2))
        dtr.append(Rt @ E3 * (thrust / pv.mass_kg - nav.thrust_gain * u1 / cfg.vehicle.mass_kg)
                   + tr.aero_force_n / pv.mass_kg)
        trk.append(np.linalg.norm(tr.pos_m - pilot.reference(tr.t_us * 1e-6)[0]))
        d = nav.disturbance_accel_m_s2 if compensate else None
        gain = nav.thrust_gain if compensate else 1.0
        omega, u1 = pilot.command(tr.t_us * 1e-6, tr.pos_m, tr.vel_m_s, Rt, tr.body_rates_rad_s, d, gain)
        if command_hook is not None:
            omega, u1 = command_hook(k, omega, u1)
        frame = plant.advance(omega)
    fl.t, fl.pos_err, fl.vel_err, fl.att_err = np.array(t), np.array(ep), np.array(ev), np.array(ea)
    fl.d_true, fl.track_err = np.array(dtr), np.array(trk)
    return fl


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(np.atleast_2d(x.T).T ** 2, axis=-1))))


# ---- consistency -----------------------------------------------------------------------------

N_MC = 8


@pytest.fixture(scope="module")
def monte_carlo() -> list[Flight]:
    return [fly("paper-nominal", seed, 10.0) for seed in range(N_MC)]


def test_nees_of_position_velocity_attitude_inside_chi2_bounds(monte_carlo) -> None:
    lo, hi = chi2.ppf(0.025, 3 * N_MC) / N_MC, chi2.ppf(0.975, 3 * N_MC) / N_MC
    for name, sl, attr in (("pos", slice(0, 3), "pos_err"), ("vel", slice(3, 6), "vel_err"),
                           ("att", slice(6, 9), "att_err")):
        per_run = []
        for fl in monte_carlo:
            e = getattr(fl, attr)
            vals = [float(e[k] @ np.linalg.solve(P[sl, sl], e[k])) for k, P in fl.P[::5] if fl.t[k] >= 2.0]
            per_run.append(vals)
        avg = np.mean(np.array(per_run), axis=0)  # average over runs at each instant
        inside = np.mean((avg >= lo) & (avg <= hi))
        assert inside >= 0.8, f"{name}: average NEES inside [{lo:.2f}, {hi:.2f}] only {inside:.0%}"
        assert lo <= avg.mean() <= hi, f"{name}: time-averaged NEES {avg.mean():.2f}"


def test_nis_of_each_sensor_inside_chi2_bounds(monte_carlo) -> None:
    for sensor, dof in (("position", 3), ("heading", 1)):
        nis = np.array([v for fl in monte_carlo for (s, t, v, _, _) in fl.ekf.innovation_log
                        if s == sensor and t >= 2e6])
        k = nis.size
        lo, hi = chi2.ppf(0.025, k * dof) / k, chi2.ppf(0.975, k * dof) / k
        assert lo <= nis.mean() <= hi, f"{sensor}: mean NIS {nis.mean():.3f} not in [{lo:.3f}, {hi:.3f}]"
        # with a 99.9 % gate, about 0.1 % of good measurements are rejected, not more
        rejected = sum(fl.ekf.stats[sensor].rejected for fl in monte_carlo)
        assert rejected <= max(3, 0.005 * k)


def test_covariance_stays_symmetric_positive_definite(monte_carlo) -> None:
    for fl in monte_carlo:
        for _, P in fl.P:
            assert np.all(np.isfinite(P))
            np.testing.assert_array_equal(P, P.T)
            assert np.linalg.eigvalsh(P)[0] > 0.0


def test_estimation_accuracy_and_health_paper_nominal(monte_carlo) -> None:
    for fl in monte_carlo:
        m = fl.t >= 2.0
        assert rms(fl.pos_err[m]) < 0.015
        assert rms(fl.vel_err[m]) < 0.03
        assert rms(fl.att_err[m]) < 0.012
        h = fl.ekf.health()
        assert h.healthy and h.converged and h.reset_count == 0
        assert h.position.time_since_accepted_s <= 0.02 and h.heading.time_since_accepted_s <= 0.02


# ---- start-up, convergence ------------------------------------------------------------------


@pytest.mark.parametrize("axis", [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.6, -0.48, 0.64)])
def test_converges_from_wrong_initial_state(axis) -> None:
    cfg = load_config("paper-nominal")
    ini = cfg.scenario.initial
    rng = np.random.default_rng(1)
    offset = rng.standard_normal(3)
    offset *= 1.0 / np.linalg.norm(offset)  # 1 m
    q_true = euler_to_quat(*ini.euler_rad)
    q_wrong = quat_multiply(q_true, quat_exp(0.3 * np.array(axis) / np.linalg.norm(axis)))
    pose = air_start(np.array(ini.position_m) + offset, quat_to_euler(q_wrong))
    dq = quat_multiply(quat_conj(q_true), euler_to_quat(*quat_to_euler(q_wrong)))
    assert np.linalg.norm(pose.pos_m - ini.position_m) == pytest.approx(1.0)
    assert np.linalg.norm(quat_log(dq)) == pytest.approx(0.3)
    fl = fly("paper-nominal", 0, 5.0, known_pose=pose)
    late = fl.t >= 3.0
    assert np.max(np.linalg.norm(fl.pos_err[late], axis=1)) < 0.05
    assert np.max(np.linalg.norm(fl.att_err[late], axis=1)) < 0.02
    assert fl.ekf.health().converged and fl.ekf.health().healthy


def test_air_start_is_converged_quickly() -> None:
    fl = fly("paper-nominal", 3, 1.5, keep_states=True)
    conv = [n.converged for n in fl.navs]
    first = conv.index(True)
    assert fl.t[first] <= 1.0
    assert all(conv[first:])


def test_ground_alignment_at_rest() -> None:
    """ground-start: rotors off on the ground; attitude from gravity + heading, gyro bias."""
    cfg = load_config("ground-start")
    fl = fly("ground-start", 4, 2.0, start="ground", keep_states=True,
             command_hook=lambda k, om, u1: (np.zeros(4), 0.0))
    ekf, plant = fl.ekf, fl.plant
    align_frames = int(cfg.estimator.align_duration_s * cfg.sensors.imu.rate_hz)
    assert not any(n.converged or n.healthy for n in fl.navs[:align_frames])
    assert ekf.aligned
    tr = fl.truths[-1]
    phi_t, th_t, psi_t = tr.euler_rad
    phi, th, psi = fl.navs[-1].euler_rad
    # tilt: limited by the horizontal accel bias (sigma 0.05 m/s^2 -> ~5 mrad)
    assert abs(phi - phi_t) < 0.015 and abs(th - th_t) < 0.015
    assert abs(math.remainder(psi - psi_t, 2 * math.pi)) < 0.01
    np.testing.assert_allclose(ekf.bg, plant.imu.gyro_bias, atol=6e-4)
    assert abs(ekf.ba[2] - plant.imu.accel_bias[2]) < 0.01
    assert np.linalg.norm(fl.pos_err[-1]) < 0.03 and np.linalg.norm(fl.vel_err[-1]) < 0.02
    assert fl.navs[-1].converged and fl.navs[-1].healthy


def test_ground_alignment_restarts_when_the_vehicle_moves() -> None:
    def tamper(k, frame):
        if 100 <= k < 110:  # someone bumps the vehicle at 0.4 s
            imu = frame.imu
            return dataclasses.replace(frame, imu=ImuSample(imu.t_us, imu.gyro_rad_s + 0.5, imu.accel_m_s2))
        return frame

    fl = fly("ground-start", 4, 2.0, start="ground", tamper=tamper, keep_states=True,
             command_hook=lambda k, om, u1: (np.zeros(4), 0.0))
    assert fl.ekf.aligner.restarts == 10
    first_aligned = next(k for k, n in enumerate(fl.navs) if n.pos_std_m < math.inf)
    # aligned one align_duration after the motion stopped (not after the start)
    assert fl.t[first_aligned] == pytest.approx(fl.t[109] + fl.cfg.estimator.align_duration_s, abs=0.03)
    np.testing.assert_allclose(fl.ekf.bg, fl.plant.imu.gyro_bias, atol=6e-4)


def test_biases_converge_to_plant_truth() -> None:
    fl = fly("paper-nominal", 5, 30.0, yaw_rate=0.3, log_innovations=False)
    ekf, imu = fl.ekf, fl.plant.imu
    P = ekf.covariance
    sg, sa = np.sqrt(np.diag(P)[9:12]), np.sqrt(np.diag(P)[12:15])
    eg, ea = ekf.bg - imu.gyro_bias, ekf.ba - imu.accel_bias
    assert np.all(np.abs(eg) < 1e-3), eg
    assert np.all(np.abs(ea) < 0.03), ea
    assert np.all(np.abs(eg) < 4 * sg) and np.all(np.abs(ea) < 4 * sa)
    # and they improved on the turn-on sigma (0.005 rad/s, 0.05 m/s^2)
    assert np.linalg.norm(eg) < 0.3 * np.linalg.norm(imu.gyro_bias)


# ---- gating, sensor loss, bad input, divergence ---------------------------------------------------


def _edit_fix(at_frame: int, jump_m: np.ndarray | None):
    """Tamper with the first position fix at or after ``at_frame``: shift it by ``jump_m``, or
    drop it (None)."""
    def tamper(k, frame):
        if k >= at_frame and frame.position is not None and not getattr(tamper, "done", False):
            tamper.done = True
            tamper.frame = k
            if jump_m is None:
                return dataclasses.replace(frame, position=None)
            p = frame.position
            return dataclasses.replace(frame, position=PositionSample(p.t_us, p.pos_m + jump_m))
        return frame
    return tamper


def test_position_jump_is_rejected_and_estimate_does_not_move() -> None:
    """A 5 m jump of one fix is rejected, and the estimate is exactly what it would be had the
    fix never arrived."""
    dropped = fly("paper-nominal", 2, 6.0, tamper=_edit_fix(1000, None), keep_states=True)
    tamper = _edit_fix(1000, np.array([5.0, 0.0, 0.0]))
    hit = fly("paper-nominal", 2, 6.0, tamper=tamper, keep_states=True)
    assert hit.ekf.stats["position"].rejected == dropped.ekf.stats["position"].rejected + 1
    bad = [r for r in hit.ekf.innovation_log if r[0] == "position" and not r[4]]
    assert abs(bad[-1][1] - hit.t[tamper.frame] * 1e6) < 1.0 and bad[-1][2] > 1000.0
    assert hit.ekf.health().position.test_ratio < 1.0  # later fixes pass again
    for a, b in zip(dropped.navs, hit.navs):
        np.testing.assert_array_equal(a.pos_m, b.pos_m)
        np.testing.assert_array_equal(a.vel_m_s, b.vel_m_s)
        np.testing.assert_array_equal(a.quat_wxyz, b.quat_wxyz)
    assert np.linalg.norm(hit.pos_err[tamper.frame]) < 0.03
    assert hit.ekf.health().healthy and hit.ekf.reset_count == 0


@pytest.mark.parametrize("sensor", ["position", "heading"])
def test_sensor_stop_grows_uncertainty_and_drops_health(sensor) -> None:
    stop, resume = 1250, 1750  # 5 s .. 7 s

    def tamper(k, frame):
        if stop <= k < resume:
            return dataclasses.replace(frame, **{sensor: None})
        return frame

    fl = fly("paper-nominal", 1, 9.0, tamper=tamper, keep_states=True)
    timeout = fl.cfg.estimator.sensor_timeout_s
    if sensor == "position":
        std = np.array([n.pos_std_m for n in fl.navs[stop:resume]])
        assert np.all(np.diff(std) >= 0.0) and std[-1] > 5 * std[0]
        assert np.all(np.diff([n.vel_std_m_s for n in fl.navs[stop:resume]]) >= 0.0)
    else:
        yaw_var = [P[8, 8] for k, P in fl.P if stop <= k < resume]
        assert np.all(np.diff(yaw_var) >= 0.0) and yaw_var[-1] > 2 * yaw_var[0]
    t_unhealthy = [fl.t[k] for k in range(stop, resume) if not fl.navs[k].healthy]
    assert t_unhealthy and t_unhealthy[0] - fl.t[stop] <= timeout + 0.03
    assert all(not fl.navs[k].healthy for k in range(stop + int(timeout * 250) + 8, resume))
    # health recovers once the sensor is back
    assert all(n.healthy for n in fl.navs[resume + 25:])
    h = fl.ekf.health()
    assert h.reset_count == 0 and getattr(h, sensor).time_since_accepted_s <= 0.02


def test_time_since_last_accepted_is_reported() -> None:
    def tamper(k, frame):
        return dataclasses.replace(frame, position=None) if k >= 500 else frame

    fl = fly("paper-nominal", 1, 3.0, tamper=tamper, keep_states=True)
    h = fl.ekf.health()
    assert h.position.time_since_accepted_s == pytest.approx(fl.t[-1] - fl.t[499], abs=0.021)
    assert not h.healthy and h.pos_std_m > 4 * fl.navs[499].pos_std_m
    assert h.heading.time_since_accepted_s <= 0.02


def test_nonfinite_input_is_rejected_without_corrupting_state() -> None:
    nan3 = np.array([np.nan, 0.0, 0.0])

    def tamper(k, frame):
        if k == 600:
            return dataclasses.replace(frame, imu=ImuSample(frame.imu.t_us, nan3, frame.imu.accel_m_s2))
        if k == 601:
            return dataclasses.replace(frame, imu=ImuSample(frame.imu.t_us, frame.imu.gyro_rad_s,
                                                            np.array([0.0, np.inf, 9.8])))
        if 700 <= k < 720 and frame.position is not None:
            return dataclasses.replace(frame, position=PositionSample(frame.position.t_us, nan3))
        if 800 <= k < 820 and frame.heading is not None:
            return dataclasses.replace(frame, heading=HeadingSample(frame.heading.t_us, math.nan))
        return frame

    u1_bad = {900, 901}
    fl = fly("paper-nominal", 0, 5.0, tamper=tamper,
             command_hook=lambda k, om, u1: (om, math.nan if k + 1 in u1_bad else u1))
    h = fl.ekf.health()
    assert h.imu_nonfinite == 2
    assert h.position.nonfinite == 4 and h.heading.nonfinite == 4
    assert np.all(np.isfinite(fl.pos_err)) and np.all(np.isfinite(fl.att_err))
    assert rms(fl.pos_err[fl.t >= 2]) < 0.015 and h.healthy and h.reset_count == 0
    assert np.all(np.isfinite(fl.ekf.covariance))


def test_divergence_resets_and_reports_unhealthy() -> None:
    """The position source jumps by 5 m for good: fixes are rejected, the filter resets onto the
    new source after ``divergence_reject_time_s``, is unhealthy until it has re-converged."""
    shift = np.array([0.0, 5.0, 0.0])

    def tamper(k, frame):
        if k >= 1000 and frame.position is not None:
            p = frame.position
            return dataclasses.replace(frame, position=PositionSample(p.t_us, p.pos_m + shift))
        return frame

    resets = []
    fl = fly("paper-nominal", 0, 8.0, tamper=tamper, keep_states=True,
             ekf_hook=lambda k, ekf: resets.append(ekf.reset_count))
    resets = resets[1:] + [fl.ekf.reset_count]  # count after each frame
    limit = fl.cfg.estimator.divergence_reject_time_s
    timeout = fl.cfg.estimator.sensor_timeout_s
    h = fl.ekf.health()
    assert h.reset_count == 1 and "position" in h.last_reset_reason
    k_reset = resets.index(1)
    assert fl.t[k_reset] - fl.t[1000] == pytest.approx(limit, abs=0.05)
    # before the reset the estimate ignored the jump, and health dropped after the sensor timeout
    assert np.linalg.norm(fl.pos_err[k_reset - 1]) < 0.05
    k_unhealthy = next(k for k in range(1000, len(fl.navs)) if not fl.navs[k].healthy)
    assert fl.t[k_unhealthy] - fl.t[1000] == pytest.approx(timeout, abs=0.03)
    assert not any(fl.navs[k].healthy for k in range(k_unhealthy, k_reset + 1))
    # after it, the filter follows the new (shifted) source and is healthy again
    np.testing.assert_allclose(fl.pos_err[-1], shift, atol=0.05)
    assert h.healthy and h.converged


def test_divergence_reset_on_corrupted_covariance() -> None:
    def corrupt(k, ekf):
        if k == 500:
            ekf.kf.P[3, 3] = np.nan

    fl = fly("paper-nominal", 0, 4.0, ekf_hook=corrupt, keep_states=True)
    assert fl.ekf.reset_count == 1 and "non-finite" in fl.ekf.last_reset_reason
    assert not fl.navs[500].healthy
    assert np.all(np.isfinite(fl.pos_err)) and np.all(np.isfinite(fl.ekf.covariance))
    assert np.linalg.norm(fl.pos_err[-1]) < 0.05 and fl.navs[-1].healthy


def test_heading_innovation_wraps_at_pi() -> None:
    fl = fly("paper-nominal", 6, 6.0, overrides=["scenario.initial.euler_rad=[0.0, 0.0, 3.13]"],
             yaw0=3.13, known_pose=air_start((0, 0, 0), (0.0, 0.0, 3.13)))
    psis = [v for (s, _, v, _, _) in fl.ekf.innovation_log if s == "heading"]
    assert fl.ekf.stats["heading"].rejected == 0
    assert np.mean(psis) < 1.5
    assert rms(fl.att_err[fl.t >= 1]) < 0.012


def test_barometer_and_position_latency() -> None:
    fl = fly("paper-nominal", 7, 12.0,
             overrides=["sensors.baro.enabled=true", "sensors.position.latency_s=0.02"])
    ekf = fl.ekf
    st = ekf.stats["baro"]
    assert st.accepted > 200 and st.rejected <= 1
    nis = [v for (s, t, v, _, _) in ekf.innovation_log if s == "baro" and t > 2e6]
    assert 0.7 < np.mean(nis) < 1.3
    P = ekf.covariance
    assert abs(ekf.bb - fl.plant.baro.bias_m) < 4 * math.sqrt(P[18, 18])
    # latency compensated: position accuracy as without latency
    assert rms(fl.pos_err[fl.t >= 2]) < 0.015


# ---- disturbance ------------------------------------------------------------------------------


@pytest.mark.parametrize("scenario, bound", [("paper-wind", 0.15), ("paper-disturbed", 0.3)])
def test_disturbance_follows_true_aerodynamic_force(scenario, bound) -> None:
    fl = fly(scenario, 0, 30.0, compensate=True, keep_states=True, log_innovations=False)
    d_est = np.array([n.disturbance_accel_m_s2 for n in fl.navs])
    m = fl.t >= 5.0
    err = d_est[m] - fl.d_true[m]
    assert rms(err) < bound, f"RMS {rms(err):.3f} m/s^2, true RMS {rms(fl.d_true[m]):.2f}"
    # wind: the mean wind's drag is what the estimate converges to (2 m/s * 0.25 N s/m / m),
    # horizontally; the vertical drag of the climb acts along body z, which the thrust gain
    # carries by design (autopilot.estimation.thrust_gain), so d_z is checked by the definition
    # above only
    if scenario == "paper-wind":
        calm = (fl.t > 8) & (fl.t < 19)
        aero = np.array([tr.aero_force_n for tr in fl.truths]) / fl.cfg.vehicle.mass_kg
        np.testing.assert_allclose(d_est[calm].mean(0)[:2], aero[calm].mean(0)[:2], atol=0.06)
        gust = (fl.t > 20) & (fl.t < 22)
        assert np.max(np.abs(d_est[gust, 0] - aero[gust, 0])) < 0.7  # measured 0.47: ~2 rad/s lag
    # compensation on the test pilot: tracking with the EKF's disturbance beats without
    off = fly(scenario, 0, 30.0, compensate=False, log_innovations=False)
    assert rms(fl.track_err[m]) < 0.5 * rms(off.track_err[m])


# ---- property: arbitrary garbage never corrupts the filter ------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_BAD = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1),
       events=st.lists(st.tuples(st.integers(5, 199), st.sampled_from(["gyro", "accel", "pos", "head", "u1", "dt"]),
                                 _BAD), max_size=8))
def test_garbage_input_keeps_state_finite_and_covariance_spd(seed, events) -> None:
    """Hover samples with random non-finite / absurd values and time glitches injected."""
    cfg = load_config("paper-nominal")
    ekf = ErrorStateEkf(cfg)
    rng = np.random.default_rng(seed)
    g = cfg.vehicle.gravity_m_s2
    u1 = cfg.vehicle.mass_kg * g
    bad = {}
    for k, what, val in events:
        bad.setdefault(k, []).append((what, val))
    t_us = 0
    for k in range(200):
        t_us += 4000
        gyro = 0.003 * rng.standard_normal(3)
        accel = np.array([0.0, 0.0, g]) + 0.03 * rng.standard_normal(3)
        pos = PositionSample(t_us, 0.02 * rng.standard_normal(3)) if k % 5 == 0 else None
        head = HeadingSample(t_us, 0.5 + 0.02 * float(rng.standard_normal())) if k % 5 == 0 else None
        thrust, t_frame = u1, t_us
        for what, val in bad.get(k, []):
            if what == "gyro":
                gyro = np.array([val, 0.0, 0.0])
            elif what == "accel":
                accel = np.array([0.0, val, g])
            elif what == "pos":
                pos = PositionSample(t_us, np.array([val, 0.0, 0.0]))
            elif what == "head":
                head = HeadingSample(t_us, val)
            elif what == "u1":
                thrust = val
            elif what == "dt":
                t_frame = t_us - 8000  # out-of-order / duplicate timestamp
        nav = ekf.update(SensorFrame(k, t_frame, ImuSample(t_frame, gyro, accel), pos, head), thrust)
        assert np.all(np.isfinite(nav.pos_m)) and np.all(np.isfinite(nav.quat_wxyz))
        assert np.all(np.isfinite(nav.disturbance_accel_m_s2)) and math.isfinite(nav.pos_std_m)
    P = ekf.covariance
    assert np.all(np.isfinite(P)) and np.linalg.eigvalsh(P)[0] > 0.0
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.norm(nav.pos_m) < 0.1  # still hovering at the origin


# ---- ground contact: touchdown, landed, spool-up ---------------------------------------------------


class _DescentPilot(PdPilot):
    """Descends at 0.3 m/s from the start through the ground plane (reference down to -0.3 m)."""

    def reference(self, t: float):
        z = max(self.p0[2] - 0.3 * t, -0.3)
        vz = -0.3 if z > -0.3 else 0.0
        return np.array([self.p0[0], self.p0[1], z]), np.array([0.0, 0.0, vz]), np.zeros(3), 0.0


def _touchdown(duration=4.0, touchdown_expected=True, ground_contact_after_s=None):
    """Air start 0.6 m above the ground, truth-PD descent onto it (the plant's touchdown stops the
    vehicle within one step; the accelerometer never sees an impact)."""
    cfg = load_config("ground-start", overrides=["scenario.initial.position_m=[0.0,0.0,0.6]",
                                                 "scenario.initial.rotors_spinning=true"])
    plant = Plant(cfg, 0)
    ekf = ErrorStateEkf(cfg, start="air")
    pilot = _DescentPilot(cfg)
    frame = plant.initial_frame()
    u1 = cfg.vehicle.mass_kg * cfg.vehicle.gravity_m_s2
    rows, t_td = [], None
    for _ in range(int(round(duration * 1e6 / plant.frame_period_us))):
        tr = plant.truth()
        t = tr.t_us * 1e-6
        if t_td is None and tr.pos_m[2] <= 0.0 and t > 0.1:
            t_td = t
        ekf.set_touchdown_expected(touchdown_expected and ekf.p[2] < 0.5)
        if ground_contact_after_s is not None and t_td is not None and t - t_td >= ground_contact_after_s:
            ekf.set_ground_contact(True)
        nav = ekf.update(frame, u1)
        rows.append((t, nav, tr, ekf.d.copy()))
        Rt = quat_to_rotation(tr.quat_wxyz)
        omega, u1 = pilot.command(t, tr.pos_m, tr.vel_m_s, Rt, tr.body_rates_rad_s)
        u1 = max(u1, 0.0)
        frame = plant.advance(omega)
    return ekf, rows, t_td


def test_touchdown_expected_estimate_stops_with_the_vehicle() -> None:
    """With the touchdown flag (set by the commander when landing below touchdown_alt_m), the
    position fixes pull the vertical velocity to ~zero within 0.3 s of the touchdown; the estimate
    stays on the ground plane, the filter healthy, no reset of any kind."""
    ekf, rows, t_td = _touchdown()
    assert t_td is not None and 1.5 < t_td < 2.5
    after = [(t, n) for t, n, _, _ in rows if t >= t_td]
    assert all(n.healthy for _, n in after)
    assert max(abs(float(n.pos_m[2])) for _, n in after) < 0.04
    vz = np.array([float(n.vel_m_s[2]) for t, n in after if t >= t_td + 0.3])
    # (measured: RMS 0.07, max 0.20 m/s with the flag left on; the flight core clears it once
    # the land detector suspects ground contact)
    assert rms(vz) < 0.1 and np.max(np.abs(vz)) < 0.3
    h = ekf.health()
    assert h.reset_count == 0 and h.position_resets == 0 and h.healthy


def test_touchdown_unexpected_recovers_by_position_reset_not_filter_reset() -> None:
    """Without the flag the IMU-driven prediction keeps descending until the fixes fail their
    gate; after two rejected fixes with small innovations the position/velocity reset puts the
    estimate back on the fixes: healthy throughout, no filter reset (it used to drift below the
    ground, turn unhealthy and reset after divergence_reject_time_s)."""
    ekf, rows, t_td = _touchdown(touchdown_expected=False)
    after = [(t, n) for t, n, _, _ in rows if t >= t_td]
    h = ekf.health()
    assert h.position_resets >= 1 and h.reset_count == 0
    assert all(n.healthy for _, n in after)
    assert min(float(n.pos_m[2]) for _, n in after) > -0.2
    assert max(abs(float(n.pos_m[2])) for t, n in after if t >= t_td + 1.0) < 0.04


def test_ground_contact_zero_velocity_update_and_disturbance_held() -> None:
    """Landed (set_ground_contact): the zero-velocity update holds v at ~0 and the specific-force
    disturbance update is skipped, so d does not learn the ground reaction (the pilot pushes
    the thrust well below hover on the ground)."""
    ekf, rows, t_td = _touchdown(duration=5.0, ground_contact_after_s=0.5)
    t_gc = t_td + 0.5
    on = [(t, n, d) for t, n, _, d in rows if t >= t_gc + 0.1]
    assert ekf.stats["zero_velocity"].accepted > 100
    assert max(float(np.linalg.norm(n.vel_m_s)) for _, n, _ in on) < 0.05
    d0 = on[0][2]
    assert max(float(np.linalg.norm(d - d0)) for _, _, d in on) < 1e-9
    assert all(n.healthy for _, n, _ in on) and ekf.health().on_ground
    assert ekf.health().reset_count == 0


def test_position_jump_still_ends_in_divergence_reset_not_position_reset() -> None:
    """The position/velocity reset only takes small innovations: a 5 m jump of the source is
    not followed (covered in detail by test_divergence_resets_and_reports_unhealthy)."""
    shift = np.array([0.0, 5.0, 0.0])

    def tamper(k, frame):
        if k >= 1000 and frame.position is not None:
            p = frame.position
            return dataclasses.replace(frame, position=PositionSample(p.t_us, p.pos_m + shift))
        return frame

    fl = fly("paper-nominal", 0, 6.5, tamper=tamper)
    h = fl.ekf.health()
    assert h.position_resets == 0 and h.reset_count == 1


# ---- IMU gaps (frames the loop could not take in time) ---------------------------------------------


def _fly_with_gaps(gaps: dict[int, int], duration: float = 8.0, seed: int = 2):
    """The PD pilot flies on truth; the EKF does not see the frames of each gap (start frame ->
    number of frames missed). Returns (cfg, ekf, per-frame (k, nav, truth) the EKF saw)."""
    cfg = load_config("paper-nominal")
    plant = Plant(cfg, seed)
    ekf = ErrorStateEkf(cfg)
    pilot = PdPilot(cfg, 0.3)
    frame = plant.initial_frame()
    u1 = cfg.vehicle.mass_kg * cfg.vehicle.gravity_m_s2
    seen = []
    skip_until = -1
    for k in range(int(round(duration * 1e6 / plant.frame_period_us))):
        tr = plant.truth()
        if k in gaps:
            skip_until = k + gaps[k]
        if k >= skip_until:
            seen.append((k, ekf.update(frame, u1), tr, ekf.covariance))
        Rt = quat_to_rotation(tr.quat_wxyz)
        omega, u1 = pilot.command(tr.t_us * 1e-6, tr.pos_m, tr.vel_m_s, Rt, tr.body_rates_rad_s)
        frame = plant.advance(omega)
    return cfg, ekf, seen


def test_imu_gaps_are_bridged_with_inflated_covariance_and_a_bounded_estimate() -> None:
    gaps = {750 + 250 * i: 15 + 5 * i for i in range(5)}  # 64 .. 144 ms gaps, one per second
    cfg, ekf, seen = _fly_with_gaps(gaps)
    _, _, ref = _fly_with_gaps({})
    assert ekf.imu_gaps == len(gaps) and ekf.imu_gap_resets == 0
    h = ekf.health()
    assert h.imu_gaps == len(gaps) and h.last_imu_gap_s == pytest.approx(0.144, abs=0.001)
    for start, n in gaps.items():
        after = next(i for i, s in enumerate(seen) if s[0] >= start + n)
        before = after - 1
        P0, P1 = seen[before][3], seen[after][3]
        # the velocity and attitude uncertainty after the gap covers what the held sample may miss
        assert np.trace(P1[3:6, 3:6]) > np.trace(P0[3:6, 3:6]) + 3 * (2.0 * n * 0.004) ** 2 * 0.9
        assert np.trace(P1[6:9, 6:9]) > np.trace(P0[6:9, 6:9])
    err = np.array([np.linalg.norm(nav.pos_m - tr.pos_m) for _, nav, tr, _ in seen])
    ref_err = np.array([np.linalg.norm(nav.pos_m - tr.pos_m) for _, nav, tr, _ in ref])
    assert err.max() < 0.1 and err.max() < 4 * ref_err.max()
    # consistent: the error stays within ~4 sigma of the reported uncertainty after every gap
    assert all(np.linalg.norm(nav.pos_m - tr.pos_m) <= 4 * nav.pos_std_m + 0.01 for _, nav, tr, _ in seen)
    assert all(nav.healthy for _, nav, _, _ in seen[300:])
    assert h.reset_count == 0


def test_imu_gap_too_long_to_bridge_reinitialises_from_the_next_fix() -> None:
    cfg, ekf, seen = _fly_with_gaps({1000: 203})  # 0.8 s without a frame; 1203 carries no fix
    assert ekf.imu_gap_resets == 1 and ekf.health().imu_gap_resets == 1
    i = next(i for i, s in enumerate(seen) if s[0] >= 1203)
    # unhealthy from the gap until the first position fix re-initialises position and velocity
    assert not seen[i][1].healthy
    fix = next(j for j in range(i, len(seen)) if seen[j][1].healthy)
    assert seen[fix][0] - 1203 <= 5  # position fixes come at 50 Hz
    assert np.linalg.norm(seen[fix][1].pos_m - seen[fix][2].pos_m) < 0.08
    later = [np.linalg.norm(nav.pos_m - tr.pos_m) for _, nav, tr, _ in seen[fix + 250:]]
    assert max(later) < 0.05 and all(nav.healthy for _, nav, _, _ in seen[fix + 250:])
