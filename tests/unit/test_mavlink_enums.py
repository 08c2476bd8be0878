"""The commander's MAVLink-mirroring enums have the dialect's numbers, member by member (the
MAVLink layer sends them unchanged)."""

from __future__ import annotations

import enum
import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander import LandedState, MissionState, Result, Severity, SystemState
from autopilot.mavlink import commands

MIRRORS: list[tuple[type[enum.IntEnum], str]] = [
    (Result, "MAV_RESULT"),
    (Severity, "MAV_SEVERITY"),
    (LandedState, "MAV_LANDED_STATE"),
    (SystemState, "MAV_STATE"),
    (MissionState, "MISSION_STATE"),
]


@pytest.mark.parametrize("ours, dialect_enum", MIRRORS, ids=[name for _, name in MIRRORS])
def test_every_member_has_the_dialect_value(ours: type[enum.IntEnum], dialect_enum: str) -> None:
    entries = mavlink.enums[dialect_enum]
    for member in ours:
        name = f"{dialect_enum}_{member.name}"
        assert getattr(mavlink, name) == int(member), name
        assert entries[int(member)].name == name


@pytest.mark.parametrize("ours, dialect_enum", MIRRORS, ids=[name for _, name in MIRRORS])
def test_the_values_the_commander_uses_are_contiguous_from_zero(ours: type[enum.IntEnum], dialect_enum: str) -> None:
    # no dialect value below the largest one we mirror is missing from ours
    entries = {v: e.name for v, e in mavlink.enums[dialect_enum].items() if not e.name.endswith("_ENUM_END")}
    top = max(int(m) for m in ours)
    assert {v for v in entries if v <= top} == {int(m) for m in ours}


def test_the_command_dispatcher_constants_match() -> None:
    assert commands.ACCEPTED == Result.ACCEPTED
    assert commands.TEMPORARILY_REJECTED == Result.TEMPORARILY_REJECTED
    assert commands.DENIED == Result.DENIED
    assert commands.UNSUPPORTED == Result.UNSUPPORTED
    assert commands.FAILED == Result.FAILED
    assert commands.IN_PROGRESS == Result.IN_PROGRESS
    # MAV_RESULT_CANCELLED (6) is newer than this pymavlink's dialect: the number must stay free
    assert 6 not in mavlink.enums["MAV_RESULT"] or mavlink.enums["MAV_RESULT"][6].name == "MAV_RESULT_CANCELLED"
    assert commands.CANCELLED == 6
