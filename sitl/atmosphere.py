"""Wind and aerodynamic drag: mean wind, Dryden turbulence, discrete 1-cosine gusts, drag.

Pure math, no I/O; randomness only from the ``numpy.random.Generator`` passed in.

Wind at the vehicle (world ENU)::

    w(t) = mean + turbulence(t) + sum of gusts(t)

Dryden turbulence (MIL-F-8785C form). With T_i = L_i / V (V the airspeed, floored at
``min_airspeed_m_s``) the shaping filters driven by unit white noise are::

    H_u(s) = sigma_u sqrt(2 T_u)            / (1 + T_u s)          (first order)
    H_v(s) = sigma_v sqrt(T_v) (1 + sqrt(3) T_v s) / (1 + T_v s)^2 (second order)
    H_w(s) = sigma_w sqrt(T_w) (1 + sqrt(3) T_w s) / (1 + T_w s)^2

i.e. the MIL-F-8785C spectra, normalised so each component has standard deviation sigma. The
components u, v, w are applied along the world x, y, z axes (the scenario configures one sigma and
one length scale per world axis; for a hovering quadrotor there is no preferred flight direction).
Each filter is discretised exactly for continuous white-noise input (exact transition matrix
exp(A dt) and exact discrete noise covariance over the step, closed form), and its state starts
drawn from the stationary distribution, so the standard deviation is sigma from t = 0.

The airspeed V used for T = L / V is |v_vehicle - mean wind| floored at ``min_airspeed_m_s``; the
filter coefficients are recomputed when V changes by more than 5 %.

Rate: turbulence is stepped once per call of :meth:`Atmosphere.step_turbulence`; the plant calls it
once per sensor frame (250 Hz by default). The Dryden correlation times L/V are seconds, so the
lower rate changes nothing measurable and keeps the 1 kHz plant step cheap. Gusts and drag are
evaluated at every integration step.

Gusts: ``v(t) = peak/2 (1 - cos(2 pi (t - start) / duration))`` along the unit direction for
``start <= t <= start + duration``, zero outside; the peak is at mid-duration.

Drag on the air-relative velocity ``v_rel = v_vehicle - w`` (world frame), per axis::

    F_i = -(c_lin_i v_rel_i + c_quad_i |v_rel_i| v_rel_i)

Run-time changes (the plant's SIM settings, ``docs/failures.md``): :meth:`Atmosphere.set_mean_horizontal`
(mean wind), :meth:`Atmosphere.set_turbulence_sigma` (one Dryden sigma on every axis; the
filter states are kept, so the turbulence stays continuous in time: the output scales with the
new sigma, and a filter that was off starts from its current state), :meth:`Atmosphere.add_gust`
(a 1-cosine gust from a given time), :meth:`Atmosphere.set_linear_drag` (one coefficient on every
axis).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from sitl.plant_config import DragConfig, GustConfig, TurbulenceConfig, WindConfig

SQRT3 = math.sqrt(3.0)


def gust_speed(gust: GustConfig, t_s: float) -> float:
    """Speed (m/s, signed like ``peak_m_s``) of one 1-cosine gust at time ``t_s``."""
    tau = t_s - gust.start_s
    if tau < 0.0 or tau > gust.duration_s:
        return 0.0
    return 0.5 * gust.peak_m_s * (1.0 - math.cos(2.0 * math.pi * tau / gust.duration_s))


class Gusts:
    """The scenario's discrete gusts, summed, as a world-frame wind vector."""

    def __init__(self, gusts: Sequence[GustConfig]) -> None:
        self.gusts = tuple(gusts)
        self._dirs = []
        for g in self.gusts:
            n = math.sqrt(sum(c * c for c in g.direction))
            self._dirs.append(tuple(c / n for c in g.direction))
        self._windows = [(g.start_s, g.start_s + g.duration_s) for g in self.gusts]

    def wind(self, t_s: float) -> tuple[float, float, float]:
        wx = wy = wz = 0.0
        for g, (t0, t1), (dx, dy, dz) in zip(self.gusts, self._windows, self._dirs):
            if t0 <= t_s <= t1:
                s = gust_speed(g, t_s)
                wx += s * dx
                wy += s * dy
                wz += s * dz
        return (wx, wy, wz)


