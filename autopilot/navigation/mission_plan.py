"""Mission validation: uploaded items -> the flown plan (:class:`PlanStep` list) or the first error.

Pure: no I/O, no clock reads. Items: :mod:`autopilot.navigation.mission_items`; the store that
validates whole uploads: :mod:`autopilot.navigation.mission`.

The ArduPilot / MAVProxy home row
---------------------------------
PX4 and MAVSDK treat seq 0 as the first mission item; so does this autopilot. ArduPilot and
MAVProxy treat seq 0 as home: a QGC WPL 110 file written by Mission Planner or MAVProxy has home
on its first row (frame 0 GLOBAL, absolute altitude, NAV_WAYPOINT, often current = 1) and
``wp load`` uploads that row as item 0. Flying it would send the vehicle to the ground at home.

Rule (``NavigationConfig.home_row_detect``, on by default): item seq 0 is a *home row* and is not
flown when all of these hold

1. its command is NAV_WAYPOINT,
2. its frame is MAV_FRAME_GLOBAL (0) or MAV_FRAME_GLOBAL_INT (5), i.e. absolute altitude,
3. it lies within ``home_row_radius_m`` (5 m) of home horizontally, and
4. its altitude is within ``home_row_alt_tol_m`` (1 m) of the home altitude AMSL.

Such a row is a waypoint on the ground at home, which no mission means to fly to, so dropping it
is safe; PX4-style missions (QGC, MAVSDK) use relative-altitude frames and are not affected. The
home row is not validated further. The store keeps it: a download returns the mission exactly
as uploaded (seq 0 included), ``count`` includes it, MISSION_CURRENT and MISSION_ITEM_REACHED use
the uploaded seq numbers, and the flown plan starts at seq 1. Setting the current item to the
dropped row selects seq 1. A home row that is not at this vehicle's home (a file saved at
another site) is an ordinary item and is validated as such (usually failing the distance limit).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from autopilot.frames import wrap_pi
from autopilot.navigation.config import NavigationConfig
from autopilot.geodesy import HomeGeodesy
from autopilot.navigation.mission_items import *  # noqa: F401,F403  (constants and MissionItem)
from autopilot.navigation.mission_items import MissionItem



# ---- validation --------------------------------------------------------------------------------


@dataclass(frozen=True)
class MissionError:
    """Why one item (or the whole upload, seq = None) is rejected."""

    seq: int | None
    result: int  # MAV_MISSION_RESULT
    reason: str

    @property
    def result_name(self) -> str:
        return result_name(self.result)

    def __str__(self) -> str:
        where = f"item {self.seq}" if self.seq is not None else "mission"
        return f"{where}: {self.result_name}: {self.reason}"


class StepKind(enum.Enum):
    TAKEOFF = "takeoff"
    WAYPOINT = "waypoint"
    LOITER_TIME = "loiter_time"
    LAND = "land"
    RTL = "rtl"
    CHANGE_SPEED = "change_speed"


class SpeedKind(enum.Enum):
    CRUISE = "cruise"
    CLIMB = "climb"
    DESCENT = "descent"


@dataclass(frozen=True)
class PlanStep:
    """One validated mission item in local ENU terms (what the trajectory generator flies).

    ``pos_enu_m`` is None when the item has no position or means "where the vehicle is" (LAND
    or LOITER_TIME without lat/lon, RTL, DO_CHANGE_SPEED). For TAKEOFF only z is meaningful.
    ``yaw_rad`` is the ENU yaw psi (None: keep the current yaw). ``speed_m_s`` is the new speed
    of a CHANGE_SPEED step (None: no change; ``speed_reset`` True: back to the default).
    """

    seq: int
    kind: StepKind
    pos_enu_m: tuple[float, float, float] | None = None
    hold_s: float = 0.0
    acceptance_radius_m: float | None = None
    yaw_rad: float | None = None
    speed_m_s: float | None = None
    speed_kind: SpeedKind = SpeedKind.CRUISE
    speed_reset: bool = False


@dataclass(frozen=True)
class MissionPlan:
    """A validated mission: the uploaded items and the steps flown (home row dropped)."""

    items: tuple[MissionItem, ...] = ()
    steps: tuple[PlanStep, ...] = ()
    home_row_dropped: bool = False

    @property
    def count(self) -> int:
        return len(self.items)

    def step_index_for_seq(self, seq: int) -> int:
        """Index in ``steps`` of the first step with seq >= ``seq`` (len(steps) if none)."""
        for i, s in enumerate(self.steps):
            if s.seq >= seq:
                return i
        return len(self.steps)


def _finite(v: float) -> bool:
    return math.isfinite(v)


def _yaw_from_param4(p4: float) -> float | None:
    """MAVLink yaw (deg, NED heading, clockwise from north) -> ENU psi (rad).

    NaN and 0 mean "keep the current yaw" (None): QGC sends NaN, but MAVProxy files and most
    scripts leave param4 at 0 without meaning north. Use 360 to command north.
    """
    if math.isnan(p4) or p4 == 0.0:
        return None
    return wrap_pi(math.pi / 2.0 - math.radians(p4))


def is_home_row(item: MissionItem, geodesy: HomeGeodesy, cfg: NavigationConfig) -> bool:
    """True when ``item`` is an ArduPilot/MAVProxy home row (module docstring rule)."""
    if not cfg.home_row_detect or item.seq != 0:
        return False
    if item.command != CMD_NAV_WAYPOINT or item.frame not in ABSOLUTE_ALT_FRAMES:
        return False
    lat, lon = item.xy_float()
    if not (_finite(lat) and _finite(lon) and _finite(item.z)) or abs(lat) > 90.0 or abs(lon) > 180.0:
        return False
    if abs(item.z - geodesy.home.alt_amsl_m) > cfg.home_row_alt_tol_m:
        return False
    return geodesy.distance_to_home_m(lat, lon) <= cfg.home_row_radius_m


class _Invalid(Exception):
    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


def _position_enu(item: MissionItem, geodesy: HomeGeodesy, allow_current: bool) -> tuple[float, float, float] | None:
    """Item position in local ENU (m); None for "current position" when ``allow_current``."""
    x, y = item.xy_float()
    z = float(item.z)
    if item.frame in GLOBAL_FRAMES:
        unset = (x == 0.0 and y == 0.0) or (math.isnan(x) and math.isnan(y))
        if allow_current and unset:
            return None
        if not _finite(x) or abs(x) > 90.0:
            raise _Invalid(MISSION_INVALID_PARAM5_X, f"latitude {x!r} deg not in [-90, 90]")
        if not _finite(y) or abs(y) > 180.0:
            raise _Invalid(MISSION_INVALID_PARAM6_Y, f"longitude {y!r} deg not in [-180, 180]")
        if not _finite(z):
            raise _Invalid(MISSION_INVALID_PARAM7, f"altitude {z!r} is not finite")
        if item.frame in ABSOLUTE_ALT_FRAMES:
            pos = geodesy.global_to_enu(x, y, z)
        else:
            pos = geodesy.global_rel_to_enu(x, y, z)
    else:  # local frames
        if allow_current and math.isnan(x) and math.isnan(y):
            return None
        if not _finite(x):
            raise _Invalid(MISSION_INVALID_PARAM5_X, f"x {x!r} m is not finite")
        if not _finite(y):
            raise _Invalid(MISSION_INVALID_PARAM6_Y, f"y {y!r} m is not finite")
        if not _finite(z):
            raise _Invalid(MISSION_INVALID_PARAM7, f"z {z!r} m is not finite")
        pos = np.array([y, x, -z]) if item.frame == FRAME_LOCAL_NED else np.array([x, y, z])
    return (float(pos[0]), float(pos[1]), float(pos[2]))


def _check_limits(pos: tuple[float, float, float], cfg: NavigationConfig, check_alt: bool) -> None:
    dist = math.hypot(pos[0], pos[1])
    if dist > cfg.max_distance_m:
        raise _Invalid(
            MISSION_INVALID_PARAM5_X,
            f"position {dist:.1f} m from home exceeds max_distance_m = {cfg.max_distance_m:g} m",
        )
    if check_alt and pos[2] < cfg.min_alt_m - 1e-6:
        raise _Invalid(MISSION_INVALID_PARAM7, f"altitude {pos[2]:.2f} m above home is below min_alt_m = {cfg.min_alt_m:g} m")
    if pos[2] > cfg.max_alt_m:
        raise _Invalid(MISSION_INVALID_PARAM7, f"altitude {pos[2]:.2f} m above home exceeds max_alt_m = {cfg.max_alt_m:g} m")


def _param_finite_or_nan(item: MissionItem, index: int) -> None:
    v = getattr(item, f"param{index}")
    if math.isinf(v):
        raise _Invalid(MISSION_INVALID_PARAM1 + index - 1, f"param{index} = {v!r} is not finite")


def item_to_step(item: MissionItem, geodesy: HomeGeodesy, cfg: NavigationConfig) -> PlanStep:
    """Validate one item and convert it to a :class:`PlanStep`.

    Raises:
        ValueError: carrying a :class:`MissionError` as ``args[0]``; use :func:`validate_item`
        for a non-raising check.
    """
    err = validate_item(item, geodesy, cfg)
    if err is not None:
        raise ValueError(err)
    return _to_step(item, geodesy, cfg)


def validate_item(item: MissionItem, geodesy: HomeGeodesy, cfg: NavigationConfig) -> MissionError | None:
    """The :class:`MissionError` of one item, or None when it is valid (sequence not checked)."""
    try:
        _to_step(item, geodesy, cfg)
    except _Invalid as exc:
        return MissionError(item.seq, exc.result, exc.reason)
    return None


def _to_step(item: MissionItem, geodesy: HomeGeodesy, cfg: NavigationConfig) -> PlanStep:
    if item.mission_type != MISSION_TYPE_MISSION:
        raise _Invalid(MISSION_UNSUPPORTED, f"mission_type {item.mission_type} is not supported (only MISSION)")
    if item.command not in SUPPORTED_COMMANDS:
        raise _Invalid(MISSION_UNSUPPORTED, f"command {item.command} is not supported")
    if item.frame not in SUPPORTED_FRAMES:
        raise _Invalid(MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} is not supported")
    if item.current not in (0, 1):
        raise _Invalid(MISSION_INVALID, f"current = {item.current} must be 0 or 1")
    if item.autocontinue not in (0, 1):
        raise _Invalid(MISSION_INVALID, f"autocontinue = {item.autocontinue} must be 0 or 1")
    cmd = item.command
    needs_position = cmd in (CMD_NAV_WAYPOINT, CMD_NAV_LOITER_TIME, CMD_NAV_LAND, CMD_NAV_TAKEOFF)
    if needs_position and item.frame == FRAME_MISSION:
        raise _Invalid(MISSION_UNSUPPORTED_FRAME, f"command {cmd} needs a position frame, got MAV_FRAME_MISSION")
    for i in (1, 2, 3, 4):
        _param_finite_or_nan(item, i)

    if cmd == CMD_NAV_WAYPOINT:
        if not (_finite(item.param1) and 0.0 <= item.param1 <= MAX_HOLD_S):
            raise _Invalid(MISSION_INVALID_PARAM1, f"hold time {item.param1!r} s not in [0, {MAX_HOLD_S:g}]")
        if not (_finite(item.param2) and item.param2 >= 0.0):
            raise _Invalid(MISSION_INVALID_PARAM2, f"acceptance radius {item.param2!r} m must be >= 0")
        if math.isnan(item.param3):
            raise _Invalid(MISSION_INVALID_PARAM3, "pass radius is NaN")
        pos = _position_enu(item, geodesy, allow_current=False)
        assert pos is not None
        _check_limits(pos, cfg, check_alt=True)
        return PlanStep(
            item.seq, StepKind.WAYPOINT, pos, hold_s=float(item.param1),
            acceptance_radius_m=float(item.param2) if item.param2 > 0.0 else None,
            yaw_rad=_yaw_from_param4(item.param4),
        )
    if cmd == CMD_NAV_LOITER_TIME:
        if not (_finite(item.param1) and 0.0 <= item.param1 <= MAX_HOLD_S):
            raise _Invalid(MISSION_INVALID_PARAM1, f"loiter time {item.param1!r} s not in [0, {MAX_HOLD_S:g}]")
        pos = _position_enu(item, geodesy, allow_current=True)
        if pos is not None:
            _check_limits(pos, cfg, check_alt=True)
        return PlanStep(item.seq, StepKind.LOITER_TIME, pos, hold_s=float(item.param1))
    if cmd == CMD_NAV_LAND:
        pos = _position_enu(item, geodesy, allow_current=True)
        if pos is not None:
            pos = (pos[0], pos[1], 0.0)
            _check_limits(pos, cfg, check_alt=False)
        return PlanStep(item.seq, StepKind.LAND, pos, yaw_rad=_yaw_from_param4(item.param4))
    if cmd == CMD_NAV_TAKEOFF:
        z = float(item.z)
        if not _finite(z):
            raise _Invalid(MISSION_INVALID_PARAM7, f"takeoff altitude {z!r} is not finite")
        if item.frame in ABSOLUTE_ALT_FRAMES:
            alt = z - geodesy.home.alt_amsl_m
        elif item.frame == FRAME_LOCAL_NED:
            alt = -z
        else:
            alt = z
        if alt < cfg.takeoff_min_alt_m or alt > cfg.max_alt_m:
            raise _Invalid(
                MISSION_INVALID_PARAM7,
                f"takeoff altitude {alt:.2f} m above home not in [{cfg.takeoff_min_alt_m:g}, {cfg.max_alt_m:g}] m",
            )
        return PlanStep(item.seq, StepKind.TAKEOFF, (math.nan, math.nan, alt), yaw_rad=_yaw_from_param4(item.param4))
    if cmd == CMD_NAV_RETURN_TO_LAUNCH:
        return PlanStep(item.seq, StepKind.RTL)
    # DO_CHANGE_SPEED
    kinds = {0: SpeedKind.CRUISE, 1: SpeedKind.CRUISE, 2: SpeedKind.CLIMB, 3: SpeedKind.DESCENT}
    if not _finite(item.param1) or item.param1 not in kinds:
        raise _Invalid(MISSION_INVALID_PARAM1, f"speed type {item.param1!r} must be 0, 1, 2 or 3")
    speed = item.param2
    if speed == -1.0:
        return PlanStep(item.seq, StepKind.CHANGE_SPEED, speed_kind=kinds[int(item.param1)])
    if speed == -2.0:
        return PlanStep(item.seq, StepKind.CHANGE_SPEED, speed_kind=kinds[int(item.param1)], speed_reset=True)
    if not (_finite(speed) and 0.0 < speed <= cfg.max_speed_m_s):
        raise _Invalid(
            MISSION_INVALID_PARAM2,
            f"speed {speed!r} m/s not in (0, {cfg.max_speed_m_s:g}] (or -1 no change, -2 default)",
        )
    return PlanStep(item.seq, StepKind.CHANGE_SPEED, speed_m_s=float(speed), speed_kind=kinds[int(item.param1)])


def validate_mission(
    items: list[MissionItem] | tuple[MissionItem, ...], geodesy: HomeGeodesy, cfg: NavigationConfig
) -> tuple[MissionPlan | None, list[MissionError]]:
    """Validate a whole upload; return (plan, []) or (None, every error found).

    Checks: seq numbers 0..n-1 in order (MAV_MISSION_INVALID_SEQUENCE), one mission_type,
    capacity (MAV_MISSION_NO_SPACE), every item (:func:`validate_item`), the home-row rule.
    """
    items = tuple(items)
    errors: list[MissionError] = []
    if len(items) > cfg.mission_capacity:
        return None, [MissionError(None, MISSION_NO_SPACE, f"{len(items)} items exceed the capacity of {cfg.mission_capacity}")]
    steps: list[PlanStep] = []
    dropped = False
    for i, item in enumerate(items):
        if item.seq != i:
            errors.append(MissionError(item.seq, MISSION_INVALID_SEQUENCE, f"item at position {i} has seq {item.seq}"))
            continue
        if i == 0 and is_home_row(item, geodesy, cfg):
            dropped = True
            continue
        try:
            steps.append(_to_step(item, geodesy, cfg))
        except _Invalid as exc:
            errors.append(MissionError(item.seq, exc.result, exc.reason))
    if errors:
        return None, errors
    return MissionPlan(items, tuple(steps), dropped), []


__all__ = [
    "MissionError",
    "MissionPlan",
    "PlanStep",
    "SpeedKind",
    "StepKind",
    "is_home_row",
    "item_to_step",
    "validate_item",
    "validate_mission",
]
