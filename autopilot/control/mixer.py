"""Mixer: U = (U1, U2, U3, U4) -> rotor speeds by inverting paper Eq. 4.

Rotor layout (Eq. 4): 1 front (+x), 2 left (+y), 3 rear (-x), 4 right (-y); body FLU.

    U1 = b (W1 + W2 + W3 + W4)     U2 = b l (W2 - W4)
    U3 = b l (W3 - W1)             U4 = d (W1 - W2 + W3 - W4)       with W_i = Omega_i^2

Saturation priority (documented behaviour when 0 <= W_i <= Omega_max^2 cannot hold):
1. thrust U1 is kept (clipped only to [0, 4 b Omega_max^2]);
2. roll/pitch (U2, U3) are scaled down together (direction kept) until every rotor fits with
   zero yaw torque;
3. yaw U4 is scaled down last, to the largest value that still fits.
The output always satisfies 0 <= Omega_i <= Omega_max.

Pure math: no I/O, no clock.
"""

from __future__ import annotations

import math

import numpy as np


class Mixer:
    def __init__(self, thrust_coeff_n_s2: float, drag_coeff_nm_s2: float, arm_length_m: float,
                 omega_max_rad_s: float) -> None:
        b, d, l = thrust_coeff_n_s2, drag_coeff_nm_s2, arm_length_m
        self.b, self.d, self.l = b, d, l
        self.omega_max_rad_s = float(omega_max_rad_s)
        self.w_max = self.omega_max_rad_s ** 2
        # U = M W
        self.M = np.array([
            [b, b, b, b],
            [0.0, b * l, 0.0, -b * l],
            [-b * l, 0.0, b * l, 0.0],
            [d, -d, d, -d],
        ])
        self.M_inv = np.linalg.inv(self.M)
        self.u1_max = 4.0 * b * self.w_max
        self._m_inv_rows = [tuple(r) for r in self.M_inv.tolist()]  # plain floats for mix()

    def squared_speeds(self, u: np.ndarray) -> np.ndarray:
        """Omega_i^2 = M^-1 U, unsaturated (may be negative or above the limit)."""
        return self.M_inv @ np.asarray(u, float)

    def wrench(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """Eq. 4: rotor speeds -> (U1, U2, U3, U4)."""
        w = np.asarray(omega_rad_s, float) ** 2
        return self.M @ w

    @staticmethod
    def _max_scale(base: np.ndarray, direction: np.ndarray, lo: float, hi: float) -> float:
        """Largest a in [0, 1] with lo <= base + a direction <= hi (base assumed inside)."""
        a = 1.0
        for k in range(base.size):
            dk = direction[k]
            if dk > 1e-15:
                a = min(a, (hi - base[k]) / dk)
            elif dk < -1e-15:
                a = min(a, (lo - base[k]) / dk)
        return max(0.0, a)

    def mix(self, u: np.ndarray) -> tuple[np.ndarray, bool]:
        """U -> (Omega (4,), saturated flag) with the priority of the module docstring."""
        u = np.asarray(u, float)
        u0, u1, u2, u3 = u.tolist()
        if not math.isfinite(u0 + u1 + u2 + u3):
            u = np.where(np.isfinite(u), u, 0.0)
            u0, u1, u2, u3 = u.tolist()
        # unsaturated case in plain floats (4-vectors: numpy's per-call cost dominates)
        w_max = self.w_max
        w = [a * u0 + b * u1 + c * u2 + d * u3 for a, b, c, d in self._m_inv_rows]
        if min(w) >= 0.0 and max(w) <= w_max:
            return np.array([math.sqrt(wi) for wi in w]), False
        u1 = min(max(u[0], 0.0), self.u1_max)
        base = self.M_inv[:, 0] * u1
        rp = self.M_inv[:, 1:3] @ u[1:3]
        a = self._max_scale(base, rp, 0.0, self.w_max)
        base = base + a * rp
        yaw = self.M_inv[:, 3] * u[3]
        c = self._max_scale(base, yaw, 0.0, self.w_max)
        w = np.clip(base + c * yaw, 0.0, self.w_max)
        return np.sqrt(w), True

    def hover_speed(self, mass_kg: float, gravity_m_s2: float) -> float:
        return math.sqrt(mass_kg * gravity_m_s2 / (4.0 * self.b))
