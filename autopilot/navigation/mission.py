"""Mission model: MAVLink mission items, validation, and the mission store.

Pure: no I/O, no clock reads. MAVLink enum values come from ``pymavlink.dialects.v20.common``
(a pure table of constants); messages are not built or parsed here. The MAVLink endpoint turns
MISSION_ITEM / MISSION_ITEM_INT messages into :class:`MissionItem` (``MissionItem.from_fields``)
and back (``MissionItem.as_int_encoding``), and answers with the result codes computed here.

Items and encodings
-------------------
A :class:`MissionItem` keeps exactly what was uploaded, in the encoding it arrived in:

- ``int_encoding=True`` (MISSION_ITEM_INT): x, y are integers, lat/lon in deg * 1e7 for global
  frames and metres * 1e4 for local frames (MAV_FRAME_LOCAL_NED, LOCAL_ENU). The *frame* does not
  decide the encoding: MAVProxy sends frame 0 / 3 items inside MISSION_ITEM_INT with int x, y.
- ``int_encoding=False`` (legacy MISSION_ITEM): x, y are floats, degrees or metres.

Supported frames: MAV_FRAME_GLOBAL (0, altitude AMSL), GLOBAL_RELATIVE_ALT (3, altitude above
home), GLOBAL_INT (5, AMSL), GLOBAL_RELATIVE_ALT_INT (6, above home), LOCAL_NED (1) and LOCAL_ENU
(4) with the origin at home, and MISSION (2) for items without a position (DO_CHANGE_SPEED,
NAV_RETURN_TO_LAUNCH). Global frames convert to the local ENU frame around home
(:mod:`autopilot.navigation.geodesy`; home may change while disarmed, see "Store semantics").

Supported commands and the parameters read:

- NAV_WAYPOINT (16): param1 hold time s (>= 0), param2 acceptance radius m (0: default),
  param3 pass radius (ignored, must be finite), param4 yaw deg (NaN or 0: keep the yaw; 360
  for north), x y z position.
- NAV_LOITER_TIME (19): param1 loiter time s (>= 0), param2..4 ignored (finite or NaN),
  x y z position; lat = lon = 0, or NaN (float message), means "at the current position".
- NAV_RETURN_TO_LAUNCH (20): no parameters; any supported frame.
- NAV_LAND (21): param4 yaw deg (NaN or 0: keep); x y where to land (lat = lon = 0 or NaN: land
  where the vehicle is); z ignored (descends until touchdown).
- NAV_TAKEOFF (22): param4 yaw deg (NaN or 0: keep); z target altitude (above home after frame
  conversion, at least ``takeoff_min_alt_m``); x y ignored (vertical climb, as ArduPilot).
- DO_CHANGE_SPEED (178): param1 speed type (0 airspeed, 1 ground speed: cruise speed; 2 climb
  speed; 3 descent speed), param2 speed m/s (-1: no change, -2: back to the default; else in
  (0, max_speed_m_s]); any supported frame, x y z ignored.

``autocontinue`` is accepted (0 or 1) and ignored: the mission always continues (as PX4).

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

Store semantics
---------------
:class:`MissionStore` validates a whole upload before touching the stored mission (like PX4's
inactive slot): a failed upload leaves the old mission, its current item and its generation
unchanged. Only ``mission_type`` MISSION is stored; FENCE and RALLY are answered
MAV_MISSION_UNSUPPORTED; clearing MAV_MISSION_TYPE_ALL clears the mission. A count above
``mission_capacity`` is MAV_MISSION_NO_SPACE. ``generation`` increments on every change so the
commander can tell that the mission it flies was replaced (docs/missions.md).

Home and navigation settings may change (parameters HOME_*, NAV_*; :mod:`autopilot.parameters`):
the store keeps the items as uploaded and re-derives the flown steps
(:meth:`MissionStore.apply_settings`), so a global-frame item stays at its lat/lon when home
moves (PX4/ArduPilot semantics; a download returns the same lat/lon) while its local position
changes; local-frame items stay at their offset from home. A change under which the stored
mission would be invalid (an item now beyond ``max_distance_m`` of the new home, a lowered
capacity) is refused (:meth:`MissionStore.check_settings`) -- clear or replace the mission first.
"""

