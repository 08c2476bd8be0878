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

import math

import numpy as np


class DisturbanceObserver:
    """The observer of the module docstring, in plain float math (3-vectors: numpy's per-call cost
    would dominate); the state is kept as Python floats, the public arrays are built on demand."""

    def __init__(self, mass_kg: float, gravity_m_s2: float, bandwidth_rad_s: float,
                 damping: float = 1.0, max_accel_m_s2: float = 8.0) -> None:
        self.mass = mass_kg
        self.g = gravity_m_s2
        self.w = bandwidth_rad_s
        self.zeta = damping
        self.max_accel = max_accel_m_s2
        self.reset()

    def reset(self) -> None:
        self._v: list[float] | None = None
        self._d = [0.0, 0.0, 0.0]
        self._t_us: int | None = None
        self._a = [0.0, 0.0, 0.0]

    @property
    def v_hat(self) -> np.ndarray | None:
        return None if self._v is None else np.array(self._v)

    @property
    def d_hat(self) -> np.ndarray:
        return np.array(self._d)

    def update(self, t_us: int, vel_m_s: np.ndarray, euler_rad: np.ndarray, thrust_n: float) -> np.ndarray:
        """Feed the velocity at ``t_us``; ``thrust_n`` and the attitude act from now on."""
        v0, v1, v2 = float(vel_m_s[0]), float(vel_m_s[1]), float(vel_m_s[2])
        if self._v is None or self._t_us is None:
            self._v = [v0, v1, v2]
        else:
            dt = (t_us - self._t_us) * 1e-6
            if dt > 0.0:
                vh, d, a = self._v, self._d, self._a
                k1 = 2.0 * self.zeta * self.w
                k2 = dt * self.w * self.w
                lim = self.max_accel
                for i, vi in enumerate((v0, v1, v2)):
                    e = vi - vh[i]
                    vh[i] = vh[i] + dt * (a[i] + d[i] + k1 * e)
                    di = d[i] + k2 * e
                    d[i] = -lim if di < -lim else (lim if di > lim else di)
        self._t_us = t_us
        # third column of R = Rz(psi) Ry(theta) Rx(phi) (autopilot.frames.euler_to_rotation)
        phi, theta, psi = float(euler_rad[0]), float(euler_rad[1]), float(euler_rad[2])
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        k = thrust_n / self.mass
        self._a = [(cp * st * cf + sp * sf) * k, (sp * st * cf - cp * sf) * k, ct * cf * k - self.g]
        return np.array(self._d)
