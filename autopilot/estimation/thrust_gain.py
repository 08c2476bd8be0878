"""Online estimate of the thrust gain: the multiplicative part of the thrust-model error.

The controller's model of the collective thrust is Table 1's: a commanded U1 (N) accelerates the
vehicle by U1 / m_nominal along its body z axis. A real vehicle differs by a factor

    gain = (b_true / b_nominal) / (m_true / m_nominal)      (dimensionless, 1: Table 1)

which the +-40 % envelope of the paper spreads over 0.43..2.33. An additive disturbance estimate
can only absorb this error at the current operating point: it cannot change the model's gain, so
across the envelope the loop gain of the cascade changes by more than 2x, and the disturbance
estimate, following the MPC's own commands, adds a lagging feedback path (docs/paper.md,
"Robustness across the envelope"). This module estimates the gain itself, as PX4's hover thrust
estimator (a small Kalman filter on the hover thrust from the vertical acceleration) and
ArduPilot's learned hover throttle do.

Model (one scalar Kalman filter, filterpy's ``KalmanFilter``; state ``gain``, random walk):

    f_z = gain * U1 / m_nominal + v,          v ~ N(0, r)

with ``f_z`` the body-z specific force (the window's mean accelerometer reading minus the
estimated accel bias, m/s^2) and U1 the commanded collective thrust through the motor lag. Body-z
specific force is attributed to the gain alone (PX4's choice): a vertical wind force at hover is
indistinguishable from a thrust error, and taking it as one keeps the world disturbance estimate
``d`` for what really is additive. ``d`` is then fused against ``gain * U1 / m_nominal`` (the
estimates form a cascade: the gain never reads ``d``, so the two cannot trade one unobservable
direction back and forth).

The caller decides when a measurement is valid (airborne, motors above idle, commands flown as
modelled); otherwise it only calls :meth:`ThrustGainEstimator.predict` and the gain is held. A
measurement beyond the chi-square gate is rejected; a run of rejections re-initialises the gain
from the measurement (a step the random walk cannot follow, e.g. a payload dropped).

Pure math: no I/O, no clock; time comes in as the interval between measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter


@dataclass(frozen=True)
class ThrustGainSettings:
    """Tuning of :class:`ThrustGainEstimator` (``[estimator]`` ``thrust_gain_*`` keys)."""

    initial_gain: float = 1.0           # the Table 1 model
    initial_std: float = 0.5            # covers the +-40 % envelope (0.43..2.33) within ~3 sigma
    walk_per_sqrt_s: float = 0.005      # 1/sqrt(s): random walk of the gain (sets its bandwidth)
    meas_noise_m_s2: float = 0.15       # m/s^2: sigma of the window's body-z specific force model
    gate_chi2: float = 100.0            # 1 dof; a larger normalised innovation is rejected
    reset_after_rejections: int = 25    # consecutive rejections -> re-initialised from the measurement
    min_gain: float = 0.2               # clamp: outside this the thrust model is not a gain error
    max_gain: float = 5.0


class ThrustGainEstimator:
    """The scalar filter of the module docstring."""

    def __init__(self, settings: ThrustGainSettings | None = None) -> None:
        self.settings = settings or ThrustGainSettings()
        self._kf = KalmanFilter(dim_x=1, dim_z=1)
        self.reset()

    def reset(self) -> None:
        """Back to the prior (a new vehicle: a new plant epoch or an estimator restart)."""
        s = self.settings
        kf = self._kf
        kf.x = np.array([[s.initial_gain]])
        kf.P = np.array([[s.initial_std ** 2]])
        kf.F = np.eye(1)
        kf.R = np.array([[s.meas_noise_m_s2 ** 2]])
        self.updates = 0
        self.rejections = 0
        self.resets = 0
        self._reject_run = 0
        self.last_nis = math.nan

    @property
    def gain(self) -> float:
        """Estimated thrust gain (actual / nominal thrust acceleration per newton commanded)."""
        return float(self._kf.x[0, 0])

    @property
    def std(self) -> float:
        """Standard deviation of the gain estimate."""
        return math.sqrt(max(float(self._kf.P[0, 0]), 0.0))

    def predict(self, dt_s: float) -> None:
        """The random walk over ``dt_s`` seconds."""
        if dt_s > 0.0 and math.isfinite(dt_s):
            q = self.settings.walk_per_sqrt_s
            self._kf.predict(Q=np.array([[q * q * dt_s]]))

    def update(self, specific_force_z_m_s2: float, thrust_accel_nominal_m_s2: float,
               extra_variance_m2_s4: float = 0.0) -> bool:
        """Fuse one measurement: the body-z specific force (m/s^2, accel bias removed) at the
        nominal thrust acceleration U1 / m_nominal (m/s^2) that produced it; ``extra_variance``
        adds the caller's own uncertainty of ``f_z`` (e.g. the accel bias variance). Returns
        True if fused, False if gated out or invalid."""
        z, h = float(specific_force_z_m_s2), float(thrust_accel_nominal_m_s2)
        if not (math.isfinite(z) and math.isfinite(h) and h > 0.0):
            return False
        s = self.settings
        kf = self._kf
        r = s.meas_noise_m_s2 ** 2 + max(float(extra_variance_m2_s4), 0.0)
        p = float(kf.P[0, 0])
        innovation = z - h * self.gain
        nis = innovation * innovation / (h * h * p + r)
        self.last_nis = nis
        if nis > s.gate_chi2:
            self.rejections += 1
            self._reject_run += 1
            if self._reject_run >= s.reset_after_rejections:
                self._reinitialise(z / h)
            return False
        self._reject_run = 0
        kf.update(np.array([[z]]), R=np.array([[r]]), H=np.array([[h]]))
        g = min(max(self.gain, s.min_gain), s.max_gain)
        kf.x[0, 0] = g
        self.updates += 1
        return True

    def _reinitialise(self, gain: float) -> None:
        s = self.settings
        self._kf.x[0, 0] = min(max(gain, s.min_gain), s.max_gain)
        self._kf.P[0, 0] = s.initial_std ** 2
        self._reject_run = 0
        self.resets += 1
