"""The vehicle of the ground-station API: the verbs a ground station uses, in the style of MAVSDK.

A :class:`Vehicle` is a :class:`~gcs_tools.link.Link` (one pymavlink connection) plus the vehicle
verbs (arm, modes, takeoff, land, RTL, mission start, speed), telemetry accessors in natural
units, and two protocol clients: ``vehicle.mission`` (:class:`~gcs_tools.mission_client.MissionClient`:
upload, download, clear, set_current, verify) and ``vehicle.params``
(:class:`~gcs_tools.param_client.ParamClient`: list, get, set). :func:`connect` opens one.
"""

from __future__ import annotations

import contextlib
import io
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from gcs_tools.errors import (
    MAV_RESULT,
    ArmingRefused,
    CommandFailed,
    CommandTimeout,
    ModeChangeFailed,
    NoHeartbeat,
    WaitTimeout,
    enum_name,
    mavlink,
)
from gcs_tools.link import Link, apply_signing
from gcs_tools.mission_client import MissionClient
from gcs_tools.param_client import ParamClient
from pymavlink import mavutil

#: Serialises the stdout redirection around pymavlink's connect (sys.stdout is process-wide).
_STDOUT_LOCK = threading.Lock()

FORCE_ARM_MAGIC = 21196.0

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


class Vehicle(Link):
    """A MAVLink vehicle reached through one pymavlink connection (see :func:`connect`)."""

    def __init__(self, conn: Any, conn_str: str = "", link_timeout_s: float = 5.0,
                 gcs_heartbeat_hz: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(conn, conn_str, link_timeout_s, gcs_heartbeat_hz, clock=clock)
        self.mission = MissionClient(self)
        self.params = ParamClient(self)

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
                reason = f"{enum_name(MAV_RESULT, ack.result)} without a STATUSTEXT saying why"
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
        deadline = self.clock() + timeout_s
        while True:
            try:
                self.arm()
                return
            except ArmingRefused:
                if self.clock() + retry_s > deadline:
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


def connect(conn_str: str = "tcp:127.0.0.1:5760", source_system: int = 255,
            source_component: int = mavlink.MAV_COMP_ID_MISSIONPLANNER, timeout_s: float = 10.0,
            wait_heartbeat: bool = True, target_system: int | None = None,
            link_timeout_s: float = 5.0, signing_key: bytes | None = None,
            clock: Callable[[], float] = time.monotonic) -> Vehicle:
    """Open a pymavlink connection (``tcp:host:port``, ``udpin:0.0.0.0:14550``, ``udpout:...``,
    serial device, ...) and, by default, wait up to ``timeout_s`` s for a vehicle HEARTBEAT.

    ``signing_key`` (32 bytes, :func:`gcs_tools.link.signing_key`): MAVLink 2 signing from the
    first frame on; only frames signed with that key are accepted.

    ``clock`` (:attr:`gcs_tools.link.Link.clock`): the time source of the vehicle's timeouts,
    the HEARTBEAT wait included (given what is left of ``timeout_s``); opening the connection
    is timed on the real monotonic clock (it sleeps between attempts).

    Raises :class:`NoHeartbeat` if the connection cannot be opened or no vehicle answers.
    """
    end = time.monotonic() + timeout_s
    conn = None
    while conn is None:
        try:
            # mavtcp prints "... sleeping"; redirect_stdout swaps the process-wide sys.stdout,
            # so concurrent connects (gcs-fleet) take turns or one leaves it on a StringIO
            with _STDOUT_LOCK, contextlib.redirect_stdout(io.StringIO()):
                conn = mavutil.mavlink_connection(
                    conn_str, source_system=source_system, source_component=source_component,
                    retries=0, reconnect_delay=0.2, autoreconnect=False,
                )
        except OSError as e:
            if time.monotonic() >= end:
                raise NoHeartbeat(f"cannot open {conn_str}: {e} (is the vehicle running?)") from None
            time.sleep(0.5)
    if signing_key is not None:
        apply_signing(conn, signing_key)
    v = Vehicle(conn, conn_str, link_timeout_s=link_timeout_s, clock=clock)
    if wait_heartbeat:
        try:
            v.wait_heartbeat(max(0.1, end - time.monotonic()), target_system=target_system)
        except NoHeartbeat as e:
            v.close()
            if signing_key is not None and conn.mav.signing.reject_count:
                raise NoHeartbeat(f"{e}; {conn.mav.signing.reject_count} frames were refused for their "
                                  "signature: does the vehicle use this signing key?") from None
            raise
        except BaseException:
            v.close()
            raise
    return v
