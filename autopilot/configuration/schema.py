"""Configuration schema: the composition point of every section of the project's TOML configuration.

One frozen dataclass per section. Units are SI and carried in the field names. Each section is
declared by the side that owns it (``docs/architecture.md`` "Layers"); :class:`Config` composes
them, and every section class is importable from here:

- ``config/vehicle.toml``    -> ``[vehicle]``     (Table 1 of the paper; common:
  :mod:`autopilot.vehicle_params`)
- ``config/sensors.toml``    -> ``[sensors.*]``   (IMU, position, heading, barometer; the plant:
  :mod:`sitl.plant_config`)
- ``config/controller.toml`` -> ``[controller]``  (cascade MPC rates, horizons, weights; here)
- ``config/estimator.toml``  -> ``[estimator]``   (EKF noise and gates; here)
- ``config/link.toml``       -> ``[link]``        (zenoh plant link; common:
  :mod:`autopilot.plant_link.config`)
- ``config/home.toml``       -> ``[home]``        (common: :mod:`autopilot.geodesy`)
- ``config/navigation.toml`` -> ``[navigation]``  (:mod:`autopilot.navigation.config`)
- ``config/failsafe.toml``   -> ``[failsafe]`` (:mod:`autopilot.failsafe_config`), ``[failure]``
  (failure injection; here)
- ``config/mavlink.toml``    -> ``[mavlink.signing]`` (MAVLink 2 signing of the vehicle; here)
- ``config/scenarios/NAME.toml`` -> ``[scenario]`` (plant model, initial state, wind,
  parameter uncertainty; the plant: :mod:`sitl.plant_config`); a scenario file may also
  override keys of any other section.

Ownership: the plant (``sitl``) reads ``vehicle``, ``sensors``, ``scenario`` and ``link``; the
controller keeps the nominal ``vehicle`` values and never reads ``scenario.uncertainty``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.config_loader import ConfigError, param
from autopilot.failsafe_config import FailsafeConfig
from autopilot.geodesy import HomeConfig
from autopilot.mavlink.signing_keys import parse_allow_unsigned, parse_hex_key, passphrase_to_key
from autopilot.navigation.config import NavigationConfig
from autopilot.plant_link.config import LinkAccessConfig, LinkConfig, LinkTlsConfig
from autopilot.vehicle_params import VehicleParams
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

# --------------------------------------------------------------------------------------------
# Failure injection
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FailureConfig:
    """Failure injection over MAVLink (``MAV_CMD_INJECT_FAILURE``, ``docs/failures.md``);
    parameters ``SYS_FAILURE_EN``, ``SYS_FAILURE_SIG`` (PX4's SYS_FAILURE_EN)."""

    enabled: bool = param(False, doc="accept MAV_CMD_INJECT_FAILURE (off: every injection is DENIED)")
    signal_loss_s: float = param(30.0, unit="s", lo=0.0, hi=3600.0,
                                 doc="a MAVLink-signal failure clears itself after this much wall time "
                                     "(0: lasts until the autopilot restarts)")


# --------------------------------------------------------------------------------------------
# MAVLink (autopilot/mavlink/signing.py, docs/mavlink.md "Signing")
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MavlinkSigningConfig:
    """MAVLink 2 signing of the vehicle. Signing is on while a key is active: one given here
    (installed at every start) or one a ground station provisioned with SETUP_SIGNING (kept in
    the key store file ``mavlink-signing-<instance>.json`` of ``state_dir``)."""

    key: str = param("", doc="secret key, 64 hex digits (empty: none); at most one of key, passphrase, key_file")
    passphrase: str = param("", doc="secret key as a passphrase, hashed as MAVProxy's 'signing setup' (SHA-256 of its ASCII)")
    key_file: str = param("", doc="file holding the key (64 hex digits or 32 raw bytes)")
    state_dir: str = param("", doc="directory of the key store file (empty: the working directory, as ArduPilot SITL's eeprom; "
                                   "autopilot --state-dir overrides)")
    allow_unsigned: str = param("", doc="comma-separated endpoints that accept unsigned frames with a key active: "
                                        "'loopback', 'all' or an endpoint as given to --mavlink (tcpin:127.0.0.1:5760)")
    timestamp_margin_s: float = param(10.0, unit="s", lo=1.0, hi=3600.0,
                                      doc="added to the stored signing timestamp at start (covers frames sent after the last save)")
    timestamp_save_period_s: float = param(10.0, unit="s", lo=1.0, hi=60.0,
                                           doc="wall time between saves of the signing timestamp while it advances")

    def validate(self) -> None:
        given = [n for n in ("key", "passphrase", "key_file") if getattr(self, n)]
        if len(given) > 1:
            raise ConfigError(f"give only one of {given}", key=f"mavlink.signing.{given[1]}")
        try:
            if self.key:
                parse_hex_key(self.key)
            if self.passphrase:
                passphrase_to_key(self.passphrase)
        except ValueError as exc:
            raise ConfigError(str(exc), key=f"mavlink.signing.{given[0]}") from None
        try:
            parse_allow_unsigned(self.allow_unsigned)
        except ValueError as exc:
            raise ConfigError(str(exc), key="mavlink.signing.allow_unsigned") from None
        if self.timestamp_margin_s < self.timestamp_save_period_s:
            raise ConfigError("must be at least timestamp_save_period_s (the frames sent after the last save "
                              "must stay covered)", key="mavlink.signing.timestamp_margin_s")


@dataclass(frozen=True)
class MavlinkConfig:
    """The vehicle's MAVLink surface (endpoints are command-line options: ``--mavlink``)."""

    signing: MavlinkSigningConfig = MavlinkSigningConfig()


# --------------------------------------------------------------------------------------------
# Controller and estimator: owned by autopilot/control and autopilot/estimation
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InnerMpcConfig:
    """Attitude MPC (paper Eq. 3 linearized at the current rates, outputs phi, theta, psi, p, q, r).

    The torque limits |U2|, |U3|, |U4| come from ``[vehicle]``; the per-rotor limits
    0 <= Omega_i <= Omega_max (for the current U1) are linear constraints in the QP.
    """

    prediction_horizon: int = param(12, lo=1, hi=200, doc="Hp, inner prediction horizon (steps)")
    control_horizon: int = param(3, lo=1, hi=50, doc="Hu, inner control horizon (steps)")
    angle_weight: tuple[float, float, float] = param((10.0, 10.0, 1.0), unit="1/rad^2", lo=0.0, hi=1e9, doc="Q on (phi, theta, psi) errors")
    rate_weight: tuple[float, float, float] = param((0.002, 0.002, 0.01), unit="s^2/rad^2", lo=0.0, hi=1e9, doc="Q on the body rates p, q, r (reference 0; damping, yaw rate)")
    du_weight: tuple[float, float, float] = param((0.1, 0.1, 0.5), unit="1/(N m)^2", lo=0.0, hi=1e9, doc="R on the Delta-u of (U2, U3, U4)")
    du_max_nm: tuple[float, float, float] = param((7.2, 7.2, 1.5), unit="N m", lo=1e-6, hi=1e3, doc="|Delta U2..U4| per inner step")
    angle_limit_rad: float = param(math.pi / 4, unit="rad", lo=0.01, hi=1.5, doc="soft output limit |phi|, |theta| (Eq. 18 corrected)")
    min_rotor_speed_rad_s: float = param(0.0, unit="rad/s", lo=0.0, hi=1e4, doc="lower rotor-speed limit in the QP (keeps some authority)")
    motor_time_constant_s: float = param(0.02, unit="s", lo=0.0, hi=1.0, doc="rotor lag in the inner model (0: Eq. 3 alone)")
    relinearize_tolerance: float = param(0.05, unit="rad, rad/s", lo=0.0, hi=10.0, doc="rebuild the model when the linearization point moved more than this (0: every step)")
    slack_weight_quadratic: float = param(1e3, lo=0.0, hi=1e9, doc="rho of the soft-limit slack penalty rho s^2 (objective normalised to unit Hessian diagonal)")
    soft_limit_stride: int = param(3, lo=1, hi=200, doc="apply the soft angle limits every this many prediction steps (ending at Hp)")
    slack_weight_linear: float = param(1e2, lo=0.0, hi=1e9, doc="lambda of the soft-limit slack penalty lambda s (normalised objective)")

    def validate(self) -> None:
        if self.control_horizon > self.prediction_horizon:
            raise ConfigError("control_horizon must not exceed prediction_horizon", key="controller.inner.control_horizon")


@dataclass(frozen=True)
class OuterMpcConfig:
    """Translational MPC (paper Eq. 2 by successive linearization; outputs x, y, z)."""

    prediction_horizon: int = param(30, lo=1, hi=400, doc="Hp, outer prediction horizon (steps)")
    control_horizon: int = param(4, lo=1, hi=100, doc="Hu, outer control horizon (steps)")
    position_weight: tuple[float, float, float] = param((1.0, 1.0, 1.0), unit="1/m^2", lo=0.0, hi=1e9, doc="Q on (x, y, z) errors")
    velocity_weight: tuple[float, float, float] = param((0.015, 0.015, 0.015), unit="s^2/m^2", lo=0.0, hi=1e9, doc="Q on velocity errors against the preview's velocity (attitude-lag model only; 0: paper cost)")
    du_weight: tuple[float, float, float] = param((0.01, 0.5, 0.5), unit="1/N^2, 1/rad^2", lo=0.0, hi=1e9, doc="R on Delta of (U1, phi_r, theta_r)")
    thrust_min_n: float = param(0.0, unit="N", lo=0.0, hi=1e4, doc="lower limit of U1 (upper: vehicle.max_total_thrust_n)")
    du_max_thrust_n: float = param(5.0, unit="N", lo=1e-6, hi=1e4, doc="|Delta U1| per outer step")
    du_max_angle_rad: float = param(0.03, unit="rad", lo=1e-6, hi=1.5, doc="|Delta phi_r|, |Delta theta_r| per outer step")
    angle_limit_rad: float = param(math.pi / 4, unit="rad", lo=0.01, hi=1.5, doc="|phi_r|, |theta_r| limit (Eq. 18 corrected)")
    relinearize_tolerance: float = param(0.02, unit="rad, U1/(m g)", lo=0.0, hi=10.0, doc="rebuild the lag model when (U1/mg, phi, theta, psi) moved more than this (0: every step)")
    attitude_time_constant_s: float = param(0.04, unit="s", lo=0.0, hi=5.0, doc="first-order attitude response in the outer model (0: references act instantly, as the paper)")

    def validate(self) -> None:
        if self.control_horizon > self.prediction_horizon:
            raise ConfigError("control_horizon must not exceed prediction_horizon", key="controller.outer.control_horizon")


@dataclass(frozen=True)
class ObserverConfig:
    """Disturbance observer of the truth pass-through (the EKF estimates it otherwise)."""

    bandwidth_rad_s: float = param(2.0, unit="rad/s", lo=0.01, hi=500.0, doc="natural frequency of the velocity/disturbance observer")
    damping: float = param(1.0, lo=0.1, hi=10.0, doc="damping ratio of the observer error dynamics")
    max_accel_m_s2: float = param(30.0, unit="m/s^2", lo=0.0, hi=100.0, doc="clamp on each axis of the estimate")


@dataclass(frozen=True)
class SolverConfig:
    """OSQP settings shared by both MPCs."""

    eps_abs: float = param(3e-6, lo=1e-12, hi=1.0, doc="OSQP absolute tolerance")
    eps_rel: float = param(3e-6, lo=0.0, hi=1.0, doc="OSQP relative tolerance")
    max_iter: int = param(4000, lo=1, hi=1000000, doc="OSQP iteration limit (reaching it selects the fallback)")
    check_termination: int = param(2, lo=1, hi=1000, doc="OSQP checks the termination criteria every this many iterations")
    adaptive_rho: bool = param(True, doc="OSQP adapts its step size rho (iteration-based)")
    adaptive_rho_interval: int = param(50, lo=1, hi=100000, doc="OSQP iterations between rho updates")
    warm_starting: bool = param(True, doc="OSQP starts from the previous solution")
    polishing: bool = param(False, doc="OSQP polishes the solution by an active-set solve")

    def osqp_settings(self) -> dict:
        """The settings as OSQP keyword arguments."""
        return dict(eps_abs=self.eps_abs, eps_rel=self.eps_rel, max_iter=self.max_iter,
                    check_termination=self.check_termination, adaptive_rho=self.adaptive_rho,
                    adaptive_rho_interval=self.adaptive_rho_interval,
                    warm_starting=self.warm_starting, polishing=self.polishing)


@dataclass(frozen=True)
class ControllerConfig:
    """Cascade MPC settings (paper Section 3; see autopilot/control)."""

    disturbance_compensation: bool = param(True, doc="use the disturbance estimate in the outer MPC (false: the paper's controller)")
    inner_rate_hz: float = param(250.0, unit="Hz", lo=10.0, hi=5000.0, doc="attitude MPC rate")
    outer_rate_hz: float = param(50.0, unit="Hz", lo=1.0, hi=1000.0, doc="translational MPC rate")
    inner: InnerMpcConfig = InnerMpcConfig()
    outer: OuterMpcConfig = OuterMpcConfig()
    observer: ObserverConfig = ObserverConfig()
    solver: SolverConfig = SolverConfig()

    def validate(self) -> None:
        ratio = self.inner_rate_hz / self.outer_rate_hz
        if self.outer_rate_hz > self.inner_rate_hz or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                f"key 'controller.outer_rate_hz' = {self.outer_rate_hz:g} Hz must divide "
                f"'controller.inner_rate_hz' = {self.inner_rate_hz:g} Hz exactly",
                key="controller.outer_rate_hz",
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
