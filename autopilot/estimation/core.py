"""The EKF's core: nominal state and filterpy filter, IMU prediction, gated update, injection.

The nominal state p, v, q, bg, ba, d, bb lives in attributes of the filter object (world ENU,
body FLU, quaternion (w, x, y, z) body -> world; see :mod:`autopilot.estimation.jacobians`), so
the filter is a :class:`~autopilot.estimation.jacobians.NominalLike` and passes itself to the
jacobians functions (they read these arrays and return new ones, never write them). filterpy's
``ExtendedKalmanFilter`` holds the 19-element error state ``x`` (zero between updates) and its
covariance ``P``:

* prediction (every IMU sample): the nominal state moves by
  :func:`~autopilot.estimation.jacobians.propagate_step`, ``kf.F`` is the analytic
  :func:`~autopilot.estimation.jacobians.transition_matrix`, ``kf.Q`` the process noise of the
  per-sample gyro/accel sigmas (integrated over one IMU period) and of the bias / disturbance
  random walks, and filterpy's ``predict()`` equations run in place on ``kf.x`` / ``kf.P`` (same
  products, same order; ``x_prior`` / ``P_prior`` are not refreshed), then P is symmetrised;
* update: ``kf.update(z, HJacobian, Hx, R, residual=...)`` (Joseph form inside filterpy) behind
  the chi-square gate of :mod:`autopilot.estimation.supervision`, then the error is injected
  into the nominal state (:func:`~autopilot.estimation.jacobians.inject`) and reset to zero with
  the attitude reset Jacobian applied to P
  (:func:`~autopilot.estimation.jacobians.reset_covariance`).

With numba the same steps run in the compiled kernels of :mod:`autopilot.estimation.kernels`
(``_fast``), which ``tests/unit/test_ekf_kernels.py`` checks against this reference path and
the reference path against the jacobians functions above, which ``test_ekf_jacobians.py``
checks against finite differences.

:class:`FilterCore` is one part of :class:`~autopilot.estimation.ekf.ErrorStateEkf` (a mixin:
it reads the configuration and the bookkeeping the other parts keep on the same object).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from autopilot.configuration.schema import Config
from autopilot.estimation import jacobians as J
from autopilot.estimation import kernels as _K
from autopilot.estimation.alignment import AlignmentResult
from autopilot.estimation.health import SensorStats
from autopilot.frames import quat_normalize
from autopilot.samples import SensorFrame

#: Touchdown expected (landing, close to the ground): extra vertical-acceleration process noise
#: (PSD, (m/s^2)^2/Hz), so that the position fixes pull the vertical velocity to zero within
#: ~0.1 s of a touchdown the accelerometer did not see (ArduPilot's EKF has the same flag).
TOUCHDOWN_VZ_ACCEL_PSD = 0.15


class FilterCore:
    """Nominal state, filterpy filter, prediction, gated update and injection (a part of
    :class:`~autopilot.estimation.ekf.ErrorStateEkf`)."""

    def _init_core(self, config: Config) -> None:
        """Noise model, filterpy filter and the kernels' buffers (once, at construction)."""
        ec = config.estimator
        s = config.sensors
        self.g = config.vehicle.gravity_m_s2
        self.imu_dt_nominal = 1.0 / s.imu.rate_hz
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

    # ---- nominal state ---------------------------------------------------------------------

    def _reset_core(self) -> None:
        """Nominal state at the origin, level; P = I (before alignment)."""
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.bg = np.zeros(3)
        self.ba = np.zeros(3)
        self.d = np.zeros(3)
        self.bb = 0.0
        self.kf.x = np.zeros(J.N_ERR)
        self.kf.P = np.eye(J.N_ERR)

    def _set_nominal(self, al: AlignmentResult) -> None:
        """Start the nominal state and the covariance at an alignment result (d, bb zero)."""
        self.p = np.array(al.pos_m, dtype=float)
        self.v = np.array(al.vel_m_s, dtype=float)
        self.q = quat_normalize(np.array(al.quat_wxyz, dtype=float), canonical=True)
        self.bg = np.array(al.gyro_bias_rad_s, dtype=float)
        self.ba = np.array(al.accel_bias_m_s2, dtype=float)
        self.d = np.zeros(3)
        self.bb = 0.0
        self.kf.x = np.zeros(J.N_ERR)
        self.kf.P = self._initial_covariance(al.gyro_bias_std_rad_s)

    def nominal(self) -> J.Nominal:
        """A copy of the nominal state."""
        return J.Nominal(self.p.copy(), self.v.copy(), self.q.copy(), self.bg.copy(),
                         self.ba.copy(), self.d.copy(), self.bb)

    @property
    def covariance(self) -> np.ndarray:
        """The 19x19 error-state covariance (a copy)."""
        return self.kf.P.copy()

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
        """Predict to the frame's IMU time: an invalid sample is replaced by the last good one (by
        the neutral sample once the IMU has failed), a
        gap longer than ``max_imu_gap_s`` is integrated in nominal steps and then bridged
        (:meth:`~autopilot.estimation.supervision.Supervision._bridge_gap`)."""
        dt = (frame.t_us - self.t_us) * 1e-6
        if dt <= 0.0:
            self.imu_out_of_order += 1
            return
        imu = frame.imu
        gyro, accel = imu.gyro_rad_s, imu.accel_m_s2
        gyro_ok, accel_ok = self._imu_ok(imu)
        if not (gyro_ok and accel_ok):
            if not self._imu_held_sample:  # held while requalifying is not an invalid input
                self.imu_nonfinite += 1
            if self.imu_failed:
                gyro, accel = self._imu_substitute()  # no live IMU: fly on the neutral sample
            else:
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
        if self.imu_failed:
            self._inflate_imu_failed(dt)

    def _predict_step(self, gyro: np.ndarray, accel: np.ndarray, dt: float) -> None:
        """One IMU step of ``dt`` s: nominal state, F, Q, filterpy's predict() equations, the
        touchdown noise, symmetrisation."""
        kf = self.kf
        P = kf.P
        # the kernels take C-contiguous float64 P and float64 x of the warm-up shapes only (another
        # layout would be a JIT compile mid-flight); the test is written out: it runs every sample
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
        step = J.propagate_step(self, gyro, accel, dt, self.g)
        self.p, self.v, self.q = step.x.p, step.x.v, step.x.q
        F = kf.F = J.transition_matrix(step.R, step.f_body, step.w_body, dt, out=self._F)
        Q = kf.Q = self._Q(dt)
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

    # ---- measurement update ----------------------------------------------------------------

    def _gated_update(self, st: SensorStats, z: np.ndarray, H: np.ndarray, hx: np.ndarray,
                      R: np.ndarray, gate: float, residual=None) -> bool:
        """Chi-square gate (NIS of the innovation ``z - hx`` or ``residual(z, hx)`` against
        ``gate``), then filterpy's (Joseph-form) update and the error injection. True if fused."""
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
        if not self._gate_passed(st, nis, m, gate):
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
        st.accepted += 1  # (the supervision's statistics, written out: every update passes here)
        st.last_accept_us = self.t_us
        st.first_reject_us = None
        return True

    def _inject(self) -> None:
        """x (+) kf.x into the nominal state, the attitude reset of P, error state back to 0."""
        dx = self.kf.x
        (self.p, self.v, self.q, self.bg, self.ba, self.d,
         self.bb) = J.inject(self, dx)
        J.reset_covariance(self.kf.P, dx[J.ITH])
        self.kf.x = np.zeros(J.N_ERR)