class _FirstOrder:
    """Exact discretisation of x' = (-x + sqrt(2T) sigma n) / T, stationary std sigma."""

    def __init__(self, sigma: float) -> None:
        self.sigma = sigma
        self.a = 0.0
        self.k = 0.0
        self.x = 0.0

    def set_coeffs(self, t_corr: float, dt: float) -> None:
        self.a = math.exp(-dt / t_corr)
        self.k = self.sigma * math.sqrt(max(0.0, 1.0 - self.a * self.a))

    def init_state(self, n: float) -> None:
        self.x = self.sigma * n

    def step(self, n: float) -> float:
        self.x = self.a * self.x + self.k * n
        return self.x

    def output(self) -> float:
        return self.x


class _SecondOrder:
    """Exact discretisation of sigma sqrt(T) (1 + sqrt3 T s) / (1 + T s)^2 driven by unit white noise.

    Realisation: x1 = n / (1 + T s), x2 = x1 / (1 + T s), y = sqrt3 x1 + (1 - sqrt3) x2, whose
    stationary output variance is 1 / T for unit noise intensity; scaling by sigma sqrt(T)
    gives variance sigma^2. With a = dt / T and e = exp(-a)::

        Phi = e [[1, 0], [a, 1]]
        Qd  = (1/T) [[(1 - e^2)/2,              1/4 - e^2 (2a + 1)/4],
                     [1/4 - e^2 (2a + 1)/4,     1/4 - e^2 (2a^2 + 2a + 1)/4]]
    """

    def __init__(self, sigma: float) -> None:
        self.sigma = sigma
        self.x1 = 0.0
        self.x2 = 0.0
        self.e = self.ea = 0.0
        self.l11 = self.l21 = self.l22 = 0.0

    def set_coeffs(self, t_corr: float, dt: float) -> None:
        a = dt / t_corr
        e = math.exp(-a)
        e2 = e * e
        # covariance in units of 1/T; the state is kept in those units (scale applied at output)
        q11 = 0.5 * (1.0 - e2)
        q12 = 0.25 - 0.25 * e2 * (2.0 * a + 1.0)
        q22 = 0.25 - 0.25 * e2 * (2.0 * a * a + 2.0 * a + 1.0)
        l11 = math.sqrt(max(q11, 0.0))
        l21 = q12 / l11 if l11 > 0.0 else 0.0
        l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
        self.e, self.ea = e, e * a
        self.l11, self.l21, self.l22 = l11, l21, l22

    def init_state(self, n1: float, n2: float) -> None:
        # stationary covariance (units 1/T): [[1/2, 1/4], [1/4, 1/4]]
        l11 = math.sqrt(0.5)
        l21 = 0.25 / l11
        l22 = math.sqrt(0.25 - l21 * l21)
        self.x1 = l11 * n1
        self.x2 = l21 * n1 + l22 * n2

    def step(self, n1: float, n2: float) -> float:
        x1, x2 = self.x1, self.x2
        self.x1 = self.e * x1 + self.l11 * n1
        self.x2 = self.ea * x1 + self.e * x2 + self.l21 * n1 + self.l22 * n2
        return self.output()

    def output(self) -> float:
        # state in units where the stationary output variance is 1
        return self.sigma * (SQRT3 * self.x1 + (1.0 - SQRT3) * self.x2)


