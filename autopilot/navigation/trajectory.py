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

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from autopilot.navigation.config import NavigationConfig
from autopilot.navigation.mission import PlanStep, SpeedKind, StepKind
from autopilot.navigation.paths import HermitePath
from autopilot.navigation.speed_profile import ramp_dist
from autopilot.navigation.timeline import (
    GATE_ARRIVE,
    GATE_NEVER,
    GATE_TIME,
    GATE_TOUCHDOWN,
    Leg,
    Marker,
    Timeline,
    advance,
    hold_leg,
    path_leg,
    yaw_key,
)

_EPS_M = 1e-6
# Waypoints closer than this to the previous point are the same point (MAVLink int quantisation
# is ~1 cm; a takeoff ends within it of a first waypoint straight above the start).
_MERGE_M = 0.01


# ---- reference state ---------------------------------------------------------------------------


@dataclass(frozen=True)
class RefState:
    """Reference at one time: ENU position (m), velocity (m/s), acceleration (m/s^2), yaw (rad)."""

    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    acc_enu_m_s2: np.ndarray
    yaw_rad: float


class _SourceBase:
    """preview / yaw_rad / state over a :class:`Timeline` (the ReferenceSource protocol).

    The last evaluation (its times, bit for bit) and the last yaw are cached until the timeline's
    progress state changes (``Timeline.version``) or the timeline is replaced: the flight core,
    the commander and the telemetry evaluate the same time several times per frame. Callers get
    copies of the cached arrays (no aliasing).
    """

    _tl: Timeline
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
        times = np.asarray(times, float)  # what Timeline.evaluate does first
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
        self._tl = Timeline([hold_leg(self.hold_pos_enu_m, math.inf, yaw_rad, GATE_NEVER)], start_time_s)

    @classmethod
    def braking(cls, pos_enu_m: Sequence[float], vel_enu_m_s: Sequence[float], yaw_rad: float,
                start_time_s: float, cfg: NavigationConfig) -> "HoldSource":
        """Decelerate along the current velocity (smooth ramp at ``accel_m_s2``), then hold."""
        p = np.asarray(pos_enu_m, float).reshape(3)
        v = np.asarray(vel_enu_m_s, float).reshape(3)
        speed = float(np.linalg.norm(v))
        if speed < 1e-3:
            return cls(p, yaw_rad, start_time_s)
        stop = p + v / speed * ramp_dist(speed, 0.0, cfg.accel_m_s2)
        self = cls(stop, yaw_rad, start_time_s)
        leg = path_leg(HermitePath.line(p, stop), [speed], cfg, yaw_rad, v_start=speed, gate=GATE_TIME)
        self._tl = Timeline([leg, hold_leg(stop, math.inf, yaw_rad, GATE_NEVER)], start_time_s)
        return self

    def update(self, t_s: float, pos_enu_m: Sequence[float] | None = None, landed: bool = False) -> list[int]:
        advance(self._tl, t_s, pos_enu_m, landed, [])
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
        legs: list[Leg] = []
        yaw_end = start_yaw_rad if yaw_rad is None else yaw_rad
        if np.linalg.norm(self.target_enu_m - p0) > _EPS_M:
            if v0n > 1e-3:
                path = HermitePath.catmull_rom(np.stack([p0, self.target_enu_m]), start_dir=v0)
            else:
                path = HermitePath.line(p0, self.target_enu_m)
            vmax = _curvature_limited([speed], path, cfg)
            leg = path_leg(path, vmax, cfg, start_yaw_rad, v_start=v0n, gate=GATE_ARRIVE, radius=radius)
            if yaw_rad is not None:
                leg.yaw_keys.append(yaw_key(0.0, start_yaw_rad, yaw_rad, math.radians(cfg.yaw_rate_deg_s)))
                yaw_end = leg.yaw_end
            legs.append(leg)
        hold = hold_leg(self.target_enu_m, math.inf, yaw_end, GATE_NEVER)
        if not legs and yaw_rad is not None:
            hold.yaw_keys.append(yaw_key(0.0, start_yaw_rad, yaw_rad, math.radians(cfg.yaw_rate_deg_s)))
        legs.append(hold)
        self._tl = Timeline(legs, start_time_s)
        self.reached = False

    def update(self, t_s: float, pos_enu_m: Sequence[float] | None = None, landed: bool = False) -> list[int]:
        """Advance; ``reached`` becomes True once the target is reached (gated on the vehicle)."""
        advance(self._tl, t_s, pos_enu_m, landed, [])
        self.reached = self._tl.active == len(self._tl.legs) - 1
        return []


