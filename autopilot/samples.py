"""Timestamped data that crosses the plant link: sensor samples, rotor commands, ground truth.

These are the autopilot's hardware-interface types. ``autopilot.plant_link`` encodes them on
the wire; ``sitl`` produces sensor frames and truth and consumes rotor commands; the
flight-controller core consumes sensor frames and produces rotor commands.

Frames and units (README "Conventions"):
- world frame: ENU, z up (the paper's frame); body frame: x forward, y left, z up (FLU);
- Euler angles (phi, theta, psi) in the ZYX convention of the paper's Eq. 2: R = Rz(psi) Ry(theta) Rx(phi)
  maps body vectors into the world frame;
- time: integer microseconds of simulated time since the plant started (``t_us``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _vec(n: int) -> np.ndarray:
    return np.zeros(n)


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Gyro and accelerometer, body FLU frame.

    ``accel_m_s2`` is specific force (what an accelerometer reads): R^T (a_world - g_world), so a
    vehicle at rest reads (0, 0, +g).
    """

    t_us: int
    gyro_rad_s: np.ndarray = field(default_factory=lambda: _vec(3))
    accel_m_s2: np.ndarray = field(default_factory=lambda: _vec(3))


@dataclass(frozen=True, slots=True)
class PositionSample:
    """World ENU position fix. ``t_us`` is the time of measurement (before any latency)."""

    t_us: int
    pos_m: np.ndarray = field(default_factory=lambda: _vec(3))


@dataclass(frozen=True, slots=True)
class HeadingSample:
    """Yaw angle psi (world frame, rad, in (-pi, pi]), magnetometer style."""

    t_us: int
    psi_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class BaroSample:
    """Barometric altitude above the start ground level, z up (m)."""

    t_us: int
    alt_m: float = 0.0


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """Everything the plant's sensors produced during one frame (one inner control period).

    ``frame`` counts frames from 0 after a plant (re)start; ``t_us`` is the simulated time at the
    end of the frame, which is also the IMU sample time. Slow sensors appear in the frame in which
    their sample became available and are ``None`` otherwise.
    """

    frame: int
    t_us: int
    imu: ImuSample
    position: PositionSample | None = None
    heading: HeadingSample | None = None
    baro: BaroSample | None = None


@dataclass(frozen=True, slots=True)
class RotorCommand:
    """Rotor speed commands Omega_1..4 (rad/s, >= 0) answering sensor frame ``frame``."""

    frame: int
    t_us: int
    omega_rad_s: np.ndarray = field(default_factory=lambda: _vec(4))


@dataclass(frozen=True, slots=True)
class TruthState:
    """Ground truth of the plant (logging, evaluation, and flying on truth for debugging).

    ``body_rates_rad_s`` are (p, q, r) in the body frame; ``euler_rates_rad_s`` the time
    derivatives of (phi, theta, psi). ``aero_force_n`` is the total aerodynamic (drag) force on the
    vehicle in the world frame; ``wind_m_s`` the air velocity at the vehicle in the world frame.
    """

    t_us: int
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    quat_wxyz: np.ndarray
    euler_rad: np.ndarray
    body_rates_rad_s: np.ndarray
    euler_rates_rad_s: np.ndarray
    omega_rad_s: np.ndarray
    wind_m_s: np.ndarray
    aero_force_n: np.ndarray
    on_ground: bool = False
