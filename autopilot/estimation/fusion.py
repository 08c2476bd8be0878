"""The EKF's sensor fusion: position fixes (with latency), zero-velocity updates on the ground,
the position/velocity reset after a touchdown, heading and barometer.

* Position fixes older than the state (``latency``) are compared with p - v * age
  (:func:`~autopilot.estimation.jacobians.h_position`). Heading innovations are wrapped to
  (-pi, pi]; the baro measures z + bb.
* Ground contact (``set_ground_contact``, from the land detector via the flight core): while the
  vehicle rests on the ground a zero-velocity pseudo-measurement (ZUPT, v = 0 with
  :data:`ZUPT_SIGMA_M_S`) is fused at every position fix. Nothing is reset on touchdown.
* Touchdown transient: the simulated touchdown stops the vehicle within one plant step and the
  accelerometer never sees the impact, so the IMU-driven prediction keeps the descent speed and
  the position fixes soon fail their gate (the estimate used to sink below the ground, turn
  unhealthy and reset after ``divergence_reject_time_s``). After
  :data:`POSITION_RESET_REJECTIONS` consecutive rejected fixes the filter does what PX4's EKF2
  does when its aiding is rejected: position reset to the latest fix, the velocity uncertainty
  re-opened (so the next fixes pull the velocity in), attitude, biases and d kept; it stays
  healthy (``position_resets``). Fixes that come back after the sensor timeout (dead
  reckoning) and fail their gate reset the same way at once.

:class:`SensorFusion` is one part of :class:`~autopilot.estimation.ekf.ErrorStateEkf` (a mixin:
each update goes through the core's ``_gated_update``).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from autopilot.configuration.schema import Config
from autopilot.estimation import jacobians as J
from autopilot.estimation.health import SensorStats
from autopilot.estimation.supervision import within
from autopilot.frames import quat_to_rotation, wrap_pi
from autopilot.samples import SensorFrame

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
#: Fixes used for the velocity of a position/velocity reset: those of the last 0.25 s (us).
_RESET_SLOPE_WINDOW_US = 0.25e6


class SensorFusion:
    """Position (+ ZUPT, position reset), heading and baro updates (a part of
    :class:`~autopilot.estimation.ekf.ErrorStateEkf`)."""

    def _init_fusion(self, config: Config) -> None:
        self.pos_limit_m = 1e6
        self.R_pos = np.eye(3) * self.sig_pos**2
        self.R_head = np.array([[self.sig_head**2]])
        self.R_baro = np.array([[self.sig_baro**2]])
        self.H_pos0 = J.H_position(0.0)
        self.H_baro = J.H_baro()
        self.H_vel = J.H_velocity()
        self.R_zupt = np.eye(3) * ZUPT_SIGMA_M_S**2

    def _reset_fusion(self) -> None:
        self.last_pos_meas: np.ndarray | None = None
        self._fix_history: deque = deque(maxlen=16)
        self.last_head_meas: float | None = None
        self.on_ground = False
        self.ground_touch = False
        self.touchdown_expected = False
        self.position_resets = 0
        self._pos_reject_run = 0

    def set_touchdown_expected(self, expected: bool) -> None:
        """Landing close to the ground: the vertical velocity may stop at any moment."""
        self.touchdown_expected = bool(expected)

    def set_ground_contact(self, resting: bool, touching: bool | None = None) -> None:
        """Ground contact from the land detector: ``resting`` (landed: ZUPT on, disturbance
        update off) or only ``touching`` (spool-up before lift-off: disturbance update off)."""
        self.on_ground = bool(resting)
        self.ground_touch = bool(resting if touching is None else (touching or resting))

    # ---- position ----------------------------------------------------------------------------

    def _update_position(self, frame: SensorFrame) -> None:
        st = self.stats["position"]
        z = frame.position.pos_m
        # the fixes come back after they stopped for the sensor timeout (not a run of rejections:
        # a jump of the source is held off, then ends in the divergence reset)
        lost = self.aligned and st.first_reject_us is None and not self._fresh("position")
        if not within(z, self.pos_limit_m):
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
        H = J.H_position(age) if age > 0.0 else self.H_pos0
        if self.on_ground:
            self._zero_velocity_update()  # first: the fix is compared with the corrected state
        # (age 0: a copy of p, not p - 0 v, which a non-finite v would turn into NaN)
        hx = J.h_position(self, age) if age > 0.0 else self.p.copy()
        if self._gated_update(st, z, H, hx, self.R_pos, self.cfg.position_gate_chi2):
            self._pos_reject_run = 0
            return
        # a run of rejections: small innovations count towards the reset; one large innovation
        # (a jump of the source) disables it for the rest of the run
        if lost and self.ever_converged:
            # back after dead reckoning: the drift is not a jump of the source, so reset onto the
            # fixes now (PX4's EKF2 resets on GNSS regain) rather than reject them until the
            # divergence reset
            self._reset_position_velocity(z + age * self.v, st)
            return
        small = float(np.linalg.norm(z - hx)) <= POSITION_RESET_MAX_INNOVATION_M
        self._pos_reject_run = self._pos_reject_run + 1 if small else -10**9
        if self.ever_converged and self._pos_reject_run >= POSITION_RESET_REJECTIONS:
            self._reset_position_velocity(z + age * self.v, st)

    def _zero_velocity_update(self) -> None:
        """ZUPT: the vehicle rests on the ground, v = 0 (world)."""
        self._gated_update(self.stats["zero_velocity"], np.zeros(3), self.H_vel, J.h_velocity(self),
                           self.R_zupt, ZUPT_GATE_CHI2)

    def _reset_position_velocity(self, pos_m: np.ndarray, st: SensorStats) -> None:
        """Position fixes keep failing their gate: jump to the latest fix and re-open the velocity
        uncertainty (cross-covariances of p and v dropped); everything else is kept. The velocity
        is the least-squares slope of the recent fixes (zero on the ground)."""
        self.position_resets += 1
        self._pos_reject_run = 0
        self.p = np.array(pos_m, dtype=float)
        hist = [h for h in self._fix_history if self.t_us - h[0] <= _RESET_SLOPE_WINDOW_US]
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
        P[J.IP, J.IP] = self.R_pos
        P[J.IV, J.IV] = np.eye(3) * POSITION_RESET_VEL_STD_M_S**2
        self.kf.x = np.zeros(J.N_ERR)
        st.last_accept_us = self.t_us
        st.first_reject_us = None

    # ---- heading and baro --------------------------------------------------------------------

    def _update_heading(self, frame: SensorFrame) -> None:
        st = self.stats["heading"]
        psi = frame.heading.psi_rad
        if not (psi is not None and math.isfinite(psi)):
            st.nonfinite += 1
            return
        self.last_head_meas = wrap_pi(float(psi))
        R = quat_to_rotation(self.q)
        hx = np.array([J.h_heading_from_R(R)])
        H = J.H_heading_from_R(R)
        self._gated_update(st, np.array([float(psi)]), H, hx, self.R_head,
                           self.cfg.heading_gate_chi2, residual=J.heading_residual)

    def _update_baro(self, frame: SensorFrame) -> None:
        st = self.stats["baro"]
        alt = frame.baro.alt_m
        if not (alt is not None and math.isfinite(alt) and abs(alt) <= self.pos_limit_m):
            st.nonfinite += 1
            return
        hx = np.array([J.h_baro(self)])
        self._gated_update(st, np.array([float(alt)]), self.H_baro, hx, self.R_baro,
                           self.cfg.baro_gate_chi2)
