"""The SIM settings: the plant's run-time failures and weather, one table (``docs/failures.md``).

Every setting the autopilot's ``SIM_`` parameter group lists and the plant link message SIM
(``docs/plant-link.md``) carries is one :class:`SimSetting` row of :data:`SIM_SETTINGS`: name,
unit, range, integer or float, meaning. The autopilot's parameter table, the codec (which names
a SIM message may carry) and the plant (which names it applies) all read this one table.

:func:`scenario_values` gives the starting value of every setting from a loaded
:class:`~autopilot.configuration.Config` (the scenario both processes load), :func:`validate`
says whether a value may be applied. Pure: no I/O, no clock.

Names are at most :data:`SIM_NAME_MAX` (16) characters: the MAVLink parameter id and the SIM
message's ``name`` field are 16 bytes. ``docs/failures.md``'s ``SIM_INERTIA_SCALE`` is 17
characters, so the setting is named ``SIM_INERTIA_SCL`` here.

Frames: wind and gust directions are meteorological (the direction the air comes **from**,
degrees clockwise from north); the plant converts them to world ENU vectors with
:func:`wind_vector_enu`. Biases are body FLU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

SIM_NAME_MAX = 16
"""Longest setting name, characters (MAVLink param_id and SIM ``name`` are 16 bytes)."""

IMU_OK = 0
IMU_OFF = 1
IMU_STUCK = 2
IMU_GARBAGE = 3
"""``SIM_IMU_FAIL`` values: ok, off (reads exactly zero), stuck (last good sample), garbage."""

GUST_LEN_DEFAULT_S = 2.0
"""``SIM_GUST_LEN`` starting value, s (no scenario field: scenario gusts are scheduled, not SIM)."""


@dataclass(frozen=True)
class SimSetting:
    """One SIM setting (a row of ``docs/failures.md``'s SIM_ table).

    Args:
        name: setting / parameter name, ASCII, at most :data:`SIM_NAME_MAX` characters.
        unit: unit and frame ("-" for none).
        lo, hi: inclusive range.
        integer: the value must be a whole number (flags, masks, enums).
        doc: meaning, one line.
        default: the value when the scenario says nothing (see :func:`scenario_values`).
    """

    name: str
    unit: str
    lo: float
    hi: float
    integer: bool
    doc: str
    default: float

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= SIM_NAME_MAX) or not self.name.isascii():
            raise ValueError(f"SIM setting name {self.name!r}: 1..{SIM_NAME_MAX} ASCII characters")
        if not (self.lo <= self.default <= self.hi):
            raise ValueError(f"SIM setting {self.name}: default {self.default} outside [{self.lo}, {self.hi}]")


def _s(name: str, unit: str, lo: float, hi: float, doc: str, default: float = 0.0, integer: bool = False) -> SimSetting:
    return SimSetting(name, unit, float(lo), float(hi), integer, doc, float(default))


SIM_SETTINGS: tuple[SimSetting, ...] = (
    _s("SIM_WIND_SPD", "m/s", 0, 30, "mean wind speed (horizontal)"),
    _s("SIM_WIND_DIR", "deg", 0, 360, "direction the mean wind comes from, clockwise from north"),
    _s("SIM_WIND_TURB", "m/s", 0, 10, "Dryden turbulence intensity (sigma), every axis"),
    _s("SIM_GUST_SPD", "m/s", 0, 30,
       "a 1-cosine gust now: every set > 0 starts one with the current SIM_GUST_DIR and SIM_GUST_LEN"),
    _s("SIM_GUST_DIR", "deg", 0, 360, "direction the gust comes from, clockwise from north"),
    _s("SIM_GUST_LEN", "s", 0.1, 60, "gust length", GUST_LEN_DEFAULT_S),
    _s("SIM_DRAG_LIN", "N s/m", 0, 10, "linear drag on the air-relative velocity, every axis"),
    _s("SIM_ENGINE_MUL", "-", 0, 1, "thrust multiplier of the motors in SIM_ENGINE_FAIL (0: off)", 1.0),
    _s("SIM_ENGINE_FAIL", "-", 0, 15,
       "bit mask of the motors SIM_ENGINE_MUL applies to (bit 0 = motor 1; 0: none)", integer=True),
    _s("SIM_MASS_SCALE", "-", 0.2, 5, "mass factor on the scenario's (a payload picked up)", 1.0),
    _s("SIM_INERTIA_SCL", "-", 0.2, 5, "inertia factor (Ixx, Iyy, Izz) on the scenario's", 1.0),
    _s("SIM_GPS_DISABLE", "-", 0, 1, "1: no position fixes", integer=True),
    _s("SIM_MAG_DISABLE", "-", 0, 1, "1: no heading fixes", integer=True),
    _s("SIM_BARO_DISABLE", "-", 0, 1, "1: no barometer samples", integer=True),
    _s("SIM_IMU_FAIL", "-", 0, 3,
       "0 ok, 1 off (gyro and accelerometer read zero), 2 stuck (last good sample), 3 garbage", integer=True),
    _s("SIM_IMU_NOISE", "-", 0, 100, "factor on the IMU noise densities", 1.0),
    _s("SIM_GYR_BIAS_X", "rad/s", -1, 1, "added gyro bias, body FLU x"),
    _s("SIM_GYR_BIAS_Y", "rad/s", -1, 1, "added gyro bias, body FLU y"),
    _s("SIM_GYR_BIAS_Z", "rad/s", -1, 1, "added gyro bias, body FLU z"),
    _s("SIM_ACC_BIAS_X", "m/s^2", -5, 5, "added accelerometer bias, body FLU x"),
    _s("SIM_ACC_BIAS_Y", "m/s^2", -5, 5, "added accelerometer bias, body FLU y"),
    _s("SIM_ACC_BIAS_Z", "m/s^2", -5, 5, "added accelerometer bias, body FLU z"),
)
"""Every SIM setting, in the order of ``docs/failures.md``."""

SIM_BY_NAME: dict[str, SimSetting] = {s.name: s for s in SIM_SETTINGS}
SIM_NAMES: tuple[str, ...] = tuple(s.name for s in SIM_SETTINGS)


def validate(name: str, value: float) -> str | None:
    """Whether ``value`` may be applied to setting ``name``.

    Returns:
        None if it may, else the reason (unknown name, not finite, not a whole number for an
        integer setting, outside the range).
    """
    s = SIM_BY_NAME.get(name)
    if s is None:
        return f"unknown SIM setting {name!r}"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return f"{name}: {value!r} is not a number"
    if not math.isfinite(v):
        return f"{name}: {v} is not finite"
    if s.integer and v != math.floor(v):
        return f"{name}: {v} is not a whole number"
    if not (s.lo <= v <= s.hi):
        return f"{name}: {v:g} outside [{s.lo:g}, {s.hi:g}] {s.unit}"
    return None


def direction_from_deg(east: float, north: float) -> float:
    """The meteorological direction (deg, [0, 360), clockwise from north) a horizontal air
    velocity (world ENU east, north; m/s) comes **from**; 0 for a zero vector."""
    if east == 0.0 and north == 0.0:
        return 0.0
    # The air moves toward bearing atan2(e, n); it comes from the opposite bearing.
    d = math.degrees(math.atan2(-east, -north)) % 360.0
    return 0.0 if d >= 360.0 else d


def wind_vector_enu(speed_m_s: float, from_deg: float) -> tuple[float, float]:
    """Horizontal air velocity (world ENU east, north; m/s) of a wind of ``speed_m_s`` coming
    from ``from_deg`` (clockwise from north): wind from the north (0 deg) blows toward -north."""
    a = math.radians(from_deg)
    return (-speed_m_s * math.sin(a), -speed_m_s * math.cos(a))


def _clip(s: SimSetting, v: float) -> float:
    return min(max(v, s.lo), s.hi)


def scenario_values(config: Any) -> dict[str, float]:
    """The starting value of every SIM setting from a loaded ``autopilot.configuration.Config``.

    - ``SIM_WIND_SPD`` = |horizontal part of ``scenario.wind.mean_m_s``| (world ENU), and
      ``SIM_WIND_DIR`` the direction it comes from (deg clockwise from north);
    - ``SIM_WIND_TURB`` = the largest ``scenario.wind.turbulence.sigma_m_s`` axis;
    - ``SIM_DRAG_LIN`` = the mean of ``scenario.wind.drag.linear_n_s_m``;
    - ``SIM_GUST_*``: 0 m/s, 0 deg, 2 s (scenario gusts are scheduled in the scenario, not here);
    - scales 1, disables 0, ``SIM_IMU_FAIL`` 0, ``SIM_IMU_NOISE`` 1, biases 0.

    A scenario value beyond a setting's range (the scenario allows more turbulence and drag)
    is clipped into it; the plant keeps the scenario's own value until the setting is changed.
    """
    wind = config.scenario.wind
    east, north = float(wind.mean_m_s[0]), float(wind.mean_m_s[1])
    values = {s.name: s.default for s in SIM_SETTINGS}
    values["SIM_WIND_SPD"] = math.hypot(east, north)
    values["SIM_WIND_DIR"] = direction_from_deg(east, north)
    values["SIM_WIND_TURB"] = max(float(x) for x in wind.turbulence.sigma_m_s)
    drag = [float(x) for x in wind.drag.linear_n_s_m]
    values["SIM_DRAG_LIN"] = sum(drag) / len(drag)
    return {name: _clip(SIM_BY_NAME[name], v) for name, v in values.items()}


__all__ = [
    "GUST_LEN_DEFAULT_S", "IMU_GARBAGE", "IMU_OFF", "IMU_OK", "IMU_STUCK", "SIM_BY_NAME", "SIM_NAMES",
    "SIM_NAME_MAX", "SIM_SETTINGS", "SimSetting", "direction_from_deg", "scenario_values", "validate",
    "wind_vector_enu",
]
