"""Configuration schema: the composition point of every section of the project's TOML configuration.

One frozen dataclass per section. Units are SI and carried in the field names. Each section is
declared by the side that owns it (``docs/architecture.md`` "Layers"); :class:`Config` composes
them, and every section class is importable from here:

- ``config/vehicle.toml``    -> ``[vehicle]``     (Table 1 of the paper; common:
  :mod:`autopilot.vehicle_config`)
- ``config/sensors.toml``    -> ``[sensors.*]``   (IMU, position, heading, barometer; the plant:
  :mod:`sitl.plant_config`)
- ``config/controller.toml`` -> ``[controller]``  (cascade MPC rates, horizons, weights;
  :mod:`autopilot.control.config`)
- ``config/estimator.toml``  -> ``[estimator]``   (EKF noise and gates; here: a module under
  ``autopilot/estimation/`` would load the EKF with its package, and the EKF reads the composed
  ``Config``)
- ``config/link.toml``       -> ``[link]``        (zenoh plant link; common:
  :mod:`autopilot.plant_link.config`)
- ``config/home.toml``       -> ``[home]``        (common: :mod:`autopilot.geodesy`)
- ``config/navigation.toml`` -> ``[navigation]``  (:mod:`autopilot.navigation.config`)
- ``config/failsafe.toml``   -> ``[failsafe]`` (:mod:`autopilot.failsafe_config`), ``[failure]``
  (failure injection over MAVLink; :mod:`autopilot.mavlink.config`)
- ``config/mavlink.toml``    -> ``[mavlink.signing]`` (MAVLink 2 signing of the vehicle;
  :mod:`autopilot.mavlink.config`)
- ``config/scenarios/NAME.toml`` -> ``[scenario]`` (plant model, initial state, wind,
  parameter uncertainty; the plant: :mod:`sitl.plant_config`); a scenario file may also
  override keys of any other section.

Ownership: the plant (``sitl``) reads ``vehicle``, ``sensors``, ``scenario`` and ``link``; the
controller keeps the nominal ``vehicle`` values and never reads ``scenario.uncertainty``.
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.config_loader import ConfigError, param
from autopilot.control.config import (  # noqa: F401  (every section importable from here)
    ControllerConfig, InnerMpcConfig, ObserverConfig, OuterMpcConfig, SolverConfig,
)
from autopilot.failsafe_config import FailsafeConfig
from autopilot.geodesy import HomeConfig
from autopilot.mavlink.config import FailureConfig, MavlinkConfig, MavlinkSigningConfig  # noqa: F401
from autopilot.navigation.config import NavigationConfig
from autopilot.plant_link.config import LinkAccessConfig, LinkConfig, LinkTlsConfig
from autopilot.vehicle_config import VehicleParams
from sitl.plant_config import (
    BaroConfig,
    DragConfig,
    GustConfig,
    HeadingSensorConfig,
    ImuConfig,
    InitialStateConfig,
    PlantModelConfig,
    PositionSensorConfig,
    ScenarioConfig,
    SensorsConfig,
    TurbulenceConfig,
    UncertaintyConfig,
    UncertaintyScale,
    WindConfig,
)

@dataclass(frozen=True)
class EstimatorConfig:
    """Error-state EKF settings (``autopilot.estimation``).

    Noise model: with ``noise_source = "sensors"`` the IMU, position, heading and baro noise and
    bias-walk figures come from ``[sensors.*]`` (the SITL knows its sensors); with
    ``"estimator"`` the ``*_noise*`` / ``*_walk*`` values below are used (tuning on real hardware).
    """

    kind: str = param("ekf", choices=("ekf", "truth"), doc="state source of the flight controller")
    start: str = param(
        "auto", choices=("auto", "ground", "air"),
        doc="ground: align at rest from the first samples; air: start at the known initial pose "
            "(scenario.initial, rotors at hover); auto: air if scenario.initial.rotors_spinning",
    )
    noise_source: str = param("sensors", choices=("sensors", "estimator"),
                              doc="take sensor noise figures from [sensors.*] or from this section")
    # -- process / measurement noise (used when noise_source = "estimator") --
    gyro_noise_rad_s: float = param(0.003, unit="rad/s", lo=1e-6, hi=10.0, doc="gyro white noise sigma per sample")
    accel_noise_m_s2: float = param(0.03, unit="m/s^2", lo=1e-6, hi=100.0, doc="accel white noise sigma per sample")
    gyro_bias_walk_rad_s_sqrt_s: float = param(1e-4, unit="rad/s/sqrt(s)", lo=0.0, hi=1.0, doc="gyro bias random walk")
    accel_bias_walk_m_s2_sqrt_s: float = param(5e-4, unit="m/s^2/sqrt(s)", lo=0.0, hi=10.0, doc="accel bias random walk")
    position_noise_m: float = param(0.02, unit="m", lo=1e-6, hi=100.0, doc="position fix sigma per axis")
    heading_noise_rad: float = param(0.02, unit="rad", lo=1e-6, hi=3.0, doc="heading sigma")
    baro_noise_m: float = param(0.1, unit="m", lo=1e-6, hi=100.0, doc="barometer sigma")
    baro_bias_walk_m_sqrt_s: float = param(0.005, unit="m/sqrt(s)", lo=0.0, hi=10.0, doc="barometer bias random walk")
    # -- disturbance (always from this section) --
    disturbance_walk_m_s2_sqrt_s: float = param(
        0.05, unit="m/s^2/sqrt(s)", lo=0.0, hi=100.0,
        doc="random walk of the world disturbance acceleration: sets the estimate's bandwidth "
            "(~2 rad/s at 0.05; >= 0.2 made the MPC + estimate loop oscillate on paper-disturbed)")
    disturbance_meas_noise_m_s2: float = param(
        0.15, unit="m/s^2", lo=1e-4, hi=100.0,
        doc="thrust-model error sigma of the specific-force pseudo-measurement (added to accel noise / N)")
    disturbance_update_every_n_imu: int = param(
        5, lo=1, hi=1000, doc="average N IMU samples per disturbance pseudo-measurement (5 -> 50 Hz)")
    disturbance_min_thrust_fraction: float = param(
        0.3, lo=0.0, hi=2.0, doc="no disturbance update while U1 < fraction * m_nom g (on ground / idle)")
    disturbance_limit_m_s2: float = param(
        20.0, unit="m/s^2", lo=0.0, hi=100.0,
        doc="the published disturbance is clamped to this norm (it lumps thrust-model errors: b/m -40 % ~ 13 m/s^2)")
    thrust_lag_time_constant_s: float = param(
        0.02, unit="s", lo=0.0, hi=1.0, doc="first-order lag applied to commanded U1 (motor response model); 0: none")
    thrust_gain_estimation: bool = param(
        True, doc="estimate the thrust gain (actual / nominal thrust per N commanded) from the body-z "
                  "specific force; the disturbance is then what the gain does not explain, and the "
                  "compensating outer MPC flies on both (false: d lumps thrust errors, as before)")
    thrust_gain_walk_per_sqrt_s: float = param(
        0.005, unit="1/sqrt(s)", lo=0.0, hi=10.0, doc="random walk of the thrust gain (sets its bandwidth)")
    thrust_gain_meas_noise_m_s2: float = param(
        0.15, unit="m/s^2", lo=1e-4, hi=100.0, doc="sigma of the body-z specific-force model per pseudo-measurement")
    thrust_gain_init_std: float = param(
        0.5, lo=1e-4, hi=10.0, doc="initial sigma of the thrust gain (1.0 +- this covers the +-40 % envelope)")
    # -- initial uncertainty --
    init_pos_std_m: float = param(0.1, unit="m", lo=1e-4, hi=1e4, doc="initial position sigma per axis")
    init_vel_std_m_s: float = param(0.1, unit="m/s", lo=1e-4, hi=1e3, doc="initial velocity sigma per axis")
    init_tilt_std_rad: float = param(0.03, unit="rad", lo=1e-5, hi=3.0, doc="initial roll/pitch error sigma")
    init_yaw_std_rad: float = param(0.05, unit="rad", lo=1e-5, hi=3.2, doc="initial yaw error sigma")
    init_gyro_bias_std_rad_s: float = param(0.005, unit="rad/s", lo=1e-6, hi=10.0, doc="initial gyro bias sigma (air start)")
    init_accel_bias_std_m_s2: float = param(0.05, unit="m/s^2", lo=1e-6, hi=100.0, doc="initial accel bias sigma")
    init_disturbance_std_m_s2: float = param(0.5, unit="m/s^2", lo=1e-4, hi=100.0, doc="initial disturbance sigma")
    init_baro_bias_std_m: float = param(1.0, unit="m", lo=1e-4, hi=1e4, doc="initial barometer bias sigma")
    align_duration_s: float = param(1.0, unit="s", lo=0.004, hi=60.0, doc="ground alignment: averaging time at rest")
    align_max_gyro_rad_s: float = param(0.1, unit="rad/s", lo=1e-3, hi=100.0, doc="ground alignment: |gyro| above this is motion (restart)")
    align_max_accel_dev_m_s2: float = param(0.5, unit="m/s^2", lo=1e-3, hi=100.0, doc="ground alignment: ||accel| - g| above this is motion (restart)")
    # -- innovation gates (chi-square thresholds; test ratio = NIS / gate, > 1 rejects) --
    position_gate_chi2: float = param(16.27, lo=1.0, hi=1e6, doc="position gate (3 dof; 16.27 = 99.9 %)")
    heading_gate_chi2: float = param(10.83, lo=1.0, hi=1e6, doc="heading gate (1 dof; 10.83 = 99.9 %)")
    baro_gate_chi2: float = param(10.83, lo=1.0, hi=1e6, doc="baro gate (1 dof; 10.83 = 99.9 %)")
    disturbance_gate_chi2: float = param(
        1e4, lo=1.0, hi=1e12,
        doc="specific-force pseudo-measurement gate (3 dof); loose on purpose: the random-walk model "
            "is a tuning choice, thrust-model steps are not outliers")
    disturbance_reset_after_rejections: int = param(
        3, lo=1, hi=10000, doc="re-initialise the disturbance from the specific force after this many consecutive gate rejections")
    init_gate_scale: float = param(100.0, lo=1.0, hi=1e6, doc="gates are this many times looser until the filter first converges")
    # -- convergence, health, divergence --
    converged_pos_std_m: float = param(0.05, unit="m", lo=1e-4, hi=100.0, doc="converged: sqrt(trace P_pos) below")
    converged_vel_std_m_s: float = param(0.1, unit="m/s", lo=1e-4, hi=100.0, doc="converged: sqrt(trace P_vel) below")
    converged_att_std_rad: float = param(0.05, unit="rad", lo=1e-5, hi=3.0, doc="converged: sqrt(trace P_att) below")
    converged_min_time_s: float = param(0.5, unit="s", lo=0.0, hi=600.0, doc="converged: time since (re)initialisation at least")
    sensor_timeout_s: float = param(0.3, unit="s", lo=0.01, hi=60.0, doc="position/heading not accepted for this long -> unhealthy")
    divergence_reject_time_s: float = param(
        2.0, unit="s", lo=0.05, hi=600.0, doc="position fixes arriving but all rejected this long -> divergence reset")
    max_pos_std_m: float = param(50.0, unit="m", lo=0.01, hi=1e6, doc="sqrt(trace P_pos) above -> unhealthy")
    max_imu_gap_s: float = param(0.05, unit="s", lo=0.001, hi=10.0, doc="IMU steps longer than this are split and counted as gaps")


@dataclass(frozen=True)
class Config:
    """The whole configuration of one run (one vehicle instance)."""

    vehicle: VehicleParams = VehicleParams()
    sensors: SensorsConfig = SensorsConfig()
    scenario: ScenarioConfig = ScenarioConfig()
    home: HomeConfig = HomeConfig()
    link: LinkConfig = LinkConfig()
    controller: ControllerConfig = ControllerConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    navigation: NavigationConfig = NavigationConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    failure: FailureConfig = FailureConfig()
    mavlink: MavlinkConfig = MavlinkConfig()

    def validate(self) -> None:
        plant_hz = self.scenario.plant.integration_rate_hz
        for name, rate in (
            ("sensors.imu.rate_hz", self.sensors.imu.rate_hz),
            ("sensors.position.rate_hz", self.sensors.position.rate_hz),
            ("sensors.heading.rate_hz", self.sensors.heading.rate_hz),
            ("sensors.baro.rate_hz", self.sensors.baro.rate_hz),
            ("controller.inner_rate_hz", self.controller.inner_rate_hz),
            ("controller.outer_rate_hz", self.controller.outer_rate_hz),
        ):
            ratio = plant_hz / rate
            if abs(ratio - round(ratio)) > 1e-9 or rate > plant_hz:
                raise ConfigError(
                    f"key '{name}' = {rate:g} Hz must divide scenario.plant.integration_rate_hz "
                    f"= {plant_hz:g} Hz exactly",
                    key=name,
                )
        if self.controller.inner_rate_hz != self.sensors.imu.rate_hz:
            raise ConfigError(
                "key 'controller.inner_rate_hz' must equal 'sensors.imu.rate_hz' "
                "(one sensor frame per inner control period)",
                key="controller.inner_rate_hz",
            )


__all__ = [
    "BaroConfig", "Config", "ConfigError", "ControllerConfig", "DragConfig", "EstimatorConfig",
    "FailsafeConfig", "FailureConfig", "GustConfig", "HeadingSensorConfig", "HomeConfig", "ImuConfig",
    "InitialStateConfig", "InnerMpcConfig", "LinkAccessConfig", "LinkConfig", "LinkTlsConfig",
    "MavlinkConfig", "MavlinkSigningConfig", "NavigationConfig", "ObserverConfig", "OuterMpcConfig",
    "PlantModelConfig", "PositionSensorConfig", "ScenarioConfig", "SensorsConfig", "SolverConfig",
    "TurbulenceConfig", "UncertaintyConfig", "UncertaintyScale", "VehicleParams", "WindConfig",
]