from __future__ import annotations

import enum
import math
import zlib
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.frames import wrap_pi
from autopilot.navigation.config import NavigationConfig
from autopilot.navigation.geodesy import DEG_E7, LocalFrame

# ---- MAVLink constants used here ------------------------------------------------------------

FRAME_GLOBAL = mavlink.MAV_FRAME_GLOBAL  # 0
FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED  # 1
FRAME_MISSION = mavlink.MAV_FRAME_MISSION  # 2
FRAME_GLOBAL_RELATIVE_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT  # 3
FRAME_LOCAL_ENU = mavlink.MAV_FRAME_LOCAL_ENU  # 4
FRAME_GLOBAL_INT = mavlink.MAV_FRAME_GLOBAL_INT  # 5
FRAME_GLOBAL_RELATIVE_ALT_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # 6

GLOBAL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT})
ABSOLUTE_ALT_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_INT})
LOCAL_FRAMES = frozenset({FRAME_LOCAL_NED, FRAME_LOCAL_ENU})
POSITION_FRAMES = GLOBAL_FRAMES | LOCAL_FRAMES
SUPPORTED_FRAMES = POSITION_FRAMES | {FRAME_MISSION}

CMD_NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT  # 16
CMD_NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME  # 19
CMD_NAV_RETURN_TO_LAUNCH = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
CMD_NAV_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
CMD_NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF  # 22
CMD_DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED  # 178
SUPPORTED_COMMANDS = frozenset(
    {CMD_NAV_WAYPOINT, CMD_NAV_LOITER_TIME, CMD_NAV_RETURN_TO_LAUNCH, CMD_NAV_LAND, CMD_NAV_TAKEOFF, CMD_DO_CHANGE_SPEED}
)

MISSION_TYPE_MISSION = mavlink.MAV_MISSION_TYPE_MISSION  # 0
MISSION_TYPE_FENCE = mavlink.MAV_MISSION_TYPE_FENCE  # 1
MISSION_TYPE_RALLY = mavlink.MAV_MISSION_TYPE_RALLY  # 2
MISSION_TYPE_ALL = mavlink.MAV_MISSION_TYPE_ALL  # 255

MISSION_ACCEPTED = mavlink.MAV_MISSION_ACCEPTED  # 0
MISSION_ERROR = mavlink.MAV_MISSION_ERROR  # 1
MISSION_UNSUPPORTED_FRAME = mavlink.MAV_MISSION_UNSUPPORTED_FRAME  # 2
MISSION_UNSUPPORTED = mavlink.MAV_MISSION_UNSUPPORTED  # 3
MISSION_NO_SPACE = mavlink.MAV_MISSION_NO_SPACE  # 4
MISSION_INVALID = mavlink.MAV_MISSION_INVALID  # 5
MISSION_INVALID_PARAM1 = mavlink.MAV_MISSION_INVALID_PARAM1  # 6
MISSION_INVALID_PARAM2 = mavlink.MAV_MISSION_INVALID_PARAM2  # 7
MISSION_INVALID_PARAM3 = mavlink.MAV_MISSION_INVALID_PARAM3  # 8
MISSION_INVALID_PARAM4 = mavlink.MAV_MISSION_INVALID_PARAM4  # 9
MISSION_INVALID_PARAM5_X = mavlink.MAV_MISSION_INVALID_PARAM5_X  # 10
MISSION_INVALID_PARAM6_Y = mavlink.MAV_MISSION_INVALID_PARAM6_Y  # 11
MISSION_INVALID_PARAM7 = mavlink.MAV_MISSION_INVALID_PARAM7  # 12
MISSION_INVALID_SEQUENCE = mavlink.MAV_MISSION_INVALID_SEQUENCE  # 13
MISSION_DENIED = mavlink.MAV_MISSION_DENIED  # 14
MISSION_OPERATION_CANCELLED = mavlink.MAV_MISSION_OPERATION_CANCELLED  # 15

