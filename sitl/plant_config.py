"""The plant's configuration sections: ``[sensors.*]`` and ``[scenario]``.

Declared by the plant (``docs/architecture.md`` "Layers"), which simulates them:

- ``config/sensors.toml`` -> ``[sensors.*]``: IMU, position, heading, barometer as the plant
  samples them (the estimator takes its noise figures from here with
  ``estimator.noise_source = "sensors"``);
- ``config/scenarios/NAME.toml`` -> ``[scenario]``: plant model, initial state, wind (turbulence,
  gusts, drag) and parameter uncertainty.

The composition point :class:`autopilot.configuration.schema.Config` puts them next to the
flight software's sections; the flight software reads them only through it (and never reads
``scenario.uncertainty``). This module imports only the common layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.config_loader import ConfigError, param, section_list

# --------------------------------------------------------------------------------------------
# Sensors
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuConfig:
    """Body-frame gyro and accelerometer (specific force), sampled at ``rate_hz``."""

    rate_hz: float = param(250.0, unit="Hz", lo=1.0, hi=10000.0, doc="IMU sample rate")
    gyro_noise_rad_s: float = param(0.003, unit="rad/s", lo=0.0, hi=10.0, doc="gyro white noise sigma per sample")
    gyro_bias_initial_rad_s: float = param(0.005, unit="rad/s", lo=0.0, hi=10.0, doc="sigma of the initial gyro bias per axis")
    gyro_bias_walk_rad_s_sqrt_s: float = param(1e-4, unit="rad/s/sqrt(s)", lo=0.0, hi=1.0, doc="gyro bias random walk")
    gyro_range_rad_s: float = param(34.9, unit="rad/s", lo=0.1, hi=1000.0, doc="gyro saturation (2000 deg/s)")
    accel_noise_m_s2: float = param(0.03, unit="m/s^2", lo=0.0, hi=100.0, doc="accelerometer white noise sigma per sample")
    accel_bias_initial_m_s2: float = param(0.05, unit="m/s^2", lo=0.0, hi=100.0, doc="sigma of the initial accel bias per axis")
    accel_bias_walk_m_s2_sqrt_s: float = param(5e-4, unit="m/s^2/sqrt(s)", lo=0.0, hi=10.0, doc="accel bias random walk")
    accel_range_m_s2: float = param(156.9, unit="m/s^2", lo=1.0, hi=10000.0, doc="accelerometer saturation (16 g)")


@dataclass(frozen=True)
class PositionSensorConfig:
    """World-frame position fix (the paper's "position data"; motion capture or RTK style)."""

    rate_hz: float = param(50.0, unit="Hz", lo=0.1, hi=10000.0, doc="position sample rate")
    noise_m: float = param(0.02, unit="m", lo=0.0, hi=100.0, doc="white noise sigma per axis")
    latency_s: float = param(0.0, unit="s", lo=0.0, hi=1.0, doc="delay between measurement and delivery")


@dataclass(frozen=True)
class HeadingSensorConfig:
    """Magnetometer-style heading (yaw angle psi, world frame)."""

    rate_hz: float = param(50.0, unit="Hz", lo=0.1, hi=10000.0, doc="heading sample rate")
    noise_rad: float = param(0.02, unit="rad", lo=0.0, hi=3.0, doc="white noise sigma")


@dataclass(frozen=True)
class BaroConfig:
    """Optional barometric altitude (z up, relative to the ground at start)."""

    enabled: bool = param(False, doc="simulate a barometer")
    rate_hz: float = param(20.0, unit="Hz", lo=0.1, hi=10000.0, doc="barometer sample rate")
    noise_m: float = param(0.1, unit="m", lo=0.0, hi=100.0, doc="white noise sigma")
    bias_walk_m_sqrt_s: float = param(0.005, unit="m/sqrt(s)", lo=0.0, hi=10.0, doc="bias random walk")


@dataclass(frozen=True)
class SensorsConfig:
    imu: ImuConfig = ImuConfig()
    position: PositionSensorConfig = PositionSensorConfig()
    heading: HeadingSensorConfig = HeadingSensorConfig()
    baro: BaroConfig = BaroConfig()


# --------------------------------------------------------------------------------------------
# Scenario
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlantModelConfig:
    model: str = param(
        "rigid-body", choices=("rigid-body", "paper"),
        doc="rigid-body: Newton-Euler with quaternion; paper: Eq. 2-4 exactly as printed",
    )
    integration_rate_hz: float = param(1000.0, unit="Hz", lo=10.0, hi=100000.0, doc="RK4 step rate")
    motor_time_constant_s: float = param(0.02, unit="s", lo=0.0, hi=1.0, doc="first-order motor lag; 0 turns it off")
    ground_enabled: bool = param(True, doc="ground plane at z = 0 (off: free flight from the start)")


@dataclass(frozen=True)
class InitialStateConfig:
    position_m: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="m", lo=-1e5, hi=1e5, doc="world ENU position")
    euler_rad: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="rad", lo=-math.pi, hi=math.pi, doc="(phi, theta, psi)")
    velocity_m_s: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="m/s", lo=-100.0, hi=100.0, doc="world ENU velocity")
    rotors_spinning: bool = param(False, doc="start with rotors at hover speed (free-flight starts)")


