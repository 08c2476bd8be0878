"""Navigation settings: mission limits, speeds and trajectory shaping (``[navigation]``).

File: ``config/navigation.toml``. Every field is a parameter with unit and range (loader
``param()``), so the MAVLink parameter protocol can expose it.
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.config_loader import ConfigError, param


@dataclass(frozen=True)
class NavigationConfig:
    """Mission store limits and trajectory generator settings."""

    # Speeds and accelerations
    cruise_speed_m_s: float = param(1.0, unit="m/s", lo=0.05, hi=20.0, doc="default speed along mission legs and GUIDED go-to (DO_CHANGE_SPEED overrides)")
    max_speed_m_s: float = param(10.0, unit="m/s", lo=0.1, hi=30.0, doc="largest speed a DO_CHANGE_SPEED may set")
    climb_speed_m_s: float = param(0.5, unit="m/s", lo=0.05, hi=10.0, doc="vertical speed of takeoff and RTL climb")
    land_speed_m_s: float = param(0.3, unit="m/s", lo=0.05, hi=5.0, doc="descent speed when landing")
    accel_m_s2: float = param(0.5, unit="m/s^2", lo=0.05, hi=10.0, doc="peak tangential acceleration of speed changes (smooth ramps)")
    lateral_accel_m_s2: float = param(2.0, unit="m/s^2", lo=0.05, hi=20.0, doc="curvature speed limit: v^2 * curvature <= this")
    yaw_rate_deg_s: float = param(45.0, unit="deg/s", lo=1.0, hi=360.0, doc="peak yaw rate of yaw changes")
    # Geometry
    corner_stop_angle_deg: float = param(60.0, unit="deg", lo=0.0, hi=180.0, doc="turn angle at a waypoint above which the vehicle stops there; smaller turns are flown through on a spline")
    acceptance_radius_m: float = param(0.3, unit="m", lo=0.01, hi=100.0, doc="default waypoint acceptance radius (item param2 = 0)")
    takeoff_min_alt_m: float = param(1.0, unit="m", lo=0.1, hi=1000.0, doc="lowest altitude (above home) of a takeoff, implicit or commanded")
    rtl_alt_m: float = param(5.0, unit="m", lo=0.5, hi=1000.0, doc="RTL climbs to this altitude above home first if lower")
    land_floor_m: float = param(-1.0, unit="m", lo=-10.0, hi=0.0, doc="landing reference descends to this z (below the home ground plane) and waits for touchdown")
    land_lead_m: float = param(0.3, unit="m", lo=0.05, hi=10.0, doc="the landing descent waits for the vehicle: its reference stays at most this far below the vehicle")
    # Mission store
    mission_capacity: int = param(1000, lo=1, hi=65535, doc="largest number of mission items (MAV_MISSION_NO_SPACE above)")
    max_distance_m: float = param(10000.0, unit="m", lo=1.0, hi=1.0e6, doc="largest horizontal distance of a mission item from home")
    max_alt_m: float = param(1000.0, unit="m", lo=1.0, hi=1.0e5, doc="highest mission item altitude above home")
    min_alt_m: float = param(0.0, unit="m", lo=-100.0, hi=0.0, doc="lowest waypoint altitude above home (the flat simulated ground is z = 0)")
    home_row_detect: bool = param(True, doc="drop an ArduPilot-style home row at seq 0 (docs/missions.md)")
    home_row_radius_m: float = param(5.0, unit="m", lo=0.0, hi=1000.0, doc="home row rule: horizontal distance from home")
    home_row_alt_tol_m: float = param(1.0, unit="m", lo=0.0, hi=100.0, doc="home row rule: |alt AMSL - home alt|")

    def validate(self) -> None:
        if self.cruise_speed_m_s > self.max_speed_m_s:
            raise ConfigError(
                f"key 'navigation.cruise_speed_m_s' = {self.cruise_speed_m_s:g} m/s exceeds "
                f"'navigation.max_speed_m_s' = {self.max_speed_m_s:g} m/s",
                key="navigation.cruise_speed_m_s",
            )
        if self.takeoff_min_alt_m > self.max_alt_m:
            raise ConfigError(
                "key 'navigation.takeoff_min_alt_m' exceeds 'navigation.max_alt_m'",
                key="navigation.takeoff_min_alt_m",
            )
