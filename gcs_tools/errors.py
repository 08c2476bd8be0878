"""Typed errors of the ground-station API and the MAVLink enum names they quote.

Every error derives from :class:`GcsError`: :class:`NoHeartbeat`, :class:`LinkLost`,
:class:`CommandFailed` (:class:`CommandTimeout`, :class:`ArmingRefused`,
:class:`ModeChangeFailed`), :class:`MissionRejected`, :class:`MissionTransferTimeout`,
:class:`MissionVerifyFailed`, :class:`ParamError`, :class:`WaitTimeout` (a ``TimeoutError``).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

MAV_RESULT = mavlink.enums["MAV_RESULT"]
MAV_MISSION_RESULT = mavlink.enums["MAV_MISSION_RESULT"]
MAV_CMD = mavlink.enums["MAV_CMD"]
MAV_FRAME = mavlink.enums["MAV_FRAME"]


def enum_name(enum: dict, value: int) -> str:
    """The name of ``value`` in a pymavlink enum table, or UNKNOWN(value)."""
    e = enum.get(int(value))
    return e.name if e is not None else f"UNKNOWN({int(value)})"


def enum_desc(enum: dict, value: int) -> str:
    """The description (else the name) of ``value`` in a pymavlink enum table."""
    e = enum.get(int(value))
    return (e.description or e.name) if e is not None else f"unknown code {int(value)}"


def command_name(command: int) -> str:
    """MAV_CMD name of a command id, e.g. 400 -> 'MAV_CMD_COMPONENT_ARM_DISARM'."""
    return enum_name(MAV_CMD, command)


def frame_name(frame: int) -> str:
    """MAV_FRAME name of a frame id."""
    return enum_name(MAV_FRAME, frame)


# ---- errors -----------------------------------------------------------------------------------


class GcsError(Exception):
    """Base class of every error raised by gcs_tools."""


class NoHeartbeat(GcsError, TimeoutError):
    """No vehicle HEARTBEAT arrived (wrong connection string, vehicle not running)."""


class LinkLost(NoHeartbeat):
    """The vehicle's HEARTBEATs stopped for longer than the link timeout."""


class WaitTimeout(GcsError, TimeoutError):
    """A condition waited for with :meth:`Vehicle.wait_for` did not become true in time."""


class CommandFailed(GcsError):
    """A COMMAND_LONG got a COMMAND_ACK other than MAV_RESULT_ACCEPTED."""

    def __init__(self, command: int, result: int | None, reason: str = "") -> None:
        self.command = int(command)
        self.command_name = command_name(command)
        self.result = result
        self.result_name = "no COMMAND_ACK" if result is None else enum_name(MAV_RESULT, result)
        self.reason = reason
        msg = f"{self.command_name} failed: {self.result_name}"
        if reason:
            msg += f" ({reason})"
        super().__init__(msg)


class CommandTimeout(CommandFailed, TimeoutError):
    """No COMMAND_ACK arrived after all retransmissions."""


class ArmingRefused(CommandFailed):
    """The vehicle refused to arm; ``reason`` names the failed check (from its STATUSTEXTs)."""

    def __init__(self, reason: str, result: int | None = None) -> None:
        super().__init__(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, result, reason)
        self.args = (f"vehicle refused to arm: {reason}",)

    def __str__(self) -> str:  # one clear line
        return self.args[0]


class ModeChangeFailed(CommandFailed):
    """The vehicle refused a mode or its HEARTBEAT never showed the new mode."""

    def __init__(self, mode: str, result: int | None, reason: str = "") -> None:
        super().__init__(mavlink.MAV_CMD_DO_SET_MODE, result, reason)
        self.mode = mode
        self.args = (f"mode change to {mode} failed: {self.result_name}" + (f" ({reason})" if reason else ""),)

    def __str__(self) -> str:
        return self.args[0]


class MissionRejected(GcsError):
    """The vehicle answered a mission transfer with a MISSION_ACK error.

    ``item_seq`` is the item the vehicle was given last before it rejected (None when it
    rejected the MISSION_COUNT itself, e.g. MAV_MISSION_NO_SPACE); ``result_code`` and
    ``result_name`` the MAV_MISSION_RESULT; ``reason`` its description plus any STATUSTEXT.
    """

    def __init__(
        self, item_seq: int | None, result_code: int, reason: str = "", item_desc: str = ""
    ) -> None:
        self.item_seq = item_seq
        self.result_code = int(result_code)
        self.result_name = enum_name(MAV_MISSION_RESULT, result_code)
        self.reason = reason or enum_desc(MAV_MISSION_RESULT, result_code)
        where = "the mission" if item_seq is None else f"item {item_seq}"
        if item_desc:
            where += f" ({item_desc})"
        super().__init__(f"vehicle rejected {where}: {self.result_name}: {self.reason}")


class MissionTransferTimeout(GcsError, TimeoutError):
    """A mission transfer stalled after all retries."""


class MissionVerifyFailed(GcsError):
    """The mission downloaded back differs from the one uploaded."""


class ParamError(GcsError):
    """A parameter read or write failed (unknown name, no echo, value not taken)."""
