"""The navigation package behind the commander's :class:`~autopilot.commander.types.Planner`
interface: ``autopilot.navigation.trajectory`` sources (HoldSource, GotoSource,
MissionTrajectory) wrapped as trajectories that report progress as
:class:`~autopilot.commander.types.TrajectoryEvent`.

Speeds (MAV_CMD_DO_CHANGE_SPEED, ``set_speed``), as ArduPilot's WPNAV_SPEED / WPNAV_SPEED_UP /
WPNAV_SPEED_DN: the cruise speed (speed types 0 and 1) flies horizontal and 3-D legs and GUIDED
go-to; the climb speed (type 2) flies vertical climbs (takeoff, the implicit takeoff of a mission
started on the ground, RTL's climb); the descent speed (type 3) flies the landing descent
(LAND, RTL, a mission's land item) -- the navigation config's ``cruise_speed_m_s``,
``climb_speed_m_s`` and ``land_speed_m_s``. A speed applies to the trajectories built after it
(the next mode entry, go-to, takeoff or mission start); DO_CHANGE_SPEED *items* inside a mission
apply in flight.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from autopilot.commander.types import TrajectoryEvent, TrajectoryEventKind, TrajectoryKind
from autopilot.estimator_interface import NavState
from autopilot.navigation.mission import PlanStep, SpeedKind
from autopilot.navigation.trajectory import (
    GotoSource,
    HoldSource,
    MissionTrajectory,
    RefState,
    land_trajectory,
    rtl_trajectory,
    takeoff_trajectory,
)

#: Synthetic seq numbers of commander-built single-step missions (never reported as items).
SEQ_TAKEOFF = -1
SEQ_LAND = -2
SEQ_RTL = -3

#: The navigation config field that holds the default of each vertical speed.
VERTICAL_SPEED_FIELD: dict[SpeedKind, str] = {
    SpeedKind.CLIMB: "climb_speed_m_s",
    SpeedKind.DESCENT: "land_speed_m_s",
}
#: DO_CHANGE_SPEED speed values that are not speeds.
SPEED_NO_CHANGE = -1.0
SPEED_DEFAULT = -2.0


class LevelTrajectory:
    """A trajectory flown on its altitude only, with level attitude (the position-loss failsafe:
    without position fixes the horizontal estimate drifts, and chasing it would be a fly-away).

    The flight core reads :attr:`level_attitude` and :attr:`trim_disturbance` (it is a
    :class:`~autopilot.navigation.reference.LevelReference`); everything else is the wrapped
    trajectory's.
    Its progress is fed with the vehicle on the reference horizontally (the horizontal estimate
    means nothing here), so a landing descends where it is instead of waiting to arrive."""

    level_attitude = True

    def __init__(self, inner: Any, trim_disturbance: bool = True) -> None:
        self.inner = inner
        #: the flight core still cancels the estimated horizontal disturbance (False: it flies
        #: estimated-level and drifts with the wind)
        self.trim_disturbance = trim_disturbance

    @property
    def kind(self) -> TrajectoryKind:
        return self.inner.kind

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray:
        return self.inner.preview(t_s, dt_s, n)

    def yaw_rad(self, t_s: float) -> float:
        return self.inner.yaw_rad(t_s)

    def state(self, t_s: float) -> RefState:
        return self.inner.state(t_s)

    def __getattr__(self, name: str) -> Any:
        # anything else a caller reads of a trajectory (preview_states, source, ...) is the
        # wrapped one's
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def update(self, t_s: float, nav: NavState, landed: bool) -> list[TrajectoryEvent]:
        ref = np.asarray(self.inner.preview(t_s, 0.0, 1)[0], float)
        pos = np.array([ref[0], ref[1], float(nav.pos_m[2])])
        return self.inner.update(t_s, dataclasses.replace(nav, pos_m=pos), landed)


class NavTrajectory:
    """A navigation source (HoldSource, GotoSource, MissionTrajectory) as a Trajectory."""

    def __init__(self, source: Any, kind: TrajectoryKind) -> None:
        self.source = source
        self.kind = kind
        self._last_current: int | None = None
        self._complete = False
        self._arrived = False

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray:
        return self.source.preview(t_s, dt_s, n)

    def preview_states(self, t_s: float, dt_s: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.source.preview_states(t_s, dt_s, n)

    def yaw_rad(self, t_s: float) -> float:
        return self.source.yaw_rad(t_s)

    def state(self, t_s: float) -> RefState:
        return self.source.state(t_s)

    def position(self, t_s: float) -> np.ndarray:
        return self.source.position(t_s)

    def velocity(self, t_s: float) -> np.ndarray:
        return self.source.velocity(t_s)

    def update(self, t_s: float, nav: NavState, landed: bool) -> list[TrajectoryEvent]:
        """Advance the source with the vehicle's position; the progress since the last call."""
        reached = self.source.update(t_s, np.asarray(nav.pos_m, float), landed)
        events: list[TrajectoryEvent] = []
        for seq in reached:
            if seq >= 0:
                events.append(TrajectoryEvent(TrajectoryEventKind.ITEM_REACHED, int(seq)))
            elif seq == SEQ_TAKEOFF:
                events.append(TrajectoryEvent(TrajectoryEventKind.TAKEOFF_COMPLETE))
        if self.kind == TrajectoryKind.GOTO and self.source.reached and not self._arrived:
            self._arrived = True
            events.append(TrajectoryEvent(TrajectoryEventKind.ARRIVED))
        if self.kind == TrajectoryKind.MISSION:
            cur = self.source.current_seq
            if cur is not None and cur != self._last_current and cur >= 0:
                self._last_current = int(cur)
                events.append(TrajectoryEvent(TrajectoryEventKind.CURRENT, int(cur)))
            if self.source.complete and not self._complete:
                self._complete = True
                events.append(TrajectoryEvent(TrajectoryEventKind.COMPLETE))
        return events


