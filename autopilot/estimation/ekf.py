"""Error-state EKF on filterpy: IMU-driven prediction, position / heading / baro updates and a
world-frame disturbance-acceleration estimate for the outer MPC.

Design
------
* Nominal state p, v, q (quaternion), bg, ba, d, bb; 19-element error state with the attitude
  error local to the body (see :mod:`autopilot.estimation.jacobians`). filterpy's
  ``ExtendedKalmanFilter`` holds the error state ``x`` (zero between updates) and the covariance
  ``P``: the prediction sets ``kf.F`` (analytic, :func:`transition_matrix`) and a constant
  ``kf.Q`` and applies filterpy's ``predict()`` equations in place on ``kf.x`` / ``kf.P`` (same
  products, same order; ``x_prior`` / ``P_prior`` are not refreshed); each measurement goes
  through ``kf.update(z, HJacobian, Hx, R, residual=...)`` (Joseph form inside filterpy), after
  which the error is injected into the nominal state and reset to zero (with the attitude reset
  Jacobian applied to P).
* Prediction on every IMU sample (strapdown mechanization). Process noise from the per-sample
  gyro/accel sigmas (integrated over one IMU period) and the bias / disturbance random walks.
* Updates at each sensor's own rate, each behind a chi-square gate (NIS > gate -> rejected and
  counted; test ratio = NIS / gate). Heading innovations are wrapped to (-pi, pi]. Position fixes
  older than the state (``latency``) are compared with p - v * age.
* Disturbance: modelled as a *measurement*, not in the prediction. The IMU-driven prediction
  already integrates the true acceleration, so d has no business there (it would be counted
  twice, and a thrust-driven model would throw away the accelerometer). Instead, every
  ``disturbance_update_every_n_imu`` IMU samples the mean accelerometer reading is compared with
  the nominal thrust model f = e3 U1/m_nom + R^T d + ba, where U1 is the commanded collective
  thrust passed through a first-order motor-lag model. This makes d exactly the quantity defined
  by ``NavState.disturbance_accel_m_s2``. The update is *decoupled* ("consider" form): only the
  d block of the Jacobian is used and the attitude and accel-bias uncertainty is added to the
  noise, because the thrust model is wrong by design (b/m errors give |d| ~ 13 m/s^2) and the
  full coupling let it drag the attitude by 0.5 rad and ba by 0.9 m/s^2 on paper-disturbed.
  d is a random walk whose rate sets the estimate's bandwidth (~2 rad/s by default): faster
  (>= 0.2 m/s^2/sqrt(s)) made the MPC + estimate loop oscillate, because d then follows the
  multiplicative thrust error of the MPC's own commands. Below
  ``disturbance_min_thrust_fraction`` of hover thrust (on the ground, motors idle) the
  pseudo-measurement is skipped (ground reaction would be taken for a disturbance); a run of
  gate rejections re-initialises d from the measurement (``disturbance_resets``).
* Ground contact (``set_ground_contact``, from the land detector via the flight core): while the
  vehicle rests on the ground a zero-velocity pseudo-measurement (ZUPT, v = 0 with
  ``ZUPT_SIGMA_M_S``) is fused at every position fix and the specific-force disturbance update is
  skipped (the ground reaction is not a disturbance; d is held). Nothing is reset on touchdown.
* Touchdown transient: the simulated touchdown stops the vehicle within one plant step and the
  accelerometer never sees the impact, so the IMU-driven prediction keeps the descent speed and
  the position fixes soon fail their gate (the estimate used to sink below the ground, turn
  unhealthy and reset after ``divergence_reject_time_s``). After ``POSITION_RESET_REJECTIONS``
  consecutive rejected fixes the filter does what PX4's EKF2 does when its aiding is rejected:
  position reset to the latest fix, the velocity uncertainty re-opened (so the next fixes pull
  the velocity in), attitude, biases and d kept; it stays healthy (``position_resets``).
* Numerical care: P symmetrised after every step, Joseph-form updates, Cholesky check at the
  pseudo-measurement rate, non-finite inputs refused (IMU: the last good sample is held), a reset
  path when the filter diverges (non-finite / non-SPD covariance, or a sensor whose fixes keep
  arriving but are all rejected for ``divergence_reject_time_s``), reported as unhealthy until
  the filter has converged again.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from autopilot.configuration.schema import Config
from autopilot.estimation import jacobians as J
from autopilot.estimation import kernels as _K
from autopilot.estimation.alignment import AlignmentResult, GroundAligner, air_start, tilt_from_specific_force
from autopilot.estimation.health import EkfHealth, SensorStats
from autopilot.frames import euler_to_quat, quat_to_euler, quat_to_rotation, wrap_pi
from autopilot.nav_state import NavState
from autopilot.samples import SensorFrame, TruthState

_E3 = np.array([0.0, 0.0, 1.0])

#: Touchdown expected (landing, close to the ground): extra vertical-acceleration process noise
#: (PSD, (m/s^2)^2/Hz), so that the position fixes pull the vertical velocity to zero within
#: ~0.1 s of a touchdown the accelerometer did not see (ArduPilot's EKF has the same flag).
TOUCHDOWN_VZ_ACCEL_PSD = 0.15
#: Zero-velocity update while on the ground: 1-sigma of the "v = 0" pseudo-measurement (m/s).
ZUPT_SIGMA_M_S = 0.03
#: ZUPT chi-square gate (3 dof): loose, a landed vehicle does not move; only a gross false
#: ground-contact flag is refused.
ZUPT_GATE_CHI2 = 1.0e3
#: Consecutive rejected position fixes (50 Hz: 40 ms) before the position/velocity reset.
POSITION_RESET_REJECTIONS = 2
#: ... only while every rejected innovation of the run is below this (m): the growing error of an
#: unseen velocity change (touchdown), not a jump of the position source (that one is held off
#: and, if it persists, ends in the divergence reset after ``divergence_reject_time_s``).
POSITION_RESET_MAX_INNOVATION_M = 0.5
#: Velocity 1-sigma (m/s) after a position/velocity reset.
POSITION_RESET_VEL_STD_M_S = 0.5
#: IMU gaps (frames the autopilot could not take in time, a stalled link): over a gap the held
#: sample is integrated, but the true motion may differ from it by about this much, so the
#: velocity and attitude covariances are inflated by (std * gap)^2 on top of the process noise.
GAP_ACCEL_STD_M_S2 = 2.0
GAP_GYRO_STD_RAD_S = 0.5
#: After a gap the disturbance pseudo-measurement is held this long: the commands the thrust
#: model assumes were not the ones the rotors got (late or held), so it would learn a fake wind.
GAP_DISTURBANCE_HOLD_S = 0.2
#: A gap longer than this cannot be bridged: position and velocity are re-initialised from the
#: next fixes and the estimate is unhealthy until then.
IMU_GAP_RESET_S = 0.5


def _finite_vec(v) -> bool:
    """All entries finite (cheap: the sum of finite floats is finite; inf - inf is nan)."""
    if v is None:
        return False
    if type(v) is np.ndarray and v.dtype.kind == "f":
        if v.size <= 4:
            return math.isfinite(sum(v.tolist()))
        return math.isfinite(float(v.sum()))
    try:
        return math.isfinite(float(np.sum(v)) if len(v) > 4 else sum(float(x) for x in v))
    except (TypeError, ValueError):
        return False


def _within(v, limit: float) -> bool:
    """``_finite_vec(v) and max|v_i| <= limit`` for a finite ``limit`` (far below 1e308).

    For a float 3-vector this is one comparison per entry (NaN compares false; with a finite
    limit every entry within it is finite and so is their sum)."""
    if type(v) is np.ndarray and v.shape == (3,) and v.dtype.kind == "f":
        a, b, c = v.tolist()
        return abs(a) <= limit and abs(b) <= limit and abs(c) <= limit
    return _finite_vec(v) and float(np.max(np.abs(v))) <= limit


class ErrorStateEkf:
    """The flight controller's state estimator (implements ``StateEstimator``).

    Args:
        config: the run's configuration (``estimator``, ``sensors``, nominal ``vehicle``).
        start: "ground" or "air"; default from ``config.estimator.start`` ("auto" -> air when
            the scenario starts with rotors spinning).
        known_pose: initial pose for an air start; default ``config.scenario.initial``.
    """

    def __init__(self, config: Config, start: str | None = None,
                 known_pose: AlignmentResult | None = None) -> None:
        ec = config.estimator
        self.cfg = ec
        self.g = config.vehicle.gravity_m_s2
        self.m_nom = config.vehicle.mass_kg
        self.imu_dt_nominal = 1.0 / config.sensors.imu.rate_hz
        start = start or ec.start
        if start == "auto":
            start = "air" if config.scenario.initial.rotors_spinning else "ground"
        self.start_mode = start
        if known_pose is None:
            ini = config.scenario.initial
            known_pose = air_start(ini.position_m, ini.euler_rad, ini.velocity_m_s)
        self.known_pose = known_pose

        s = config.sensors
        if ec.noise_source == "sensors":
            self.sig_g, self.sig_a = s.imu.gyro_noise_rad_s, s.imu.accel_noise_m_s2
            self.walk_bg, self.walk_ba = s.imu.gyro_bias_walk_rad_s_sqrt_s, s.imu.accel_bias_walk_m_s2_sqrt_s
            self.sig_pos, self.sig_head = s.position.noise_m, s.heading.noise_rad
            self.sig_baro, self.walk_bb = s.baro.noise_m, s.baro.bias_walk_m_sqrt_s
        else:
            self.sig_g, self.sig_a = ec.gyro_noise_rad_s, ec.accel_noise_m_s2
            self.walk_bg, self.walk_ba = ec.gyro_bias_walk_rad_s_sqrt_s, ec.accel_bias_walk_m_s2_sqrt_s
            self.sig_pos, self.sig_head = ec.position_noise_m, ec.heading_noise_rad
            self.sig_baro, self.walk_bb = ec.baro_noise_m, ec.baro_bias_walk_m_sqrt_s
        # floor the noise so that R and Q stay positive definite with ideal sensors
        self.sig_g, self.sig_a = max(self.sig_g, 1e-5), max(self.sig_a, 1e-4)
        self.sig_pos, self.sig_head = max(self.sig_pos, 1e-4), max(self.sig_head, 1e-5)
        self.sig_baro = max(self.sig_baro, 1e-4)

        # plausibility limits: beyond twice the sensor's full scale a sample is invalid
        self.gyro_limit = 2.0 * s.imu.gyro_range_rad_s
        self.accel_limit = 2.0 * s.imu.accel_range_m_s2
        self.pos_limit_m = 1e6
        self.u1_limit_n = 10.0 * config.vehicle.max_total_thrust_n
        self.R_pos = np.eye(3) * self.sig_pos**2
        self.R_head = np.array([[self.sig_head**2]])
        self.R_baro = np.array([[self.sig_baro**2]])
        n = ec.disturbance_update_every_n_imu
        self.R_sf = np.eye(3) * (self.sig_a**2 / n + ec.disturbance_meas_noise_m_s2**2)
        self.H_pos0 = J.H_position(0.0)
        self.H_baro = J.H_baro()
        self._H_sf = np.zeros((3, J.N_ERR))
        self._Q_cache: dict[float, np.ndarray] = {}
        self._Q_last_dt, self._Q_last = math.nan, None

        self.kf = ExtendedKalmanFilter(dim_x=J.N_ERR, dim_z=3)
        self.kf.x = np.zeros(J.N_ERR)  # 1-D error state: avoids (19,1)+(19,) broadcasting
        self.kf.B = 0.0
        self._F = np.eye(J.N_ERR)
        self._FP = np.empty((J.N_ERR, J.N_ERR))  # F P scratch of the in-place prediction
        # compiled fixed-size kernels (autopilot.estimation.kernels), compiled / loaded here,
        # never mid-flight; False -> the numpy/filterpy path (the reference the tests compare to)
        self._fast = _K.AVAILABLE
        self.kernel_load_s = _K.warm_up() if self._fast else 0.0
        n_err = J.N_ERR
        self._xt = np.empty(n_err)
        self._dx = np.empty(n_err)
        self._L = np.empty((n_err, n_err))
        self._IKH = np.empty((n_err, n_err))
        self._T = np.empty((n_err, n_err))
        self._ubuf = {m: (np.empty((n_err, m)), np.empty((m, m)), np.empty((m, m)), np.empty((n_err, m)))
                      for m in (1, 3)}
        self._tdvz = TOUCHDOWN_VZ_ACCEL_PSD
        self._g_f = float(self.g)  # the kernels' argument types are fixed at warm-up (no mid-flight JIT)
        self.reset_count = 0
        self.last_reset_reason = ""
        #: when a list, every gated measurement appends (sensor, t_us, nis, dof, accepted)
        self.innovation_log: list | None = None
        self.reset()

    # ---- public API ----------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the start: ground alignment again, or the known pose for an air start."""
        self.aligned = False
        self.aligner = GroundAligner(self.cfg.align_duration_s, self.g, self.sig_g,
                                     self.cfg.align_max_gyro_rad_s, self.cfg.align_max_accel_dev_m_s2)
        self.t_us = 0
        self.t_init_us = 0
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.bg = np.zeros(3)
        self.ba = np.zeros(3)
        self.d = np.zeros(3)
        self.bb = 0.0
        self.kf.x = np.zeros(J.N_ERR)
        self.kf.P = np.eye(J.N_ERR)
        self.ever_converged = False
        self.awaiting_reconvergence = False
        self.stats = {k: SensorStats(k) for k in ("position", "heading", "baro", "specific_force", "zero_velocity")}
        self.imu_nonfinite = 0
        self._imu_checked = None
        self.imu_gaps = 0
        self.imu_gap_resets = 0
        self.last_imu_gap_s = 0.0
        self._disturbance_hold_until_us = -1
        self._gap_reset_pending = False
        self._last_imu_dt_s = self.imu_dt_nominal
        self.imu_out_of_order = 0
        self.last_gyro = np.zeros(3)
        self.last_accel = np.array([0.0, 0.0, self.g])
        self.last_pos_meas: np.ndarray | None = None
        self._fix_history: deque = deque(maxlen=16)
        self.last_head_meas: float | None = None
        self.u1_filt: float | None = None
        self._sf_sum = np.zeros(3)
        self._u_sum = 0.0
        self._sf_n = 0
        self._sf_reject_run = 0
        self.disturbance_resets = 0
        self.on_ground = False
        self.ground_touch = False
        self.touchdown_expected = False
        self.position_resets = 0
        self._pos_reject_run = 0
        self._converged = False
        self._nav: NavState | None = None

    def update(self, frame: SensorFrame, collective_thrust_n: float,
               truth: TruthState | None = None) -> NavState:
        """Consume one sensor frame (predict to its IMU time, then apply its fixes)."""
        self._imu_checked = None  # validity of this frame's IMU sample, computed once
        if not self.aligned:
            if self.start_mode == "air":
                self._initialize(self.known_pose, frame.t_us)
            else:
                self.aligner.add(frame)
                if not self.aligner.done:
                    return self._provisional_nav(frame)
                self._initialize(self.aligner.result(), frame.t_us)
                self._remember_fixes(frame)
                self._thrust_lag(collective_thrust_n, 0.0)
                return self._make_nav(frame)
        else:
            self._predict(frame)
        self._thrust_lag(collective_thrust_n, self._last_imu_dt_s)
        if frame.position is not None:
            self._update_position(frame)
        if frame.heading is not None:
            self._update_heading(frame)
        if frame.baro is not None:
            self._update_baro(frame)
        self._accumulate_specific_force(frame)
        self._check_divergence()
        return self._make_nav(frame)

    def set_touchdown_expected(self, expected: bool) -> None:
        """Landing close to the ground: the vertical velocity may stop at any moment."""
        self.touchdown_expected = bool(expected)

    def set_ground_contact(self, resting: bool, touching: bool | None = None) -> None:
        """Ground contact from the land detector: ``resting`` (landed: ZUPT on, disturbance
        update off) or only ``touching`` (spool-up before lift-off: disturbance update off)."""
        self.on_ground = bool(resting)
        self.ground_touch = bool(resting if touching is None else (touching or resting))

    def health(self) -> EkfHealth:
        P = self.kf.P
        t = self.t_us
        return EkfHealth(
            t_us=t,
            aligned=self.aligned,
            converged=self._converged,
            healthy=self._healthy(),
            reset_count=self.reset_count,
            last_reset_reason=self.last_reset_reason,
            pos_std_m=math.sqrt(max(P[0, 0] + P[1, 1] + P[2, 2], 0.0)),
            vel_std_m_s=math.sqrt(max(P[3, 3] + P[4, 4] + P[5, 5], 0.0)),
            att_std_rad=math.sqrt(max(P[6, 6] + P[7, 7] + P[8, 8], 0.0)),
            disturbance_std_m_s2=math.sqrt(max(P[15, 15] + P[16, 16] + P[17, 17], 0.0)),
            position=self.stats["position"].snapshot(t),
            heading=self.stats["heading"].snapshot(t),
            baro=self.stats["baro"].snapshot(t),
            specific_force=self.stats["specific_force"].snapshot(t),
            imu_nonfinite=self.imu_nonfinite,
            imu_gaps=self.imu_gaps,
            imu_gap_resets=self.imu_gap_resets,
            last_imu_gap_s=self.last_imu_gap_s,
            imu_out_of_order=self.imu_out_of_order,
            disturbance_resets=self.disturbance_resets,
            position_resets=self.position_resets,
            on_ground=self.on_ground,
        )

    @property
    def covariance(self) -> np.ndarray:
        """The 19x19 error-state covariance (a copy)."""
        return self.kf.P.copy()

    def nominal(self) -> J.Nominal:
        return J.Nominal(self.p.copy(), self.v.copy(), self.q.copy(), self.bg.copy(),
                         self.ba.copy(), self.d.copy(), self.bb)

    # ---- initialisation and resets --------------------------------------------------------

    def _initial_covariance(self, gyro_bias_std: float | None) -> np.ndarray:
        c = self.cfg
        diag = np.empty(J.N_ERR)
        diag[J.IP] = c.init_pos_std_m**2
        diag[J.IV] = c.init_vel_std_m_s**2
        diag[6:8] = c.init_tilt_std_rad**2
        diag[8] = c.init_yaw_std_rad**2
        diag[J.IBG] = (gyro_bias_std if gyro_bias_std is not None else c.init_gyro_bias_std_rad_s) ** 2
        diag[J.IBA] = c.init_accel_bias_std_m_s2**2
        diag[J.ID] = c.init_disturbance_std_m_s2**2
        diag[J.IBB] = c.init_baro_bias_std_m**2
        return np.diag(diag)

    def _initialize(self, al: AlignmentResult, t_us: int) -> None:
        self.p = np.array(al.pos_m, dtype=float)
        self.v = np.array(al.vel_m_s, dtype=float)
        self.q = J.quat_normalize(np.array(al.quat_wxyz, dtype=float))
        self.bg = np.array(al.gyro_bias_rad_s, dtype=float)
        self.ba = np.array(al.accel_bias_m_s2, dtype=float)
        self.d = np.zeros(3)
        self.bb = 0.0
        self.kf.x = np.zeros(J.N_ERR)
        self.kf.P = self._initial_covariance(al.gyro_bias_std_rad_s)
        self.aligned = True
        self.t_us = t_us
        self.t_init_us = t_us
        for st in self.stats.values():
            st.reset_timing(t_us)
        self._sf_sum[:] = 0.0
        self._u_sum = 0.0
        self._sf_n = 0
        self._pos_reject_run = 0

    def _reset_filter(self, reason: str) -> None:
        """Divergence: restart from the latest fixes, keeping what is still finite."""
        self.reset_count += 1
        self.last_reset_reason = reason
        R_ok = _finite_vec(self.q) and abs(float(self.q @ self.q) - 1.0) < 1e-3
        if R_ok:
            phi, theta, psi = quat_to_euler(self.q)
        else:
            phi, theta = tilt_from_specific_force(self.last_accel)
            psi = 0.0
        if self.last_head_meas is not None:
            psi = self.last_head_meas
        if self.last_pos_meas is not None:
            p = self.last_pos_meas
        elif _finite_vec(self.p):
            p = self.p
        else:
            p = np.zeros(3)
        bg = self.bg if _finite_vec(self.bg) else np.zeros(3)
        ba = self.ba if _finite_vec(self.ba) else np.zeros(3)
        d = self.d.copy() if _finite_vec(self.d) else np.zeros(3)
        al = AlignmentResult(p, np.zeros(3), euler_to_quat(phi, theta, psi), bg, ba, "reset")
        t = self.t_us
        self._initialize(al, t)
        self.d = d  # keep the disturbance (b/m errors make it large; zero would drop the vehicle)
        # velocity is unknown after a reset
        self.kf.P[3:6, 3:6] = np.eye(3) * max(self.cfg.init_vel_std_m_s, 1.0) ** 2
        self.awaiting_reconvergence = True

    # ---- prediction ------------------------------------------------------------------------

    def _Q(self, dt: float) -> np.ndarray:
        if dt == self._Q_last_dt:  # the nominal IMU period, every sample: skip the rounding
            return self._Q_last
        key = round(dt, 7)
        Q = self._Q_cache.get(key)
        if Q is None:
            Q = np.zeros((J.N_ERR, J.N_ERR))
            sa2 = self.sig_a**2
            # velocity noise = accel noise * dt (world frame: isotropic so R S R^T = S)
            Q[J.IP, J.IP] = np.eye(3) * sa2 * dt**4 / 4.0
            Q[J.IP, J.IV] = Q[J.IV, J.IP] = np.eye(3) * sa2 * dt**3 / 2.0
            Q[J.IV, J.IV] = np.eye(3) * sa2 * dt**2
            Q[J.ITH, J.ITH] = np.eye(3) * (self.sig_g * dt) ** 2
            Q[J.IBG, J.IBG] = np.eye(3) * self.walk_bg**2 * dt
            Q[J.IBA, J.IBA] = np.eye(3) * self.walk_ba**2 * dt
            Q[J.ID, J.ID] = np.eye(3) * self.cfg.disturbance_walk_m_s2_sqrt_s**2 * dt
            Q[J.IBB, J.IBB] = self.walk_bb**2 * dt
            if len(self._Q_cache) < 64:
                self._Q_cache[key] = Q
        self._Q_last_dt, self._Q_last = dt, Q
        return Q

    def _predict(self, frame: SensorFrame) -> None:
        dt = (frame.t_us - self.t_us) * 1e-6
        if dt <= 0.0:
            self.imu_out_of_order += 1
            return
        imu = frame.imu
        gyro, accel = imu.gyro_rad_s, imu.accel_m_s2
        gyro_ok, accel_ok = self._imu_ok(imu)
        if not (gyro_ok and accel_ok):
            self.imu_nonfinite += 1
            gyro, accel = self.last_gyro, self.last_accel  # hold the last good sample
        else:
            gyro = self.last_gyro = np.array(gyro, dtype=float)
            accel = self.last_accel = np.array(accel, dtype=float)
        self.t_us = frame.t_us
        self._last_imu_dt_s = dt
        if dt > self.cfg.max_imu_gap_s:
            n = int(math.ceil(dt / self.imu_dt_nominal))
            for _ in range(n):
                self._predict_step(gyro, accel, dt / n)
            self._bridge_gap(dt)
        else:
            self._predict_step(gyro, accel, dt)

    def _bridge_gap(self, dt: float) -> None:
        """After integrating the held sample over a gap of ``dt`` seconds: say how much less is
        known (covariance inflated), stop learning the disturbance for a while, and re-initialise
        position and velocity from the next fixes if the gap is too long to bridge."""
        self.imu_gaps += 1
        self.last_imu_gap_s = dt
        P = self.kf.P
        P[J.IV, J.IV] += np.eye(3) * (GAP_ACCEL_STD_M_S2 * dt) ** 2
        P[J.IP, J.IP] += np.eye(3) * (0.5 * GAP_ACCEL_STD_M_S2 * dt * dt) ** 2
        P[J.ITH, J.ITH] += np.eye(3) * (GAP_GYRO_STD_RAD_S * dt) ** 2
        self._disturbance_hold_until_us = self.t_us + int(GAP_DISTURBANCE_HOLD_S * 1e6)
        self._sf_sum[:] = 0.0
        self._u_sum = 0.0
        self._sf_n = 0
        if dt > IMU_GAP_RESET_S:
            self.imu_gap_resets += 1
            self._gap_reset_pending = True
            self.last_reset_reason = f"IMU gap {dt:.2f} s"

    def note_late_commands(self) -> None:
        """The loop just skipped frames, so the rotors ran late or held commands rather than the
        ones the thrust model assumes: hold the disturbance estimate (no specific-force updates)
        for ``GAP_DISTURBANCE_HOLD_S`` from now, as after an IMU gap."""
        self._disturbance_hold_until_us = max(self._disturbance_hold_until_us,
                                              self.t_us + int(GAP_DISTURBANCE_HOLD_S * 1e6))

    def _imu_ok(self, imu) -> tuple[bool, bool]:
        """(gyro valid, accel valid) of ``imu`` (finite, within twice the full scale), once per
        ``update`` call."""
        c = self._imu_checked
        if c is not None and c[0] is imu:
            return c[1], c[2]
        g_ok = _within(imu.gyro_rad_s, self.gyro_limit)
        a_ok = _within(imu.accel_m_s2, self.accel_limit)
        self._imu_checked = (imu, g_ok, a_ok)
        return g_ok, a_ok

    def _predict_step(self, gyro: np.ndarray, accel: np.ndarray, dt: float) -> None:
        kf = self.kf
        P = kf.P
        if self._fast and type(P) is np.ndarray and P.shape == self._FP.shape and P.dtype == np.float64 \
                and P.flags.c_contiguous and type(kf.x) is np.ndarray and kf.x.shape == self._xt.shape \
                and kf.x.dtype == np.float64:
            # the same mechanization, transition matrix and filterpy predict() equations in one
            # compiled call, in place on p, v, q, kf.F, kf.x and kf.P (autopilot.estimation.kernels)
            kf.F = self._F
            Q = kf.Q = self._Q(dt)
            vz = self._tdvz * dt if (self.touchdown_expected and not self.on_ground) else 0.0
            _K.predict_step(self.p, self.v, self.q, self.bg, self.ba, gyro, accel, dt, self._g_f,
                            kf.x, P, Q, self._F, self._FP, self._xt, vz)
            return
        w = gyro - self.bg
        f = accel - self.ba
        R = quat_to_rotation(self.q)
        a = R @ f
        a[2] -= self.g
        self.p += self.v * dt + (0.5 * dt * dt) * a
        self.v += a * dt
        q = J.quat_multiply_fast(self.q, J.quat_exp(w * dt))
        self.q = q / math.sqrt(float(q @ q))
        kf = self.kf
        F = kf.F = J.transition_matrix(R, f, w, dt, out=self._F)
        Q = kf.Q = self._Q(dt)
        P = kf.P
        if type(P) is np.ndarray and P.shape == self._FP.shape and P.dtype == np.float64 and P.flags.c_contiguous:
            # filterpy's ExtendedKalmanFilter.predict() (x = F x + B u with B = 0, u = 0;
            # P = F P F^T + Q), the same products in the same order, in place on preallocated
            # buffers and without the x_prior / P_prior copies (nothing reads them).
            x = np.dot(F, kf.x)
            x += 0.0
            kf.x = x
            FP = np.dot(F, P, out=self._FP)
            np.dot(FP, F.T, out=P)
            P += Q
        else:
            kf.predict()
            P = kf.P
        if self.touchdown_expected and not self.on_ground:
            P[5, 5] += TOUCHDOWN_VZ_ACCEL_PSD * dt
        P += P.T
        P *= 0.5

    # ---- measurement updates ---------------------------------------------------------------

    def _gated_update(self, st: SensorStats, z: np.ndarray, H: np.ndarray, hx: np.ndarray,
                      R: np.ndarray, gate: float, residual=None) -> bool:
        """Chi-square gate, then filterpy's (Joseph-form) update and the error injection."""
        y = residual(z, hx) if residual is not None else z - hx
        kf = self.kf
        P = kf.P
        m = len(y)
        fast = (self._fast and m in self._ubuf and type(P) is np.ndarray and P.dtype == np.float64
                and P.flags.c_contiguous and P.shape == self._FP.shape and type(kf.x) is np.ndarray
                and kf.x.dtype == np.float64 and kf.x.shape == self._xt.shape)
        if fast:
            PHT, S, SI, Kb = self._ubuf[m]
            H = np.ascontiguousarray(H, dtype=np.float64)
            R = np.ascontiguousarray(R, dtype=np.float64)
            y = np.ascontiguousarray(y, dtype=np.float64)
            nis = float(_K.gate(P, H, R, y, PHT, S, SI))
        else:
            S = H @ P @ H.T + R
            try:
                nis = float(y @ np.linalg.solve(S, y))
            except np.linalg.LinAlgError:
                nis = math.inf
        st.nis = nis
        if self.innovation_log is not None:
            self.innovation_log.append((st.name, self.t_us, nis, len(y), nis <= (
                gate if self.ever_converged else gate * self.cfg.init_gate_scale)))
        if not self.ever_converged:
            gate = gate * self.cfg.init_gate_scale
        st.test_ratio = nis / gate
        if not (nis <= gate):
            st.rejected += 1
            if st.first_reject_us is None:
                st.first_reject_us = self.t_us
            return False
        if fast:
            # filterpy's update equations (K, x + K y, Joseph form) with the error injection and
            # the attitude reset, in one compiled call in place on kf.x / kf.P and the nominal
            # state; kf.S / kf.K / kf.y / x_post / P_post are not refreshed (nothing reads them)
            self.bb += _K.joseph_update_inject(P, kf.x, H, R, y, PHT, SI, self.p, self.v, self.q, self.bg,
                                               self.ba, self.d, Kb, self._IKH, self._T, self._dx)
        else:
            kf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: hx, R=R,
                      residual=residual if residual is not None else np.subtract)
            self._inject()
        st.accepted += 1
        st.last_accept_us = self.t_us
        st.first_reject_us = None
        return True

    def _inject(self) -> None:
        dx = self.kf.x
        self.p += dx[0:3]
        self.v += dx[3:6]
        dth = dx[6:9]
        q = J.quat_multiply_fast(self.q, J.quat_exp(dth))
        self.q = q / math.sqrt(float(q @ q))
        self.bg += dx[9:12]
        self.ba += dx[12:15]
        self.d += dx[15:18]
        self.bb += float(dx[18])
        # attitude reset Jacobian G = I - [dth/2]x: P <- G P G^T
        G = J.reset_jacobian_attitude(dth)
        P = self.kf.P
        P[6:9, :] = G @ P[6:9, :]
        P[:, 6:9] = P[:, 6:9] @ G.T
        P += P.T
        P *= 0.5
        self.kf.x = np.zeros(J.N_ERR)

    def _update_position(self, frame: SensorFrame) -> None:
        st = self.stats["position"]
        z = frame.position.pos_m
        if not _within(z, self.pos_limit_m):
            st.nonfinite += 1
            return
        z = np.asarray(z, dtype=float)
        self.last_pos_meas = z.copy()
        self._fix_history.append((frame.position.t_us, z))
        age = max(0.0, (self.t_us - frame.position.t_us) * 1e-6)
        if self._gap_reset_pending:
            self._gap_reset_pending = False
            self._fix_history.clear()  # fixes from before the gap give no velocity
            self._fix_history.append((frame.position.t_us, z))
            self._reset_position_velocity(z, st)
            return
        if age > 0.0:
            H = J.H_position(age)
            hx = self.p - age * self.v
        else:
            H = self.H_pos0
            hx = self.p.copy()
        if self.on_ground:
            self._zero_velocity_update()
            hx = self.p - age * self.v if age > 0.0 else self.p.copy()
        if self._gated_update(st, z, H, hx, self.R_pos, self.cfg.position_gate_chi2):
            self._pos_reject_run = 0
            return
        # a run of rejections: small innovations count towards the reset; one large innovation
        # (a jump of the source) disables it for the rest of the run
        small = float(np.linalg.norm(z - hx)) <= POSITION_RESET_MAX_INNOVATION_M
        self._pos_reject_run = self._pos_reject_run + 1 if small else -10**9
        if self.ever_converged and self._pos_reject_run >= POSITION_RESET_REJECTIONS:
            self._reset_position_velocity(z + age * self.v, st)

    def _zero_velocity_update(self) -> None:
        """ZUPT: the vehicle rests on the ground, v = 0 (world)."""
        H = np.zeros((3, J.N_ERR))
        H[:, J.IV] = np.eye(3)
        R = np.eye(3) * ZUPT_SIGMA_M_S**2
        self._gated_update(self.stats["zero_velocity"], np.zeros(3), H, self.v.copy(), R, ZUPT_GATE_CHI2)

    def _reset_position_velocity(self, pos_m: np.ndarray, st: SensorStats) -> None:
        """Position fixes keep failing their gate: jump to the latest fix and re-open the velocity
        uncertainty (cross-covariances of p and v dropped); everything else is kept."""
        self.position_resets += 1
        self._pos_reject_run = 0
        self.p = np.array(pos_m, dtype=float)
        hist = [h for h in self._fix_history if self.t_us - h[0] <= 0.25e6]
        if self.on_ground:
            self.v = np.zeros(3)
        elif len(hist) >= 5:  # least-squares slope of the recent fixes
            t = np.array([h[0] for h in hist]) * 1e-6
            zs = np.array([h[1] for h in hist])
            t = t - t.mean()
            self.v = (t @ (zs - zs.mean(axis=0))) / float(t @ t)
        P = self.kf.P
        P[0:6, :] = 0.0
        P[:, 0:6] = 0.0
        P[0:3, 0:3] = self.R_pos
        P[3:6, 3:6] = np.eye(3) * POSITION_RESET_VEL_STD_M_S**2
        self.kf.x = np.zeros(J.N_ERR)
        st.last_accept_us = self.t_us
        st.first_reject_us = None

    def _update_heading(self, frame: SensorFrame) -> None:
        st = self.stats["heading"]
        psi = frame.heading.psi_rad
        if not (psi is not None and math.isfinite(psi)):
            st.nonfinite += 1
            return
        self.last_head_meas = wrap_pi(float(psi))
        R = quat_to_rotation(self.q)
        hx = np.array([math.atan2(R[1, 0], R[0, 0])])
        H = J.H_heading_from_R(R)
        self._gated_update(st, np.array([float(psi)]), H, hx, self.R_head,
                           self.cfg.heading_gate_chi2, residual=J.heading_residual)

    def _update_baro(self, frame: SensorFrame) -> None:
        st = self.stats["baro"]
        alt = frame.baro.alt_m
        if not (alt is not None and math.isfinite(alt) and abs(alt) <= self.pos_limit_m):
            st.nonfinite += 1
            return
        hx = np.array([self.p[2] + self.bb])
        self._gated_update(st, np.array([float(alt)]), self.H_baro, hx, self.R_baro,
                           self.cfg.baro_gate_chi2)

    def _thrust_lag(self, u1: float, dt: float) -> None:
        if not (u1 is not None and math.isfinite(u1) and abs(u1) <= self.u1_limit_n):
            return
        tau = self.cfg.thrust_lag_time_constant_s
        if self.u1_filt is None or tau <= 0.0:
            self.u1_filt = float(u1)
        else:
            self.u1_filt += dt / (tau + dt) * (float(u1) - self.u1_filt)

    def _accumulate_specific_force(self, frame: SensorFrame) -> None:
        accel = frame.imu.accel_m_s2
        if self.u1_filt is None or not self._imu_ok(frame.imu)[1]:
            return
        self._sf_sum += accel
        self._u_sum += self.u1_filt
        self._sf_n += 1
        if self._sf_n < self.cfg.disturbance_update_every_n_imu:
            return
        f_mean = self._sf_sum / self._sf_n
        u_mean = self._u_sum / self._sf_n
        self._sf_sum[:] = 0.0
        self._u_sum = 0.0
        self._sf_n = 0
        self._check_covariance()
        if self.ground_touch or u_mean < self.cfg.disturbance_min_thrust_fraction * self.m_nom * self.g:
            return  # the ground reaction is not a disturbance: d is held
        if self.t_us < self._disturbance_hold_until_us:
            return  # commands late or held after a gap: the thrust model is not what flew
        R = quat_to_rotation(self.q)
        Rt_d = R.T @ self.d
        hx = (u_mean / self.m_nom) * _E3 + Rt_d + self.ba
        # Decoupled ("consider") update: attitude and accel bias are treated as known here and
        # their uncertainty is added to the noise, so the full Jacobian
        # (J.H_specific_force_from_R) is reduced to its disturbance block. The thrust model is
        # wrong by design (that is what d absorbs), and letting it correct the attitude and the
        # accel bias corrupted both when |d| is large (b/m errors: |d| ~ 13 m/s^2).
        H = self._H_sf
        H[:, 15:18] = R.T
        P = self.kf.P
        S_th = J.skew(Rt_d)
        R_eff = self.R_sf + P[12:15, 12:15] + S_th @ P[6:9, 6:9] @ S_th.T
        st = self.stats["specific_force"]
        if self._gated_update(st, f_mean, H, hx, R_eff, self.cfg.disturbance_gate_chi2):
            self._sf_reject_run = 0
            return
        # The random-walk model could not follow a step of the disturbance (thrust-model error
        # at take-off, a gust onset): after a few consecutive rejections re-initialise d from the
        # measurement (ba and attitude untouched) instead of staying stuck.
        self._sf_reject_run += 1
        if self._sf_reject_run >= self.cfg.disturbance_reset_after_rejections:
            self._sf_reject_run = 0
            self.disturbance_resets += 1
            self.d = R @ (f_mean - self.ba) - (u_mean / self.m_nom) * (R @ _E3)
            P = self.kf.P
            P[15:18, :] = 0.0
            P[:, 15:18] = 0.0
            P[15:18, 15:18] = self.R_sf * 2.0
            st.first_reject_us = None

    # ---- health ------------------------------------------------------------------------------

    def _check_covariance(self) -> None:
        P = self.kf.P
        if (self._fast and type(P) is np.ndarray and P.dtype == np.float64 and P.shape == self._L.shape
                and P.flags.c_contiguous):
            # the same Cholesky factorisation in a compiled loop (no LAPACK call, no factor copy)
            if not _K.spd_check(P, self._L):
                self._reset_filter("covariance not positive definite")
            return
        try:
            np.linalg.cholesky(P)
        except np.linalg.LinAlgError:
            self._reset_filter("covariance not positive definite")

    def _check_divergence(self) -> None:
        P = self.kf.P
        if self._fast and type(P) is np.ndarray and P.dtype == np.float64 and P.ndim == 2 and P.flags.c_contiguous:
            finite = (math.isfinite(sum(self.p.tolist()) + sum(self.v.tolist()) + sum(self.q.tolist())
                                    + sum(self.d.tolist())) and math.isfinite(_K.matrix_sum(P)))
            if not finite:  # the exact per-vector test (a sum of finite sums can overflow)
                finite = (_finite_vec(self.p) and _finite_vec(self.v) and _finite_vec(self.q)
                          and _finite_vec(P) and _finite_vec(self.d))
        else:
            finite = (_finite_vec(self.p) and _finite_vec(self.v) and _finite_vec(self.q)
                      and _finite_vec(P) and _finite_vec(self.d))
        if not finite:
            self._reset_filter("non-finite state or covariance")
            return
        limit_us = self.cfg.divergence_reject_time_s * 1e6
        for name in ("position", "heading"):
            st = self.stats[name]
            if st.first_reject_us is not None and self.t_us - st.first_reject_us > limit_us:
                self._reset_filter(f"{name} fixes rejected for {self.cfg.divergence_reject_time_s:g} s")
                return

    def _stds(self) -> tuple[float, float, float]:
        P = self.kf.P
        return (math.sqrt(max(P[0, 0] + P[1, 1] + P[2, 2], 0.0)),
                math.sqrt(max(P[3, 3] + P[4, 4] + P[5, 5], 0.0)),
                math.sqrt(max(P[6, 6] + P[7, 7] + P[8, 8], 0.0)))

    def _fresh(self, name: str) -> bool:
        st = self.stats[name]
        return (st.last_accept_us is not None
                and self.t_us - st.last_accept_us <= self.cfg.sensor_timeout_s * 1e6)

    def _update_converged(self, stds: tuple[float, float, float]) -> None:
        c = self.cfg
        ps, vs, ats = stds
        self._converged = (
            self.aligned
            and (self.t_us - self.t_init_us) >= c.converged_min_time_s * 1e6
            and ps <= c.converged_pos_std_m and vs <= c.converged_vel_std_m_s
            and ats <= c.converged_att_std_rad
        )
        if self._converged:
            self.ever_converged = True
            self.awaiting_reconvergence = False

    def _healthy(self, stds: tuple[float, float, float] | None = None) -> bool:
        stds = stds or self._stds()
        return (self.aligned and not self.awaiting_reconvergence and not self._gap_reset_pending
                and self._fresh("position") and self._fresh("heading")
                and stds[0] <= self.cfg.max_pos_std_m and math.isfinite(stds[0]))

    # ---- outputs -------------------------------------------------------------------------------

    def _remember_fixes(self, frame: SensorFrame) -> None:
        if (frame.position is not None and _finite_vec(frame.position.pos_m)
                and float(np.max(np.abs(frame.position.pos_m))) <= self.pos_limit_m):
            self.last_pos_meas = np.array(frame.position.pos_m, dtype=float)
        if frame.heading is not None and math.isfinite(frame.heading.psi_rad):
            self.last_head_meas = float(frame.heading.psi_rad)
        if (_finite_vec(frame.imu.accel_m_s2) and _finite_vec(frame.imu.gyro_rad_s)
                and float(np.max(np.abs(frame.imu.gyro_rad_s))) <= self.gyro_limit
                and float(np.max(np.abs(frame.imu.accel_m_s2))) <= self.accel_limit):
            self.last_gyro = np.array(frame.imu.gyro_rad_s, dtype=float)
            self.last_accel = np.array(frame.imu.accel_m_s2, dtype=float)

    def _provisional_nav(self, frame: SensorFrame) -> NavState:
        """During ground alignment: mean position so far, level attitude, not converged."""
        self.t_us = frame.t_us
        f = self.aligner.accel_sum / max(self.aligner.n_imu, 1)
        phi, theta = tilt_from_specific_force(f) if self.aligner.n_imu else (0.0, 0.0)
        cs = self.aligner.head_cs
        psi = math.atan2(cs[1], cs[0]) if self.aligner.n_head else 0.0
        return NavState(
            t_us=frame.t_us, pos_m=self.aligner.provisional_position(), vel_m_s=np.zeros(3),
            euler_rad=np.array([phi, theta, psi]), quat_wxyz=euler_to_quat(phi, theta, psi),
            body_rates_rad_s=np.zeros(3), disturbance_accel_m_s2=np.zeros(3),
            pos_std_m=math.inf, vel_std_m_s=math.inf, converged=False, healthy=False,
        )

    def _make_nav(self, frame: SensorFrame) -> NavState:
        stds = self._stds()
        self._update_converged(stds)
        ps, vs, _ = stds
        gyro = frame.imu.gyro_rad_s
        if not self._imu_ok(frame.imu)[0]:
            gyro = self.last_gyro
        d = self.d
        d0, d1, d2 = d.tolist()
        dn = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        lim = self.cfg.disturbance_limit_m_s2
        d_out = d * (lim / dn) if dn > lim else d.copy()
        self._nav = NavState(
            t_us=self.t_us,
            pos_m=self.p.copy(),
            vel_m_s=self.v.copy(),
            euler_rad=quat_to_euler(self.q),
            quat_wxyz=self.q.copy(),
            body_rates_rad_s=gyro - self.bg,
            disturbance_accel_m_s2=d_out,
            pos_std_m=ps,
            vel_std_m_s=vs,
            converged=self._converged,
            healthy=self._healthy(stds),
        )
        return self._nav


def make_estimator(config: Config, kind: str | None = None):
    """Estimator factory: ``kind`` (default ``config.estimator.kind``) "ekf" ->
    :class:`ErrorStateEkf`; "truth" -> the truth pass-through of ``autopilot.control``."""
    kind = kind or config.estimator.kind
    if kind == "ekf":
        return ErrorStateEkf(config)
    if kind == "truth":
        from autopilot.control.truth_estimator import TruthEstimator

        return TruthEstimator(config)
    raise ValueError(f"unknown estimator kind {kind!r}; choose 'ekf' or 'truth'")
