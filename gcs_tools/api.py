"""A small ground-station API over pymavlink (MAVLink 2), for scripts and tests.

It speaks only MAVLink, so it works against any vehicle that implements the common protocols
(ArduPilot, PX4, this project's autopilot). Nothing here imports the flight software.

Typical use::

    from gcs_tools.api import connect, MissionItem
    with connect("tcp:127.0.0.1:5760") as v:          # waits for a vehicle HEARTBEAT
        v.upload_mission(items)                        # mission protocol, with the spec's retries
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

Mission protocol (mavlink.io "Mission Protocol"): upload sends MISSION_COUNT, answers each
MISSION_REQUEST_INT (and legacy MISSION_REQUEST) with MISSION_ITEM_INT and ends on MISSION_ACK.
Default timeout 1.5 s per step and 5 retries: MISSION_COUNT is resent while the vehicle has not
requested anything yet, otherwise the last item is resent (a vehicle drops an out-of-sequence item
and re-requests, and re-acknowledges a repeated final item). ``seq`` 0 is the first item sent:
PX4 and this project treat it as a mission item, ArduPilot as home; pass a home item yourself for
ArduPilot (see :func:`home_item`).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

MAV_RESULT = mavlink.enums["MAV_RESULT"]
MAV_MISSION_RESULT = mavlink.enums["MAV_MISSION_RESULT"]
MAV_CMD = mavlink.enums["MAV_CMD"]
MAV_FRAME = mavlink.enums["MAV_FRAME"]

#: MAV_FRAME values whose x/y are latitude/longitude (degE7 in the INT messages).
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
#: MAV_FRAME values whose x/y are metres (metres * 1e4 in the INT messages).
LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 13, 20, 21, 22, 23, 24})
#: Frames that are the same frame in float and INT spelling (for comparisons).
_FRAME_CANON = {5: 0, 6: 3, 11: 10}

#: Heartbeat types that are not vehicles (QGroundControl and mavutil ignore them).
_NON_VEHICLE_TYPES = frozenset(
    {
        mavlink.MAV_TYPE_GCS,
        mavlink.MAV_TYPE_GIMBAL,
        mavlink.MAV_TYPE_ADSB,
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    }
)

FORCE_ARM_MAGIC = 21196.0


def _enum_name(enum: dict, value: int) -> str:
    e = enum.get(int(value))
    return e.name if e is not None else f"UNKNOWN({int(value)})"


def _enum_desc(enum: dict, value: int) -> str:
    e = enum.get(int(value))
    return (e.description or e.name) if e is not None else f"unknown code {int(value)}"


def command_name(command: int) -> str:
    """MAV_CMD name of a command id, e.g. 400 -> 'MAV_CMD_COMPONENT_ARM_DISARM'."""
    return _enum_name(MAV_CMD, command)


def frame_name(frame: int) -> str:
    """MAV_FRAME name of a frame id."""
    return _enum_name(MAV_FRAME, frame)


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
        self.result_name = "no COMMAND_ACK" if result is None else _enum_name(MAV_RESULT, result)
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
        self.result_name = _enum_name(MAV_MISSION_RESULT, result_code)
        self.reason = reason or _enum_desc(MAV_MISSION_RESULT, result_code)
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


# ---- data ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One mission item in natural units.

    ``x``/``y``: latitude/longitude (deg) in global frames, metres in local frames (for
    MAV_FRAME_LOCAL_NED x north, y east; for MAV_FRAME_LOCAL_ENU x east, y north), param5/6 for
    other frames; ``z``: metres (altitude in global frames: relative to home for
    *_RELATIVE_ALT, AMSL for GLOBAL; local z as the frame says: down for NED, up for ENU).
    """

    command: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True
    current: bool = False

    def int_xy(self) -> tuple[int, int]:
        """x, y as MISSION_ITEM_INT encodes them (degE7, metres*1e4, or raw)."""
        if self.frame in GLOBAL_FRAMES:
            s = 1e7
        elif self.frame in LOCAL_FRAMES:
            s = 1e4
        else:
            s = 1.0
        return int(round(self.x * s)), int(round(self.y * s))

    def describe(self) -> str:
        """Short text: command and frame names."""
        return f"{command_name(self.command)}, {frame_name(self.frame)}"

    def to_mavlink(self, seq: int, target_system: int, target_component: int, mission_type: int = 0):
        """The MISSION_ITEM_INT message for position ``seq``."""
        xi, yi = self.int_xy()
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, seq, self.frame, self.command,
            1 if self.current else 0, 1 if self.autocontinue else 0,
            self.param1, self.param2, self.param3, self.param4, xi, yi, self.z, mission_type,
        )

    @classmethod
    def from_mavlink(cls, msg: Any) -> "MissionItem":
        """From a MISSION_ITEM_INT or (float) MISSION_ITEM message, e.g. from ``mavwp``."""
        frame = int(msg.frame)
        x, y = float(msg.x), float(msg.y)
        if msg.get_type() == "MISSION_ITEM_INT":
            if frame in GLOBAL_FRAMES:
                x, y = x * 1e-7, y * 1e-7
            elif frame in LOCAL_FRAMES:
                x, y = x * 1e-4, y * 1e-4
        return cls(
            command=int(msg.command), frame=frame, param1=float(msg.param1),
            param2=float(msg.param2), param3=float(msg.param3), param4=float(msg.param4),
            x=x, y=y, z=float(msg.z), autocontinue=bool(msg.autocontinue),
            current=bool(msg.current),
        )