LOCAL_INT_SCALE = 1.0e4  # MISSION_ITEM_INT local frames: x, y in metres * 1e4
MAX_HOLD_S = 86400.0


def result_name(code: int) -> str:
    """MAV_MISSION_RESULT code -> its MAVLink name (e.g. 'MAV_MISSION_UNSUPPORTED_FRAME')."""
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT({code})"


# ---- items -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MissionItem:
    """One mission item exactly as uploaded (fields of MISSION_ITEM_INT / MISSION_ITEM).

    ``int_encoding`` tells how x and y are encoded (see the module docstring).
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0
    y: float = 0
    z: float = 0.0
    mission_type: int = MISSION_TYPE_MISSION
    int_encoding: bool = True

    @classmethod
    def from_fields(cls, msg: object, int_encoding: bool) -> "MissionItem":
        """Build from any object with the MISSION_ITEM(_INT) field names (e.g. a pymavlink message)."""
        g = lambda name, default=0: getattr(msg, name, default)  # noqa: E731
        return cls(
            seq=int(g("seq")), frame=int(g("frame")), command=int(g("command")),
            current=int(g("current")), autocontinue=int(g("autocontinue", 1)),
            param1=float(g("param1")), param2=float(g("param2")), param3=float(g("param3")),
            param4=float(g("param4")),
            x=int(g("x")) if int_encoding else float(g("x")),
            y=int(g("y")) if int_encoding else float(g("y")),
            z=float(g("z")), mission_type=int(g("mission_type", MISSION_TYPE_MISSION)),
            int_encoding=int_encoding,
        )

    def _xy_scale(self) -> float | None:
        if self.frame in GLOBAL_FRAMES:
            return DEG_E7
        if self.frame in LOCAL_FRAMES:
            return LOCAL_INT_SCALE
        return None  # MISSION frame: x, y are plain numbers

    def xy_float(self) -> tuple[float, float]:
        """x, y as degrees (global frames) or metres (local frames), whatever the encoding."""
        if not self.int_encoding:
            return float(self.x), float(self.y)
        scale = self._xy_scale()
        if scale is None:
            return float(self.x), float(self.y)
        return self.x / scale, self.y / scale

    def as_int_encoding(self) -> "MissionItem":
        """The same item for MISSION_ITEM_INT (x, y rounded; NaN becomes 0)."""
        if self.int_encoding:
            return self
        scale = self._xy_scale() or 1.0
        conv = lambda v: int(round(v * scale)) if math.isfinite(v) else 0  # noqa: E731
        return replace(self, x=conv(self.x), y=conv(self.y), int_encoding=True)

    def as_float_encoding(self) -> "MissionItem":
        """The same item for the legacy MISSION_ITEM (float degrees / metres)."""
        if not self.int_encoding:
            return self
        x, y = self.xy_float()
        return replace(self, x=x, y=y, int_encoding=False)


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


def is_home_row(item: MissionItem, frame: LocalFrame, cfg: NavigationConfig) -> bool:
    """True when ``item`` is an ArduPilot/MAVProxy home row (module docstring rule)."""
    if not cfg.home_row_detect or item.seq != 0:
        return False
    if item.command != CMD_NAV_WAYPOINT or item.frame not in ABSOLUTE_ALT_FRAMES:
        return False
    lat, lon = item.xy_float()
    if not (_finite(lat) and _finite(lon) and _finite(item.z)) or abs(lat) > 90.0 or abs(lon) > 180.0:
        return False
    if abs(item.z - frame.home.alt_amsl_m) > cfg.home_row_alt_tol_m:
        return False
    return frame.distance_to_home_m(lat, lon) <= cfg.home_row_radius_m


class _Invalid(Exception):
    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


def _position_enu(item: MissionItem, frame: LocalFrame, allow_current: bool) -> tuple[float, float, float] | None:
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
            pos = frame.global_to_enu(x, y, z)
        else:
            pos = frame.global_rel_to_enu(x, y, z)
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


def item_to_step(item: MissionItem, frame: LocalFrame, cfg: NavigationConfig) -> PlanStep:
    """Validate one item and convert it to a :class:`PlanStep`.

    Raises:
        ValueError: carrying a :class:`MissionError` as ``args[0]``; use :func:`validate_item`
        for a non-raising check.
    """
    err = validate_item(item, frame, cfg)
    if err is not None:
        raise ValueError(err)
    return _to_step(item, frame, cfg)


def validate_item(item: MissionItem, frame: LocalFrame, cfg: NavigationConfig) -> MissionError | None:
    """The :class:`MissionError` of one item, or None when it is valid (sequence not checked)."""
    try:
        _to_step(item, frame, cfg)
    except _Invalid as exc:
        return MissionError(item.seq, exc.result, exc.reason)
    return None


def _to_step(item: MissionItem, frame: LocalFrame, cfg: NavigationConfig) -> PlanStep:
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
        pos = _position_enu(item, frame, allow_current=False)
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
        pos = _position_enu(item, frame, allow_current=True)
        if pos is not None:
            _check_limits(pos, cfg, check_alt=True)
        return PlanStep(item.seq, StepKind.LOITER_TIME, pos, hold_s=float(item.param1))
    if cmd == CMD_NAV_LAND:
        pos = _position_enu(item, frame, allow_current=True)
        if pos is not None:
            pos = (pos[0], pos[1], 0.0)
            _check_limits(pos, cfg, check_alt=False)
        return PlanStep(item.seq, StepKind.LAND, pos, yaw_rad=_yaw_from_param4(item.param4))
    if cmd == CMD_NAV_TAKEOFF:
        z = float(item.z)
        if not _finite(z):
            raise _Invalid(MISSION_INVALID_PARAM7, f"takeoff altitude {z!r} is not finite")
        if item.frame in ABSOLUTE_ALT_FRAMES:
            alt = z - frame.home.alt_amsl_m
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
    items: list[MissionItem] | tuple[MissionItem, ...], frame: LocalFrame, cfg: NavigationConfig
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
        if i == 0 and is_home_row(item, frame, cfg):
            dropped = True
            continue
        try:
            steps.append(_to_step(item, frame, cfg))
        except _Invalid as exc:
            errors.append(MissionError(item.seq, exc.result, exc.reason))
    if errors:
        return None, errors
    return MissionPlan(items, tuple(steps), dropped), []


# ---- store -------------------------------------------------------------------------------------


def _steps_key(plan: MissionPlan) -> str:
    """The plan's flown steps as text: equal iff the steps are (NaN-safe, exact for floats)."""
    return repr((plan.steps, plan.home_row_dropped))


