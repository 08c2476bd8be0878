"""Health and consistency outputs of the EKF (telemetry: ESTIMATOR_STATUS, SYS_STATUS bits).

``test_ratio`` follows PX4's convention: NIS / gate, so a value above 1 means the measurement was
rejected by its chi-square gate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


class SensorStats:
    """Mutable per-sensor counters kept by the filter (snapshot with :meth:`snapshot`)."""

    __slots__ = ("name", "accepted", "rejected", "nonfinite", "nis", "test_ratio",
                 "last_accept_us", "first_reject_us")

    def __init__(self, name: str) -> None:
        self.name = name
        self.accepted = 0
        self.rejected = 0
        self.nonfinite = 0
        self.nis = math.nan
        self.test_ratio = math.nan
        self.last_accept_us: int | None = None
        self.first_reject_us: int | None = None  # start of the current run of rejections

    def reset_timing(self, t_us: int) -> None:
        """After (re)initialisation: time-since counters start now."""
        self.last_accept_us = t_us
        self.first_reject_us = None

    def snapshot(self, t_us: int) -> "SensorHealth":
        since = math.inf if self.last_accept_us is None else (t_us - self.last_accept_us) * 1e-6
        return SensorHealth(self.name, self.accepted, self.rejected, self.nonfinite,
                            self.nis, self.test_ratio, since)


@dataclass(frozen=True, slots=True)
class SensorHealth:
    """One sensor's update statistics."""

    name: str
    accepted: int
    rejected: int          # by the innovation gate
    nonfinite: int         # samples refused because they were not finite (or implausibly large)
    nis: float             # normalised innovation squared of the last sample (nan: none yet)
    test_ratio: float      # last NIS / gate (> 1: rejected)
    time_since_accepted_s: float  # inf: never accepted


@dataclass(frozen=True, slots=True)
class AidingStatus:
    """Which inputs the filter is working with now (what the vehicle reports and acts on).

    ``position_ok`` / ``heading_ok`` / ``baro_ok``: a fix of that sensor was accepted within
    ``EKF_SENS_TIMEOUT`` (``baro_ok`` is True when no barometer is configured: nothing to lose).
    ``imu_ok``: the IMU input checks pass (``imu_fault`` names the failure: "off" for exact
    zeros, "stuck" for a repeated sample, "implausible" for samples beyond the sensor ranges or
    physics). ``core_ok``: the estimate is sound apart from lost fixes and a failed IMU (aligned,
    not re-converging after a reset, position uncertainty finite and within bounds): lost fixes
    have their own failsafes, so the estimator failsafe acts on this. ``position_lost_s``: time
    since the last accepted position fix (s; 0 while fresh), i.e. how long it has dead-reckoned.
    """

    position_ok: bool = True
    heading_ok: bool = True
    baro_ok: bool = True
    imu_ok: bool = True
    imu_fault: str = ""
    core_ok: bool = True
    position_lost_s: float = 0.0


@dataclass(frozen=True, slots=True)
class EkfHealth:
    """Snapshot of the filter's health at ``t_us``."""

    t_us: int
    aligned: bool                # initialised (ground alignment finished, or air start done)
    converged: bool              # arming check: uncertainties below the configured bounds
    healthy: bool                # aligned, no recent reset, position and heading fresh, finite
    reset_count: int
    last_reset_reason: str
    pos_std_m: float             # sqrt(trace P_pos): 1-sigma of the 3-D position error
    vel_std_m_s: float           # sqrt(trace P_vel)
    att_std_rad: float           # sqrt(trace P_att)
    disturbance_std_m_s2: float  # sqrt(trace P_dist)
    position: SensorHealth
    heading: SensorHealth
    baro: SensorHealth
    specific_force: SensorHealth  # the disturbance pseudo-measurement
    imu_nonfinite: int
    imu_gaps: int
    imu_out_of_order: int
    disturbance_resets: int      # d re-initialised from the specific force after rejections
    position_resets: int = 0     # position/velocity reset to the fixes after repeated rejections
    on_ground: bool = False      # ground-contact flag (ZUPT on, disturbance update off)
    imu_gap_resets: int = 0      # gaps too long to bridge (position/velocity re-initialised)
    last_imu_gap_s: float = 0.0  # length of the last IMU gap bridged (s)
    aiding: AidingStatus = AidingStatus()  # inputs in use (position / heading / baro / IMU)
