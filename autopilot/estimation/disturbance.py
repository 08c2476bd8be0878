"""The EKF's disturbance estimate: the specific-force pseudo-measurement of d.

d (m/s^2, world) is the disturbance acceleration of ``NavState.disturbance_accel_m_s2``, the
outer MPC's feed-forward. It is modelled as a *measurement*, not in the prediction: the
IMU-driven prediction already integrates the true acceleration, so d has no business there (it
would be counted twice, and a thrust-driven model would throw away the accelerometer). Instead,
every ``disturbance_update_every_n_imu`` IMU samples the mean accelerometer reading is compared
with the nominal thrust model f = e3 U1/m_nom + R^T d + ba
(:func:`~autopilot.estimation.jacobians.h_specific_force_from_R`), where U1 is the commanded
collective thrust passed through a first-order motor-lag model. This makes d exactly the
quantity NavState defines.

The update is *decoupled* ("consider" form): only the d block of the Jacobian is used
(:func:`~autopilot.estimation.jacobians.H_disturbance_from_R`) and the attitude and accel-bias
uncertainty is added to the noise, because the thrust model is wrong by design (b/m errors give
|d| ~ 13 m/s^2) and the full coupling let it drag the attitude by 0.5 rad and ba by 0.9 m/s^2 on
paper-disturbed. d is a random walk whose rate sets the estimate's bandwidth (~2 rad/s by
default): faster (>= 0.2 m/s^2/sqrt(s)) made the MPC + estimate loop oscillate, because d then
follows the multiplicative thrust error of the MPC's own commands. Below
``disturbance_min_thrust_fraction`` of hover thrust (on the ground, motors idle), while touching
the ground, and for a while after an IMU gap or late commands, the pseudo-measurement is skipped
and d is held (ground reaction and commands that did not fly are no disturbance); a run of gate
rejections re-initialises d from the measurement (``disturbance_resets``).

:class:`DisturbanceFusion` is one part of :class:`~autopilot.estimation.ekf.ErrorStateEkf` (a
mixin: the update goes through the core's ``_gated_update``).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.configuration.schema import Config
from autopilot.estimation import jacobians as J
from autopilot.estimation.thrust_gain import ThrustGainEstimator, ThrustGainSettings
from autopilot.frames import quat_to_rotation, skew
from autopilot.samples import SensorFrame

_E3 = np.array([0.0, 0.0, 1.0])


class DisturbanceFusion:
    """Thrust-lag model, specific-force accumulation and the decoupled d update (a part of
    :class:`~autopilot.estimation.ekf.ErrorStateEkf`)."""

    def _init_disturbance(self, config: Config) -> None:
        ec = config.estimator
        self.m_nom = config.vehicle.mass_kg
        self.u1_limit_n = 10.0 * config.vehicle.max_total_thrust_n
        n = ec.disturbance_update_every_n_imu
        self.R_sf = np.eye(3) * (self.sig_a**2 / n + ec.disturbance_meas_noise_m_s2**2)
        self._H_sf = np.zeros((3, J.N_ERR))
        self.thrust_gain_enabled = ec.thrust_gain_estimation
        self.thrust_gain = ThrustGainEstimator(ThrustGainSettings(
            initial_std=ec.thrust_gain_init_std, walk_per_sqrt_s=ec.thrust_gain_walk_per_sqrt_s,
            meas_noise_m_s2=ec.thrust_gain_meas_noise_m_s2))

    def _reset_disturbance(self) -> None:
        self.u1_filt: float | None = None
        self._sf_sum = np.zeros(3)
        self._u_sum = 0.0
        self._sf_n = 0
        self._sf_reject_run = 0
        self.disturbance_resets = 0
        self.thrust_gain.reset()
        self._thrust_gain_t_us: int | None = None

    def _clear_specific_force_window(self) -> None:
        """Drop the samples accumulated towards the next pseudo-measurement."""
        self._sf_sum[:] = 0.0
        self._u_sum = 0.0
        self._sf_n = 0

    def _thrust_lag(self, u1: float, dt: float) -> None:
        """The commanded collective thrust ``u1`` (N) through the first-order motor lag over
        ``dt`` s (implicit Euler: stable for any dt); invalid commands are ignored."""
        if not (u1 is not None and math.isfinite(u1) and abs(u1) <= self.u1_limit_n):
            return
        tau = self.cfg.thrust_lag_time_constant_s
        if self.u1_filt is None or tau <= 0.0:
            self.u1_filt = float(u1)
        else:
            self.u1_filt += dt / (tau + dt) * (float(u1) - self.u1_filt)

    def _accumulate_specific_force(self, frame: SensorFrame) -> None:
        """Add the frame's accelerometer sample; every ``disturbance_update_every_n_imu``
        samples, check the covariance and fuse the window's mean (unless d is held)."""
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
        self._clear_specific_force_window()
        self._check_covariance()
        if self._thrust_gain_t_us is not None:
            self.thrust_gain.predict((self.t_us - self._thrust_gain_t_us) * 1e-6)
        self._thrust_gain_t_us = self.t_us
        if self.ground_touch or u_mean < self.cfg.disturbance_min_thrust_fraction * self.m_nom * self.g:
            return  # the ground reaction is not a disturbance: d and the thrust gain are held
        if self.t_us < self._disturbance_hold_until_us:
            return  # commands late or held after a gap: the thrust model is not what flew
        if self.thrust_gain_enabled:
            # body-z specific force -> the thrust gain first (it never reads d: a cascade)
            ba_z_var = float(self.kf.P[14, 14])  # the accel bias's z variance (error state 12:15)
            self.thrust_gain.update(float(f_mean[2]) - float(self.ba[2]), u_mean / self.m_nom, ba_z_var)
        self._update_disturbance(f_mean, u_mean)

    @property
    def thrust_gain_estimate(self) -> float:
        """The thrust gain the disturbance is defined against (1.0 when not estimated)."""
        return self.thrust_gain.gain if self.thrust_gain_enabled else 1.0

    def _update_disturbance(self, f_mean: np.ndarray, u_mean: float) -> None:
        """The decoupled pseudo-measurement: mean specific force ``f_mean`` (m/s^2, body) at the
        mean lagged thrust ``u_mean`` (N)."""
        R = quat_to_rotation(self.q)
        thrust_accel = self.thrust_gain_estimate * u_mean / self.m_nom
        hx = J.h_specific_force_from_R(R, self.d, self.ba, thrust_accel)
        # Decoupled ("consider") update: attitude and accel bias are treated as known here and
        # their uncertainty is added to the noise, so the full Jacobian
        # (J.H_specific_force_from_R) is reduced to its disturbance block.
        H = J.H_disturbance_from_R(R, out=self._H_sf)
        P = self.kf.P
        S_th = skew(R.T @ self.d)  # the attitude block of the full Jacobian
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
            self.d = R @ (f_mean - self.ba) - thrust_accel * (R @ _E3)
            P = self.kf.P
            P[J.ID, :] = 0.0
            P[:, J.ID] = 0.0
            P[J.ID, J.ID] = self.R_sf * 2.0
            st.first_reject_us = None
