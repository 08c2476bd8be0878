"""Supervision of the EKF: gating statistics, input plausibility, IMU-gap bridging, divergence
checks and resets, convergence and health.

* Gating: every measurement passes a chi-square gate (NIS > gate -> rejected and counted in its
  :class:`~autopilot.estimation.health.SensorStats`; test ratio = NIS / gate; the gate is
  ``init_gate_scale`` times wider until the filter has first converged). ``innovation_log``
  (a list, when set) records every gated measurement.
* Inputs: non-finite samples and samples beyond twice the sensor's full scale are refused (the
  IMU's last good sample is held). IMU input checks (:meth:`Supervision._screen_imu`, every
  frame): a sample that is exactly zero on all six axes (a dead sensor), exactly the previous
  sample repeated (a stuck sensor; only with a noisy sensor configured, an ideal one may repeat
  at rest), or that jumps from the last good sample by more than the airframe can turn or
  accelerate in the time between them (:data:`IMU_GYRO_JUMP_RAD_S2`,
  :data:`IMU_ACCEL_JUMP_M_S3`: garbage) is refused like a non-finite one. A leaky count of
  refused samples (+1 bad, -1 per :data:`IMU_GOOD_TO_FORGIVE` good ones) reaching :data:`IMU_FAIL_SAMPLES` declares the IMU failed
  (20 ms at 250 Hz for a dead or stuck IMU, a few more samples for garbage): latched until
  :meth:`reset` (a reboot or a calibration), since attitude is lost. While failed the
  prediction runs on a neutral sample (no rotation after the gyro bias, no acceleration) with
  inflated velocity and attitude noise, so that position and baro fixes carry the velocity
  and altitude for a landing, and the reported body rates are zero.
* IMU gaps (frames the autopilot could not take in time, a stalled link): the held sample is
  integrated over the gap, the velocity and attitude covariances are inflated by
  (std * gap)^2 on top of the process noise, the disturbance pseudo-measurement is held for
  :data:`GAP_DISTURBANCE_HOLD_S`, and a gap longer than :data:`IMU_GAP_RESET_S` re-initialises
  position and velocity from the next fix (unhealthy until then).
* Numerical care: Cholesky check of P at the pseudo-measurement rate; a reset path when the
  filter diverges (non-finite / non-SPD covariance, or a sensor whose fixes keep arriving but
  are all rejected for ``divergence_reject_time_s``), reported as unhealthy until the filter has
  converged again.

:class:`Supervision` is one part of :class:`~autopilot.estimation.ekf.ErrorStateEkf` (a mixin).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.configuration.schema import Config
from autopilot.estimation import jacobians as J
from autopilot.estimation import kernels as _K
from autopilot.estimation.alignment import AlignmentResult, tilt_from_specific_force
from autopilot.estimation.health import AidingStatus, EkfHealth, SensorStats
from autopilot.frames import euler_to_quat, quat_to_euler, quat_to_rotation

#: IMU gaps: the true motion may differ from the held sample by about this much over a gap, so
#: the velocity and attitude covariances are inflated by (std * gap)^2.
GAP_ACCEL_STD_M_S2 = 2.0
GAP_GYRO_STD_RAD_S = 0.5
#: After a gap the disturbance pseudo-measurement is held this long: the commands the thrust
#: model assumes were not the ones the rotors got (late or held), so it would learn a fake wind.
GAP_DISTURBANCE_HOLD_S = 0.2
#: A gap longer than this cannot be bridged: position and velocity are re-initialised from the
#: next fixes and the estimate is unhealthy until then.
IMU_GAP_RESET_S = 0.5

#: IMU input checks: refused samples (leaky count) that declare the IMU failed.
IMU_FAIL_SAMPLES = 5
#: ... the count goes down by one per this many good samples in a row.
IMU_GOOD_TO_FORGIVE = 5
#: Garbage check: a gyro axis may change from the last good sample by at most this rate times
#: the time between them (rad/s^2; 3x the nominal airframe's maximum torque / inertia, so a
#: lighter SIM_INERTIA_SCALE still passes) plus :data:`IMU_GYRO_JUMP_FLOOR_RAD_S` (noise).
IMU_GYRO_JUMP_RAD_S2 = 3000.0
IMU_GYRO_JUMP_FLOOR_RAD_S = 1.0
#: ... and an accelerometer axis by this rate (m/s^3: full thrust over the motor lag, 3x) plus
#: :data:`IMU_ACCEL_JUMP_FLOOR_M_S2`.
IMU_ACCEL_JUMP_M_S3 = 25000.0
IMU_ACCEL_JUMP_FLOOR_M_S2 = 10.0
#: After a refused sample, this many samples in a row must each be plausible next to the sample
#: before them (whatever its status) before one is used again; until then the last confirmed
#: sample is held. A failing sensor's garbage is independent from sample to sample, so it
#: almost never forms such a chain; one that happens to lie near the last good sample (a few %
#: of garbage samples do) is then not flown on for the 16-20 ms until the failure latches.
IMU_REQUALIFY_SAMPLES = 3
#: While the IMU is failed: the neutral sample's uncertainty (velocity and attitude process noise).
IMU_FAILED_ACCEL_STD_M_S2 = 3.0
IMU_FAILED_GYRO_STD_RAD_S = 0.3

SENSORS = ("position", "heading", "baro", "specific_force", "zero_velocity")


def finite_vec(v) -> bool:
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


def within(v, limit: float) -> bool:
    """``finite_vec(v) and max|v_i| <= limit`` for a finite ``limit`` (far below 1e308).

    For a float 3-vector this is one comparison per entry (NaN compares false; with a finite
    limit every entry within it is finite and so is their sum)."""
    if type(v) is np.ndarray and v.shape == (3,) and v.dtype.kind == "f":
        a, b, c = v.tolist()
        return abs(a) <= limit and abs(b) <= limit and abs(c) <= limit
    return finite_vec(v) and float(np.max(np.abs(v))) <= limit


class Supervision:
    """Gating statistics, input checks, IMU gaps, divergence, convergence and health (a part of
    :class:`~autopilot.estimation.ekf.ErrorStateEkf`)."""

    def _init_supervision(self, config: Config) -> None:
        s = config.sensors
        # plausibility limits: beyond twice the sensor's full scale a sample is invalid
        self.gyro_limit = 2.0 * s.imu.gyro_range_rad_s
        self.accel_limit = 2.0 * s.imu.accel_range_m_s2
        # an ideal (noise-free) IMU may repeat a sample at rest: the stuck check needs noise
        self._stuck_check = s.imu.gyro_noise_rad_s > 0.0 and s.imu.accel_noise_m_s2 > 0.0
        self.baro_configured = bool(s.baro.enabled)
        self.reset_count = 0
        self.last_reset_reason = ""
        #: when a list, every gated measurement appends (sensor, t_us, nis, dof, accepted)
        self.innovation_log: list | None = None

    def _reset_supervision(self) -> None:
        self.ever_converged = False
        self.awaiting_reconvergence = False
        self.stats = {k: SensorStats(k) for k in SENSORS}
        self.imu_nonfinite = 0
        self._imu_checked = None
        self.imu_gaps = 0
        self.imu_gap_resets = 0
        self.last_imu_gap_s = 0.0
        self._disturbance_hold_until_us = -1
        self._gap_reset_pending = False
        self._last_imu_dt_s = self.imu_dt_nominal
        self.imu_out_of_order = 0
        self._converged = False
        self.imu_failed = False
        self.imu_fault = ""
        self.imu_fail_t_us: int | None = None
        self.imu_refused = 0  # samples refused by the input checks (dead, stuck, implausible)
        self._imu_bad_score = 0
        self._imu_good_run = 0
        self._imu_good_t_us: int | None = None
        self._imu_prev_raw: tuple | None = None
        self._imu_held_sample = False  # this frame's sample is plausible but held (requalifying)
        self.imu_requalify_held = 0  # samples held while requalifying (not refused, not used)
        self._imu_requalify = 0  # samples still to chain after a refusal (IMU_REQUALIFY_SAMPLES)
        self._imu_confirmed: tuple[np.ndarray, np.ndarray] | None = None  # accepted, and followed by an accepted one

    # ---- gating statistics -----------------------------------------------------------------

    def _gate_passed(self, st: SensorStats, nis: float, dof: int, gate: float) -> bool:
        """Record the NIS of a measurement with ``dof`` components and decide its gate (a
        rejection is counted here, an acceptance by the core's update once fused)."""
        st.nis = nis
        if self.innovation_log is not None:
            self.innovation_log.append((st.name, self.t_us, nis, dof, nis <= (
                gate if self.ever_converged else gate * self.cfg.init_gate_scale)))
        if not self.ever_converged:
            gate = gate * self.cfg.init_gate_scale
        st.test_ratio = nis / gate
        if not (nis <= gate):
            st.rejected += 1
            if st.first_reject_us is None:
                st.first_reject_us = self.t_us
            return False
        return True

    # ---- inputs and IMU gaps ---------------------------------------------------------------

    def _imu_ok(self, imu) -> tuple[bool, bool]:
        """(gyro valid, accel valid) of ``imu`` (finite, within twice the full scale), once per
        ``update`` call."""
        c = self._imu_checked
        if c is not None and c[0] is imu:
            return c[1], c[2]
        if self.imu_failed:
            return False, False
        g_ok = within(imu.gyro_rad_s, self.gyro_limit)
        a_ok = within(imu.accel_m_s2, self.accel_limit)
        self._imu_checked = (imu, g_ok, a_ok)
        return g_ok, a_ok

    def _screen_imu(self, frame) -> None:
        """The IMU input checks of this frame's sample (see the module docstring); sets what
        :meth:`_imu_ok` returns for it and, after :data:`IMU_FAIL_SAMPLES`, ``imu_failed``."""
        imu = frame.imu
        g_ok = within(imu.gyro_rad_s, self.gyro_limit)
        a_ok = within(imu.accel_m_s2, self.accel_limit)
        fault = ""
        held = False  # plausible, but still requalifying after a refusal: not used, not counted
        if not (g_ok and a_ok):
            fault = "implausible"
        else:
            gl = [float(x) for x in imu.gyro_rad_s]
            al = [float(x) for x in imu.accel_m_s2]
            prev = self._imu_prev_raw
            if not any(gl) and not any(al):
                fault = "off"  # six exact zeros: no live sensor reads that (gravity, noise)
            elif self._stuck_check and prev is not None and prev[0] < frame.t_us and prev[1] == gl and prev[2] == al:
                fault = "stuck"
            elif self._imu_good_t_us is not None and frame.t_us > self._imu_good_t_us:
                # the change allowed in one sample interval (not the time since the last good
                # sample: refused samples in a row must not widen the check for the next ones)
                dt = max(min(frame.t_us - self._imu_good_t_us,
                             frame.t_us - (prev[0] if prev is not None else self._imu_good_t_us)) * 1e-6,
                         self.imu_dt_nominal)
                lg, la = self.last_gyro.tolist(), self.last_accel.tolist()
                g_jump = max(abs(gl[0] - lg[0]), abs(gl[1] - lg[1]), abs(gl[2] - lg[2]))
                a_jump = max(abs(al[0] - la[0]), abs(al[1] - la[1]), abs(al[2] - la[2]))
                if self._imu_requalify > 0 and prev is not None and prev[0] < frame.t_us:
                    # requalifying: the chain is judged sample to sample (one interval's change)
                    dt1 = max((frame.t_us - prev[0]) * 1e-6, self.imu_dt_nominal)
                    pg, pa = prev[1], prev[2]
                    g_jump = max(abs(gl[0] - pg[0]), abs(gl[1] - pg[1]), abs(gl[2] - pg[2]))
                    a_jump = max(abs(al[0] - pa[0]), abs(al[1] - pa[1]), abs(al[2] - pa[2]))
                    dt = dt1
                if (g_jump > IMU_GYRO_JUMP_RAD_S2 * dt + IMU_GYRO_JUMP_FLOOR_RAD_S
                        or a_jump > IMU_ACCEL_JUMP_M_S3 * dt + IMU_ACCEL_JUMP_FLOOR_M_S2):
                    fault = "implausible"
                elif self._imu_requalify > 0:
                    self._imu_requalify -= 1
                    held = self._imu_requalify > 0
            self._imu_prev_raw = (frame.t_us, gl, al)
        if fault:
            self.imu_refused += 1
            self._imu_bad_score += 1
            self._imu_good_run = 0
            g_ok = a_ok = False
            if self._imu_requalify == 0 and self._imu_confirmed is not None and not self.imu_failed:
                # the first refusal after accepted samples: the last accepted one may already be
                # the failure's (a garbage sample near the good ones), so hold the one before it
                self.last_gyro, self.last_accel = self._imu_confirmed
            self._imu_requalify = IMU_REQUALIFY_SAMPLES
            if not self.imu_failed and self._imu_bad_score >= IMU_FAIL_SAMPLES:
                self.imu_failed = True
                self.imu_fault = fault
                self.imu_fail_t_us = frame.t_us
        elif held:
            g_ok = a_ok = False
        else:
            # the count decays one per IMU_GOOD_TO_FORGIVE good samples (a failing sensor may
            # let a plausible-looking sample through now and then)
            self._imu_good_run += 1
            if self._imu_good_run >= IMU_GOOD_TO_FORGIVE:
                self._imu_good_run = 0
                self._imu_bad_score = max(self._imu_bad_score - 1, 0)
            self._imu_good_t_us = frame.t_us
            if not self.imu_failed:  # the reference of the next jump check (also while aligning)
                self._imu_confirmed = (self.last_gyro, self.last_accel)
                self.last_gyro = np.array(imu.gyro_rad_s, dtype=float)
                self.last_accel = np.array(imu.accel_m_s2, dtype=float)
        if self.imu_failed:
            g_ok = a_ok = False  # latched: attitude is lost, later samples are not trusted
        self._imu_checked = (imu, g_ok, a_ok)
        self._imu_held_sample = held and not self.imu_failed
        if self._imu_held_sample:
            self.imu_requalify_held += 1

    def _imu_substitute(self) -> tuple[np.ndarray, np.ndarray]:
        """The neutral sample flown on while the IMU is failed: gyro = estimated bias (no
        rotation), accelerometer = gravity in the body frame plus its bias (no acceleration)."""
        R = quat_to_rotation(self.q)
        return self.bg.copy(), self.g * R[2, :] + self.ba

    def _inflate_imu_failed(self, dt: float) -> None:
        """Process noise of the neutral sample over ``dt`` s (velocity and attitude)."""
        P = self.kf.P
        for i in range(3, 6):
            P[i, i] += (IMU_FAILED_ACCEL_STD_M_S2 * dt) ** 2
        for i in range(6, 9):
            P[i, i] += (IMU_FAILED_GYRO_STD_RAD_S * dt) ** 2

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
        self._clear_specific_force_window()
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

    # ---- divergence ------------------------------------------------------------------------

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
                finite = (finite_vec(self.p) and finite_vec(self.v) and finite_vec(self.q)
                          and finite_vec(P) and finite_vec(self.d))
        else:
            finite = (finite_vec(self.p) and finite_vec(self.v) and finite_vec(self.q)
                      and finite_vec(P) and finite_vec(self.d))
        if not finite:
            self._reset_filter("non-finite state or covariance")
            return
        limit_us = self.cfg.divergence_reject_time_s * 1e6
        for name in ("position", "heading"):
            st = self.stats[name]
            if st.first_reject_us is not None and self.t_us - st.first_reject_us > limit_us:
                self._reset_filter(f"{name} fixes rejected for {self.cfg.divergence_reject_time_s:g} s")
                return

    def _reset_filter(self, reason: str) -> None:
        """Divergence: restart from the latest fixes, keeping what is still finite."""
        self.reset_count += 1
        self.last_reset_reason = reason
        R_ok = finite_vec(self.q) and abs(float(self.q @ self.q) - 1.0) < 1e-3
        if R_ok:
            phi, theta, psi = quat_to_euler(self.q)
        else:
            phi, theta = tilt_from_specific_force(self.last_accel)
            psi = 0.0
        if self.last_head_meas is not None:
            psi = self.last_head_meas
        if self.last_pos_meas is not None:
            p = self.last_pos_meas
        elif finite_vec(self.p):
            p = self.p
        else:
            p = np.zeros(3)
        bg = self.bg if finite_vec(self.bg) else np.zeros(3)
        ba = self.ba if finite_vec(self.ba) else np.zeros(3)
        d = self.d.copy() if finite_vec(self.d) else np.zeros(3)
        al = AlignmentResult(p, np.zeros(3), euler_to_quat(phi, theta, psi), bg, ba, "reset")
        t = self.t_us
        self._initialize(al, t)
        self.d = d  # keep the disturbance (b/m errors make it large; zero would drop the vehicle)
        # velocity is unknown after a reset
        self.kf.P[3:6, 3:6] = np.eye(3) * max(self.cfg.init_vel_std_m_s, 1.0) ** 2
        self.awaiting_reconvergence = True

    # ---- convergence and health ------------------------------------------------------------

    def _stds(self) -> tuple[float, float, float]:
        """1-sigma of position (m), velocity (m/s), attitude (rad): sqrt of the block traces."""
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
        return (self._core_ok(stds) and not self.imu_failed
                and self._fresh("position") and self._fresh("heading"))

    def _core_ok(self, stds: tuple[float, float, float] | None = None) -> bool:
        """Sound apart from lost fixes and a failed IMU (those have failsafes of their own)."""
        stds = stds or self._stds()
        return (self.aligned and not self.awaiting_reconvergence and not self._gap_reset_pending
                and stds[0] <= self.cfg.max_pos_std_m and math.isfinite(stds[0]))

    def aiding(self) -> AidingStatus:
        """Which inputs the filter works with now (:class:`AidingStatus`). Before the filter is
        aligned a fix cannot be "lost": the sensor flags are True and ``core_ok`` False."""
        if not self.aligned:
            return AidingStatus(imu_ok=not self.imu_failed, imu_fault=self.imu_fault, core_ok=False)
        pos_ok = self._fresh("position")
        last = self.stats["position"].last_accept_us
        lost_s = 0.0 if pos_ok or last is None else (self.t_us - last) * 1e-6
        return AidingStatus(
            position_ok=pos_ok, heading_ok=self._fresh("heading"),
            baro_ok=not self.baro_configured or self._fresh("baro"),
            imu_ok=not self.imu_failed, imu_fault=self.imu_fault, core_ok=self._core_ok(),
            position_lost_s=lost_s,
        )

    def health(self) -> EkfHealth:
        """The filter's telemetry snapshot now."""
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
            aiding=self.aiding(),
        )
