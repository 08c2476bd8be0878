"""Error-state EKF on filterpy: IMU-driven prediction, position / heading / baro updates and a
world-frame disturbance-acceleration estimate for the outer MPC.

Design
------
* Nominal state p, v, q (quaternion), bg, ba, d, bb; 19-element error state with the attitude
  error local to the body (:mod:`autopilot.estimation.jacobians`). filterpy's
  ``ExtendedKalmanFilter`` holds the error state and its covariance; prediction on every IMU
  sample (strapdown mechanization), updates at each sensor's own rate, each behind a chi-square
  gate, then error injection and reset (:mod:`autopilot.estimation.core`).
* Position (with latency), heading, baro, and on the ground a zero-velocity update; the
  position/velocity reset of a touchdown the accelerometer did not see
  (:mod:`autopilot.estimation.fusion`).
* Thrust gain and disturbance d: the mean specific force's body-z part feeds a scalar filter of
  the thrust gain (:mod:`autopilot.estimation.thrust_gain`), then a decoupled pseudo-measurement
  of d against the gain's thrust model; neither is part of the prediction
  (:mod:`autopilot.estimation.disturbance`).
* Gating statistics, input plausibility, IMU-gap bridging, divergence checks and resets,
  convergence and health (:mod:`autopilot.estimation.supervision`).
* Start: ground alignment at rest or an air start at a known pose
  (:mod:`autopilot.estimation.alignment`).

:class:`ErrorStateEkf` puts these parts together (each part is a mixin class holding its own
methods and constants; they share the filter's state on the one object) and produces the
:class:`~autopilot.estimator_interface.NavState` of every frame. The constants of the parts are importable
from here as well.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.configuration.schema import Config
from autopilot.estimation.alignment import AlignmentResult, GroundAligner, air_start, tilt_from_specific_force
from autopilot.estimation.core import TOUCHDOWN_VZ_ACCEL_PSD, FilterCore
from autopilot.estimation.disturbance import DisturbanceFusion
from autopilot.estimation.fusion import (
    POSITION_RESET_MAX_INNOVATION_M,
    POSITION_RESET_REJECTIONS,
    POSITION_RESET_VEL_STD_M_S,
    ZUPT_GATE_CHI2,
    ZUPT_SIGMA_M_S,
    SensorFusion,
)
from autopilot.estimation.supervision import (
    GAP_ACCEL_STD_M_S2,
    GAP_DISTURBANCE_HOLD_S,
    GAP_GYRO_STD_RAD_S,
    IMU_GAP_RESET_S,
    Supervision,
    finite_vec,
)
from autopilot.frames import euler_to_quat, quat_to_euler
from autopilot.estimator_interface import ImuGapCounts, NavState
from autopilot.samples import SensorFrame, TruthState

__all__ = [
    "GAP_ACCEL_STD_M_S2", "GAP_DISTURBANCE_HOLD_S", "GAP_GYRO_STD_RAD_S", "IMU_GAP_RESET_S",
    "POSITION_RESET_MAX_INNOVATION_M", "POSITION_RESET_REJECTIONS", "POSITION_RESET_VEL_STD_M_S",
    "TOUCHDOWN_VZ_ACCEL_PSD", "ZUPT_GATE_CHI2", "ZUPT_SIGMA_M_S", "ErrorStateEkf", "make_estimator",
]


class ErrorStateEkf(Supervision, DisturbanceFusion, SensorFusion, FilterCore):
    """The flight controller's state estimator (implements ``StateEstimator``: ``update`` and
    ``reset`` here, the flight core's hints in the mixins -- ``set_ground_contact`` and
    ``set_touchdown_expected`` in :class:`SensorFusion`, ``note_late_commands`` and ``aiding``
    in :class:`Supervision`).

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
        start = start or ec.start
        if start == "auto":
            start = "air" if config.scenario.initial.rotors_spinning else "ground"
        self.start_mode = start
        if known_pose is None:
            ini = config.scenario.initial
            known_pose = air_start(ini.position_m, ini.euler_rad, ini.velocity_m_s)
        self.known_pose = known_pose
        self._init_core(config)
        self._init_fusion(config)
        self._init_disturbance(config)
        self._init_supervision(config)
        self.reset()

    # ---- public API ----------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the start: ground alignment again, or the known pose for an air start."""
        self.aligned = False
        self.aligner = GroundAligner(self.cfg.align_duration_s, self.g, self.sig_g,
                                     self.cfg.align_max_gyro_rad_s, self.cfg.align_max_accel_dev_m_s2)
        self.t_us = 0
        self.t_init_us = 0
        self._reset_core()
        self._reset_supervision()
        self._reset_fusion()
        self._reset_disturbance()
        self.last_gyro = np.zeros(3)
        self.last_accel = np.array([0.0, 0.0, self.g])
        self._nav: NavState | None = None

    def update(self, frame: SensorFrame, collective_thrust_n: float,
               truth: TruthState | None = None) -> NavState:
        """Consume one sensor frame (predict to its IMU time, then apply its fixes); the
        commanded collective thrust (N) feeds the disturbance estimate. ``truth`` is unused."""
        self._imu_checked = None
        self._screen_imu(frame)  # validity of this frame's IMU sample (input checks), once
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

    def imu_gap_counts(self) -> ImuGapCounts:
        """The IMU gaps bridged and the re-initialisations after too long a gap (Supervision)."""
        return ImuGapCounts(self.imu_gaps, self.imu_gap_resets, self.last_imu_gap_s)

    # ---- initialisation --------------------------------------------------------------------

    def _initialize(self, al: AlignmentResult, t_us: int) -> None:
        """Start (or restart) the filter at ``al`` at time ``t_us``."""
        self._set_nominal(al)
        self.aligned = True
        self.t_us = t_us
        self.t_init_us = t_us
        for st in self.stats.values():
            st.reset_timing(t_us)
        self._clear_specific_force_window()
        self._pos_reject_run = 0

    # ---- outputs -------------------------------------------------------------------------------

    def _remember_fixes(self, frame: SensorFrame) -> None:
        if (frame.position is not None and finite_vec(frame.position.pos_m)
                and float(np.max(np.abs(frame.position.pos_m))) <= self.pos_limit_m):
            self.last_pos_meas = np.array(frame.position.pos_m, dtype=float)
        if frame.heading is not None and math.isfinite(frame.heading.psi_rad):
            self.last_head_meas = float(frame.heading.psi_rad)
        if (finite_vec(frame.imu.accel_m_s2) and finite_vec(frame.imu.gyro_rad_s)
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
        if self.imu_failed:
            gyro = self.bg  # no rate measurement: report none rather than a held one
        elif not self._imu_ok(frame.imu)[0]:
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
            thrust_gain=self.thrust_gain_estimate,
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
