"""Small disturbance observer for the outer MPC (used with the truth pass-through).

Estimates ``d`` in the nominal translational model (paper Eq. 2 with Table 1 values)::

    v_dot = R(phi, theta, psi) e3 U1 / m_nominal - g e3 + d

from the measured velocity with a second-order Luenberger observer on (v_hat, d_hat)::

    e = v - v_hat
    v_hat += dt (a_nom + d_hat + 2 zeta w e)
    d_hat += dt (w^2 e)

so the estimation error of a constant d decays like a critically damped (zeta = 1) second-order
system of natural frequency w. ``d`` lumps wind and drag (divided by the nominal mass) and
thrust-to-weight errors, which is what ``NavState.disturbance_accel_m_s2`` means.

Pure math: no I/O, no clock; time comes from the sample timestamps.
"""

from __future__ import annotations

import numpy as np

from autopilot.frames import euler_to_rotation


class DisturbanceObserver:
    def __init__(self, mass_kg: float, gravity_m_s2: float, bandwidth_rad_s: float,
                 damping: float = 1.0, max_accel_m_s2: float = 8.0) -> None:
        self.mass = mass_kg
        self.g = gravity_m_s2
        self.w = bandwidth_rad_s
        self.zeta = damping
        self.max_accel = max_accel_m_s2
        self.reset()

    def reset(self) -> None:
        self.v_hat: np.ndarray | None = None
        self.d_hat = np.zeros(3)
        self._t_us: int | None = None
        self._a_nom = np.zeros(3)

    @property
    def estimate_m_s2(self) -> np.ndarray:
        return self.d_hat.copy()

    def update(self, t_us: int, vel_m_s: np.ndarray, euler_rad: np.ndarray, thrust_n: float) -> np.ndarray:
        """Feed the velocity at ``t_us``; ``thrust_n`` and the attitude act from now on."""
        v = np.asarray(vel_m_s, float)
        if self.v_hat is None or self._t_us is None:
            self.v_hat = v.copy()
        else:
            dt = (t_us - self._t_us) * 1e-6
            if dt > 0.0:
                e = v - self.v_hat
                self.v_hat = self.v_hat + dt * (self._a_nom + self.d_hat + 2.0 * self.zeta * self.w * e)
                self.d_hat = np.clip(self.d_hat + dt * self.w * self.w * e, -self.max_accel, self.max_accel)
        self._t_us = t_us
        r = euler_to_rotation(float(euler_rad[0]), float(euler_rad[1]), float(euler_rad[2]))
        self._a_nom = r[:, 2] * (thrust_n / self.mass) - np.array([0.0, 0.0, self.g])
        return self.d_hat.copy()
