"""Flight modes: the one module that owns mode numbers, names and the PX4 mapping.

Numbers are ArduCopter's, so pymavlink (``mavutil.mode_string_v10``) and MAVProxy name them from
the HEARTBEAT ``custom_mode`` of a generic quadrotor, and ``master.set_mode('GUIDED')`` /
MAVProxy ``mode guided`` send them (MAV_CMD_DO_SET_MODE, param1 = CUSTOM_MODE_ENABLED,
param2 = number, param3 = 0).

Meaning of each mode (there is no RC input in this SITL, so there are no "manual" modes):

========= == ==================================================================================
STABILIZE  0 refused (MAV_RESULT_UNSUPPORTED): it means pilot sticks, and there are none
ALT_HOLD   2 hold the current altitude and heading; with no sticks also the position reached
AUTO       3 fly the stored mission (needs a valid mission)
GUIDED     4 go to / hold the last SET_POSITION_TARGET_* or takeoff target
LOITER     5 hold the position where the vehicle comes to rest (smooth stop)
RTL        6 climb to the RTL altitude, return above home, land, disarm
LAND       9 descend at the landing speed where it is, disarm on touchdown
POSHOLD   16 same behaviour as LOITER (no sticks to hold against)
BRAKE     17 stop as hard as the limits allow (hold where entered) and hold that point
========= == ==================================================================================

MAV_CMD_DO_SET_MODE has two encodings in the wild (``decode_do_set_mode``):

* ArduCopter / pymavlink / MAVProxy: param2 = ArduCopter number, param3 = 0.
* PX4 / MAVSDK with a generic autopilot: param2 = PX4 main mode, param3 = PX4 sub mode.

**Collision rule**: param3 != 0 is read as PX4 (main, sub); param3 == 0 is always read as an
ArduCopter number. PX4 main modes without a sub mode therefore collide and are read the
ArduCopter way: PX4 ALTCTL (2, 0) = ALT_HOLD (harmless), POSCTL (3, 0) = AUTO, OFFBOARD (6, 0)
= RTL, STABILIZED (7, 0) = unknown number 7 (refused). MAVSDK's Offboard plugin is therefore not
supported; its Action/Mission plugins only use AUTO sub modes, which always carry param3 != 0.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class FlightMode(enum.IntEnum):
    """ArduCopter custom_mode numbers (the HEARTBEAT custom_mode of this vehicle)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    POSHOLD = 16
    BRAKE = 17


class ModeAction(enum.Enum):
    """What the commander flies on entering a mode armed (``MODE_ACTION``)."""

    MISSION = "mission"  # the stored mission from its current item (re-entry while flying it: no change)
    HOLD_SMOOTH = "hold_smooth"  # come to rest smoothly (braking within the limits), hold there
    HOLD_HERE = "hold_here"  # hold the point of entry (stop as hard as the limits allow)
    LAND = "land"  # descend where the vehicle is until touchdown
    RTL = "rtl"  # climb to the RTL altitude, return above home, land (on the ground: land)


#: Every mode the commander can fly, and how it flies it (see the table in the module docstring).
MODE_ACTION: dict[FlightMode, ModeAction] = {
    FlightMode.ALT_HOLD: ModeAction.HOLD_HERE,
    FlightMode.AUTO: ModeAction.MISSION,
    FlightMode.GUIDED: ModeAction.HOLD_SMOOTH,  # until a position target or takeoff arrives
    FlightMode.LOITER: ModeAction.HOLD_SMOOTH,
    FlightMode.RTL: ModeAction.RTL,
    FlightMode.LAND: ModeAction.LAND,
    FlightMode.POSHOLD: ModeAction.HOLD_SMOOTH,
    FlightMode.BRAKE: ModeAction.HOLD_HERE,
}

#: Modes the commander can actually fly.
SUPPORTED_MODES: frozenset[FlightMode] = frozenset(MODE_ACTION)

#: Why a known-but-unsupported mode is refused (sent as STATUSTEXT).
REFUSAL_REASON: dict[FlightMode, str] = {
    FlightMode.STABILIZE: "STABILIZE needs RC sticks; none in SITL (use ALT_HOLD/LOITER)",
}

#: The mode the vehicle boots in: position hold (idle on the ground while disarmed).
BOOT_MODE = FlightMode.LOITER

# PX4 custom main modes and AUTO sub modes (px4_custom_mode.h).
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6
PX4_SUB_AUTO_FOLLOW = 8
PX4_SUB_AUTO_PRECLAND = 9


class ModeEncoding(enum.StrEnum):
    """Which DO_SET_MODE encoding a request used (``StrEnum``: compares equal to its value)."""

    ARDUCOPTER = "arducopter"
    PX4 = "px4"


