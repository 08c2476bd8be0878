"""Telemetry messages: the vehicle snapshot and the MAVLink message builders.

The flight-controller side publishes a :class:`VehicleSnapshot` (project frames: world ENU,
body FLU); :class:`TelemetryBuilder` turns it into MAVLink messages (NED/FRD through
``autopilot.frames``, global positions through ``autopilot.geodesy``). Which message
is due on which link, the rate caps and the per-link byte budget are
:mod:`autopilot.mavlink.stream_scheduler`.

``time_boot_ms`` fields carry simulated milliseconds since the plant started;
SYSTEM_TIME.time_unix_usec is the wall clock.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot import frames  # noqa: E402
from autopilot.control.plan import ControllerPlan  # noqa: E402
from autopilot.modes import FlightMode  # noqa: E402
from autopilot.nav_state import NavState  # noqa: E402
from autopilot.geodesy import LocalFrame  # noqa: E402
from autopilot.samples import TruthState  # noqa: E402

def _boot_ms(s: "VehicleSnapshot") -> int:
    """``time_boot_ms``: simulated milliseconds since the plant started, wrapped to uint32."""
    return (s.t_us // 1000) & 0xFFFFFFFF


# ------------------------------------------------------------------------------------------
# Snapshot
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TargetSnapshot:
    """What the controllers track: the outer-MPC reference and the inner-MPC attitude target.

    World ENU; ``euler_rad`` is the attitude reference (phi_r, theta_r, psi_r) the outer MPC
    hands the inner MPC, ``thrust_n`` the collective thrust U1.
    """

    pos_m: np.ndarray
    vel_m_s: np.ndarray | None = None
    acc_m_s2: np.ndarray | None = None
    yaw_rad: float = 0.0
    euler_rad: np.ndarray | None = None
    thrust_n: float | None = None


@dataclass(frozen=True, slots=True)
class HealthFlags:
    """Subsystem health as SYS_STATUS reports it (True = healthy/ok)."""

    plant_link_ok: bool = True
    imu_ok: bool = True
    position_ok: bool = True  # reported as the GPS sensor (MAVSDK is_global_position_ok)
    heading_ok: bool = True  # reported as the magnetometer
    baro_present: bool = False
    baro_ok: bool = True
    estimator_ok: bool = True
    control_loop_ok: bool = True  # every sensor frame controlled in time (no overrun in the last 1 s)
    estimator_converged: bool = True
    prearm_ok: bool = False  # every arming check passes (MAVSDK is_armable)
    motors_ok: bool = True
    fence_enabled: bool = False
    fence_ok: bool = True


@dataclass(frozen=True, slots=True)
class MissionProgress:
    """MISSION_CURRENT content (seq is the current item, total the item count)."""

    seq: int = 0
    total: int = 0
    state: int = mavlink.MISSION_STATE_NO_MISSION
    in_auto: bool = False


@dataclass(frozen=True, slots=True)
class VehicleSnapshot:
    """Everything telemetry reports, at simulated time ``t_us``."""

    t_us: int
    armed: bool = False
    mode: FlightMode = FlightMode.LOITER
    system_status: int = mavlink.MAV_STATE_STANDBY
    landed_state: int = mavlink.MAV_LANDED_STATE_ON_GROUND
    nav: NavState | None = None
    truth: TruthState | None = None
    target: TargetSnapshot | None = None
    health: HealthFlags = field(default_factory=HealthFlags)
    mission: MissionProgress = field(default_factory=MissionProgress)
    position_fix_m: np.ndarray | None = None  # latest raw position sample (ENU), for GPS_RAW_INT
    max_thrust_n: float = 125.0  # normalises ATTITUDE_TARGET.thrust
    load_fraction: float = 0.0  # control loop busy fraction (SYS_STATUS.load)
    comm_errors: int = 0
    plan: ControllerPlan | None = None  # the MPCs' predictions (None: controllers held)
    rotor_speeds_rad_s: np.ndarray | None = None  # commanded rotor speeds, rotors 1..4 (rad/s)


# ------------------------------------------------------------------------------------------
# Builders
# ------------------------------------------------------------------------------------------

S = mavlink  # short alias for sensor bit names

SENSOR_BITS = {
    "gyro": mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO,
    "accel": mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "baro": mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "gps": mavlink.MAV_SYS_STATUS_SENSOR_GPS,
    "rate_ctl": mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL,
    "att_ctl": mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION,
    "yaw_ctl": mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION,
    "z_ctl": mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL,
    "xy_ctl": mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL,
    "motors": mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    "fence": mavlink.MAV_SYS_STATUS_GEOFENCE,
    "ahrs": mavlink.MAV_SYS_STATUS_AHRS,
    "prearm": mavlink.MAV_SYS_STATUS_PREARM_CHECK,
}

AUTO_BASE_MODES = frozenset({FlightMode.AUTO, FlightMode.RTL, FlightMode.LAND})


def heartbeat_base_mode(armed: bool, mode: FlightMode) -> int:
    """base_mode: CUSTOM_MODE_ENABLED | STABILIZE | GUIDED (| AUTO in AUTO/RTL/LAND) | SAFETY_ARMED."""
    base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
    if mode in AUTO_BASE_MODES:
        base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    if armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return base


def _ned_quat(euler_enu_flu: np.ndarray) -> list[float]:
    roll, pitch, yaw = frames.euler_enu_flu_to_ned_frd(euler_enu_flu)
    return [float(v) for v in frames.euler_to_quat(roll, pitch, yaw)]


#: Points of TRAJECTORY_REPRESENTATION_WAYPOINTS (the message's array length).
PLAN_POINTS = 5
#: DEBUG_VECT / NAMED_VALUE_FLOAT names (at most 10 characters).
DISTURBANCE_VECT_NAME = "DIST_ACC"
THRUST_GAIN_NAME = "THR_GAIN"
#: TRAJECTORY_REPRESENTATION_WAYPOINTS.command of a point that is not a mission item.
_NO_COMMAND = 0xFFFF


def _padded(values: np.ndarray, n: int) -> list[float]:
    out = [float(v) for v in values[:n]]
    return out + [math.nan] * (n - len(out))


def _clamp_int(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return 0
    return int(max(lo, min(hi, round(v))))


class TelemetryBuilder:
    """Builds MAVLink messages from a snapshot. ``mav`` is any pymavlink ``MAVLink`` object
    (only its ``*_encode`` methods are used; packing happens per link in the endpoint)."""

    def __init__(self, local_frame: LocalFrame, mav: Any | None = None) -> None:
        self.frame = local_frame
        self.mav = mav or mavlink.MAVLink(None)

    def build(self, name: str, s: VehicleSnapshot, wall_unix_s: float = 0.0) -> Any | None:
        """The message ``name`` for snapshot ``s``, or None if the snapshot lacks its data (or
        this vehicle does not build ``name``: not in :attr:`BUILDERS`)."""
        fn = self.BUILDERS.get(name)
        if fn is None:
            return None
        return fn(self, s, wall_unix_s)

    # -- status ------------------------------------------------------------------------------
    def _heartbeat(self, s: VehicleSnapshot, _w: float) -> Any:
        return self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC,
            heartbeat_base_mode(s.armed, s.mode), int(s.mode), int(s.system_status), 3,
        )

    def sensor_bits(self, s: VehicleSnapshot) -> tuple[int, int, int]:
        h = s.health
        b = SENSOR_BITS
        present = (b["gyro"] | b["accel"] | b["mag"] | b["gps"] | b["rate_ctl"] | b["att_ctl"] | b["yaw_ctl"]
                   | b["z_ctl"] | b["xy_ctl"] | b["motors"] | b["ahrs"] | b["prearm"])
        if h.baro_present:
            present |= b["baro"]
        if h.fence_enabled:
            present |= b["fence"]
        enabled = present
        if not s.armed:
            enabled &= ~(b["rate_ctl"] | b["att_ctl"] | b["yaw_ctl"] | b["z_ctl"] | b["xy_ctl"] | b["motors"])
        health = 0
        link = h.plant_link_ok
        if link and h.imu_ok:
            health |= b["gyro"] | b["accel"]
        if link and h.heading_ok:
            health |= b["mag"]
        if link and h.baro_present and h.baro_ok:
            health |= b["baro"]
        if link and h.position_ok:
            health |= b["gps"]
        if h.estimator_ok and link:
            health |= b["ahrs"]
            if h.control_loop_ok:  # a loop that skips frames controls late: say so as ArduPilot does
                health |= b["rate_ctl"] | b["att_ctl"] | b["yaw_ctl"] | b["z_ctl"] | b["xy_ctl"]
        if h.motors_ok and link:
            health |= b["motors"]
        if h.fence_enabled and h.fence_ok:
            health |= b["fence"]
        if h.prearm_ok:
            health |= b["prearm"]
        return present, enabled, health

    def _sys_status(self, s: VehicleSnapshot, _w: float) -> Any:
        present, enabled, health = self.sensor_bits(s)
        return self.mav.sys_status_encode(
            present, enabled, health, _clamp_int(s.load_fraction * 1000, 0, 1000),
            65535, -1, -1, 0, _clamp_int(s.comm_errors, 0, 65535), 0, 0, 0, 0,
        )

    def _extended_sys_state(self, s: VehicleSnapshot, _w: float) -> Any:
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, int(s.landed_state))

    def _system_time(self, s: VehicleSnapshot, wall_unix_s: float) -> Any:
        return self.mav.system_time_encode(int(wall_unix_s * 1e6), _boot_ms(s))

    def _mission_current(self, s: VehicleSnapshot, _w: float) -> Any:
        m = s.mission
        return self.mav.mission_current_encode(
            _clamp_int(m.seq, 0, 65535), _clamp_int(m.total, 0, 65535), int(m.state), 1 if m.in_auto else 0
        )

    def _home_position(self, s: VehicleSnapshot, _w: float) -> Any:
        home = self.frame.home
        return self.mav.home_position_encode(
            int(round(home.lat_deg * 1e7)), int(round(home.lon_deg * 1e7)), int(round(home.alt_amsl_m * 1000)),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, s.t_us,
        )

    # -- estimated state ------------------------------------------------------------------
    def _attitude(self, s: VehicleSnapshot, _w: float) -> Any | None:
        if s.nav is None:
            return None
        roll, pitch, yaw = frames.euler_enu_flu_to_ned_frd(s.nav.euler_rad)
        p, q, r = frames.flu_to_frd(s.nav.body_rates_rad_s)
        return self.mav.attitude_encode(_boot_ms(s), roll, pitch, yaw, p, q, r)

    def _attitude_quaternion(self, s: VehicleSnapshot, _w: float) -> Any | None:
        if s.nav is None:
            return None
        q = _ned_quat(s.nav.euler_rad)
        p, qq, r = frames.flu_to_frd(s.nav.body_rates_rad_s)
        return self.mav.attitude_quaternion_encode(_boot_ms(s), *q, p, qq, r, [0.0, 0.0, 0.0, 0.0])

    def _local_position_ned(self, s: VehicleSnapshot, _w: float) -> Any | None:
        if s.nav is None:
            return None
        x, y, z = frames.enu_to_ned(s.nav.pos_m)
        vx, vy, vz = frames.enu_to_ned(s.nav.vel_m_s)
        return self.mav.local_position_ned_encode(_boot_ms(s), x, y, z, vx, vy, vz)

    def _global_position_int(self, s: VehicleSnapshot, _w: float) -> Any | None:
        if s.nav is None:
            return None
        lat, lon, alt_amsl = self.frame.enu_to_global_int(s.nav.pos_m, relative_alt=False)
        v = frames.enu_to_ned(s.nav.vel_m_s)
        yaw = frames.euler_enu_flu_to_ned_frd(s.nav.euler_rad)[2]
        hdg = _clamp_int(math.degrees(yaw) % 360.0 * 100, 0, 35999)
        return self.mav.global_position_int_encode(
            _boot_ms(s), lat, lon, _clamp_int(alt_amsl * 1000, -2**31, 2**31 - 1),
            _clamp_int(float(s.nav.pos_m[2]) * 1000, -2**31, 2**31 - 1),
            _clamp_int(v[0] * 100, -32768, 32767), _clamp_int(v[1] * 100, -32768, 32767),
            _clamp_int(v[2] * 100, -32768, 32767), hdg,
        )

    def _gps_raw_int(self, s: VehicleSnapshot, _w: float) -> Any | None:
        pos = s.position_fix_m if s.position_fix_m is not None else (s.nav.pos_m if s.nav is not None else None)
        if pos is None:
            return self.mav.gps_raw_int_encode(s.t_us, mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
        lat, lon, alt = self.frame.enu_to_global_int(pos, relative_alt=False)
        fix = mavlink.GPS_FIX_TYPE_RTK_FIXED if s.health.position_ok and s.health.plant_link_ok else mavlink.GPS_FIX_TYPE_NO_FIX
        vel, cog = 65535, 65535
        if s.nav is not None:
            vh = float(np.hypot(s.nav.vel_m_s[0], s.nav.vel_m_s[1]))
            vel = _clamp_int(vh * 100, 0, 65534)
            cog = _clamp_int(math.degrees(math.atan2(s.nav.vel_m_s[0], s.nav.vel_m_s[1])) % 360.0 * 100, 0, 35999)
        return self.mav.gps_raw_int_encode(s.t_us, fix, lat, lon, _clamp_int(alt * 1000, -2**31, 2**31 - 1),
                                           10, 10, vel, cog, 16)

    @staticmethod
    def estimator_flags(s: VehicleSnapshot) -> int:
        """ESTIMATOR_STATUS flags (``s.nav`` set). Healthy: attitude, velocity, relative
        horizontal and absolute vertical position (absolute horizontal once converged). With the
        position fixes lost (``health.position_ok`` false) the estimate dead-reckons: attitude
        only, plus vertical velocity and position when a barometer is present and fresh, and
        CONST_POS_MODE -- no horizontal position bit (a ground station must not trust it). A
        failed IMU or an estimate unsound for another reason: ACCEL_ERROR (PX4's "unhealthy")."""
        nav, h = s.nav, s.health
        lost_fix_only = not nav.healthy and h.imu_ok and not (h.position_ok and h.heading_ok)
        if not (nav.healthy or lost_fix_only) or not h.imu_ok:
            flags = mavlink.ESTIMATOR_ACCEL_ERROR
        elif h.position_ok:
            flags = (mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
                     | mavlink.ESTIMATOR_POS_HORIZ_REL | mavlink.ESTIMATOR_POS_VERT_ABS)
            if nav.converged:
                flags |= mavlink.ESTIMATOR_POS_HORIZ_ABS | mavlink.ESTIMATOR_PRED_POS_HORIZ_REL | mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS
        else:
            flags = mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_CONST_POS_MODE
            if h.baro_present and h.baro_ok:
                flags |= mavlink.ESTIMATOR_VELOCITY_VERT | mavlink.ESTIMATOR_POS_VERT_ABS
        if not nav.converged:
            flags |= mavlink.ESTIMATOR_CONST_POS_MODE
        return flags

    def _estimator_status(self, s: VehicleSnapshot, _w: float) -> Any | None:
        if s.nav is None:
            return None
        flags = self.estimator_flags(s)
        return self.mav.estimator_status_encode(
            s.t_us, flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(s.nav.pos_std_m), float(s.nav.pos_std_m)
        )

    # -- targets ----------------------------------------------------------------------------
    def _position_target_local_ned(self, s: VehicleSnapshot, _w: float) -> Any | None:
        t = s.target
        if t is None:
            return None
        mask = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        x, y, z = frames.enu_to_ned(t.pos_m)
        if t.vel_m_s is not None:
            vx, vy, vz = frames.enu_to_ned(t.vel_m_s)
        else:
            vx = vy = vz = 0.0
            mask |= (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                     | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
        if t.acc_m_s2 is not None:
            ax, ay, az = frames.enu_to_ned(t.acc_m_s2)
        else:
            ax = ay = az = 0.0
            mask |= (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                     | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
        yaw = frames.wrap_pi(math.pi / 2 - float(t.yaw_rad))
        return self.mav.position_target_local_ned_encode(
            _boot_ms(s), mavlink.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz, ax, ay, az, yaw, 0.0
        )

    def _attitude_target(self, s: VehicleSnapshot, _w: float) -> Any | None:
        t = s.target
        if t is None or t.euler_rad is None:
            return None
        mask = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
        thrust = 0.0
        if t.thrust_n is None:
            mask |= mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
        else:
            thrust = max(0.0, min(1.0, float(t.thrust_n) / max(s.max_thrust_n, 1e-9)))
        return self.mav.attitude_target_encode(_boot_ms(s), mask, _ned_quat(t.euler_rad),
                                               0.0, 0.0, 0.0, thrust)

    def _sim_state(self, s: VehicleSnapshot, _w: float) -> Any | None:
        tr = s.truth
        if tr is None:
            return None
        q = _ned_quat(tr.euler_rad)
        roll, pitch, yaw = frames.euler_enu_flu_to_ned_frd(tr.euler_rad)
        gx, gy, gz = frames.flu_to_frd(tr.body_rates_rad_s)
        g = self.frame.enu_to_global(tr.pos_m)
        vn, ve, vd = frames.enu_to_ned(tr.vel_m_s)
        return self.mav.sim_state_encode(
            *q, roll, pitch, yaw, 0.0, 0.0, 0.0, gx, gy, gz,
            float(g.lat_deg), float(g.lon_deg), float(g.alt_amsl_m), 0.0, 0.0, vn, ve, vd,
            int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)),
        )

    def _trajectory_representation_waypoints(self, s: VehicleSnapshot, _w: float) -> Any | None:
        """The outer MPC's plan: PLAN_POINTS predictions spread over its horizon (local NED of
        home, m and m/s; yaw the reference, NED rad); time_usec is the planning step's
        simulated time (docs/mavlink.md, "The controller's plan")."""
        p = s.plan
        if p is None:
            return None
        idx = p.decimated_indices(PLAN_POINTS)
        n = PLAN_POINTS
        pos = frames.enu_to_ned(p.position_enu_m[idx].T).T
        vel = frames.enu_to_ned(p.velocity_enu_m_s[idx].T).T
        nan = [math.nan] * n
        yaw = frames.wrap_pi(math.pi / 2 - float(p.yaw_rad))
        yaws = [yaw] * len(idx) + [math.nan] * (n - len(idx))
        return self.mav.trajectory_representation_waypoints_encode(
            int(p.outer_t_us), len(idx), _padded(pos[:, 0], n), _padded(pos[:, 1], n), _padded(pos[:, 2], n),
            _padded(vel[:, 0], n), _padded(vel[:, 1], n), _padded(vel[:, 2], n), nan, nan, nan, yaws, nan,
            [_NO_COMMAND] * n)

    def _debug_vect(self, s: VehicleSnapshot, _w: float) -> Any | None:
        """The disturbance-acceleration estimate d (north, east, down; m/s^2) as DEBUG_VECT
        ``DIST_ACC``."""
        if s.nav is None:
            return None
        x, y, z = frames.enu_to_ned(s.nav.disturbance_accel_m_s2)
        return self.mav.debug_vect_encode(DISTURBANCE_VECT_NAME.encode(), int(s.t_us), x, y, z)

    def _named_value_float(self, s: VehicleSnapshot, _w: float) -> Any | None:
        """The thrust-gain estimate (dimensionless, 1 = the nominal thrust model) as
        NAMED_VALUE_FLOAT ``THR_GAIN``."""
        if s.nav is None:
            return None
        return self.mav.named_value_float_encode(_boot_ms(s), THRUST_GAIN_NAME.encode(), float(s.nav.thrust_gain))

    def _actuator_output_status(self, s: VehicleSnapshot, _w: float) -> Any | None:
        """The commanded rotor speeds (rad/s, rotors 1..4 of docs/plant-link.md) in actuator[0..3]."""
        w = s.rotor_speeds_rad_s
        if w is None:
            return None
        values = [float(v) for v in w[:4]] + [0.0] * 28
        return self.mav.actuator_output_status_encode(int(s.t_us), 0b1111, values)

    #: message name -> its builder (builder, snapshot, wall clock in Unix seconds) -> message or
    #: None: every message this vehicle builds from a snapshot, and only those
    BUILDERS: ClassVar[dict[str, Callable[..., Any]]] = {
        "HEARTBEAT": _heartbeat,
        "SYS_STATUS": _sys_status,
        "EXTENDED_SYS_STATE": _extended_sys_state,
        "SYSTEM_TIME": _system_time,
        "MISSION_CURRENT": _mission_current,
        "HOME_POSITION": _home_position,
        "ATTITUDE": _attitude,
        "ATTITUDE_QUATERNION": _attitude_quaternion,
        "LOCAL_POSITION_NED": _local_position_ned,
        "GLOBAL_POSITION_INT": _global_position_int,
        "GPS_RAW_INT": _gps_raw_int,
        "ESTIMATOR_STATUS": _estimator_status,
        "POSITION_TARGET_LOCAL_NED": _position_target_local_ned,
        "ATTITUDE_TARGET": _attitude_target,
        "SIM_STATE": _sim_state,
        "TRAJECTORY_REPRESENTATION_WAYPOINTS": _trajectory_representation_waypoints,
        "DEBUG_VECT": _debug_vect,
        "NAMED_VALUE_FLOAT": _named_value_float,
        "ACTUATOR_OUTPUT_STATUS": _actuator_output_status,
    }


# ------------------------------------------------------------------------------------------
# STATUSTEXT
# ------------------------------------------------------------------------------------------

STATUSTEXT_LEN = 50


def statustext_messages(mav: Any, severity: int, text: str, text_id: int) -> list[Any]:
    """One STATUSTEXT, or several chunks (MAVLink 2 id/chunk_seq) for text over 50 chars."""
    data = text.encode("utf-8", "replace")
    if len(data) <= STATUSTEXT_LEN:
        return [mav.statustext_encode(int(severity), data, 0, 0)]
    chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
    return [mav.statustext_encode(int(severity), c, text_id & 0xFFFF or 1, i) for i, c in enumerate(chunks)]
