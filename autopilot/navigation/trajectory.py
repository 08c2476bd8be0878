"""Trajectory generation: validated mission steps -> smooth, time-parametrized reference.

Every source here implements :class:`autopilot.navigation.reference.ReferenceSource`
(``preview(t_s, dt_s, n)`` -> (n, 3) ENU positions at ``t_s + i dt_s``, ``yaw_rad(t_s)``) and
adds ``state(t_s)`` (position, velocity, acceleration, yaw) and ``preview_states``. Pure: no I/O,
no clock reads; time is the caller's simulated time in seconds.

Method
------
A reference is a timeline of *legs*. Each motion leg is a geometric path ``P(s)`` parametrized
by arc length plus a speed profile ``s(t)``:

- Path: piecewise cubic Hermite through the leg's points with **centripetal Catmull-Rom**
  tangents (C1, no cusps or self-intersections, passes through every point); the end segments
  are quadratic (Bessel end condition) and a two-point leg is an exact straight line. The arc-length map is
  computed by Gauss-Legendre quadrature and inverted by Newton's method, so |dP/ds| = 1 to
  ~1e-12 and the speed along the path is exactly the profile's speed. A densely sampled curve
  (the paper's helix every 0.5-1 s, 14-29 deg turns) is reproduced within 0.2-2.4 mm.
- Waypoints are *flown through* without stopping while the turn angle at a waypoint is at most
  ``corner_stop_angle_deg`` (60 deg); the vehicle stops at sharper corners, at waypoints with a
  hold time, and before takeoff, loiter, land and RTL. Legs between stops are one spline.
- Speed profile: each path segment (between two waypoints) is a zone with a speed limit (the
  commanded speed in effect, capped by ``sqrt(lateral_accel / curvature)``). A forward/backward
  pass bounds the speed at zone boundaries by what the tangential acceleration allows; inside a
  zone the speed ramps with a smoothstep (C1 speed, continuous acceleration, peak
  ``accel_m_s2``), cruises at constant speed, and ramps again. So position, velocity and
  acceleration are continuous, and on legs the speed equals the commanded speed exactly.

Mission semantics
-----------------
- TAKEOFF: vertical climb at ``climb_speed_m_s`` to max(item altitude, ``takeoff_min_alt_m``).
- A mission started on the ground whose first position item is not a takeoff climbs vertically
  to that item's altitude first (PX4 behaviour; MAVSDK sends no takeoff item).
- WAYPOINT: flown through (see above) or stopped at; ``hold_s`` holds there.
- LOITER_TIME: stop at the position (or where the vehicle is) and hold ``hold_s``.
- LAND: fly to the position at the current altitude (if given and farther than the acceptance
  radius), then descend at ``land_speed_m_s`` to ``land_floor_m`` and wait there until the
  caller reports touchdown (``update(..., landed=True)``). The descent never leads the vehicle
  (the position given to ``update``) by more than ``land_lead_m``: it waits for the vehicle,
  so on the ground the reference stops that far below it and the controllers' integral action
  is not driven towards the floor while the land detector decides.
- RTL: climb to ``rtl_alt_m`` if lower, fly home at the current altitude, land as above.
- DO_CHANGE_SPEED: applies from the waypoint it follows (cruise, climb or descent speed).
- Yaw: held at the mission's start yaw; an item's explicit yaw (param4) is reached with a
  smoothstep ramp at up to ``yaw_rate_deg_s`` during the leg toward that item.

Progress (``update``): stops are *gated* on the vehicle: the leg after a stop starts only when
the vehicle is within the acceptance radius of the stop (or the caller gives no position), or,
for land/RTL, when the caller reports touchdown; until then the reference holds at the stop.
A waypoint flown through is *reached* when the reference has passed it and the vehicle is
within its acceptance radius or beyond the plane through it normal to the path. DO items are
reached when they take effect. ``update`` returns the items reached, in mission order, once each.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from autopilot.frames import wrap_pi
from autopilot.navigation import kernels as _kernels
from autopilot.navigation.config import NavigationConfig
from autopilot.navigation.mission import PlanStep, SpeedKind, StepKind

_EPS_M = 1e-6
# Waypoints closer than this to the previous point are the same point (MAVLink int quantisation
# is ~1 cm; a takeoff ends within it of a first waypoint straight above the start).
_MERGE_M = 0.01
# 5-point Gauss-Legendre nodes/weights on [0, 1]
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W
_ARC_SUBDIV = 16
_kernels.warm_up()  # compiled or loaded at import, never mid-flight


# ---- reference state ---------------------------------------------------------------------------


@dataclass(frozen=True)
class RefState:
    """Reference at one time: ENU position (m), velocity (m/s), acceleration (m/s^2), yaw (rad)."""

    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    acc_enu_m_s2: np.ndarray
    yaw_rad: float


# ---- speed profile -----------------------------------------------------------------------------


def _ramp_dist(v0: float, v1: float, accel: float) -> float:
    """Distance of a smoothstep speed ramp v0 -> v1 with peak acceleration ``accel``."""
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
            d1, d2 = _ramp_dist(v0, vp, a), _ramp_dist(vp, v1, a)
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


# ---- geometry ----------------------------------------------------------------------------------


class HermitePath:
    """C1 piecewise cubic through ``points`` with derivative ``d0[i]``, ``d1[i]`` (per unit u) at
    the ends of segment i; parametrized by arc length."""

    def __init__(self, points: np.ndarray, d0: np.ndarray, d1: np.ndarray) -> None:
        p = np.asarray(points, float)
        self.points = p
        m = len(p) - 1
        self.n_segments = m
        p0, p1 = p[:-1], p[1:]
        # P(u) = c0 + c1 u + c2 u^2 + c3 u^3
        self._c = np.stack([p0, d0, 3 * (p1 - p0) - 2 * d0 - d1, 2 * (p0 - p1) + d0 + d1], axis=1)  # (m,4,3)
        # arc length tables: per segment, cumulative at _ARC_SUBDIV sub-intervals
        u_nodes = np.linspace(0.0, 1.0, _ARC_SUBDIV + 1)
        h = 1.0 / _ARC_SUBDIV
        uq = u_nodes[:-1, None] + h * _GL_X[None, :]  # (K,5)
        speeds = self._speed(np.repeat(np.arange(m), uq.size), np.tile(uq.ravel(), m)).reshape(m, _ARC_SUBDIV, 5)
        sub = h * (speeds * _GL_W).sum(axis=2)  # (m,K)
        seg_cum = np.concatenate([np.zeros((m, 1)), np.cumsum(sub, axis=1)], axis=1)  # (m,K+1)
        self.segment_lengths_m = seg_cum[:, -1].copy()
        self.seg_start_s = np.concatenate([[0.0], np.cumsum(self.segment_lengths_m)])
        self.length_m = float(self.seg_start_s[-1])
        # flat table of nodes: global s, segment index, u
        self._node_s = (self.seg_start_s[:-1, None] + seg_cum[:, :-1]).ravel()
        self._node_seg = np.repeat(np.arange(m), _ARC_SUBDIV)
        self._node_u = np.tile(u_nodes[:-1], m)

    # -- constructors --
    @classmethod
    def line(cls, a: np.ndarray, b: np.ndarray) -> "HermitePath":
        a, b = np.asarray(a, float), np.asarray(b, float)
        c = b - a
        return cls(np.stack([a, b]), c[None], c[None])

    @classmethod
    def catmull_rom(cls, points: np.ndarray, start_dir: np.ndarray | None = None, alpha: float = 0.5) -> "HermitePath":
        """Centripetal (alpha = 0.5) Catmull-Rom through ``points`` (no two consecutive equal).

        The end segments are quadratic (Bessel end condition); a two-point path is a straight
        line. ``start_dir`` (if given) sets the direction at the start instead.
        """
        q = np.asarray(points, float)
        m = len(q) - 1
        chords = np.diff(q, axis=0)
        clen = np.linalg.norm(chords, axis=1)
        d = clen**alpha
        v = np.zeros_like(q)  # tangent w.r.t. the knot parameter
        v[0] = chords[0] / d[0]
        v[-1] = chords[-1] / d[-1]
        for i in range(1, m):
            v[i] = chords[i - 1] / d[i - 1] - (q[i + 1] - q[i - 1]) / (d[i - 1] + d[i]) + chords[i] / d[i]
        d0 = v[:-1] * d[:, None]
        d1 = v[1:] * d[:, None]
        if m == 1:
            d0[0] = d1[0] = chords[0]  # a straight line
        else:
            # Quadratic (Bessel) end segments: no cubic term, so the curve keeps the curvature of
            # the neighbouring points (a sampled circle stays on the circle to the ends).
            d0[0] = 2.0 * chords[0] - d1[0]
            d1[-1] = 2.0 * chords[-1] - d0[-1]
        if start_dir is not None:
            n = float(np.linalg.norm(start_dir))
            if n > 1e-9:
                d0[0] = np.asarray(start_dir, float) / n * clen[0]
        return cls(q, d0, d1)

    # -- evaluation --
    def _derivs(self, seg: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self._c[seg]  # (n,4,3)
        u = u[:, None]
        p = c[:, 0] + u * (c[:, 1] + u * (c[:, 2] + u * c[:, 3]))
        dp = c[:, 1] + u * (2 * c[:, 2] + 3 * u * c[:, 3])
        ddp = 2 * c[:, 2] + 6 * u * c[:, 3]
        return p, dp, ddp

    def _speed(self, seg: np.ndarray, u: np.ndarray) -> np.ndarray:
        c = self._c[seg]
        uu = u[:, None]
        dp = c[:, 1] + uu * (2 * c[:, 2] + 3 * uu * c[:, 3])
        return np.linalg.norm(dp, axis=1)

    def _locate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length -> (segment, u) with Newton refinement of the quadrature arc length."""
        s = np.clip(s, 0.0, self.length_m)
        j = np.clip(np.searchsorted(self._node_s, s, side="right") - 1, 0, self._node_s.size - 1)
        seg, u_j, s_j = self._node_seg[j], self._node_u[j], self._node_s[j]
        sp = np.maximum(self._speed(seg, u_j), 1e-12)
        u = np.clip(u_j + (s - s_j) / sp, u_j, 1.0)
        for _ in range(4):
            du = (u - u_j)[:, None]
            uq = u_j[:, None] + du * _GL_X[None, :]
            spq = self._speed(np.repeat(seg, 5), uq.ravel()).reshape(-1, 5)
            arc = s_j + du[:, 0] * (spq * _GL_W).sum(axis=1)
            sp = np.maximum(self._speed(seg, u), 1e-12)
            u = np.clip(u - (arc - s) / sp, 0.0, 1.0)
        return seg, u

    def evaluate(self, s: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration for arc length s, speed v, tangential accel a."""
        seg, u = self._locate(np.asarray(s, float))
        p, dp, ddp = self._derivs(seg, u)
        n = np.maximum(np.linalg.norm(dp, axis=1), 1e-12)[:, None]
        t = dp / n
        curv = (ddp - t * (t * ddp).sum(axis=1, keepdims=True)) / n**2  # d2P/ds2
        v = np.asarray(v, float)[:, None]
        a = np.asarray(a, float)[:, None]
        return p, t * v, t * a + curv * v * v

    def max_curvature(self, seg: int, samples: int = 9) -> float:
        u = np.linspace(0.0, 1.0, samples)
        _, dp, ddp = self._derivs(np.full(samples, seg), u)
        n = np.maximum(np.linalg.norm(dp, axis=1), 1e-12)
        return float(np.max(np.linalg.norm(np.cross(dp, ddp), axis=1) / n**3))


# ---- legs --------------------------------------------------------------------------------------

GATE_TIME = "time"  # leg ends when its time is up
GATE_ARRIVE = "arrive"  # ... and the vehicle is within the radius of its end point
GATE_TOUCHDOWN = "touchdown"  # ends when the caller reports touchdown
GATE_NEVER = "never"  # final hold


@dataclass
class _Marker:
    """An item reached during a leg: 'start' (at leg start), 'pass' (reference passes s) or 'end'."""

    seq: int
    kind: str
    t_rel_s: float = 0.0
    point: np.ndarray | None = None
    tangent: np.ndarray | None = None
    radius_m: float = 0.0


@dataclass
class _Leg:
    end_pos: np.ndarray
    duration_s: float
    gate: str = GATE_TIME
    radius_m: float = 0.0
    path: HermitePath | None = None
    profile: SpeedProfile | None = None
    hold_pos: np.ndarray | None = None
    markers: list[_Marker] = field(default_factory=list)
    hold_seq: int | None = None
    yaw_keys: list[tuple[float, float, float, float]] = field(default_factory=list)  # (t_rel, from, to, T)
    yaw0: float = 0.0
    next_marker: int = 0  # markers before this index have been reported

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.path is None or self.profile is None:
            n = tau.size
            pos = np.tile(self.hold_pos if self.hold_pos is not None else self.end_pos, (n, 1))
            return pos, np.zeros((n, 3)), np.zeros((n, 3))
        if _kernels.AVAILABLE:
            return _leg_states_compiled(self.profile, self.path, tau)
        s, v, a = self.profile.evaluate(tau)
        return self.path.evaluate(s, v, a)

    def yaw(self, tau: float) -> float:
        y = self.yaw0
        for t_rel, y_from, y_to, T in self.yaw_keys:
            if tau < t_rel:
                break
            x = 1.0 if T <= 0.0 else min(1.0, (tau - t_rel) / T)
            y = y_from + (y_to - y_from) * (3 * x * x - 2 * x**3)
        return y

    @property
    def yaw_end(self) -> float:
        return self.yaw_keys[-1][2] if self.yaw_keys else self.yaw0


def _leg_states_compiled(profile: "SpeedProfile", path: "HermitePath",
                         tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``path.evaluate(*profile.evaluate(tau))`` in one compiled call (``navigation.kernels``)."""
    tau = np.ascontiguousarray(tau, dtype=float).reshape(-1)
    n = tau.size
    pos, vel, acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    _kernels.leg_states(tau, profile._t0, profile._s0, profile._v0, profile._v1, profile._T,
                        profile.duration_s, profile._s_scale, path._c, path._node_s, path._node_seg,
                        path._node_u, path.length_m, _GL_X, _GL_W, pos, vel, acc)
    return pos, vel, acc


def _yaw_key(t_rel: float, y_from: float, y_target: float, rate_rad_s: float) -> tuple[float, float, float, float]:
    """Ramp from ``y_from`` to the equivalent of ``y_target`` nearest to it (shortest turn)."""
    y_to = y_from + wrap_pi(y_target - y_from)
    return (t_rel, y_from, y_to, 1.5 * abs(y_to - y_from) / rate_rad_s)


def _path_leg(path: HermitePath, vmax: Sequence[float], cfg: NavigationConfig, yaw0: float,
              v_start: float = 0.0, gate: str = GATE_ARRIVE, radius: float = 0.0) -> _Leg:
    profile = SpeedProfile(path.segment_lengths_m, vmax, cfg.accel_m_s2, v_start)
    return _Leg(end_pos=path.points[-1].copy(), duration_s=profile.duration_s, gate=gate, radius_m=radius,
                path=path, profile=profile, yaw0=yaw0)


def _hold_leg(pos: np.ndarray, duration: float, yaw: float, gate: str = GATE_TIME) -> _Leg:
    p = np.asarray(pos, float).copy()
    return _Leg(end_pos=p, duration_s=duration, gate=gate, hold_pos=p, yaw0=yaw)


# ---- timeline ----------------------------------------------------------------------------------


class _Timeline:
    """Legs in sequence; the active leg has a start time, later legs start when earlier end."""

    def __init__(self, legs: list[_Leg], start_time_s: float) -> None:
        self.legs = legs
        self.active = 0
        self.active_start_s = float(start_time_s)
        #: changes whenever the progress state may change (every :func:`_advance`): the key of
        #: the sources' evaluation caches
        self.version = 0

    def starts(self, t_end: float) -> list[tuple[int, float]]:
        """(leg index, start time) of the active and tentative legs up to ``t_end``."""
        out = [(self.active, self.active_start_s)]
        t = self.active_start_s
        for k in range(self.active, len(self.legs) - 1):
            leg = self.legs[k]
            if leg.gate in (GATE_TOUCHDOWN, GATE_NEVER) or not math.isfinite(leg.duration_s):
                break
            t += leg.duration_s
            if k == self.active and leg.gate == GATE_ARRIVE:
                # Overdue (the vehicle has not arrived yet): the next leg starts no earlier
                # than the latest update.
                t = max(t, getattr(self, "last_update_s", -math.inf))
            if t > t_end:
                break
            out.append((k + 1, t))
        return out

    def evaluate(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        times = np.asarray(times, float)
        n = times.size
        starts = self.starts(float(times.max()) if n else self.active_start_s)
        if len(starts) == 1:  # one leg (the common case): no per-leg split
            k, t0 = starts[0]
            return self.legs[k].evaluate(times - t0)
        if n == 1:  # one time (the flight core's reference point): the last leg started by then
            t = float(times.flat[0])
            j = max(0, min(bisect.bisect_right([s for _, s in starts], t) - 1, len(starts) - 1))
            k, t0 = starts[j]
            return self.legs[k].evaluate(times.reshape(1) - t0)
        pos, vel, acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        bounds = np.array([s for _, s in starts])
        flat = times.reshape(-1)
        if times.ndim == 1 and bool(np.all(flat[1:] >= flat[:-1])):
            # ascending times (a preview): leg j takes the slice bounds[j] <= t < bounds[j + 1]
            # (before the first start: leg 0), the same split as below without masks
            cuts = [0, *np.searchsorted(flat, bounds[1:], side="left").tolist(), n]
            for j in range(len(starts)):
                a0, a1 = cuts[j], cuts[j + 1]
                if a1 > a0:
                    k, t0 = starts[j]
                    pos[a0:a1], vel[a0:a1], acc[a0:a1] = self.legs[k].evaluate(flat[a0:a1] - t0)
            return pos, vel, acc
        idx = np.clip(np.searchsorted(bounds, times, side="right") - 1, 0, len(starts) - 1)
        for j in np.unique(idx):
            k, t0 = starts[j]
            sel = idx == j
            p, v, a = self.legs[k].evaluate(times[sel] - t0)
            pos[sel], vel[sel], acc[sel] = p, v, a
        return pos, vel, acc

    def yaw(self, t: float) -> float:
        starts = self.starts(t)
        k, t0 = starts[-1]
        for kk, tt in starts:
            if tt <= t:
                k, t0 = kk, tt
        return wrap_pi(self.legs[k].yaw(max(t - t0, 0.0)))


class _SourceBase:
    """preview / yaw_rad / state over a :class:`_Timeline` (the ReferenceSource protocol).

    The last evaluation (its times, bit for bit) and the last yaw are cached until the timeline's
    progress state changes (``_Timeline.version``) or the timeline is replaced: the flight core,
    the commander and the telemetry evaluate the same time several times per frame. Callers get
    copies of the cached arrays (no aliasing).
    """

    _tl: _Timeline
    _eval_cache: tuple | None = None  # (timeline, version, times bytes, (pos, vel, acc))
    _yaw_cache: tuple | None = None  # (timeline, version, t_s.hex(), yaw)

    def _cached(self, slot: str, key: Any, compute: Callable[[], Any]) -> Any:
        """``compute()`` through the one-entry cache in attribute ``slot``, valid while the
        timeline and its progress version are the same and ``key`` matches."""
        tl = self._tl
        c = getattr(self, slot)
        if c is not None and c[0] is tl and c[1] == tl.version and c[2] == key:
            return c[3]
        out = compute()
        setattr(self, slot, (tl, tl.version, key, out))
        return out

    def _evaluate(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``self._tl.evaluate(times)`` through the one-entry cache; the caller must copy."""
        times = np.asarray(times, float)  # what _Timeline.evaluate does first
        return self._cached("_eval_cache", times.tobytes(), lambda: self._tl.evaluate(times))

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray:
        """Positions at t_s + i dt_s, i = 0..n-1, shape (n, 3), ENU (m)."""
        return self._evaluate(t_s + dt_s * np.arange(n))[0].copy()

    def preview_states(self, t_s: float, dt_s: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions, velocities, accelerations), each (n, 3), at t_s + i dt_s."""
        p, v, a = self._evaluate(t_s + dt_s * np.arange(n))
        return p.copy(), v.copy(), a.copy()

    def yaw_rad(self, t_s: float) -> float:
        """Yaw reference psi (rad, ENU, wrapped to (-pi, pi])."""
        tl = self._tl
        if type(t_s) is not float:
            return tl.yaw(t_s)
        # keyed bit for bit (0.0 and -0.0 differ)
        return self._cached("_yaw_cache", t_s.hex(), lambda: tl.yaw(t_s))

    def state(self, t_s: float) -> RefState:
        p, v, a = self._evaluate(np.array([t_s]))
        return RefState(p[0].copy(), v[0].copy(), a[0].copy(), self.yaw_rad(t_s))

    def position(self, t_s: float) -> np.ndarray:
        return self.preview(t_s, 0.0, 1)[0]

    def velocity(self, t_s: float) -> np.ndarray:
        return self._evaluate(np.array([t_s]))[1][0].copy()


# ---- simple sources ----------------------------------------------------------------------------


class HoldSource(_SourceBase):
    """Hold a position and yaw; :meth:`braking` first brings a moving reference smoothly to rest."""

    def __init__(self, pos_enu_m: Sequence[float], yaw_rad: float, start_time_s: float = 0.0) -> None:
        self.hold_pos_enu_m = np.asarray(pos_enu_m, float).reshape(3).copy()
        self._tl = _Timeline([_hold_leg(self.hold_pos_enu_m, math.inf, yaw_rad, GATE_NEVER)], start_time_s)

    @classmethod
    def braking(cls, pos_enu_m: Sequence[float], vel_enu_m_s: Sequence[float], yaw_rad: float,
                start_time_s: float, cfg: NavigationConfig) -> "HoldSource":
        """Decelerate along the current velocity (smooth ramp at ``accel_m_s2``), then hold."""
        p = np.asarray(pos_enu_m, float).reshape(3)
        v = np.asarray(vel_enu_m_s, float).reshape(3)
        speed = float(np.linalg.norm(v))
        if speed < 1e-3:
            return cls(p, yaw_rad, start_time_s)
        stop = p + v / speed * _ramp_dist(speed, 0.0, cfg.accel_m_s2)
        self = cls(stop, yaw_rad, start_time_s)
        leg = _path_leg(HermitePath.line(p, stop), [speed], cfg, yaw_rad, v_start=speed, gate=GATE_TIME)
        self._tl = _Timeline([leg, _hold_leg(stop, math.inf, yaw_rad, GATE_NEVER)], start_time_s)
        return self

    def update(self, t_s: float, pos_enu_m: Sequence[float] | None = None, landed: bool = False) -> list[int]:
        _advance(self._tl, t_s, pos_enu_m, landed, [])
        return []


class GotoSource(_SourceBase):
    """GUIDED go-to: fly from the current reference state to ``target`` at ``speed``, then hold.

    If the reference is moving (``start_vel``), the path leaves along that velocity (cubic
    Hermite bending toward the target) and starts at that speed, so the reference stays C1.
    ``yaw_rad`` None keeps ``start_yaw``.
    """

    def __init__(self, start_pos_enu_m: Sequence[float], target_enu_m: Sequence[float], start_time_s: float,
                 cfg: NavigationConfig, speed_m_s: float | None = None, start_yaw_rad: float = 0.0,
                 yaw_rad: float | None = None, start_vel_enu_m_s: Sequence[float] | None = None,
                 acceptance_radius_m: float | None = None) -> None:
        p0 = np.asarray(start_pos_enu_m, float).reshape(3)
        self.target_enu_m = np.asarray(target_enu_m, float).reshape(3).copy()
        speed = float(speed_m_s if speed_m_s is not None else cfg.cruise_speed_m_s)
        radius = acceptance_radius_m if acceptance_radius_m is not None else cfg.acceptance_radius_m
        v0 = np.zeros(3) if start_vel_enu_m_s is None else np.asarray(start_vel_enu_m_s, float).reshape(3)
        v0n = float(np.linalg.norm(v0))
        legs: list[_Leg] = []
        yaw_end = start_yaw_rad if yaw_rad is None else yaw_rad
        if np.linalg.norm(self.target_enu_m - p0) > _EPS_M:
            if v0n > 1e-3:
                path = HermitePath.catmull_rom(np.stack([p0, self.target_enu_m]), start_dir=v0)
            else:
                path = HermitePath.line(p0, self.target_enu_m)
            vmax = _curvature_limited([speed], path, cfg)
            leg = _path_leg(path, vmax, cfg, start_yaw_rad, v_start=v0n, gate=GATE_ARRIVE, radius=radius)
            if yaw_rad is not None:
                leg.yaw_keys.append(_yaw_key(0.0, start_yaw_rad, yaw_rad, math.radians(cfg.yaw_rate_deg_s)))
                yaw_end = leg.yaw_end
            legs.append(leg)
        hold = _hold_leg(self.target_enu_m, math.inf, yaw_end, GATE_NEVER)
        if not legs and yaw_rad is not None:
            hold.yaw_keys.append(_yaw_key(0.0, start_yaw_rad, yaw_rad, math.radians(cfg.yaw_rate_deg_s)))
        legs.append(hold)
        self._tl = _Timeline(legs, start_time_s)
        self.reached = False

    def update(self, t_s: float, pos_enu_m: Sequence[float] | None = None, landed: bool = False) -> list[int]:
        """Advance; ``reached`` becomes True once the target is reached (gated on the vehicle)."""
        _advance(self._tl, t_s, pos_enu_m, landed, [])
        self.reached = self._tl.active == len(self._tl.legs) - 1
        return []


def _curvature_limited(speeds: Sequence[float], path: HermitePath, cfg: NavigationConfig) -> list[float]:
    out = []
    for i, v in enumerate(speeds):
        k = path.max_curvature(i)
        out.append(min(v, math.sqrt(cfg.lateral_accel_m_s2 / k)) if k > 1e-9 else v)
    return out


# ---- progress ----------------------------------------------------------------------------------


def _vehicle_at(pos: np.ndarray | None, point: np.ndarray, radius: float) -> bool:
    return pos is None or float(np.linalg.norm(pos - point)) <= radius


def _progress_key(tl: _Timeline) -> tuple:
    """Everything of the progress state that :meth:`_Timeline.evaluate` / :meth:`_Timeline.yaw`
    read (through :meth:`_Timeline.starts`): the active leg, its start, the number of legs, and
    ``last_update_s`` only where ``starts`` uses it (an overdue arrive-gated active leg), as
    the value it uses there."""
    k = tl.active
    legs = tl.legs
    leg = legs[k]
    eff = None
    if (k < len(legs) - 1 and leg.gate == GATE_ARRIVE and math.isfinite(leg.duration_s)):
        eff = max(tl.active_start_s + leg.duration_s, getattr(tl, "last_update_s", -math.inf))
    return (k, tl.active_start_s, len(legs), eff)


def _advance(tl: _Timeline, t: float, pos: Sequence[float] | None, landed: bool,
             reached: list[int], on_touchdown=None) -> None:
    """Report markers and activate following legs; appends reached seqs to ``reached``.

    ``tl.version`` (the key of the sources' evaluation caches) changes only when the progress
    state that the evaluation reads changed (:func:`_progress_key`) or the legs were replaced
    (touchdown), so a reference evaluated before this update at the same time is still valid.
    """
    key0 = _progress_key(tl)
    p = None if pos is None else np.asarray(pos, float).reshape(3)
    last_t = getattr(tl, "last_update_s", -math.inf)
    lead = getattr(tl, "land_lead_m", math.inf)
    leg = tl.legs[tl.active]
    if (p is not None and leg.gate == GATE_TOUCHDOWN and leg.path is not None and math.isfinite(last_t)
            and t > last_t and math.isfinite(lead)):
        z_ref = float(leg.evaluate(np.array([t - tl.active_start_s]))[0][0][2])
        if z_ref < float(p[2]) - lead:
            tl.active_start_s += t - last_t  # the descent waits for the vehicle
    while True:
        leg = tl.legs[tl.active]
        tau = t - tl.active_start_s
        while leg.next_marker < len(leg.markers):
            m = leg.markers[leg.next_marker]
            if m.kind == "start":
                ok = True
            elif m.kind == "pass":
                ok = tau >= m.t_rel_s and (
                    p is None or _vehicle_at(p, m.point, m.radius_m)
                    or float(np.dot(p - m.point, m.tangent)) >= 0.0)
            else:  # end
                ok = _gate_open(leg, tau, p, landed)
            if not ok:
                break
            reached.append(m.seq)
            leg.next_marker += 1
        if leg.next_marker < len(leg.markers) or not _gate_open(leg, tau, p, landed):
            break
        if leg.gate == GATE_TOUCHDOWN and on_touchdown is not None:
            tl.last_t_touch = t
            tl.version += 1  # legs may be replaced: cached evaluations are stale
            on_touchdown(tl, p)  # may append the continuation legs
        if tl.active >= len(tl.legs) - 1:
            break
        planned_end = tl.active_start_s + leg.duration_s
        if leg.gate == GATE_TOUCHDOWN:
            new_start = t
        else:
            # On time when this is the first update at/after the planned end; otherwise the
            # gate held the leg (the vehicle was late) and the next leg starts now.
            new_start = planned_end if last_t < planned_end else t
        tl.active += 1
        tl.active_start_s = min(new_start, t)
    tl.last_update_s = t
    if _progress_key(tl) != key0:
        tl.version += 1


def _gate_open(leg: _Leg, tau: float, p: np.ndarray | None, landed: bool) -> bool:
    if leg.gate == GATE_TOUCHDOWN:
        return landed
    if leg.gate == GATE_NEVER:
        return False
    if tau < leg.duration_s:
        return False
    if leg.gate == GATE_ARRIVE:
        return _vehicle_at(p, leg.end_pos, leg.radius_m)
    return True


# ---- mission trajectory --------------------------------------------------------------------------


class MissionTrajectory(_SourceBase):
    """The reference for flying mission ``steps`` (e.g. ``MissionStore.remaining_steps()``).

    Args:
        steps: validated plan steps, flown in order.
        cfg: navigation settings.
        start_time_s: simulated time (s) at which the mission starts.
        start_pos_enu_m: where the reference starts (the vehicle's position), at rest.
        start_yaw_rad: yaw held until an item sets another.
        on_ground: the vehicle is landed (implicit takeoff before the first position item).
        cruise_speed_m_s: speed in effect at start (default ``cfg.cruise_speed_m_s``).

    Call :meth:`update` every control step with the vehicle position; it returns the seqs
    reached since the last call (MISSION_ITEM_REACHED), in order. ``current_seq`` and
    ``complete`` give MISSION_CURRENT.
    """

    def __init__(self, steps: Sequence[PlanStep], cfg: NavigationConfig, start_time_s: float,
                 start_pos_enu_m: Sequence[float], start_yaw_rad: float = 0.0, on_ground: bool = False,
                 cruise_speed_m_s: float | None = None, home_enu_m: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.cfg = cfg
        self.steps = tuple(steps)
        self.home_enu_m = np.asarray(home_enu_m, float).reshape(3)
        self._speed = {
            SpeedKind.CRUISE: float(cruise_speed_m_s if cruise_speed_m_s is not None else cfg.cruise_speed_m_s),
            SpeedKind.CLIMB: cfg.climb_speed_m_s,
            SpeedKind.DESCENT: cfg.land_speed_m_s,
        }
        self._next_step = 0
        self.reached_seqs: list[int] = []
        self._last_seq: int | None = self.steps[-1].seq if self.steps else None
        legs = self._compile(np.asarray(start_pos_enu_m, float).reshape(3), float(start_yaw_rad), on_ground)
        self._tl = _Timeline(legs, start_time_s)
        self._tl.land_lead_m = float(getattr(cfg, "land_lead_m", math.inf))

    # -- progress --
    @property
    def complete(self) -> bool:
        """The mission is finished (holding at the end, or landed after a final land/RTL)."""
        tl = self._tl
        leg = tl.legs[tl.active]
        return tl.active == len(tl.legs) - 1 and leg.gate == GATE_NEVER and \
            leg.next_marker >= len(leg.markers) and self._next_step >= len(self.steps)

    @property
    def current_seq(self) -> int | None:
        """Seq of the item in progress (the last item once complete; None for an empty mission)."""
        if self.complete:
            return self._last_seq
        tl = self._tl
        leg = tl.legs[tl.active]
        if leg.next_marker < len(leg.markers):
            return leg.markers[leg.next_marker].seq
        if leg.hold_seq is not None:
            return leg.hold_seq
        for later in tl.legs[tl.active + 1:]:
            if later.markers:
                return later.markers[0].seq
            if later.hold_seq is not None:
                return later.hold_seq
        return self._last_seq

    def update(self, t_s: float, pos_enu_m: Sequence[float] | None = None, landed: bool = False) -> list[int]:
        """Advance progress to ``t_s``; returns the seqs reached since the last call, in order.

        ``pos_enu_m`` None: progress follows the reference alone (open loop); ``landed``: the
        caller's touchdown detection (ends land and RTL).
        """
        reached: list[int] = []
        _advance(self._tl, t_s, pos_enu_m, landed, reached, self._on_touchdown)
        self.reached_seqs.extend(reached)
        return reached

    def _on_touchdown(self, tl: _Timeline, p: np.ndarray | None) -> None:
        leg = tl.legs[tl.active]
        del tl.legs[tl.active + 1:]
        if self._next_step >= len(self.steps):  # done: hold where the reference is (continuous)
            here = leg.evaluate(np.array([max(tl.last_t_touch - tl.active_start_s, 0.0)]))[0][0]
            tl.legs.append(_hold_leg(here, math.inf, leg.yaw_end, GATE_NEVER))
            return
        ground = leg.end_pos.copy()
        ground[2] = float(p[2]) if p is not None else 0.0
        tl.legs.extend(self._compile(ground, leg.yaw_end, on_ground=True))

    # -- compilation --
    def _compile(self, pos: np.ndarray, yaw: float, on_ground: bool) -> list[_Leg]:
        """Legs from step ``_next_step`` on, up to and including the first landing (or the end)."""
        cfg = self.cfg
        legs: list[_Leg] = []
        pending: list[_Marker] = []  # DO items waiting for the next leg's start
        yaw_rate = math.radians(cfg.yaw_rate_deg_s)
        steps = self.steps

        def push(leg: _Leg) -> None:
            nonlocal pending, pos, yaw
            leg.markers[:0] = pending
            pending = []
            legs.append(leg)
            pos = leg.end_pos.copy()
            yaw = leg.yaw_end

        def vertical(target_z: float, speed: float, seq: int | None, end_marker: bool, gate: str = GATE_ARRIVE,
                     radius: float | None = None, yaw_target: float | None = None) -> None:
            target = np.array([pos[0], pos[1], target_z])
            r = cfg.acceptance_radius_m if radius is None else radius
            if abs(target_z - pos[2]) > _EPS_M:
                leg = _path_leg(HermitePath.line(pos, target), [speed], cfg, yaw, gate=gate, radius=r)
            else:
                leg = _hold_leg(target, 0.0, yaw, gate=gate if gate != GATE_ARRIVE else GATE_TIME)
                leg.radius_m = r
            leg.hold_seq = seq
            if end_marker and seq is not None:
                leg.markers.append(_Marker(seq, "end"))
            if yaw_target is not None:
                leg.yaw_keys.append(_yaw_key(0.0, yaw, yaw_target, yaw_rate))
            push(leg)

        def horizontal(target: np.ndarray, seq: int) -> None:
            if np.linalg.norm(target - pos) <= _EPS_M:
                return
            path = HermitePath.line(pos, target)
            leg = _path_leg(path, _curvature_limited([self._speed[SpeedKind.CRUISE]], path, cfg), cfg, yaw,
                            gate=GATE_ARRIVE, radius=cfg.acceptance_radius_m)
            leg.hold_seq = seq
            push(leg)

        def land_here(seq: int, yaw_target: float | None) -> None:
            vertical(cfg.land_floor_m, self._speed[SpeedKind.DESCENT], seq, True, gate=GATE_TOUCHDOWN,
                     yaw_target=yaw_target)

        def takeoff_to(z: float, seq: int, marker: bool, yaw_target: float | None = None) -> None:
            nonlocal on_ground
            vertical(max(z, cfg.takeoff_min_alt_m) if on_ground or marker else z,
                     self._speed[SpeedKind.CLIMB], seq, marker, yaw_target=yaw_target)
            on_ground = False

        i = self._next_step
        while i < len(steps):
            st = steps[i]
            if st.kind == StepKind.CHANGE_SPEED:
                self._apply_speed(st)
                pending.append(_Marker(st.seq, "start"))
                i += 1
                continue
            if st.kind == StepKind.TAKEOFF:
                alt = max(st.pos_enu_m[2], cfg.takeoff_min_alt_m)  # type: ignore[index]
                if alt > pos[2]:
                    takeoff_to(alt, st.seq, True, st.yaw_rad)
                else:  # already above: reached at once
                    vertical(pos[2], self._speed[SpeedKind.CLIMB], st.seq, True, yaw_target=st.yaw_rad)
                on_ground = False
                i += 1
                continue
            if st.kind in (StepKind.WAYPOINT, StepKind.LOITER_TIME):
                target = None if st.pos_enu_m is None else np.array(st.pos_enu_m)
                if on_ground:
                    takeoff_to(target[2] if target is not None else cfg.takeoff_min_alt_m, st.seq, False)
                if target is None:  # loiter here
                    leg = _hold_leg(pos, st.hold_s, yaw)
                    leg.markers.append(_Marker(st.seq, "start"))
                    leg.hold_seq = st.seq
                    push(leg)
                    i += 1
                    continue
                i = self._chain(i, pos, yaw, push)
                last = steps[i - 1]  # the chain ends on a waypoint (trailing DO items are left)
                if last.hold_s > 0.0:
                    leg = _hold_leg(pos, last.hold_s, yaw)
                    leg.hold_seq = last.seq
                    push(leg)
                continue
            if st.kind == StepKind.LAND:
                if st.pos_enu_m is not None:
                    target = np.array([st.pos_enu_m[0], st.pos_enu_m[1], pos[2]])
                    if math.hypot(*(target - pos)[:2]) > cfg.acceptance_radius_m:
                        horizontal(target, st.seq)
                land_here(st.seq, st.yaw_rad)
                self._next_step = i + 1
                return legs
            if st.kind == StepKind.RTL:
                home = self.home_enu_m
                far = math.hypot(*(home - pos)[:2]) > cfg.acceptance_radius_m
                if far and pos[2] < home[2] + cfg.rtl_alt_m:
                    vertical(home[2] + cfg.rtl_alt_m, self._speed[SpeedKind.CLIMB], st.seq, False)
                if far:
                    horizontal(np.array([home[0], home[1], pos[2]]), st.seq)
                land_here(st.seq, None)
                self._next_step = i + 1
                return legs
            raise ValueError(f"unsupported plan step {st.kind}")  # pragma: no cover
        self._next_step = len(steps)
        push(_hold_leg(pos, math.inf, yaw, GATE_NEVER))
        return legs

    def _apply_speed(self, st: PlanStep) -> None:
        defaults = {SpeedKind.CRUISE: self.cfg.cruise_speed_m_s, SpeedKind.CLIMB: self.cfg.climb_speed_m_s,
                    SpeedKind.DESCENT: self.cfg.land_speed_m_s}
        if st.speed_reset:
            self._speed[st.speed_kind] = defaults[st.speed_kind]
        elif st.speed_m_s is not None:
            self._speed[st.speed_kind] = st.speed_m_s

    def _chain(self, i: int, pos: np.ndarray, yaw: float, push) -> int:
        """Build one spline leg from ``pos`` through waypoints from step i; return the next step index."""
        cfg = self.cfg
        steps = self.steps
        pts = [pos.copy()]
        seg_speed: list[float] = []  # cruise speed per segment
        # items per point index: (step, point index) for markers
        entries: list[tuple[PlanStep, int]] = []
        yaw_targets: list[tuple[int, float]] = []  # (point index, yaw)
        cos_stop = math.cos(math.radians(cfg.corner_stop_angle_deg))
        undo: tuple[int, int, dict] | None = None  # DO items not yet followed by a waypoint
        j = i
        while j < len(steps):
            st = steps[j]
            if st.kind == StepKind.CHANGE_SPEED:
                # Part of the chain only if a waypoint follows before any other nav item.
                k = j
                while k < len(steps) and steps[k].kind == StepKind.CHANGE_SPEED:
                    k += 1
                if k >= len(steps) or steps[k].kind != StepKind.WAYPOINT or len(pts) == 1:
                    break
                if undo is None:
                    undo = (j, len(entries), dict(self._speed))
                self._apply_speed(st)
                entries.append((st, len(pts) - 1))
                j += 1
                continue
            if st.kind not in (StepKind.WAYPOINT, StepKind.LOITER_TIME) or st.pos_enu_m is None:
                break
            p = np.array(st.pos_enu_m)
            new_point = np.linalg.norm(p - pts[-1]) > _MERGE_M
            if len(pts) >= 2 and new_point:  # corner check at the previous point
                a = pts[-1] - pts[-2]
                b = p - pts[-1]
                if float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)) < cos_stop:
                    break
            if new_point:
                pts.append(p)
                seg_speed.append(self._speed[SpeedKind.CRUISE])
            entries.append((st, len(pts) - 1))
            undo = None
            if st.yaw_rad is not None:
                yaw_targets.append((len(pts) - 1, st.yaw_rad))
            j += 1
            if st.hold_s > 0.0 or st.kind == StepKind.LOITER_TIME:
                break
        if undo is not None:  # trailing DO items belong to the next leg
            j, n_keep, speeds = undo
            del entries[n_keep:]
            self._speed = speeds
        last_step, _ = entries[-1]
        radius = last_step.acceptance_radius_m or cfg.acceptance_radius_m
        if len(pts) == 1:  # every waypoint is where we are (within the merge distance)
            target = np.array(last_step.pos_enu_m) if last_step.pos_enu_m is not None else pos
            if np.linalg.norm(target - pos) > _EPS_M:
                # a few millimetres off: a short straight leg, so the flight ends on the waypoint
                path = HermitePath.line(pos, target)
                leg = _path_leg(path, [self._speed[SpeedKind.CRUISE]], cfg, yaw, gate=GATE_ARRIVE, radius=radius)
                for n_e, (st, _) in enumerate(entries):
                    leg.markers.append(_Marker(st.seq, "end" if n_e == len(entries) - 1 else "start"))
            else:
                leg = _hold_leg(pos, 0.0, yaw, GATE_ARRIVE)
                leg.radius_m = radius
                for st, _ in entries:
                    leg.markers.append(_Marker(st.seq, "start"))
            push(leg)
            return j
        path = HermitePath.catmull_rom(np.stack(pts))
        vmax = _curvature_limited(seg_speed, path, cfg)
        leg = _path_leg(path, vmax, cfg, yaw, gate=GATE_ARRIVE, radius=radius)
        prof = leg.profile
        assert prof is not None
        s_pts = path.seg_start_s  # arc length at each point
        t_pts = prof.time_at(s_pts)
        tangents = path.evaluate(s_pts, np.ones(s_pts.size), np.zeros(s_pts.size))[1]
        for n_e, (st, k) in enumerate(entries):
            if n_e == len(entries) - 1:
                leg.markers.append(_Marker(st.seq, "end"))
            elif k == 0:
                leg.markers.append(_Marker(st.seq, "start"))
            else:
                r = st.acceptance_radius_m or cfg.acceptance_radius_m
                leg.markers.append(_Marker(st.seq, "pass", float(t_pts[k]), pts[k], tangents[k], r))
        yaw_rate = math.radians(self.cfg.yaw_rate_deg_s)
        y = yaw
        for k, y_target in yaw_targets:
            t_rel = float(t_pts[k - 1]) if k >= 1 else 0.0
            key = _yaw_key(t_rel, y, y_target, yaw_rate)
            leg.yaw_keys.append(key)
            y = key[2]
        push(leg)
        return j


# ---- mode helpers ------------------------------------------------------------------------------


def takeoff_trajectory(cfg: NavigationConfig, t_s: float, pos_enu_m: Sequence[float], yaw_rad: float,
                       alt_m: float) -> MissionTrajectory:
    """Commanded takeoff (MAV_CMD_NAV_TAKEOFF outside a mission): climb to ``alt_m`` above home."""
    step = PlanStep(0, StepKind.TAKEOFF, (math.nan, math.nan, float(alt_m)))
    return MissionTrajectory([step], cfg, t_s, pos_enu_m, yaw_rad, on_ground=True)


def land_trajectory(cfg: NavigationConfig, t_s: float, pos_enu_m: Sequence[float], yaw_rad: float) -> MissionTrajectory:
    """LAND mode: descend where the vehicle is until touchdown (``complete`` after it)."""
    return MissionTrajectory([PlanStep(0, StepKind.LAND)], cfg, t_s, pos_enu_m, yaw_rad)


def rtl_trajectory(cfg: NavigationConfig, t_s: float, pos_enu_m: Sequence[float], yaw_rad: float,
                   home_enu_m: Sequence[float] = (0.0, 0.0, 0.0)) -> MissionTrajectory:
    """RTL mode: climb to ``rtl_alt_m`` if lower, fly home, land."""
    return MissionTrajectory([PlanStep(0, StepKind.RTL)], cfg, t_s, pos_enu_m, yaw_rad, home_enu_m=home_enu_m)
