"""Start-up of the EKF: alignment at rest on the ground, or a start in the air at a known pose.

Ground: the vehicle is at rest, so the mean specific force is gravity seen in the body frame,
f = R^T g e3 = g (-sin theta, cos theta sin phi, cos theta cos phi), which gives roll and pitch;
yaw is the circular mean of the heading fixes; the gyro bias is the mean gyro reading (earth
rate neglected); position is the mean of the fixes. The accelerometer bias is observable at rest
only along gravity ((|f| - g) along f); its horizontal part is indistinguishable from a tilt and
is left to the filter (initial tilt sigma covers it).

Air: the free-flight paper scenarios start at rest at a known pose with rotors at hover; the
filter starts from that pose with the configured initial uncertainties.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.frames import euler_to_quat
from autopilot.samples import SensorFrame


@dataclass(frozen=True, slots=True)
class AlignmentResult:
    """Initial nominal state and which parts of it were measured (for the initial covariance)."""

    pos_m: np.ndarray
    vel_m_s: np.ndarray
    quat_wxyz: np.ndarray
    gyro_bias_rad_s: np.ndarray
    accel_bias_m_s2: np.ndarray
    mode: str                      # "ground" | "air"
    gyro_bias_std_rad_s: float | None = None  # None: use the configured initial sigma
    samples: int = 0


def tilt_from_specific_force(f_body: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (phi, theta) from a specific force measured at rest."""
    fx, fy, fz = (float(v) for v in f_body)
    return math.atan2(fy, fz), math.atan2(-fx, math.hypot(fy, fz))


def air_start(pos_m, euler_rad, vel_m_s=(0.0, 0.0, 0.0)) -> AlignmentResult:
    """Known pose in the air (rotors at hover); biases start at zero."""
    return AlignmentResult(
        pos_m=np.array(pos_m, dtype=float),
        vel_m_s=np.array(vel_m_s, dtype=float),
        quat_wxyz=euler_to_quat(*(float(v) for v in euler_rad)),
        gyro_bias_rad_s=np.zeros(3),
        accel_bias_m_s2=np.zeros(3),
        mode="air",
    )


class GroundAligner:
    """Accumulates samples at rest until ``duration_s`` has passed and a position and a heading
    fix have been seen. Non-finite samples are skipped. A sample that shows motion (|gyro| above
    ``max_gyro_rad_s`` or |accel| further than ``max_accel_dev_m_s2`` from g) restarts the
    window (counted in ``restarts``): alignment at rest must not lock in a moving vehicle."""

    def __init__(self, duration_s: float, gravity_m_s2: float, gyro_noise_rad_s: float,
                 max_gyro_rad_s: float = math.inf, max_accel_dev_m_s2: float = math.inf) -> None:
        self.duration_us = int(round(duration_s * 1e6))
        self.g = gravity_m_s2
        self.gyro_noise = gyro_noise_rad_s
        self.max_gyro = max_gyro_rad_s
        self.max_accel_dev = max_accel_dev_m_s2
        self.restarts = 0
        self.reset()

    def reset(self) -> None:
        self.t0_us: int | None = None
        self.t_last_us = 0
        self.n_imu = 0
        self.gyro_sum = np.zeros(3)
        self.accel_sum = np.zeros(3)
        self.n_pos = 0
        self.pos_sum = np.zeros(3)
        self.last_pos: np.ndarray | None = None
        self.n_head = 0
        self.head_cs = np.zeros(2)

    def add(self, frame: SensorFrame) -> None:
        if self.t0_us is None:
            self.t0_us = frame.t_us
        self.t_last_us = frame.t_us
        imu = frame.imu
        if np.all(np.isfinite(imu.gyro_rad_s)) and np.all(np.isfinite(imu.accel_m_s2)):
            if (float(np.linalg.norm(imu.gyro_rad_s)) > self.max_gyro
                    or abs(float(np.linalg.norm(imu.accel_m_s2)) - self.g) > self.max_accel_dev):
                restarts = self.restarts + 1
                self.reset()
                self.restarts = restarts
                self.t0_us = frame.t_us
                self.t_last_us = frame.t_us
                return
            self.n_imu += 1
            self.gyro_sum += imu.gyro_rad_s
            self.accel_sum += imu.accel_m_s2
        if (frame.position is not None and np.all(np.isfinite(frame.position.pos_m))
                and float(np.max(np.abs(frame.position.pos_m))) < 1e6):
            self.n_pos += 1
            self.pos_sum += frame.position.pos_m
            self.last_pos = np.array(frame.position.pos_m, dtype=float)
        if frame.heading is not None and math.isfinite(frame.heading.psi_rad):
            self.n_head += 1
            self.head_cs += (math.cos(frame.heading.psi_rad), math.sin(frame.heading.psi_rad))

    @property
    def done(self) -> bool:
        return (
            self.t0_us is not None
            and self.t_last_us - self.t0_us >= self.duration_us
            and self.n_imu > 0 and self.n_pos > 0 and self.n_head > 0
        )

    def provisional_position(self) -> np.ndarray:
        return self.pos_sum / self.n_pos if self.n_pos else np.zeros(3)

    def result(self) -> AlignmentResult:
        if not self.done:
            raise RuntimeError("alignment not finished")
        f = self.accel_sum / self.n_imu
        phi, theta = tilt_from_specific_force(f)
        psi = math.atan2(self.head_cs[1], self.head_cs[0])
        fn = float(np.linalg.norm(f))
        ba = (fn - self.g) * f / fn if fn > 0 else np.zeros(3)
        return AlignmentResult(
            pos_m=self.pos_sum / self.n_pos,
            vel_m_s=np.zeros(3),
            quat_wxyz=euler_to_quat(phi, theta, psi),
            gyro_bias_rad_s=self.gyro_sum / self.n_imu,
            accel_bias_m_s2=ba,
            mode="ground",
            gyro_bias_std_rad_s=max(self.gyro_noise / math.sqrt(self.n_imu), 1e-5),
            samples=self.n_imu,
        )