def home_item(lat_deg: float, lon_deg: float, alt_amsl_m: float) -> MissionItem:
    """ArduPilot-style home item (seq 0): NAV_WAYPOINT in MAV_FRAME_GLOBAL, altitude AMSL."""
    return MissionItem(
        command=mavlink.MAV_CMD_NAV_WAYPOINT, frame=mavlink.MAV_FRAME_GLOBAL,
        x=lat_deg, y=lon_deg, z=alt_amsl_m,
    )


def items_equal(a: MissionItem, b: MissionItem, z_tol_m: float = 1e-3, param_tol: float = 1e-4) -> str | None:
    """None when two items agree as MAVLink transmits them, else the first difference as text.

    ``a`` is the item sent, ``b`` the one read back. Frames 3/6, 0/5, 10/11 (float/INT spelling
    of one frame) count as equal; ``current`` is ignored; a NaN param in ``a`` ("vehicle
    default") matches anything; x/y compared as INT-encoded (+-1 count). Frame, x, y, z are only
    compared for NAV commands (ArduPilot, for one, stores no frame for DO_ commands).
    """
    if a.command != b.command:
        return f"command {command_name(a.command)} != {command_name(b.command)}"
    for k in ("param1", "param2", "param3", "param4"):
        va, vb = getattr(a, k), getattr(b, k)
        if math.isnan(va):
            continue
        if not (abs(va - vb) <= param_tol * max(1.0, abs(va))):
            return f"{k} {va!r} != {vb!r}"
    if a.command > mavlink.MAV_CMD_NAV_LAST:
        return None
    if _FRAME_CANON.get(a.frame, a.frame) != _FRAME_CANON.get(b.frame, b.frame):
        return f"frame {frame_name(a.frame)} != {frame_name(b.frame)}"
    (ax, ay), (bx, by) = a.int_xy(), b.int_xy()
    if abs(ax - bx) > 1 or abs(ay - by) > 1:
        return f"x/y ({a.x!r}, {a.y!r}) != ({b.x!r}, {b.y!r})"
    if not abs(a.z - b.z) <= z_tol_m:
        return f"z {a.z!r} != {b.z!r}"
    if a.autocontinue != b.autocontinue:
        return f"autocontinue {a.autocontinue} != {b.autocontinue}"
    return None


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED: metres and m/s, north-east-down from the local origin."""

    t_boot_s: float
    x_m: float
    y_m: float
    z_m: float
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float

    @property
    def enu_m(self) -> tuple[float, float, float]:
        """The same position in ENU (east, north, up), the paper's frame."""
        return (self.y_m, self.x_m, -self.z_m)


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT: degrees, metres (AMSL and above home), m/s NED."""

    t_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float


@dataclass(frozen=True, slots=True)
class SimState:
    """SIM_STATE (simulator ground truth): degrees, metres AMSL, radians, m/s NED.

    Latitude/longitude come from ``lat_int``/``lon_int`` (degE7) when the vehicle fills them:
    the float fields are float32 degrees, good to only ~0.4 m at mid latitudes.
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float

    @classmethod
    def from_msg(cls, m: Any) -> "SimState":
        lat_i = getattr(m, "lat_int", 0) or 0
        lon_i = getattr(m, "lon_int", 0) or 0
        if lat_i != 0 or lon_i != 0:
            lat, lon = lat_i * 1e-7, lon_i * 1e-7
        else:
            lat, lon = float(m.lat), float(m.lon)
        return cls(lat, lon, float(m.alt), float(m.roll), float(m.pitch), float(m.yaw),
                   float(m.vn), float(m.ve), float(m.vd))