def _curvature_limited(speeds: Sequence[float], path: HermitePath, cfg: NavigationConfig) -> list[float]:
    out = []
    for i, v in enumerate(speeds):
        k = path.max_curvature(i)
        out.append(min(v, math.sqrt(cfg.lateral_accel_m_s2 / k)) if k > 1e-9 else v)
    return out


# ---- mission trajectory --------------------------------------------------------------------------


class _LegBuilder:
    """The legs of :meth:`MissionTrajectory._compile` as they are appended: where the reference
    is at the end of them (``pos``, ``yaw``), whether the vehicle is still on the ground, and the
    DO-item markers waiting for the next leg's start (``pending``).

    Args:
        cfg: navigation settings.
        speed: the speed in effect of a kind (read at each use: DO_CHANGE_SPEED items change it
            while the legs are built).
        pos, yaw, on_ground: where the legs start.
    """

    def __init__(self, cfg: NavigationConfig, speed: Callable[[SpeedKind], float], pos: np.ndarray, yaw: float,
                 on_ground: bool) -> None:
        self.cfg = cfg
        self.speed = speed
        self.legs: list[Leg] = []
        self.pending: list[Marker] = []  # DO items waiting for the next leg's start
        self.pos = pos
        self.yaw = yaw
        self.on_ground = on_ground
        self.yaw_rate = math.radians(cfg.yaw_rate_deg_s)

    def push(self, leg: Leg) -> None:
        """Append ``leg`` (with the pending markers at its start); the reference is now at its end."""
        leg.markers[:0] = self.pending
        self.pending = []
        self.legs.append(leg)
        self.pos = leg.end_pos.copy()
        self.yaw = leg.yaw_end

    def vertical(self, target_z: float, speed: float, seq: int | None, end_marker: bool, gate: str = GATE_ARRIVE,
                 radius: float | None = None, yaw_target: float | None = None) -> None:
        """A climb or descent to ``target_z`` above the current position (a hold if already there)."""
        cfg, pos, yaw = self.cfg, self.pos, self.yaw
        target = np.array([pos[0], pos[1], target_z])
        r = cfg.acceptance_radius_m if radius is None else radius
        if abs(target_z - pos[2]) > _EPS_M:
            leg = path_leg(HermitePath.line(pos, target), [speed], cfg, yaw, gate=gate, radius=r)
        else:
            leg = hold_leg(target, 0.0, yaw, gate=gate if gate != GATE_ARRIVE else GATE_TIME)
            leg.radius_m = r
        leg.hold_seq = seq
        if end_marker and seq is not None:
            leg.markers.append(Marker(seq, "end"))
        if yaw_target is not None:
            leg.yaw_keys.append(yaw_key(0.0, yaw, yaw_target, self.yaw_rate))
        self.push(leg)

    def horizontal(self, target: np.ndarray, seq: int) -> None:
        """A straight leg to ``target`` at cruise speed (nothing if already there)."""
        cfg, pos = self.cfg, self.pos
        if np.linalg.norm(target - pos) <= _EPS_M:
            return
        path = HermitePath.line(pos, target)
        leg = path_leg(path, _curvature_limited([self.speed(SpeedKind.CRUISE)], path, cfg), cfg, self.yaw,
                       gate=GATE_ARRIVE, radius=cfg.acceptance_radius_m)
        leg.hold_seq = seq
        self.push(leg)

    def land_here(self, seq: int, yaw_target: float | None) -> None:
        """Descend at landing speed until touchdown."""
        self.vertical(self.cfg.land_floor_m, self.speed(SpeedKind.DESCENT), seq, True, gate=GATE_TOUCHDOWN,
                      yaw_target=yaw_target)

    def takeoff_to(self, z: float, seq: int, marker: bool, yaw_target: float | None = None) -> None:
        """Climb to ``z`` (at least the minimum takeoff altitude from the ground or for a takeoff item)."""
        cfg = self.cfg
        self.vertical(max(z, cfg.takeoff_min_alt_m) if self.on_ground or marker else z,
                      self.speed(SpeedKind.CLIMB), seq, marker, yaw_target=yaw_target)
        self.on_ground = False

    def takeoff_item(self, st: PlanStep) -> None:
        """NAV_TAKEOFF: climb to its altitude, or reach it at once when already above."""
        alt = max(st.pos_enu_m[2], self.cfg.takeoff_min_alt_m)  # type: ignore[index]
        if alt > self.pos[2]:
            self.takeoff_to(alt, st.seq, True, st.yaw_rad)
        else:  # already above: reached at once
            self.vertical(self.pos[2], self.speed(SpeedKind.CLIMB), st.seq, True, yaw_target=st.yaw_rad)
        self.on_ground = False

    def land_item(self, st: PlanStep) -> None:
        """NAV_LAND: fly level to its position first if it has one (and it is not here), then land."""
        pos = self.pos
        if st.pos_enu_m is not None:
            target = np.array([st.pos_enu_m[0], st.pos_enu_m[1], pos[2]])
            if math.hypot(*(target - pos)[:2]) > self.cfg.acceptance_radius_m:
                self.horizontal(target, st.seq)
        self.land_here(st.seq, st.yaw_rad)

    def rtl_item(self, st: PlanStep, home: np.ndarray) -> None:
        """NAV_RETURN_TO_LAUNCH: climb to the RTL altitude if below it and away from home, fly
        level to above home, land."""
        cfg, pos = self.cfg, self.pos
        far = math.hypot(*(home - pos)[:2]) > cfg.acceptance_radius_m
        if far and pos[2] < home[2] + cfg.rtl_alt_m:
            self.vertical(home[2] + cfg.rtl_alt_m, self.speed(SpeedKind.CLIMB), st.seq, False)
        if far:
            self.horizontal(np.array([home[0], home[1], self.pos[2]]), st.seq)
        self.land_here(st.seq, None)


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
        self._tl = Timeline(legs, start_time_s)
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
        advance(self._tl, t_s, pos_enu_m, landed, reached, self._on_touchdown)
        self.reached_seqs.extend(reached)
        return reached

    def _on_touchdown(self, tl: Timeline, p: np.ndarray | None) -> None:
        leg = tl.legs[tl.active]
        del tl.legs[tl.active + 1:]
        if self._next_step >= len(self.steps):  # done: hold where the reference is (continuous)
            here = leg.evaluate(np.array([max(tl.last_t_touch - tl.active_start_s, 0.0)]))[0][0]
            tl.legs.append(hold_leg(here, math.inf, leg.yaw_end, GATE_NEVER))
            return
        ground = leg.end_pos.copy()
        ground[2] = float(p[2]) if p is not None else 0.0
        tl.legs.extend(self._compile(ground, leg.yaw_end, on_ground=True))

    # -- compilation --
    def _compile(self, pos: np.ndarray, yaw: float, on_ground: bool) -> list[Leg]:
        """Legs from step ``_next_step`` on, up to and including the first landing (or the end)."""
        b = _LegBuilder(self.cfg, lambda kind: self._speed[kind], pos, yaw, on_ground)
        steps = self.steps
        i = self._next_step
        while i < len(steps):
            st = steps[i]
            if st.kind == StepKind.CHANGE_SPEED:
                self._apply_speed(st)
                b.pending.append(Marker(st.seq, "start"))
                i += 1
            elif st.kind == StepKind.TAKEOFF:
                b.takeoff_item(st)
                i += 1
            elif st.kind in (StepKind.WAYPOINT, StepKind.LOITER_TIME):
                i = self._waypoints(b, i)
            elif st.kind == StepKind.LAND:
                b.land_item(st)
                self._next_step = i + 1
                return b.legs
            elif st.kind == StepKind.RTL:
                b.rtl_item(st, self.home_enu_m)
                self._next_step = i + 1
                return b.legs
            else:
                raise ValueError(f"unsupported plan step {st.kind}")  # pragma: no cover
        self._next_step = len(steps)
        b.push(hold_leg(b.pos, math.inf, b.yaw, GATE_NEVER))
        return b.legs

    def _waypoints(self, b: "_LegBuilder", i: int) -> int:
        """A waypoint or loiter item at step i (a takeoff first when on the ground): a hold for a
        loiter without position, else one spline leg through the waypoints that chain from it
        and its hold time. Returns the next step index."""
        st = self.steps[i]
        target = None if st.pos_enu_m is None else np.array(st.pos_enu_m)
        if b.on_ground:
            b.takeoff_to(target[2] if target is not None else self.cfg.takeoff_min_alt_m, st.seq, False)
        if target is None:  # loiter here
            leg = hold_leg(b.pos, st.hold_s, b.yaw)
            leg.markers.append(Marker(st.seq, "start"))
            leg.hold_seq = st.seq
            b.push(leg)
            return i + 1
        i = self._chain(i, b.pos, b.yaw, b.push)
        last = self.steps[i - 1]  # the chain ends on a waypoint (trailing DO items are left)
        if last.hold_s > 0.0:
            leg = hold_leg(b.pos, last.hold_s, b.yaw)
            leg.hold_seq = last.seq
            b.push(leg)
        return i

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
                leg = path_leg(path, [self._speed[SpeedKind.CRUISE]], cfg, yaw, gate=GATE_ARRIVE, radius=radius)
                for n_e, (st, _) in enumerate(entries):
                    leg.markers.append(Marker(st.seq, "end" if n_e == len(entries) - 1 else "start"))
            else:
                leg = hold_leg(pos, 0.0, yaw, GATE_ARRIVE)
                leg.radius_m = radius
                for st, _ in entries:
                    leg.markers.append(Marker(st.seq, "start"))
            push(leg)
            return j
        path = HermitePath.catmull_rom(np.stack(pts))
        vmax = _curvature_limited(seg_speed, path, cfg)
        leg = path_leg(path, vmax, cfg, yaw, gate=GATE_ARRIVE, radius=radius)
        prof = leg.profile
        assert prof is not None
        s_pts = path.seg_start_s  # arc length at each point
        t_pts = prof.time_at(s_pts)
        tangents = path.evaluate(s_pts, np.ones(s_pts.size), np.zeros(s_pts.size))[1]
        for n_e, (st, k) in enumerate(entries):
            if n_e == len(entries) - 1:
                leg.markers.append(Marker(st.seq, "end"))
            elif k == 0:
                leg.markers.append(Marker(st.seq, "start"))
            else:
                r = st.acceptance_radius_m or cfg.acceptance_radius_m
                leg.markers.append(Marker(st.seq, "pass", float(t_pts[k]), pts[k], tangents[k], r))
        yaw_rate = math.radians(self.cfg.yaw_rate_deg_s)
        y = yaw
        for k, y_target in yaw_targets:
            t_rel = float(t_pts[k - 1]) if k >= 1 else 0.0
            key = yaw_key(t_rel, y, y_target, yaw_rate)
            leg.yaw_keys.append(key)
            y = key[2]
        push(leg)
        return j


