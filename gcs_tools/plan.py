"""What the MPC thinks, as the ground sees it: the plan and the estimates a vehicle sends.

Pure (no I/O beyond reading a .tlog): pymavlink messages in, typed values out. The messages
(``docs/mavlink.md`` "The controller's plan and estimates"):

* TRAJECTORY_REPRESENTATION_WAYPOINTS (332): the outer MPC's plan, ``valid_points`` predicted
  states after ``time_usec``. :class:`Plan`: positions and velocities in MAVLink local NED of the
  vehicle's home (m, m/s), the reference yaw (rad, NED), ``t_s`` the time the plan was made
  (s, the vehicle's clock: simulated time under SITL).
* DEBUG_VECT named ``DIST_ACC``: the disturbance-acceleration estimate d (north, east, down,
  m/s^2): :func:`disturbance_ned`.
* NAMED_VALUE_FLOAT named ``THR_GAIN``: the thrust-gain estimate (1 = nominal): :func:`thrust_gain`.
* ACTUATOR_OUTPUT_STATUS (375): the commanded rotor speeds, ``actuator[0..3]`` in **rad/s**
  (this project's vehicle: ESC_STATUS is not in pymavlink's dialect); also read, in rpm, from
  ESC_STATUS (291) when a dialect has it, ArduPilot's ESC_TELEMETRY_1_TO_4 and RAW_RPM (one
  rotor per message, ``index``): :func:`rotor_rpm`.

Frames: NED at the wire, the paper's ENU (east, north, up) for figures and the web view:
``enu = (y_ned, x_ned, -z_ned)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

#: DEBUG_VECT name of the disturbance-acceleration estimate, NAMED_VALUE_FLOAT name of the thrust gain.
DIST_NAME = "DIST_ACC"
GAIN_NAME = "THR_GAIN"
#: Message types that carry rotor speeds (rpm), in order of preference.
ROTOR_MESSAGES = ("ACTUATOR_OUTPUT_STATUS", "ESC_STATUS", "ESC_TELEMETRY_1_TO_4", "RAW_RPM")
#: rad/s -> rpm
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
ROTORS = 4
#: Every message type this module reads.
PLAN_MESSAGES = ("TRAJECTORY_REPRESENTATION_WAYPOINTS", "DEBUG_VECT", "NAMED_VALUE_FLOAT", *ROTOR_MESSAGES)


def ned_to_enu(ned: np.ndarray) -> np.ndarray:
    """(..., 3) north-east-down -> (..., 3) east-north-up (same units)."""
    a = np.asarray(ned, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


@dataclass(frozen=True)
class Plan:
    """One plan of the outer MPC (TRAJECTORY_REPRESENTATION_WAYPOINTS).

    ``t_s``: when it was made (s, vehicle clock: ``time_usec`` / 1e6); ``pos_ned_m`` (N, 3) the
    predicted positions, local NED of home (m); ``vel_ned_m_s`` (N, 3) predicted velocities NED
    (m/s); ``yaw_rad`` (N,) the reference yaw (rad, from north, clockwise). N = ``valid_points``.
    """

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    yaw_rad: np.ndarray

    def __len__(self) -> int:
        return int(self.pos_ned_m.shape[0])

    @property
    def enu_m(self) -> np.ndarray:
        """The predicted positions in ENU (east, north, up), metres around home, (N, 3)."""
        return ned_to_enu(self.pos_ned_m)

    @property
    def vel_enu_m_s(self) -> np.ndarray:
        """The predicted velocities in ENU, m/s, (N, 3)."""
        return ned_to_enu(self.vel_ned_m_s)


def _name(msg: Any) -> str:
    raw = getattr(msg, "name", "")
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")


def plan_from_msg(msg: Any) -> Plan | None:
    """The :class:`Plan` of a TRAJECTORY_REPRESENTATION_WAYPOINTS message (None: another type,
    no valid point, or a non-finite position)."""
    if msg is None or msg.get_type() != "TRAJECTORY_REPRESENTATION_WAYPOINTS":
        return None
    n = max(0, min(int(msg.valid_points), len(msg.pos_x)))
    if n == 0:
        return None
    pos = np.array([msg.pos_x[:n], msg.pos_y[:n], msg.pos_z[:n]], dtype=float).T
    if not np.all(np.isfinite(pos)):
        return None
    vel = np.array([msg.vel_x[:n], msg.vel_y[:n], msg.vel_z[:n]], dtype=float).T
    yaw = np.array(msg.pos_yaw[:n], dtype=float)
    return Plan(float(msg.time_usec) * 1e-6, pos, vel, yaw)


def disturbance_ned(msg: Any) -> tuple[float, np.ndarray] | None:
    """(t_s, d) of a DEBUG_VECT ``DIST_ACC``: vehicle time (s) and d north-east-down (m/s^2)."""
    if msg is None or msg.get_type() != "DEBUG_VECT" or _name(msg) != DIST_NAME:
        return None
    return float(msg.time_usec) * 1e-6, np.array([msg.x, msg.y, msg.z], dtype=float)


def thrust_gain(msg: Any) -> tuple[float, float] | None:
    """(t_s, gain) of a NAMED_VALUE_FLOAT ``THR_GAIN``: vehicle time (s), gain (1 = nominal)."""
    if msg is None or msg.get_type() != "NAMED_VALUE_FLOAT" or _name(msg) != GAIN_NAME:
        return None
    return float(msg.time_boot_ms) * 1e-3, float(msg.value)


def rotor_rpm(msg: Any) -> tuple[int, list[float]] | None:
    """(first rotor index from 0, speeds in rpm) of a rotor-speed message (see the module
    docstring), else None. ACTUATOR_OUTPUT_STATUS carries rotors 1..4 in rad/s (converted; only
    the outputs its ``active`` mask names, at most :data:`ROTORS`); ESC_STATUS and
    ESC_TELEMETRY_1_TO_4 four rotors from ``index`` (0 for the telemetry message) in rpm;
    RAW_RPM one rotor, its ``index``."""
    if msg is None:
        return None
    t = msg.get_type()
    if t == "ACTUATOR_OUTPUT_STATUS":
        active = int(msg.active)
        n = 0
        while n < min(ROTORS, len(msg.actuator)) and active & (1 << n):
            n += 1
        return (0, [float(v) * RAD_S_TO_RPM for v in msg.actuator[:n]]) if n else None
    if t == "ESC_STATUS":
        return int(getattr(msg, "index", 0)), [float(v) for v in msg.rpm]
    if t == "ESC_TELEMETRY_1_TO_4":
        return 0, [float(v) for v in msg.rpm]
    if t == "RAW_RPM":
        return int(msg.index), [float(msg.frequency)]
    return None


def plans_from_tlog(path: str | Path, vehicle_sysid: int | None = None) -> list[Plan]:
    """Every plan in a .tlog, in log order (``vehicle_sysid``: that system only; None: every
    system but 255, the usual ground station)."""
    return [p for _, p in _iter_tlog_plans(path, vehicle_sysid)]


def _iter_tlog_plans(path: str | Path, vehicle_sysid: int | None) -> Iterator[tuple[float, Plan]]:
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path))
    try:
        while True:
            m = mlog.recv_match(type="TRAJECTORY_REPRESENTATION_WAYPOINTS")
            if m is None:
                break
            src = m.get_srcSystem()
            if (vehicle_sysid is not None and src != vehicle_sysid) or (vehicle_sysid is None and src == 255):
                continue
            p = plan_from_msg(m)
            if p is not None:
                yield float(getattr(m, "_timestamp", 0.0)), p
    finally:
        mlog.close()


def finite_or_none(v: float) -> float | None:
    """``v`` as a float, or None when NaN or infinite (JSON has no NaN)."""
    f = float(v)
    return f if math.isfinite(f) else None
