"""MAVLink mission items as uploaded, and the MAVLink constants of the mission protocol.

Pure: no I/O, no clock reads. MAVLink enum values come from ``pymavlink.dialects.v20.common``
(a pure table of constants); messages are not built or parsed here. The MAVLink endpoint turns
MISSION_ITEM / MISSION_ITEM_INT messages into :class:`MissionItem` (``MissionItem.from_fields``)
and back (``MissionItem.as_int_encoding``). Validation: :mod:`autopilot.navigation.mission_plan`;
the store: :mod:`autopilot.navigation.mission`.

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
(:mod:`autopilot.geodesy`; home may change while disarmed, see "Store semantics").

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

from autopilot.geodesy import DEG_E7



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


__all__ = [
    "ABSOLUTE_ALT_FRAMES",
    "CMD_DO_CHANGE_SPEED",
    "CMD_NAV_LAND",
    "CMD_NAV_LOITER_TIME",
    "CMD_NAV_RETURN_TO_LAUNCH",
    "CMD_NAV_TAKEOFF",
    "CMD_NAV_WAYPOINT",
    "FRAME_GLOBAL",
    "FRAME_GLOBAL_INT",
    "FRAME_GLOBAL_RELATIVE_ALT",
    "FRAME_GLOBAL_RELATIVE_ALT_INT",
    "FRAME_LOCAL_ENU",
    "FRAME_LOCAL_NED",
    "FRAME_MISSION",
    "GLOBAL_FRAMES",
    "LOCAL_FRAMES",
    "LOCAL_INT_SCALE",
    "MAX_HOLD_S",
    "MISSION_ACCEPTED",
    "MISSION_DENIED",
    "MISSION_ERROR",
    "MISSION_INVALID",
    "MISSION_INVALID_PARAM1",
    "MISSION_INVALID_PARAM2",
    "MISSION_INVALID_PARAM3",
    "MISSION_INVALID_PARAM4",
    "MISSION_INVALID_PARAM5_X",
    "MISSION_INVALID_PARAM6_Y",
    "MISSION_INVALID_PARAM7",
    "MISSION_INVALID_SEQUENCE",
    "MISSION_NO_SPACE",
    "MISSION_OPERATION_CANCELLED",
    "MISSION_TYPE_ALL",
    "MISSION_TYPE_FENCE",
    "MISSION_TYPE_MISSION",
    "MISSION_TYPE_RALLY",
    "MISSION_UNSUPPORTED",
    "MISSION_UNSUPPORTED_FRAME",
    "MissionItem",
    "POSITION_FRAMES",
    "SUPPORTED_COMMANDS",
    "SUPPORTED_FRAMES",
    "result_name",
]