@dataclass(frozen=True, slots=True)
class ModeRequest:
    """A decoded mode change request.

    ``mode`` is None when the request names no mode this vehicle knows (``reason`` says why).
    ``takeoff`` is True for PX4 AUTO/TAKEOFF, which this vehicle flies as a takeoff in GUIDED.
    ``source`` is the encoding the request was read in.
    """

    mode: FlightMode | None
    takeoff: bool = False
    source: ModeEncoding = ModeEncoding.ARDUCOPTER
    reason: str = ""


_PX4_AUTO_SUB: dict[int, tuple[FlightMode, bool]] = {
    PX4_SUB_AUTO_READY: (FlightMode.LOITER, False),
    PX4_SUB_AUTO_TAKEOFF: (FlightMode.GUIDED, True),
    PX4_SUB_AUTO_LOITER: (FlightMode.LOITER, False),
    PX4_SUB_AUTO_MISSION: (FlightMode.AUTO, False),
    PX4_SUB_AUTO_RTL: (FlightMode.RTL, False),
    PX4_SUB_AUTO_LAND: (FlightMode.LAND, False),
    PX4_SUB_AUTO_PRECLAND: (FlightMode.LAND, False),
}


def mode_name(number: int) -> str:
    """Name of an ArduCopter mode number as pymavlink prints it (``Mode(n)`` if unknown)."""
    try:
        return FlightMode(int(number)).name
    except ValueError:
        return f"Mode({int(number)})"


def mode_from_name(name: str) -> FlightMode | None:
    """``"guided"`` -> FlightMode.GUIDED; None for an unknown name."""
    try:
        return FlightMode[name.strip().upper()]
    except KeyError:
        return None


def _finite_int(v: float) -> int | None:
    """``v`` as an int if it is a finite whole number of sane size, else None."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(f) or f != int(f) or abs(f) > 2**32:
        return None
    return int(f)


def decode_arducopter(number: float) -> ModeRequest:
    """An ArduCopter custom_mode number (SET_MODE message, DO_SET_MODE with param3 = 0)."""
    n = _finite_int(number)
    if n is None or n < 0:
        return ModeRequest(None, reason=f"mode number {number!r} is not a non-negative integer")
    try:
        mode = FlightMode(n)
    except ValueError:
        return ModeRequest(None, reason=f"unknown mode number {n}")
    return ModeRequest(mode)


def decode_px4(main_mode: int, sub_mode: int) -> ModeRequest:
    """A PX4 (main, sub) mode pair as MAVSDK sends it to a generic autopilot."""
    if main_mode == PX4_MAIN_AUTO and sub_mode in _PX4_AUTO_SUB:
        mode, takeoff = _PX4_AUTO_SUB[sub_mode]
        return ModeRequest(mode, takeoff=takeoff, source=ModeEncoding.PX4)
    return ModeRequest(None, source=ModeEncoding.PX4, reason=f"PX4 mode {main_mode}/{sub_mode} not supported")


def decode_do_set_mode(param1: float, param2: float, param3: float) -> ModeRequest:
    """Decode MAV_CMD_DO_SET_MODE (see the module docstring for the collision rule).

    param1 is the MAV_MODE base mode; without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1) the request
    names a standard MAV_MODE, which this vehicle does not implement.
    """
    base = _finite_int(param1)
    if base is None or not base & 1:
        return ModeRequest(None, reason=f"base mode {param1!r} without CUSTOM_MODE_ENABLED not supported")
    sub = _finite_int(param3)
    if sub is None:
        return ModeRequest(None, reason=f"sub mode {param3!r} is not a whole number")
    if sub != 0:
        main = _finite_int(param2)
        if main is None:
            return ModeRequest(None, source=ModeEncoding.PX4, reason=f"main mode {param2!r} is not a whole number")
        return decode_px4(main, sub)
    return decode_arducopter(param2)


#: The PX4 (main, sub) mode pair that means each mode.
_PX4_MODE: dict[FlightMode, tuple[int, int]] = {
    FlightMode.AUTO: (PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION),
    FlightMode.LOITER: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    FlightMode.POSHOLD: (PX4_MAIN_POSCTL, 0),
    FlightMode.RTL: (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL),
    FlightMode.LAND: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
    FlightMode.GUIDED: (PX4_MAIN_OFFBOARD, 0),
    FlightMode.ALT_HOLD: (PX4_MAIN_ALTCTL, 0),
    FlightMode.BRAKE: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    FlightMode.STABILIZE: (PX4_MAIN_STABILIZED, 0),
}


def px4_custom_mode(mode: FlightMode) -> int:
    """The PX4-style custom_mode word (main in byte 2, sub in byte 3) that means ``mode``.

    Not sent in the HEARTBEAT (that carries the ArduCopter number); documented so that tools can
    translate.
    """
    main, sub = _PX4_MODE[mode]
    return (main << 16) | (sub << 24)