# ---- mode helpers ------------------------------------------------------------------------------


def takeoff_trajectory(cfg: NavigationConfig, t_s: float, pos_enu_m: Sequence[float], yaw_rad: float,
                       alt_m: float, *, seq: int = 0, cruise_speed_m_s: float | None = None,
                       home_enu_m: Sequence[float] = (0.0, 0.0, 0.0)) -> MissionTrajectory:
    """Commanded takeoff (MAV_CMD_NAV_TAKEOFF outside a mission): climb vertically to ``alt_m``
    above home, at least ``takeoff_min_alt_m``, then hold. ``seq`` numbers the step in the
    progress events (the commander uses a negative one: not a mission item)."""
    alt = max(float(alt_m), float(cfg.takeoff_min_alt_m))
    step = PlanStep(seq, StepKind.TAKEOFF, (math.nan, math.nan, alt))
    return MissionTrajectory([step], cfg, t_s, pos_enu_m, yaw_rad, on_ground=True,
                             cruise_speed_m_s=cruise_speed_m_s, home_enu_m=home_enu_m)


def land_trajectory(cfg: NavigationConfig, t_s: float, pos_enu_m: Sequence[float], yaw_rad: float, *,
                    seq: int = 0, cruise_speed_m_s: float | None = None,
                    home_enu_m: Sequence[float] = (0.0, 0.0, 0.0)) -> MissionTrajectory:
    """LAND mode: descend where the vehicle is until touchdown (``complete`` after it)."""
    return MissionTrajectory([PlanStep(seq, StepKind.LAND)], cfg, t_s, pos_enu_m, yaw_rad,
                             cruise_speed_m_s=cruise_speed_m_s, home_enu_m=home_enu_m)


def rtl_trajectory(cfg: NavigationConfig, t_s: float, pos_enu_m: Sequence[float], yaw_rad: float,
                   home_enu_m: Sequence[float] = (0.0, 0.0, 0.0), *, seq: int = 0,
                   cruise_speed_m_s: float | None = None) -> MissionTrajectory:
    """RTL mode: climb to ``rtl_alt_m`` if lower, fly home at the cruise speed, land."""
    return MissionTrajectory([PlanStep(seq, StepKind.RTL)], cfg, t_s, pos_enu_m, yaw_rad,
                             cruise_speed_m_s=cruise_speed_m_s, home_enu_m=home_enu_m)