@dataclass(frozen=True)
class UploadResult:
    """Outcome of :meth:`MissionStore.replace`: ``result`` is the MISSION_ACK type."""

    result: int
    errors: tuple[MissionError, ...] = ()

    @property
    def accepted(self) -> bool:
        return self.result == MISSION_ACCEPTED

    @property
    def reason(self) -> str:
        return "; ".join(str(e) for e in self.errors) if self.errors else "accepted"


@dataclass
class MissionStore:
    """The vehicle's mission (mission_type MISSION only), replaced atomically.

    Attributes:
        plan: the stored, validated mission.
        current_seq: seq of the current item (0 when empty).
        generation: incremented on every change (upload, clear); not on set_current.
    """

    frame: LocalFrame
    cfg: NavigationConfig = field(default_factory=NavigationConfig)
    plan: MissionPlan = field(default_factory=MissionPlan)
    current_seq: int = 0
    generation: int = 0

    # -- queries --
    @property
    def count(self) -> int:
        return self.plan.count

    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self.plan.items

    def item(self, seq: int) -> MissionItem:
        """The stored item ``seq`` as uploaded (IndexError when out of range)."""
        if not 0 <= seq < self.count:
            raise IndexError(f"no mission item {seq} (count {self.count})")
        return self.plan.items[seq]

    @property
    def opaque_id(self) -> int:
        """CRC-32 of the stored items (MISSION_ACK/MISSION_COUNT opaque_id; 0 when empty)."""
        if not self.plan.items:
            return 0
        text = repr([(i.frame, i.command, i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z) for i in self.plan.items])
        return zlib.crc32(text.encode()) or 1

    @staticmethod
    def check_type(mission_type: int, for_clear: bool = False) -> int | None:
        """None when ``mission_type`` is handled, else the MAV_MISSION_RESULT to answer."""
        if mission_type == MISSION_TYPE_MISSION or (for_clear and mission_type == MISSION_TYPE_ALL):
            return None
        return MISSION_UNSUPPORTED

    def check_count(self, count: int, mission_type: int = MISSION_TYPE_MISSION) -> MissionError | None:
        """Check a MISSION_COUNT before the transfer starts (type, capacity)."""
        code = self.check_type(mission_type)
        if code is not None:
            return MissionError(None, code, f"mission_type {mission_type} is not supported (only MISSION)")
        if count < 0:
            return MissionError(None, MISSION_INVALID, f"count {count} is negative")
        if count > self.cfg.mission_capacity:
            return MissionError(None, MISSION_NO_SPACE, f"{count} items exceed the capacity of {self.cfg.mission_capacity}")
        return None

    # -- changes --
    def replace(self, items: list[MissionItem] | tuple[MissionItem, ...], mission_type: int = MISSION_TYPE_MISSION) -> UploadResult:
        """Validate the whole upload and swap it in; on any error keep the old mission.

        ``result`` is the code of the first error (MISSION_ACK carries one code); ``errors``
        lists them all. The current item becomes the (first) item uploaded with current = 1,
        else seq 0, moved past a dropped home row.
        """
        err = self.check_count(len(items), mission_type)
        if err is not None:
            return UploadResult(err.result, (err,))
        wrong_type = [i for i in items if i.mission_type != mission_type]
        if wrong_type:
            e = MissionError(wrong_type[0].seq, MISSION_INVALID, f"item mission_type {wrong_type[0].mission_type} differs from the upload's {mission_type}")
            return UploadResult(e.result, (e,))
        plan, errors = validate_mission(items, self.frame, self.cfg)
        if plan is None:
            return UploadResult(errors[0].result, tuple(errors))
        self.plan = plan
        flagged = [i.seq for i in plan.items if i.current == 1]
        self.current_seq = self._normalise_seq(flagged[0] if flagged else 0)
        self.generation += 1
        return UploadResult(MISSION_ACCEPTED)

    def clear(self, mission_type: int = MISSION_TYPE_MISSION) -> int:
        """Clear the mission; returns the MAV_MISSION_RESULT for MISSION_ACK."""
        code = self.check_type(mission_type, for_clear=True)
        if code is not None:
            return code
        self.plan = MissionPlan()
        self.current_seq = 0
        self.generation += 1
        return MISSION_ACCEPTED

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item; False (unchanged) when out of range.

        Selecting a dropped home row selects the first flown item.
        """
        if not 0 <= seq < self.count:
            return False
        self.current_seq = self._normalise_seq(seq)
        return True

    def _normalise_seq(self, seq: int) -> int:
        if self.plan.home_row_dropped and seq == 0 and self.count > 1:
            return 1
        return seq

    # -- settings (home, navigation limits) --
    def revalidated(self, frame: LocalFrame | None = None,
                    cfg: NavigationConfig | None = None) -> tuple[MissionPlan | None, list[MissionError]]:
        """The stored items validated again against another home ``frame`` and/or navigation
        ``cfg`` (default: the current ones): what such a change would make of the stored mission.

        The items are kept exactly as uploaded, so a global-frame item stays at its lat/lon (its
        local ENU position moves with home, as on PX4/ArduPilot), and a local-frame item stays at
        its offset from home.
        """
        frame = self.frame if frame is None else frame
        cfg = self.cfg if cfg is None else cfg
        if not self.plan.items:
            return MissionPlan(), []
        return validate_mission(self.plan.items, frame, cfg)

    def check_settings(self, frame: LocalFrame | None = None, cfg: NavigationConfig | None = None, *,
                       allow_plan_change: bool = True) -> str | None:
        """None when the stored mission stays valid under ``frame`` / ``cfg``; else why not
        (a refusal text for the parameter protocol).

        ``allow_plan_change`` False (a mission is being flown) also refuses a change that
        would alter the flown steps (the home-row rule, home).
        """
        plan, errors = self.revalidated(frame, cfg)
        if plan is None:
            return f"the stored mission would be invalid ({errors[0]}); clear or replace it first"
        if not allow_plan_change and _steps_key(plan) != _steps_key(self.plan):
            return "it would change the mission being flown"
        return None

    def apply_settings(self, frame: LocalFrame | None = None, cfg: NavigationConfig | None = None) -> bool:
        """Switch to a new home ``frame`` and/or navigation ``cfg``, re-deriving the flown steps
        from the stored items (see :meth:`revalidated`).

        Returns True when the steps changed; then ``generation`` increments (the mission is, for
        the commander, a new one). Raises ValueError (nothing changed) if the stored mission is
        invalid under the new settings: call :meth:`check_settings` first.
        """
        frame = self.frame if frame is None else frame
        cfg = self.cfg if cfg is None else cfg
        plan, errors = self.revalidated(frame, cfg)
        if plan is None:
            raise ValueError(f"stored mission invalid under the new settings: {errors[0]}")
        self.frame, self.cfg = frame, cfg
        if _steps_key(plan) == _steps_key(self.plan):
            return False
        self.plan = plan
        self.current_seq = self._normalise_seq(self.current_seq)
        self.generation += 1
        return True

    def subscribe(self, registry: Any, *, mission_flying: Callable[[], bool] = lambda: False,
                  on_plan_changed: Callable[[], None] = lambda: None) -> None:
        """Own the ``navigation`` and ``home`` sections of a parameter registry (anything with
        ``subscribe(section, apply, check=, owner=)``, i.e. :class:`~autopilot.parameters.ParameterRegistry`).

        A change is refused when the stored mission would become invalid, or, while
        ``mission_flying()``, when it would change the steps being flown; once committed the
        steps are re-derived and ``on_plan_changed()`` is called if they changed.
        """
        flying_ok = lambda: not mission_flying()  # noqa: E731

        def check_navigation(nav: NavigationConfig) -> str | None:
            return self.check_settings(cfg=nav, allow_plan_change=flying_ok())

        def apply_navigation(nav: NavigationConfig) -> None:
            if self.apply_settings(cfg=nav):
                on_plan_changed()

        def check_home(home: Any) -> str | None:
            try:
                frame = LocalFrame.from_config(home)
            except ValueError as exc:
                return str(exc)
            return self.check_settings(frame=frame, allow_plan_change=flying_ok())

        def apply_home(home: Any) -> None:
            if self.apply_settings(frame=LocalFrame.from_config(home)):
                on_plan_changed()

        registry.subscribe("navigation", apply_navigation, check=check_navigation, owner="mission store")
        registry.subscribe("home", apply_home, check=check_home, owner="mission store")

    def remaining_steps(self) -> tuple[PlanStep, ...]:
        """The plan's steps from the current item on."""
        return self.plan.steps[self.plan.step_index_for_seq(self.current_seq):]