class NavigationPlanner:
    """:class:`~autopilot.commander.types.Planner` on ``autopilot.navigation.trajectory``.
    Takeoff, land and RTL are one-step missions with negative seq numbers.

    Args:
        nav_cfg: navigation settings (``NavigationConfig``; the process replaces ``cfg`` when a
            navigation parameter changes).
        home_enu_m: home in world ENU (m), where RTL returns.

    Speeds set by :meth:`set_speed` override the config's defaults (see the module docstring).
    A climb or descent speed is given to the mission trajectory as its config's climb or land
    speed, so a mission's own "DO_CHANGE_SPEED -2" (back to the default) item returns to the
    commanded climb/descent speed, not to the config's.
    """

    def __init__(self, nav_cfg: Any, home_enu_m: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.cfg = nav_cfg
        self.home = np.asarray(home_enu_m, float).reshape(3)
        self._speed: dict[SpeedKind, float] = {}  # commanded speeds (m/s), absent: the default

    @property
    def cruise_speed_m_s(self) -> float | None:
        """The commanded cruise speed (m/s); None: ``cfg.cruise_speed_m_s``."""
        return self._speed.get(SpeedKind.CRUISE)

    def speed_override(self, kind: SpeedKind) -> float | None:
        """The commanded speed of ``kind`` (m/s); None: the config's default."""
        return self._speed.get(kind)

    def set_speed(self, kind: SpeedKind, speed_m_s: float | None) -> bool:
        """Set the ``kind`` speed (m/s) of trajectories built afterwards. None or -2: back to
        the default; -1: no change; else it must be in (0, ``cfg.max_speed_m_s``]. False (and
        nothing changed) for an invalid speed."""
        kind = SpeedKind(kind)
        if speed_m_s is None or speed_m_s == SPEED_DEFAULT:
            self._speed.pop(kind, None)
            return True
        if speed_m_s == SPEED_NO_CHANGE:
            return True
        if not (math.isfinite(speed_m_s) and 0.0 < speed_m_s <= self.cfg.max_speed_m_s):
            return False
        self._speed[kind] = float(speed_m_s)
        return True

    def _mission_cfg(self) -> Any:
        """The navigation config with the commanded vertical speeds as its climb/land speeds."""
        vertical = {f: self._speed[k] for k, f in VERTICAL_SPEED_FIELD.items() if k in self._speed}
        return dataclasses.replace(self.cfg, **vertical) if vertical else self.cfg

    def _steps_mission(self, t_s: float, pos: np.ndarray, yaw: float, steps: Sequence[PlanStep], on_ground: bool,
                       kind: TrajectoryKind) -> NavTrajectory:
        src = MissionTrajectory(steps, self._mission_cfg(), t_s, pos, yaw, on_ground=on_ground,
                                cruise_speed_m_s=self.cruise_speed_m_s, home_enu_m=self.home)
        return NavTrajectory(src, kind)

    def hold(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None,
             smooth: bool = True) -> NavTrajectory:
        """Hold ``pos_m``; ``smooth`` with a velocity: brake to a stop first (within the limits)."""
        if smooth and vel_m_s is not None:
            return NavTrajectory(HoldSource.braking(pos_m, vel_m_s, yaw_rad, t_s, self.cfg), TrajectoryKind.HOLD)
        return NavTrajectory(HoldSource(pos_m, yaw_rad, t_s), TrajectoryKind.HOLD)

    def takeoff(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, alt_m: float) -> NavTrajectory:
        """Climb vertically to ``alt_m`` above home (at least ``takeoff_min_alt_m``), then hold."""
        src = takeoff_trajectory(self._mission_cfg(), t_s, pos_m, yaw_rad, alt_m, seq=SEQ_TAKEOFF,
                                 cruise_speed_m_s=self.cruise_speed_m_s, home_enu_m=self.home)
        return NavTrajectory(src, TrajectoryKind.TAKEOFF)

    def land(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None) -> NavTrajectory:
        src = land_trajectory(self._mission_cfg(), t_s, pos_m, yaw_rad, seq=SEQ_LAND,
                              cruise_speed_m_s=self.cruise_speed_m_s, home_enu_m=self.home)
        return NavTrajectory(src, TrajectoryKind.LAND)

    def rtl(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None) -> NavTrajectory:
        src = rtl_trajectory(self._mission_cfg(), t_s, pos_m, yaw_rad, self.home, seq=SEQ_RTL,
                             cruise_speed_m_s=self.cruise_speed_m_s)
        return NavTrajectory(src, TrajectoryKind.RTL)

    def goto(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, target_m: np.ndarray,
             target_yaw_rad: float | None, vel_m_s: np.ndarray | None = None) -> NavTrajectory:
        """Fly to ``target_m`` at the cruise speed (leaving along ``vel_m_s``), then hold."""
        src = GotoSource(pos_m, target_m, t_s, self.cfg, speed_m_s=self.cruise_speed_m_s, start_yaw_rad=yaw_rad,
                         yaw_rad=target_yaw_rad, start_vel_enu_m_s=vel_m_s)
        return NavTrajectory(src, TrajectoryKind.GOTO)

    def mission(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, plan: Any, start_seq: int,
                on_ground: bool, vel_m_s: np.ndarray | None = None) -> NavTrajectory:
        """Fly ``plan`` (a ``MissionPlan``) from item ``start_seq``."""
        steps = plan.steps[plan.step_index_for_seq(int(start_seq)):]
        return self._steps_mission(t_s, pos_m, yaw_rad, steps, on_ground, TrajectoryKind.MISSION)
