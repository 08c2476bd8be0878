"""Speed profile of a trajectory leg: arc length s(tau) over zones with speed limits.

Each zone (a path segment between two waypoints) has a speed limit; a forward/backward pass
bounds the speed at zone boundaries by what the tangential acceleration allows, and inside a
zone the speed ramps with a smoothstep (C1 speed, continuous acceleration peaking at
``accel``), cruises, and ramps again. Pure math: no I/O, no clock.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def ramp_dist(v0: float, v1: float, accel: float) -> float:
    """Distance (m) of a smoothstep speed ramp v0 -> v1 (m/s) with peak acceleration ``accel`` (m/s^2)."""
    return 0.75 * abs(v1 * v1 - v0 * v0) / accel


class SpeedProfile:
    """Arc length s(tau) over zones of given lengths and speed limits, smooth speed ramps.

    Starts with speed ``v_start`` (lowered only if stopping within the length would otherwise
    be impossible) and ends at rest. A ramp from v0 to v1 lasts
    T = 1.5 |v1 - v0| / accel with v = v0 + (v1 - v0) (3 x^2 - 2 x^3), x = tau / T, so the
    acceleration is continuous and peaks at ``accel``.
    """

    def __init__(self, zone_lengths_m: Sequence[float], zone_vmax_m_s: Sequence[float], accel_m_s2: float,
                 v_start_m_s: float = 0.0) -> None:
        lengths = [float(v) for v in zone_lengths_m]
        vmax = [max(float(v), 1e-3) for v in zone_vmax_m_s]
        a = float(accel_m_s2)
        m = len(lengths)
        self.length_m = float(sum(lengths))
        vb = [0.0] * (m + 1)
        vb[0] = float(v_start_m_s) if m else 0.0  # may exceed vmax[0]: ramps down in zone 0
        for k in range(1, m):
            vb[k] = min(vmax[k - 1], vmax[k])
        vb[m] = 0.0
        for k in range(m):  # forward pass
            vb[k + 1] = min(vb[k + 1], math.sqrt(vb[k] ** 2 + lengths[k] * a / 0.75))
        for k in range(m - 1, -1, -1):  # backward pass
            vb[k] = min(vb[k], math.sqrt(vb[k + 1] ** 2 + lengths[k] * a / 0.75))
        self.v_start_m_s = vb[0]
        # phases: (t0, s0, v0, v1, T)
        t0 = s0 = 0.0
        phases: list[tuple[float, float, float, float, float]] = []

        def add(v0: float, v1: float, dist: float) -> None:
            nonlocal t0, s0
            if abs(v1 - v0) > 1e-12:
                T = 1.5 * abs(v1 - v0) / a
            elif v0 > 0.0 and dist > 0.0:
                T = dist / v0
            else:
                return
            phases.append((t0, s0, v0, v1, T))
            t0 += T
            s0 += 0.5 * (v0 + v1) * T if abs(v1 - v0) > 1e-12 else dist

        for k in range(m):
            L, v0, v1 = lengths[k], vb[k], vb[k + 1]
            if L <= 0.0:
                continue
            vp = min(vmax[k], math.sqrt((L * a / 0.75 + v0 * v0 + v1 * v1) / 2.0))
            vp = max(vp, v1)
            d1, d2 = ramp_dist(v0, vp, a), ramp_dist(vp, v1, a)
            add(v0, vp, d1)
            add(vp, vp, max(L - d1 - d2, 0.0))
            add(vp, v1, d2)
        arr = np.array(phases, float).reshape(-1, 5)
        self._t0, self._s0, self._v0, self._v1, self._T = (np.ascontiguousarray(arr[:, i]) for i in range(5))
        self.duration_s = float(t0)
        # Rounding: scale so the profile ends exactly at length_m.
        self._s_scale = self.length_m / s0 if s0 > 0.0 else 1.0

    def evaluate(self, tau_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, v, a) at times ``tau_s`` (clamped to [0, duration])."""
        tau = np.clip(np.asarray(tau_s, float), 0.0, self.duration_s)
        if self._t0.size == 0:
            z = np.zeros_like(tau)
            return z, z.copy(), z.copy()
        i = np.clip(np.searchsorted(self._t0, tau, side="right") - 1, 0, self._t0.size - 1)
        T = self._T[i]
        x = np.clip((tau - self._t0[i]) / T, 0.0, 1.0)
        v0, dv = self._v0[i], self._v1[i] - self._v0[i]
        s = self._s0[i] + v0 * T * x + dv * T * (x**3 - 0.5 * x**4)
        v = v0 + dv * (3 * x**2 - 2 * x**3)
        acc = dv * (6 * x - 6 * x**2) / T
        # At or after the end the vehicle is at rest.
        done = tau >= self.duration_s
        v = np.where(done, 0.0, v)
        acc = np.where(done, 0.0, acc)
        return s * self._s_scale, v, acc

    def time_at(self, s_m: float | np.ndarray) -> np.ndarray:
        """First times at which s(tau) >= ``s_m`` (vectorized bisection, to ~1e-12 s)."""
        target = np.atleast_1d(np.asarray(s_m, float))
        lo = np.zeros_like(target)
        hi = np.full_like(target, self.duration_s)
        for _ in range(55):
            mid = 0.5 * (lo + hi)
            below = self.evaluate(mid)[0] < target
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        return np.where(target <= 0.0, 0.0, hi)