@dataclass(frozen=True, slots=True)
class Home:
    """HOME_POSITION: degrees and metres AMSL."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclass(frozen=True, slots=True)
class MissionProgress:
    """MISSION_CURRENT: current seq, total items (0 if not sent), MISSION_STATE (0 unknown)."""

    seq: int
    total: int
    mission_state: int


MISSION_STATE_COMPLETE = 5


@dataclass(slots=True)
class StatusText:
    """A STATUSTEXT received at wall time ``t_s`` (s since the epoch).

    MAVLink 2 splits texts over 50 characters into chunks sharing a non-zero ``id`` with rising
    ``chunk_seq``; :class:`Vehicle` joins them into one entry.
    """

    t_s: float
    severity: int
    text: str
    text_id: int = 0
    last_chunk: int = 0


# ---- the vehicle -------------------------------------------------------------------------


Listener = Callable[[Any], None]


class Vehicle:
    """A MAVLink vehicle reached through one pymavlink connection (see :func:`connect`)."""

    def __init__(self, conn: Any, conn_str: str = "", link_timeout_s: float = 5.0,
                 gcs_heartbeat_hz: float = 1.0) -> None:
        self.conn = conn
        self.conn_str = conn_str
        self.link_timeout_s = float(link_timeout_s)
        self.target_system: int = 0
        self.target_component: int = 0
        self.autopilot: int | None = None
        self.mav_type: int | None = None
        self._last: dict[str, Any] = {}
        self._last_t: dict[str, float] = {}
        self._rx_listeners: list[Listener] = []
        self._tx_listeners: list[Listener] = []
        self.statustexts: deque[StatusText] = deque(maxlen=200)
        self.reached: list[tuple[float, int]] = []  # (wall s, seq) of MISSION_ITEM_REACHED
        self._hb_period_s = 1.0 / gcs_heartbeat_hz if gcs_heartbeat_hz > 0 else math.inf
        self._next_hb_s = 0.0
        self._last_vehicle_hb_s: float | None = None
        self.gcs_heartbeat_enabled = gcs_heartbeat_hz > 0
        conn.mav.set_send_callback(self._on_send)

    # -- plumbing --
    def close(self) -> None:
        """Close the connection."""
        try:
            self.conn.close()
        except Exception:  # pragma: no cover - best effort
            pass

    def __enter__(self) -> "Vehicle":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def add_listener(self, fn: Listener, sent: bool = False) -> None:
        """Call ``fn(msg)`` for every received message (``sent=True``: every sent one)."""
        (self._tx_listeners if sent else self._rx_listeners).append(fn)

    def remove_listener(self, fn: Listener) -> None:
        """Undo :meth:`add_listener` (both directions)."""
        for lst in (self._rx_listeners, self._tx_listeners):
            while fn in lst:
                lst.remove(fn)

    def _on_send(self, msg: Any, *args: Any, **kwargs: Any) -> None:
        for fn in list(self._tx_listeners):
            fn(msg)

    def _from_target(self, msg: Any) -> bool:
        return self.target_system != 0 and msg.get_srcSystem() == self.target_system

    def _maybe_send_heartbeat(self) -> None:
        if not self.gcs_heartbeat_enabled:
            return
        now = time.monotonic()
        if now >= self._next_hb_s:
            self._next_hb_s = now + self._hb_period_s
            try:
                self.conn.mav.heartbeat_send(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
                )
            except OSError:
                pass  # udpin before the first packet: no peer address yet

    def recv(self, timeout_s: float = 0.1) -> Any | None:
        """Receive at most one message (any source) within ``timeout_s``; dispatch it.

        Messages from the target system update the cache read by :meth:`last`; STATUSTEXT and
        MISSION_ITEM_REACHED from it are kept in :attr:`statustexts` and :attr:`reached`.
        """
        try:
            self._maybe_send_heartbeat()
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, timeout_s))
        except OSError as e:  # connection reset / refused by the peer
            raise LinkLost(f"connection to {self.conn_str or 'the vehicle'} failed: {e}") from None
        if msg is None:
            return None
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return None
        now = time.time()
        if self._from_target(msg) and not (
            mtype == "HEARTBEAT" and msg.get_srcComponent() != self.target_component
        ):  # other components' heartbeats (camera, gimbal) must not hide the autopilot's state
            self._last[mtype] = msg
            self._last_t[mtype] = now
            if mtype == "HEARTBEAT":
                self._last_vehicle_hb_s = time.monotonic()
            elif mtype == "STATUSTEXT":
                self._add_statustext(msg, now)
            elif mtype == "MISSION_ITEM_REACHED":
                self.reached.append((now, int(msg.seq)))
        for fn in list(self._rx_listeners):
            fn(msg)
        return msg

    def _add_statustext(self, msg: Any, now: float) -> None:
        text = str(msg.text)
        tid = int(getattr(msg, "id", 0) or 0)
        chunk = int(getattr(msg, "chunk_seq", 0) or 0)
        if tid and self.statustexts:
            last = self.statustexts[-1]
            if last.text_id == tid and chunk == last.last_chunk + 1:
                last.text += text
                last.last_chunk = chunk
                return
        self.statustexts.append(StatusText(now, int(msg.severity), text, tid, chunk))

    def pump(self, duration_s: float) -> None:
        """Receive and dispatch messages for ``duration_s`` seconds."""
        end = time.monotonic() + duration_s
        while (left := end - time.monotonic()) > 0:
            self.recv(min(left, 0.1))

    def check_link(self) -> None:
        """Raise :class:`LinkLost` if no vehicle HEARTBEAT came for ``link_timeout_s``."""
        if self._last_vehicle_hb_s is not None and (
            time.monotonic() - self._last_vehicle_hb_s > self.link_timeout_s
        ):
            raise LinkLost(
                f"no HEARTBEAT from system {self.target_system} for more than "
                f"{self.link_timeout_s:.0f} s on {self.conn_str}: link lost"
            )

    def last(self, mtype: str) -> Any | None:
        """Latest message of a type from the target system, or None."""
        return self._last.get(mtype)

    def last_age_s(self, mtype: str) -> float:
        """Seconds since the latest message of that type arrived (inf if never)."""
        t = self._last_t.get(mtype)
        return math.inf if t is None else time.time() - t

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, what: str,
                 poll_s: float = 0.1) -> None:
        """Pump messages until ``predicate()`` is true; evaluated after each message.

        Raises :class:`WaitTimeout` ("timed out after N s waiting for <what>") or
        :class:`LinkLost` when the vehicle's heartbeats stop meanwhile.
        """
        end = time.monotonic() + timeout_s
        while True:
            if predicate():
                return
            self.check_link()
            left = end - time.monotonic()
            if left <= 0:
                raise WaitTimeout(f"timed out after {timeout_s:g} s waiting for {what}")
            self.recv(min(left, poll_s))

    def wait_message(self, mtype: str | Iterable[str], timeout_s: float,
                     condition: Callable[[Any], bool] | None = None, what: str | None = None) -> Any:
        """Wait for the next message of a type (from the target) satisfying ``condition``."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise WaitTimeout(
                    f"timed out after {timeout_s:g} s waiting for {what or '/'.join(sorted(types))}"
                )
            m = self.recv(min(left, 0.1))
            if m is not None and m.get_type() in types and self._from_target(m):
                if condition is None or condition(m):
                    return m

    def _recv_until(self, deadline: float) -> Any | None:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        return self.recv(min(left, 0.1))

    # -- heartbeat --
    def wait_heartbeat(self, timeout_s: float = 10.0, target_system: int | None = None) -> Any:
        """Wait for a vehicle HEARTBEAT; remember its system/component, autopilot and type.

        GCS, gimbal, ADSB and onboard-controller heartbeats and MAV_AUTOPILOT_INVALID are
        ignored. Prefers component 1 (MAV_COMP_ID_AUTOPILOT1) when several answer.
        Raises :class:`NoHeartbeat`.
        """
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise NoHeartbeat(
                    f"no vehicle HEARTBEAT on {self.conn_str or 'the link'} within {timeout_s:g} s "
                    "(is the vehicle running, and is the connection string right?)"
                )
            m = self.recv(min(left, 0.1))
            if m is None or m.get_type() != "HEARTBEAT":
                continue
            if m.type in _NON_VEHICLE_TYPES or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                continue
            if target_system is not None and m.get_srcSystem() != target_system:
                continue
            if self.target_system == 0 or m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
                self.target_system = m.get_srcSystem()
                self.target_component = m.get_srcComponent()
                self.autopilot = int(m.autopilot)
                self.mav_type = int(m.type)
                self.conn.target_system = self.target_system
                self.conn.target_component = self.target_component
                self._last["HEARTBEAT"] = m
                self._last_t["HEARTBEAT"] = time.time()
                self._last_vehicle_hb_s = time.monotonic()
                return m

    @property
    def armed(self) -> bool:
        """SAFETY_ARMED bit of the latest vehicle HEARTBEAT."""
        hb = self.last("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        """Mode name of the latest HEARTBEAT as pymavlink decodes it (ArduCopter names, PX4's)."""
        hb = self.last("HEARTBEAT")
        return "UNKNOWN" if hb is None else mavutil.mode_string_v10(hb)

    def mode_mapping(self) -> dict[str, Any]:
        """Mode name -> number (ArduPilot table for the vehicle type; PX4 tuples for PX4)."""
        if self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            return dict(mavutil.px4_map)
        mapping = mavutil.mode_mapping_byname(self.mav_type if self.mav_type is not None else 2)
        return dict(mapping or {})

    # -- commands --
    def command_long(self, command: int, params: Sequence[float] = (), *, timeout_s: float = 1.0,
                     retries: int = 3, check: bool = True, in_progress_timeout_s: float = 30.0) -> Any:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; returns the ACK message.

        Retransmits up to ``retries`` times on silence, with ``confirmation`` rising 0, 1, 2...
        (the vehicle must not execute a repeat twice). MAV_RESULT_IN_PROGRESS extends the wait
        up to ``in_progress_timeout_s`` for the final ACK. With ``check`` a result other than
        ACCEPTED raises :class:`CommandFailed`; no ACK at all raises :class:`CommandTimeout`.
        """
        p = list(params) + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError("COMMAND_LONG takes at most 7 params")
        own = self.conn.mav.srcSystem
        for confirmation in range(retries + 1):
            t_sent = time.time()
            self.conn.mav.command_long_send(self.target_system, self.target_component, command,
                                            confirmation, *p)
            deadline = time.monotonic() + timeout_s
            while True:
                m = self._recv_until(deadline)
                if m is None:
                    if time.monotonic() >= deadline:
                        break
                    continue
                if (m.get_type() != "COMMAND_ACK" or not self._from_target(m)
                        or m.command != command):
                    continue
                if getattr(m, "target_system", 0) not in (0, own):
                    continue  # an ACK for another ground station
                if m.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    deadline = time.monotonic() + in_progress_timeout_s
                    continue
                if check and m.result != mavlink.MAV_RESULT_ACCEPTED:
                    raise CommandFailed(command, m.result, self.failure_reason(t_sent))
                return m
        raise CommandTimeout(command, None, f"no answer after {retries + 1} tries of {timeout_s:g} s")

    def _texts_since(self, t_s: float) -> str:
        """STATUSTEXTs since wall time ``t_s``: the WARNING-or-worse ones if any, else all."""
        texts = [s for s in self.statustexts if s.t_s >= t_s]
        severe = [s for s in texts if s.severity <= mavlink.MAV_SEVERITY_WARNING]
        return "; ".join(s.text for s in (severe or texts))

    def failure_reason(self, t_s: float, linger_s: float = 0.3) -> str:
        """Pump ``linger_s`` more (explanations often trail the ACK), then :meth:`_texts_since`."""
        self.pump(linger_s)
        return self._texts_since(t_s)

    def set_message_interval(self, msg_id: int, hz: float, check: bool = True) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: stream ``msg_id`` at ``hz`` (0 = disable, <0 = default).

        Returns True when accepted; with ``check`` a refusal raises :class:`CommandFailed`.
        """
        interval_us = -1.0 if hz == 0 else (0.0 if hz < 0 else 1e6 / hz)
        ack = self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, interval_us],
                                check=check)
        return ack.result == mavlink.MAV_RESULT_ACCEPTED

    def request_message(self, msg_id: int, timeout_s: float = 3.0, params: Sequence[float] = ()) -> Any:
        """MAV_CMD_REQUEST_MESSAGE: ask for one message now and return it when it arrives."""
        t0 = time.time()
        self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, [msg_id, *params])
        name = mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map else str(msg_id)
        m = self.last(name)
        if m is not None and self._last_t.get(name, 0.0) >= t0:
            return m  # arrived together with the ACK
        return self.wait_message(name, timeout_s)

    def arm(self, force: bool = False, timeout_s: float = 5.0) -> None:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM 1; ``force`` adds 21196) and wait for the armed bit.

        A refusal raises :class:`ArmingRefused` whose reason is the STATUSTEXTs the vehicle sent
        around the ACK (e.g. "PreArm: GPS not healthy"), naming the failed check.
        """
        t_sent = time.time() - 0.2
        ack = self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                [1.0, FORCE_ARM_MAGIC if force else 0.0], check=False)
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            reason = self.failure_reason(t_sent, 0.5)
            p2 = getattr(ack, "result_param2", 0)
            if not reason:
                reason = f"{_enum_name(MAV_RESULT, ack.result)} without a STATUSTEXT saying why"
            if p2:
                reason += f" (result_param2={p2})"
            raise ArmingRefused(reason, ack.result)
        try:
            self.wait_for(lambda: self.armed, timeout_s, "the HEARTBEAT to show armed")
        except WaitTimeout as e:
            raise ArmingRefused(f"ACK accepted but {e}", ack.result) from None

    def arm_when_ready(self, timeout_s: float = 30.0, retry_s: float = 0.5) -> None:
        """Arm as soon as the vehicle's pre-arm checks pass (what QGroundControl's "Ready to fly"
        waits for): retry :meth:`arm` every ``retry_s`` while it is refused, for up to
        ``timeout_s``; then raise the last :class:`ArmingRefused` (its reason names the check)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.arm()
                return
            except ArmingRefused:
                if time.monotonic() + retry_s > deadline:
                    raise
                self.pump(retry_s)

    def disarm(self, force: bool = False, timeout_s: float = 5.0) -> None:
        """Disarm and wait for the HEARTBEAT to show it (``force``: 21196, even in the air)."""
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                          [0.0, FORCE_ARM_MAGIC if force else 0.0])
        self.wait_for(lambda: not self.armed, timeout_s, "the HEARTBEAT to show disarmed")

    def set_mode(self, name: str, timeout_s: float = 3.0) -> None:
        """Change mode by name (ArduCopter names for non-PX4 vehicles; PX4 names for PX4).

        Sends MAV_CMD_DO_SET_MODE (param1 CUSTOM_MODE_ENABLED, param2 the number, as pymavlink
        does), falls back to the SET_MODE message if the command is unsupported, then waits for
        the HEARTBEAT to show the mode. Raises :class:`ModeChangeFailed`.
        """
        name = name.upper()
        mapping = self.mode_mapping()
        if name not in mapping:
            raise ModeChangeFailed(name, None, f"unknown mode; known: {', '.join(sorted(mapping))}")
        number = mapping[name]
        if self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            base, main, sub = number
            params = [float(base), float(main), float(sub)]
            custom = (int(main) << 16) | (int(sub) << 24)
        else:
            params = [float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number), 0.0]
            custom = int(number)
        t_sent = time.time()
        try:
            ack = self.command_long(mavlink.MAV_CMD_DO_SET_MODE, params, check=False)
            result = ack.result
        except CommandTimeout:
            result = None
        if result == mavlink.MAV_RESULT_UNSUPPORTED:
            reason = self.failure_reason(t_sent)
            if reason:  # the vehicle knows the command and says why it refuses this mode
                raise ModeChangeFailed(name, result, reason)
        if result in (mavlink.MAV_RESULT_UNSUPPORTED, None):
            # no DO_SET_MODE support: the SET_MODE message (id 11), confirmed by HEARTBEAT
            self.conn.mav.set_mode_send(self.target_system,
                                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom)
        elif result != mavlink.MAV_RESULT_ACCEPTED:
            raise ModeChangeFailed(name, result, self.failure_reason(t_sent))
        try:
            self.wait_for(lambda: self.mode == name, timeout_s, f"the HEARTBEAT to show mode {name}")
        except WaitTimeout as e:
            raise ModeChangeFailed(name, result, str(e)) from None

    def takeoff(self, alt_m: float, wait_s: float | None = None, tol_m: float = 0.1) -> None:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` metres above home (ArduPilot/generic semantics).

        For PX4 (param7 is AMSL there) home's altitude is added. With ``wait_s``, waits until the
        relative altitude reaches ``alt_m - tol_m``.
        """
        alt = float(alt_m)
        if self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            alt += self.home().alt_amsl_m
        self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, 0, 0, alt])
        if wait_s is not None:
            self.wait_for(lambda: (self.relative_alt_m() or -1e9) >= alt_m - tol_m, wait_s,
                          f"the vehicle to climb to {alt_m:g} m")

    def land(self) -> None:
        """MAV_CMD_NAV_LAND here (falls back to mode LAND if the command is unsupported)."""
        t_sent = time.time()
        ack = self.command_long(mavlink.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, 0, 0, 0], check=False)
        if ack.result == mavlink.MAV_RESULT_UNSUPPORTED:
            self.set_mode("LAND")
        elif ack.result != mavlink.MAV_RESULT_ACCEPTED:
            raise CommandFailed(ack.command, ack.result, self.failure_reason(t_sent))

    def return_to_launch(self) -> None:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        self.command_long(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def mission_start(self, first_item: int = 0, last_item: int = 0) -> None:
        """MAV_CMD_MISSION_START (params first/last item, 0 0 = whole mission).

        Falls back to mode AUTO when the vehicle does not support the command.
        """
        t_sent = time.time()
        ack = self.command_long(mavlink.MAV_CMD_MISSION_START, [first_item, last_item], check=False)
        if ack.result == mavlink.MAV_RESULT_UNSUPPORTED:
            self.set_mode("AUTO")
        elif ack.result != mavlink.MAV_RESULT_ACCEPTED:
            raise CommandFailed(ack.command, ack.result, self.failure_reason(t_sent))

    def set_speed(self, speed_m_s: float, speed_type: int = 1) -> None:
        """MAV_CMD_DO_CHANGE_SPEED (type 1 ground speed, 0 airspeed, 2 climb, 3 descent)."""
        self.command_long(mavlink.MAV_CMD_DO_CHANGE_SPEED, [speed_type, speed_m_s, -1])

    # -- telemetry helpers --
    def local_position(self) -> LocalPosition | None:
        """Latest LOCAL_POSITION_NED (NED metres, m/s) or None."""
        m = self.last("LOCAL_POSITION_NED")
        if m is None:
            return None
        return LocalPosition(m.time_boot_ms * 1e-3, m.x, m.y, m.z, m.vx, m.vy, m.vz)

    def global_position(self) -> GlobalPosition | None:
        """Latest GLOBAL_POSITION_INT in degrees and metres, or None."""
        m = self.last("GLOBAL_POSITION_INT")
        if m is None:
            return None
        return GlobalPosition(m.time_boot_ms * 1e-3, m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3,
                              m.relative_alt * 1e-3, m.vx * 1e-2, m.vy * 1e-2, m.vz * 1e-2)

    def sim_state(self) -> SimState | None:
        """Latest SIM_STATE (simulator truth) or None (real vehicles do not send it)."""
        m = self.last("SIM_STATE")
        return None if m is None else SimState.from_msg(m)

    def relative_alt_m(self) -> float | None:
        """Height above home (m): GLOBAL_POSITION_INT.relative_alt, else -LOCAL_POSITION_NED.z."""
        g = self.last("GLOBAL_POSITION_INT")
        l = self.last("LOCAL_POSITION_NED")
        if g is not None and (l is None or self._last_t["GLOBAL_POSITION_INT"] >= self._last_t["LOCAL_POSITION_NED"] - 1.0):
            return g.relative_alt * 1e-3
        if l is not None:
            return -float(l.z)
        return None

    def landed_state(self) -> int | None:
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE: 1 on ground, 2 in air, ...)."""
        m = self.last("EXTENDED_SYS_STATE")
        return None if m is None else int(m.landed_state)

    def mission_current(self) -> MissionProgress | None:
        """Latest MISSION_CURRENT (seq, total, mission_state) or None."""
        m = self.last("MISSION_CURRENT")
        if m is None:
            return None
        return MissionProgress(int(m.seq), int(getattr(m, "total", 0) or 0),
                               int(getattr(m, "mission_state", 0) or 0))

    def reached_seqs(self, since_s: float = 0.0) -> set[int]:
        """Seqs of MISSION_ITEM_REACHED received at or after wall time ``since_s``."""
        return {seq for t, seq in self.reached if t >= since_s}

    def home(self, timeout_s: float = 3.0) -> Home:
        """HOME_POSITION (requested with MAV_CMD_REQUEST_MESSAGE if none arrived yet)."""
        m = self.last("HOME_POSITION")
        if m is None:
            m = self.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION, timeout_s)
        return Home(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)

    # -- missions --
    def upload_mission(self, items: Sequence[MissionItem], *, mission_type: int = 0,
                       timeout_s: float = 1.5, retries: int = 5) -> None:
        """Upload ``items`` (seq = list index) with the mission protocol.

        Raises :class:`MissionRejected` (which item, MAV_MISSION_RESULT, reason),
        :class:`MissionTransferTimeout` after ``retries`` silent timeouts in a row.
        """
        n = len(items)
        mav = self.conn.mav
        t_start = time.time()
        own = mav.srcSystem

        def send_count() -> None:
            mav.mission_count_send(self.target_system, self.target_component, n, mission_type)

        def send_item(seq: int) -> None:
            mav.send(items[seq].to_mavlink(seq, self.target_system, self.target_component, mission_type))

        send_count()
        last_sent: int | None = None
        misses = 0
        deadline = time.monotonic() + timeout_s
        while True:
            m = self._recv_until(deadline)
            if m is None:
                if time.monotonic() < deadline:
                    continue
                misses += 1
                if misses > retries:
                    where = "MISSION_COUNT" if last_sent is None else f"item {last_sent}"
                    raise MissionTransferTimeout(
                        f"mission upload stalled after {where}: no answer in {retries + 1} tries "
                        f"of {timeout_s:g} s"
                    )
                if last_sent is None:
                    send_count()
                else:
                    send_item(last_sent)
                deadline = time.monotonic() + timeout_s
                continue
            if not self._from_target(m):
                continue
            mt = m.get_type()
            if mt in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
                if getattr(m, "target_system", 0) not in (0, own):
                    continue
                if getattr(m, "mission_type", 0) != mission_type:
                    continue
            if mt in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                seq = int(m.seq)
                if not 0 <= seq < n:
                    continue  # nonsense request; the vehicle will time out and retry
                send_item(seq)
                last_sent = seq
                misses = 0
                deadline = time.monotonic() + timeout_s
            elif mt == "MISSION_ACK":
                if m.type == mavlink.MAV_MISSION_ACCEPTED:
                    if n == 0 or last_sent == n - 1:
                        return
                    continue  # a stale ACK from an earlier transfer
                texts = self.failure_reason(t_start, 0.2)
                reason = _enum_desc(MAV_MISSION_RESULT, m.type) + (f"; {texts}" if texts else "")
                desc = items[last_sent].describe() if last_sent is not None else ""
                raise MissionRejected(last_sent, m.type, reason, desc)

    def download_mission(self, *, mission_type: int = 0, timeout_s: float = 1.5,
                         retries: int = 5) -> list[MissionItem]:
        """Download the stored mission (MISSION_REQUEST_LIST, then MISSION_REQUEST_INT each)."""
        mav = self.conn.mav
        own = mav.srcSystem

        def ours(m: Any) -> bool:
            return (getattr(m, "target_system", 0) in (0, own)
                    and getattr(m, "mission_type", 0) == mission_type)

        count: int | None = None
        for _ in range(retries + 1):
            mav.mission_request_list_send(self.target_system, self.target_component, mission_type)
            try:
                m = self.wait_message(("MISSION_COUNT", "MISSION_ACK"), timeout_s, ours)
            except WaitTimeout:
                continue
            if m.get_type() == "MISSION_ACK":
                raise MissionRejected(None, m.type, "", "download")
            count = int(m.count)
            break
        if count is None:
            raise MissionTransferTimeout(f"no MISSION_COUNT after {retries + 1} requests")
        out: list[MissionItem] = []
        for seq in range(count):
            for _ in range(retries + 1):
                mav.mission_request_int_send(self.target_system, self.target_component, seq,
                                             mission_type)
                try:
                    m = self.wait_message(("MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"), timeout_s,
                                          lambda m: ours(m) and (m.get_type() == "MISSION_ACK" or m.seq == seq))
                except WaitTimeout:
                    continue
                if m.get_type() == "MISSION_ACK":
                    raise MissionRejected(seq, m.type, "", "download")
                out.append(MissionItem.from_mavlink(m))
                break
            else:
                raise MissionTransferTimeout(f"no MISSION_ITEM_INT {seq} after {retries + 1} requests")
        mav.mission_ack_send(self.target_system, self.target_component, mavlink.MAV_MISSION_ACCEPTED,
                             mission_type)
        return out

    def clear_mission(self, *, mission_type: int = 0, timeout_s: float = 1.5, retries: int = 5) -> None:
        """MISSION_CLEAR_ALL, answered by MISSION_ACK."""
        own = self.conn.mav.srcSystem
        for _ in range(retries + 1):
            self.conn.mav.mission_clear_all_send(self.target_system, self.target_component, mission_type)
            try:
                m = self.wait_message("MISSION_ACK", timeout_s,
                                      lambda m: getattr(m, "target_system", 0) in (0, own))
            except WaitTimeout:
                continue
            if m.type != mavlink.MAV_MISSION_ACCEPTED:
                raise MissionRejected(None, m.type)
            return
        raise MissionTransferTimeout(f"no MISSION_ACK to MISSION_CLEAR_ALL after {retries + 1} tries")

    def set_current_item(self, seq: int, timeout_s: float = 2.0, retries: int = 3) -> None:
        """MISSION_SET_CURRENT (no ACK in the protocol; confirmed by MISSION_CURRENT.seq)."""
        for _ in range(retries + 1):
            self.conn.mav.mission_set_current_send(self.target_system, self.target_component, seq)
            try:
                self.wait_message("MISSION_CURRENT", timeout_s, lambda m: m.seq == seq)
                return
            except WaitTimeout:
                continue
        raise WaitTimeout(f"MISSION_CURRENT never showed seq {seq}")

    def verify_mission(self, items: Sequence[MissionItem], skip_seq0: bool = False) -> None:
        """Download and compare with ``items``; raise :class:`MissionVerifyFailed` on a difference.

        ``skip_seq0``: ignore item 0 (ArduPilot replaces an uploaded home item with its home).
        """
        got = self.download_mission()
        if len(got) != len(items):
            raise MissionVerifyFailed(f"vehicle stores {len(got)} items, {len(items)} were uploaded")
        for seq, (a, b) in enumerate(zip(items, got)):
            if skip_seq0 and seq == 0:
                continue
            diff = items_equal(a, b)
            if diff:
                raise MissionVerifyFailed(f"item {seq} ({a.describe()}) differs after download: {diff}")

    # -- parameters --
    def param_list(self, timeout_s: float = 10.0, quiet_s: float = 1.0) -> dict[str, tuple[float, int]]:
        """All parameters: name -> (value, MAV_PARAM_TYPE). Re-requests missing indices."""
        own = self.conn.mav.srcSystem
        params: dict[str, tuple[float, int]] = {}
        seen: set[int] = set()
        total: int | None = None
        self.conn.mav.param_request_list_send(self.target_system, self.target_component)
        end = time.monotonic() + timeout_s
        last_rx = time.monotonic()
        while time.monotonic() < end:
            m = self.recv(0.1)
            if m is not None and m.get_type() == "PARAM_VALUE" and self._from_target(m):
                params[m.param_id] = (float(m.param_value), int(m.param_type))
                total = int(m.param_count)
                if 0 <= m.param_index < 65535:
                    seen.add(int(m.param_index))
                last_rx = time.monotonic()
                if total is not None and len(seen) >= total:
                    return params
            elif time.monotonic() - last_rx > quiet_s:
                if total is None:
                    self.conn.mav.param_request_list_send(self.target_system, self.target_component)
                else:
                    for i in sorted(set(range(total)) - seen)[:10]:
                        self.conn.mav.param_request_read_send(self.target_system,
                                                              self.target_component, b"", i)
                last_rx = time.monotonic()
        got = len(seen)
        raise ParamError(f"parameter list incomplete after {timeout_s:g} s: {got} of "
                         f"{total if total is not None else '?'} received")

    def param_get(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> tuple[float, int]:
        """Read one parameter: (value, MAV_PARAM_TYPE). Raises :class:`ParamError`."""
        for _ in range(retries + 1):
            self.conn.mav.param_request_read_send(self.target_system, self.target_component,
                                                  name.encode(), -1)
            try:
                m = self.wait_message("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)
                return float(m.param_value), int(m.param_type)
            except WaitTimeout:
                continue
        raise ParamError(f"parameter {name}: no PARAM_VALUE after {retries + 1} requests (unknown name?)")

    def param_set(self, name: str, value: float, param_type: int | None = None,
                  timeout_s: float = 1.0, retries: int = 3) -> float:
        """Set a parameter and check the PARAM_VALUE echo; returns the echoed value.

        ``param_type`` defaults to the type the vehicle reports (read first). Values travel as
        a float (C-cast, as ArduPilot and REAL32 parameters do). Raises :class:`ParamError`
        if no echo comes or the echoed value differs (rejected or clamped).
        """
        if len(name) > 16:
            raise ParamError(f"parameter id {name!r} is longer than 16 characters")
        if param_type is None:
            _, param_type = self.param_get(name)
        for _ in range(retries + 1):
            self.conn.mav.param_set_send(self.target_system, self.target_component, name.encode(),
                                         float(value), param_type)
            try:
                m = self.wait_message("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)
            except WaitTimeout:
                continue
            echoed = float(m.param_value)
            if not float32_equal(echoed, float(value)):
                raise ParamError(f"parameter {name}: set {value!r} but the vehicle reports {echoed!r}")
            return echoed
        raise ParamError(f"parameter {name}: no PARAM_VALUE echo after {retries + 1} PARAM_SETs")


def float32_equal(a: float, b: float) -> bool:
    import struct

    fa = struct.unpack("<f", struct.pack("<f", a))[0]
    fb = struct.unpack("<f", struct.pack("<f", b))[0]
    return fa == fb or abs(fa - fb) <= 1e-6 * max(1.0, abs(fb))


def connect(conn_str: str = "tcp:127.0.0.1:5760", source_system: int = 255,
            source_component: int = mavlink.MAV_COMP_ID_MISSIONPLANNER, timeout_s: float = 10.0,
            wait_heartbeat: bool = True, target_system: int | None = None,
            link_timeout_s: float = 5.0) -> Vehicle:
    """Open a pymavlink connection (``tcp:host:port``, ``udpin:0.0.0.0:14550``, ``udpout:...``,
    serial device, ...) and, by default, wait up to ``timeout_s`` s for a vehicle HEARTBEAT.

    Raises :class:`NoHeartbeat` if the connection cannot be opened or no vehicle answers.
    """
    end = time.monotonic() + timeout_s
    conn = None
    while conn is None:
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # mavtcp prints "... sleeping"
                conn = mavutil.mavlink_connection(
                    conn_str, source_system=source_system, source_component=source_component,
                    retries=0, reconnect_delay=0.2, autoreconnect=False,
                )
        except OSError as e:
            if time.monotonic() >= end:
                raise NoHeartbeat(f"cannot open {conn_str}: {e} (is the vehicle running?)") from None
            time.sleep(0.5)
    v = Vehicle(conn, conn_str, link_timeout_s=link_timeout_s)
    if wait_heartbeat:
        try:
            v.wait_heartbeat(max(0.1, end - time.monotonic()), target_system=target_system)
        except BaseException:
            v.close()
            raise
    return v


__all__ = [
    "ArmingRefused", "CommandFailed", "CommandTimeout", "GcsError", "GlobalPosition", "Home",
    "LinkLost", "LocalPosition", "MissionItem", "MissionProgress", "MissionRejected",
    "MissionTransferTimeout", "MissionVerifyFailed", "ModeChangeFailed", "NoHeartbeat",
    "ParamError", "SimState", "StatusText", "Vehicle", "WaitTimeout", "command_name", "connect",
    "frame_name", "home_item", "items_equal", "mavlink", "mavutil", "MISSION_STATE_COMPLETE",
]
