"""A small ground-station API over pymavlink (MAVLink 2), for scripts and tests.

It speaks only MAVLink, so it works against any vehicle that implements the common protocols
(ArduPilot, PX4, this project's autopilot). Nothing here imports the flight software.

Typical use::

    from gcs_tools.api import connect, MissionItem
    with connect("tcp:127.0.0.1:5760") as v:          # waits for a vehicle HEARTBEAT
        v.mission.upload(items)                        # mission protocol, with the spec's retries
        v.params.set("NAV_CRUISE_SPEED", 0.5)          # parameter protocol, echo checked
        v.set_mode("GUIDED"); v.arm_when_ready(); v.takeoff(1.0, wait_s=30)
        v.mission_start()
        v.wait_for(lambda: v.landed_state() == 1, 120, "the vehicle to land")

Conventions
-----------
* Units: seconds, metres, m/s, degrees for latitude/longitude, radians for attitude. Argument
  and field names carry their unit (``timeout_s``, ``alt_m``).
* Frames are MAVLink's: LOCAL_POSITION_NED is north-east-down metres from the vehicle's local
  origin; GLOBAL_POSITION_INT.relative_alt is metres above home.
* One thread: every wait pumps the link (``recv``), so listeners (e.g. the telemetry recorder)
  see every message, and a GCS HEARTBEAT (MAV_TYPE_GCS) is sent once per second.
* Errors are typed (all derive from :class:`GcsError`): :class:`NoHeartbeat`,
  :class:`LinkLost`, :class:`CommandFailed` (:class:`CommandTimeout`, :class:`ArmingRefused`,
  :class:`ModeChangeFailed`), :class:`MissionRejected`, :class:`MissionTransferTimeout`,
  :class:`MissionVerifyFailed`, :class:`ParamError`, :class:`WaitTimeout` (a ``TimeoutError``).

Modules: :mod:`gcs_tools.link` (the connection and its receive loop), :mod:`gcs_tools.vehicle`
(:class:`Vehicle`, :func:`connect`: the verbs and telemetry), :mod:`gcs_tools.mission_client`
(``vehicle.mission``), :mod:`gcs_tools.param_client` (``vehicle.params``),
:mod:`gcs_tools.errors`. This module re-exports their public names.

Mission protocol (mavlink.io "Mission Protocol"): upload sends MISSION_COUNT, answers each
MISSION_REQUEST_INT (and legacy MISSION_REQUEST) with MISSION_ITEM_INT and ends on MISSION_ACK.
Default timeout 1.5 s per step and 5 retries: MISSION_COUNT is resent while the vehicle has not
requested anything yet, otherwise the last item is resent (a vehicle drops an out-of-sequence item
and re-requests, and re-acknowledges a repeated final item). ``seq`` 0 is the first item sent:
PX4 and this project treat it as a mission item, ArduPilot as home; pass a home item yourself for
ArduPilot (see :func:`home_item`).
"""

from __future__ import annotations

from gcs_tools.errors import (
    ArmingRefused,
    CommandFailed,
    CommandTimeout,
    GcsError,
    LinkLost,
    MissionRejected,
    MissionTransferTimeout,
    MissionVerifyFailed,
    ModeChangeFailed,
    NoHeartbeat,
    ParamError,
    WaitTimeout,
    command_name,
    frame_name,
    mavlink,
)
from gcs_tools.link import Link, StatusText
from gcs_tools.mission_client import GLOBAL_FRAMES, LOCAL_FRAMES, MissionClient, MissionItem, home_item, items_equal
from gcs_tools.param_client import ParamClient, float32_equal
from gcs_tools.vehicle import (
    FORCE_ARM_MAGIC,
    MISSION_STATE_COMPLETE,
    GlobalPosition,
    Home,
    LocalPosition,
    MissionProgress,
    SimState,
    Vehicle,
    connect,
)
from pymavlink import mavutil

__all__ = [
    "ArmingRefused", "CommandFailed", "CommandTimeout", "FORCE_ARM_MAGIC", "GLOBAL_FRAMES", "GcsError",
    "GlobalPosition", "Home", "LOCAL_FRAMES", "Link", "LinkLost", "LocalPosition", "MISSION_STATE_COMPLETE",
    "MissionClient", "MissionItem", "MissionProgress", "MissionRejected", "MissionTransferTimeout",
    "MissionVerifyFailed", "ModeChangeFailed", "NoHeartbeat", "ParamClient", "ParamError", "SimState",
    "StatusText", "Vehicle", "WaitTimeout", "command_name", "connect", "float32_equal", "frame_name",
    "home_item", "items_equal", "mavlink", "mavutil",
]