@dataclass(frozen=True)
class GustConfig:
    """Discrete 1-cosine gust: v(t) = peak/2 (1 - cos(2 pi (t - start)/duration)) along direction."""

    start_s: float = param(0.0, unit="s", lo=0.0, hi=1e6, doc="gust start time")
    duration_s: float = param(1.0, unit="s", lo=1e-3, hi=1e4, doc="gust length")
    peak_m_s: float = param(0.0, unit="m/s", lo=-100.0, hi=100.0, doc="peak gust speed")
    direction: tuple[float, float, float] = param((1.0, 0.0, 0.0), lo=-1.0, hi=1.0, doc="world ENU direction (normalised)")

    def validate(self) -> None:
        if math.hypot(*self.direction) < 1e-6:
            raise ConfigError("gust direction must be a non-zero vector")


@dataclass(frozen=True)
class TurbulenceConfig:
    """Dryden turbulence (MIL-F-8785C form), driven by seeded white noise."""

    sigma_m_s: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="m/s", lo=0.0, hi=50.0, doc="intensity per world axis (u, v, w)")
    length_scale_m: tuple[float, float, float] = param((200.0, 200.0, 50.0), unit="m", lo=0.1, hi=1e5, doc="scale lengths L_u, L_v, L_w")
    min_airspeed_m_s: float = param(1.0, unit="m/s", lo=0.01, hi=100.0, doc="airspeed floor converting spatial to temporal frequency")


@dataclass(frozen=True)
class DragConfig:
    """Aerodynamic drag on the air-relative velocity (world frame)."""

    linear_n_s_m: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="N s/m", lo=0.0, hi=100.0, doc="linear drag per axis")
    quadratic_n_s2_m2: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="N s^2/m^2", lo=0.0, hi=100.0, doc="quadratic drag per axis")


@dataclass(frozen=True)
class WindConfig:
    mean_m_s: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="m/s", lo=-100.0, hi=100.0, doc="mean wind, world ENU")
    turbulence: TurbulenceConfig = TurbulenceConfig()
    gusts: tuple[GustConfig, ...] = section_list(GustConfig, doc="discrete 1-cosine gusts")
    drag: DragConfig = DragConfig()


@dataclass(frozen=True)
class UncertaintyScale:
    """Multiplicative factors on the plant's parameters (controller keeps nominal values)."""

    mass: float = param(1.0, lo=0.1, hi=10.0, doc="factor on m")
    arm_length: float = param(1.0, lo=0.1, hi=10.0, doc="factor on l")
    thrust_coeff: float = param(1.0, lo=0.1, hi=10.0, doc="factor on b")
    drag_coeff: float = param(1.0, lo=0.1, hi=10.0, doc="factor on d")
    ixx: float = param(1.0, lo=0.1, hi=10.0, doc="factor on Ixx")
    iyy: float = param(1.0, lo=0.1, hi=10.0, doc="factor on Iyy")
    izz: float = param(1.0, lo=0.1, hi=10.0, doc="factor on Izz")
    rotor_inertia: float = param(1.0, lo=0.0, hi=10.0, doc="factor on J")


@dataclass(frozen=True)
class UncertaintyConfig:
    mode: str = param("none", choices=("none", "scale", "random"),
                      doc="none: nominal; scale: use 'scale'; random: uniform within +-random_percent from the seed")
    scale: UncertaintyScale = UncertaintyScale()
    random_percent: float = param(40.0, unit="%", lo=0.0, hi=90.0, doc="half-width of the uniform draw")


@dataclass(frozen=True)
class ScenarioConfig:
    name: str = param("", doc="scenario name (set by the loader from the file name)")
    description: str = param("", doc="what the scenario reproduces")
    duration_s: float = param(60.0, unit="s", lo=0.1, hi=1e6, doc="default length of an evaluation run")
    plant: PlantModelConfig = PlantModelConfig()
    initial: InitialStateConfig = InitialStateConfig()
    wind: WindConfig = WindConfig()
    uncertainty: UncertaintyConfig = UncertaintyConfig()