class DrydenTurbulence:
    """Three Dryden components along world x (u, first order), y (v) and z (w, second order)."""

    _BLOCK = 4096

    def __init__(self, cfg: TurbulenceConfig, dt_s: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.dt_s = float(dt_s)
        self.rng = rng
        self.enabled = any(s > 0.0 for s in cfg.sigma_m_s)
        su, sv, sw = cfg.sigma_m_s
        self._u = _FirstOrder(su)
        self._v = _SecondOrder(sv)
        self._w = _SecondOrder(sw)
        self._noise: list[float] = []
        self._i = 0
        self.airspeed_m_s = float("nan")
        if self.enabled:
            self.set_airspeed(cfg.min_airspeed_m_s, force=True)
            n = self._draw(5)
            self._u.init_state(n[0])
            self._v.init_state(n[1], n[2])
            self._w.init_state(n[3], n[4])

    def _draw(self, k: int) -> list[float]:
        if self._i + k > len(self._noise):
            self._noise = self.rng.standard_normal(self._BLOCK * 5).tolist()
            self._i = 0
        out = self._noise[self._i:self._i + k]
        self._i += k
        return out

    def set_airspeed(self, v_m_s: float, force: bool = False) -> None:
        """Set the airspeed V for T = L / V (floored); recompute only on a > 5 % change."""
        v = max(float(v_m_s), self.cfg.min_airspeed_m_s)
        if not force and abs(v - self.airspeed_m_s) <= 0.05 * self.airspeed_m_s:
            return
        self.airspeed_m_s = v
        lu, lv, lw = self.cfg.length_scale_m
        self._u.set_coeffs(lu / v, self.dt_s)
        self._v.set_coeffs(lv / v, self.dt_s)
        self._w.set_coeffs(lw / v, self.dt_s)

    def step(self) -> tuple[float, float, float]:
        """Advance one period ``dt_s``; return the new turbulence velocity (world, m/s)."""
        if not self.enabled:
            return (0.0, 0.0, 0.0)
        n = self._draw(5)
        return (self._u.step(n[0]), self._v.step(n[1], n[2]), self._w.step(n[3], n[4]))

    def velocity(self) -> tuple[float, float, float]:
        if not self.enabled:
            return (0.0, 0.0, 0.0)
        return (self._u.output(), self._v.output(), self._w.output())

    @property
    def sigma_m_s(self) -> tuple[float, float, float]:
        """Current intensity per world axis (m/s); zeros when off."""
        if not self.enabled:
            return (0.0, 0.0, 0.0)
        return (self._u.sigma, self._v.sigma, self._w.sigma)

    def set_sigma(self, sigma_m_s: float) -> None:
        """One intensity (m/s, >= 0) on every axis from now on; 0 turns the turbulence off.

        The filter states are kept (no re-draw): the second-order states are normalised, so
        their output scales with the new sigma; the first-order state (m/s) is rescaled the same
        way. A state that never ran (sigma 0 so far) starts from 0 and builds up over L / V.
        Off, the states are frozen and no noise is drawn; on again, they continue.
        """
        s = float(sigma_m_s)
        if not s > 0.0:
            self.enabled = False
            return
        u = self._u
        u.x = u.x * (s / u.sigma) if u.sigma > 0.0 else 0.0
        u.sigma = self._v.sigma = self._w.sigma = s
        self.enabled = True
        v = self.airspeed_m_s if math.isfinite(self.airspeed_m_s) else self.cfg.min_airspeed_m_s
        self.set_airspeed(v, force=True)  # the first-order input gain depends on sigma


def drag_force(cfg: DragConfig, v_rel: Sequence[float]) -> tuple[float, float, float]:
    """World drag force (N) on the air-relative velocity ``v_rel`` (m/s), per axis."""
    cl, cq = cfg.linear_n_s_m, cfg.quadratic_n_s2_m2
    return tuple(-(cl[i] * v_rel[i] + cq[i] * abs(v_rel[i]) * v_rel[i]) for i in range(3))  # type: ignore[return-value]


class Atmosphere:
    """Mean wind + Dryden turbulence + gusts, and the drag they cause.

    ``turbulence_dt_s`` is the period at which :meth:`step_turbulence` is called.
    """

    def __init__(self, cfg: WindConfig, turbulence_dt_s: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.mean = tuple(float(v) for v in cfg.mean_m_s)
        self.turbulence = DrydenTurbulence(cfg.turbulence, turbulence_dt_s, rng)
        self.gusts = Gusts(cfg.gusts)
        self._turb = self.turbulence.velocity()
        cl, cq = cfg.drag.linear_n_s_m, cfg.drag.quadratic_n_s2_m2
        self._cl = tuple(cl)
        self._cq = tuple(cq)
        self.has_drag = any(c > 0.0 for c in cl) or any(c > 0.0 for c in cq)

    def step_turbulence(self, vel_m_s: Sequence[float]) -> None:
        """Advance the turbulence by one period, using the vehicle velocity for the airspeed."""
        if not self.turbulence.enabled:
            return
        m = self.mean
        dx, dy, dz = vel_m_s[0] - m[0], vel_m_s[1] - m[1], vel_m_s[2] - m[2]
        self.turbulence.set_airspeed(math.sqrt(dx * dx + dy * dy + dz * dz))
        self._turb = self.turbulence.step()

    def set_mean_horizontal(self, east_m_s: float, north_m_s: float) -> None:
        """Replace the horizontal mean wind (world ENU, m/s); its vertical part is kept."""
        self.mean = (float(east_m_s), float(north_m_s), self.mean[2])

    def set_turbulence_sigma(self, sigma_m_s: float) -> None:
        """Dryden intensity (m/s) on every axis from now on (see :meth:`DrydenTurbulence.set_sigma`)."""
        self.turbulence.set_sigma(sigma_m_s)
        self._turb = self.turbulence.velocity()  # off: no stale turbulence left in the wind

    def add_gust(self, start_s: float, duration_s: float, peak_m_s: float,
                 direction: Sequence[float]) -> None:
        """Add a 1-cosine gust of ``peak_m_s`` (m/s) along ``direction`` (world ENU, any length
        > 0) from ``start_s`` for ``duration_s`` (s of simulated time). Gusts that ended before
        ``start_s`` are dropped (time only moves on; a reset rebuilds the scenario's)."""
        gust = GustConfig(start_s=float(start_s), duration_s=float(duration_s), peak_m_s=float(peak_m_s),
                          direction=tuple(float(c) for c in direction))
        kept = tuple(g for g, (_t0, t1) in zip(self.gusts.gusts, self.gusts._windows) if t1 >= start_s)
        self.gusts = Gusts(kept + (gust,))

    def set_linear_drag(self, c_n_s_m: float) -> None:
        """Linear drag coefficient (N s/m, >= 0) on every axis from now on."""
        c = float(c_n_s_m)
        self._cl = (c, c, c)
        self.has_drag = c > 0.0 or any(q > 0.0 for q in self._cq)

    def wind(self, t_s: float) -> tuple[float, float, float]:
        """Total wind (world ENU, m/s) at time ``t_s`` with the current turbulence state."""
        m, tb = self.mean, self._turb
        gx, gy, gz = self.gusts.wind(t_s) if self.gusts.gusts else (0.0, 0.0, 0.0)
        return (m[0] + tb[0] + gx, m[1] + tb[1] + gy, m[2] + tb[2] + gz)

    def drag(self, vel_m_s: Sequence[float], wind_m_s: Sequence[float]) -> tuple[float, float, float]:
        """Drag force (world, N) for the vehicle velocity and the wind."""
        if not self.has_drag:
            return (0.0, 0.0, 0.0)
        cl, cq = self._cl, self._cq
        vx = vel_m_s[0] - wind_m_s[0]
        vy = vel_m_s[1] - wind_m_s[1]
        vz = vel_m_s[2] - wind_m_s[2]
        return (-(cl[0] * vx + cq[0] * abs(vx) * vx),
                -(cl[1] * vy + cq[1] * abs(vy) * vy),
                -(cl[2] * vz + cq[2] * abs(vz) * vz))
