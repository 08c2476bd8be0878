"""Legs and the timeline of a trajectory, and the gates that advance it.

A reference is a timeline of *legs*: motion legs (a :class:`~autopilot.navigation.paths.HermitePath`
and a :class:`~autopilot.navigation.speed_profile.SpeedProfile`, evaluated by one compiled kernel)
and hold legs. The active leg has a start time; later legs start when earlier ones end, unless a
*gate* holds them: ``arrive`` (the vehicle within the acceptance radius of the leg's end),
``touchdown`` (the caller reports it), ``never`` (the final hold). :func:`advance` moves the
timeline on from the vehicle's position and reports the markers (mission items) passed.
Pure math: no I/O, no clock.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from autopilot.frames import wrap_pi
from autopilot.navigation import kernels as _kernels
from autopilot.navigation.config import NavigationConfig
from autopilot.navigation.paths import GL_W, GL_X, HermitePath
from autopilot.navigation.speed_profile import SpeedProfile

_kernels.warm_up()  # compiled or loaded at import, never mid-flight

GATE_TIME = "time"  # leg ends when its time is up
GATE_ARRIVE = "arrive"  # ... and the vehicle is within the radius of its end point
GATE_TOUCHDOWN = "touchdown"  # ends when the caller reports touchdown
GATE_NEVER = "never"  # final hold


@dataclass
class Marker:
    """An item reached during a leg: 'start' (at leg start), 'pass' (reference passes s) or 'end'."""

    seq: int
    kind: str
    t_rel_s: float = 0.0
    point: np.ndarray | None = None
    tangent: np.ndarray | None = None
    radius_m: float = 0.0


@dataclass
class Leg:
    end_pos: np.ndarray
    duration_s: float
    gate: str = GATE_TIME
    radius_m: float = 0.0
    path: HermitePath | None = None
    profile: SpeedProfile | None = None
    hold_pos: np.ndarray | None = None
    markers: list[Marker] = field(default_factory=list)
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
            return leg_states_compiled(self.profile, self.path, tau)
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


def leg_states_compiled(profile: "SpeedProfile", path: "HermitePath",
                         tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``path.evaluate(*profile.evaluate(tau))`` in one compiled call (``navigation.kernels``)."""
    tau = np.ascontiguousarray(tau, dtype=float).reshape(-1)
    n = tau.size
    pos, vel, acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    _kernels.leg_states(tau, profile._t0, profile._s0, profile._v0, profile._v1, profile._T,
                        profile.duration_s, profile._s_scale, path._c, path._node_s, path._node_seg,
                        path._node_u, path.length_m, GL_X, GL_W, pos, vel, acc)
    return pos, vel, acc


def yaw_key(t_rel: float, y_from: float, y_target: float, rate_rad_s: float) -> tuple[float, float, float, float]:
    """Ramp from ``y_from`` to the equivalent of ``y_target`` nearest to it (shortest turn)."""
    y_to = y_from + wrap_pi(y_target - y_from)
    return (t_rel, y_from, y_to, 1.5 * abs(y_to - y_from) / rate_rad_s)


def path_leg(path: HermitePath, vmax: Sequence[float], cfg: NavigationConfig, yaw0: float,
              v_start: float = 0.0, gate: str = GATE_ARRIVE, radius: float = 0.0) -> Leg:
    profile = SpeedProfile(path.segment_lengths_m, vmax, cfg.accel_m_s2, v_start)
    return Leg(end_pos=path.points[-1].copy(), duration_s=profile.duration_s, gate=gate, radius_m=radius,
                path=path, profile=profile, yaw0=yaw0)


def hold_leg(pos: np.ndarray, duration: float, yaw: float, gate: str = GATE_TIME) -> Leg:
    p = np.asarray(pos, float).copy()
    return Leg(end_pos=p, duration_s=duration, gate=gate, hold_pos=p, yaw0=yaw)


# ---- timeline ----------------------------------------------------------------------------------


class Timeline:
    """Legs in sequence; the active leg has a start time, later legs start when earlier end."""

    def __init__(self, legs: list[Leg], start_time_s: float) -> None:
        self.legs = legs
        self.active = 0
        self.active_start_s = float(start_time_s)
        #: changes whenever the progress state may change (every :func:`advance`): the key of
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


def vehicle_at(pos: np.ndarray | None, point: np.ndarray, radius: float) -> bool:
    return pos is None or float(np.linalg.norm(pos - point)) <= radius


def progress_key(tl: Timeline) -> tuple:
    """Everything of the progress state that :meth:`Timeline.evaluate` / :meth:`Timeline.yaw`
    read (through :meth:`Timeline.starts`): the active leg, its start, the number of legs, and
    ``last_update_s`` only where ``starts`` uses it (an overdue arrive-gated active leg), as
    the value it uses there."""
    k = tl.active
    legs = tl.legs
    leg = legs[k]
    eff = None
    if (k < len(legs) - 1 and leg.gate == GATE_ARRIVE and math.isfinite(leg.duration_s)):
        eff = max(tl.active_start_s + leg.duration_s, getattr(tl, "last_update_s", -math.inf))
    return (k, tl.active_start_s, len(legs), eff)


def advance(tl: Timeline, t: float, pos: Sequence[float] | None, landed: bool,
             reached: list[int], on_touchdown=None) -> None:
    """Report markers and activate following legs; appends reached seqs to ``reached``.

    ``tl.version`` (the key of the sources' evaluation caches) changes only when the progress
    state that the evaluation reads changed (:func:`progress_key`) or the legs were replaced
    (touchdown), so a reference evaluated before this update at the same time is still valid.
    """
    key0 = progress_key(tl)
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
                    p is None or vehicle_at(p, m.point, m.radius_m)
                    or float(np.dot(p - m.point, m.tangent)) >= 0.0)
            else:  # end
                ok = gate_open(leg, tau, p, landed)
            if not ok:
                break
            reached.append(m.seq)
            leg.next_marker += 1
        if leg.next_marker < len(leg.markers) or not gate_open(leg, tau, p, landed):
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
    if progress_key(tl) != key0:
        tl.version += 1


def gate_open(leg: Leg, tau: float, p: np.ndarray | None, landed: bool) -> bool:
    if leg.gate == GATE_TOUCHDOWN:
        return landed
    if leg.gate == GATE_NEVER:
        return False
    if tau < leg.duration_s:
        return False
    if leg.gate == GATE_ARRIVE:
        return vehicle_at(p, leg.end_pos, leg.radius_m)
    return True
