"""Configuration schema: every section of the project's TOML configuration.

One frozen dataclass per section. Units are SI and carried in the field names. Files:

- ``config/vehicle.toml``    -> ``[vehicle]``     (Table 1 of the paper)
- ``config/sensors.toml``    -> ``[sensors.*]``   (IMU, position, heading, barometer)
- ``config/controller.toml`` -> ``[controller]``  (cascade MPC rates, horizons, weights)
- ``config/estimator.toml``  -> ``[estimator]``   (EKF noise and gates)
- ``config/link.toml``       -> ``[link]``        (zenoh plant link)
- ``config/failsafe.toml``   -> ``[failsafe]``, ``[failure]`` (failsafes; failure injection)
- ``config/mavlink.toml``    -> ``[mavlink.signing]`` (MAVLink 2 signing of the vehicle)
- ``config/scenarios/NAME.toml`` -> ``[scenario]`` (plant model, initial state, wind,
  parameter uncertainty); a scenario file may also override keys of any other section.

Ownership: the plant (``sitl``) reads ``vehicle``, ``sensors``, ``scenario`` and ``link``; the
controller keeps the nominal ``vehicle`` values and never reads ``scenario.uncertainty``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.configuration.loader import ConfigError, param, section_list
from autopilot.failsafe_config import FailsafeConfig
from autopilot.navigation.config import NavigationConfig

# --------------------------------------------------------------------------------------------
# Vehicle (paper Table 1)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleParams:
    """Nominal quadrotor parameters (paper Table 1 and Section 4 input limits)."""

    mass_kg: float = param(0.65, unit="kg", lo=0.01, hi=100.0, doc="mass m")
    arm_length_m: float = param(0.23, unit="m", lo=0.01, hi=5.0, doc="half wingspan l")
    thrust_coeff_n_s2: float = param(3.1e-5, unit="N s^2", lo=1e-9, hi=1.0, doc="thrust coefficient b")
    drag_coeff_nm_s2: float = param(7.5e-7, unit="N m s^2", lo=1e-12, hi=1.0, doc="rotor drag coefficient d")
    ixx_kg_m2: float = param(7.5e-3, unit="kg m^2", lo=1e-6, hi=100.0, doc="x-axis inertia Ixx")
    iyy_kg_m2: float = param(7.5e-3, unit="kg m^2", lo=1e-6, hi=100.0, doc="y-axis inertia Iyy")
    izz_kg_m2: float = param(1.3e-2, unit="kg m^2", lo=1e-6, hi=100.0, doc="z-axis inertia Izz")
    rotor_inertia_kg_m2: float = param(6.0e-5, unit="kg m^2", lo=0.0, hi=1.0, doc="rotor inertia J")
    gravity_m_s2: float = param(9.81, unit="m/s^2", lo=0.0, hi=100.0, doc="gravitational acceleration g")
    max_total_thrust_n: float = param(125.0, unit="N", lo=0.1, hi=1e4, doc="U1 upper limit (Section 4)")
    max_roll_torque_nm: float = param(7.2, unit="N m", lo=0.0, hi=1e3, doc="|U2| limit (Section 4)")
    max_pitch_torque_nm: float = param(7.2, unit="N m", lo=0.0, hi=1e3, doc="|U3| limit (Section 4)")
    max_yaw_torque_nm: float = param(1.5, unit="N m", lo=0.0, hi=1e3, doc="|U4| limit (Section 4)")

    @property
    def omega_max_rad_s(self) -> float:
        """Rotor speed limit from U1 <= max_total_thrust_n with four equal rotors (~1004 rad/s)."""
        return math.sqrt(self.max_total_thrust_n / (4.0 * self.thrust_coeff_n_s2))

    @property
    def omega_hover_rad_s(self) -> float:
        """Rotor speed at which four rotors carry the weight m g."""
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.thrust_coeff_n_s2))

    @property
    def inertia_diag_kg_m2(self) -> tuple[float, float, float]:
        return (self.ixx_kg_m2, self.iyy_kg_m2, self.izz_kg_m2)

    def scaled(self, factors: "UncertaintyScale") -> "VehicleParams":
        """The same vehicle with m, l, b, d, Ixx, Iyy, Izz, J multiplied by ``factors``."""
        from dataclasses import replace

        return replace(
            self,
            mass_kg=self.mass_kg * factors.mass,
            arm_length_m=self.arm_length_m * factors.arm_length,
            thrust_coeff_n_s2=self.thrust_coeff_n_s2 * factors.thrust_coeff,
            drag_coeff_nm_s2=self.drag_coeff_nm_s2 * factors.drag_coeff,
            ixx_kg_m2=self.ixx_kg_m2 * factors.ixx,
            iyy_kg_m2=self.iyy_kg_m2 * factors.iyy,
            izz_kg_m2=self.izz_kg_m2 * factors.izz,
            rotor_inertia_kg_m2=self.rotor_inertia_kg_m2 * factors.rotor_inertia,
        )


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
# Scenario (plant side only)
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
class HomeConfig:
    """Home: the origin of the local frame, for geodesy at the MAVLink boundary. Parameters
    HOME_LAT, HOME_LON, HOME_ALT change it while disarmed only (``autopilot.process``)."""

    lat_deg: float = param(47.397742, unit="deg", lo=-90.0, hi=90.0, doc="home latitude (WGS-84)")
    lon_deg: float = param(8.545594, unit="deg", lo=-180.0, hi=180.0, doc="home longitude (WGS-84)")
    alt_m: float = param(488.0, unit="m", lo=-1000.0, hi=10000.0, doc="home altitude AMSL")


@dataclass(frozen=True)
class ScenarioConfig:
    name: str = param("", doc="scenario name (set by the loader from the file name)")
    description: str = param("", doc="what the scenario reproduces")
    duration_s: float = param(60.0, unit="s", lo=0.1, hi=1e6, doc="default length of an evaluation run")
    plant: PlantModelConfig = PlantModelConfig()
    initial: InitialStateConfig = InitialStateConfig()
    wind: WindConfig = WindConfig()
    uncertainty: UncertaintyConfig = UncertaintyConfig()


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
        from autopilot.mavlink.signing import parse_allow_unsigned, parse_hex_key, passphrase_to_key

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
# Link
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkTlsConfig:
    """zenoh TLS on the plant link (``docs/plant-link.md`` "Security"); off by default.

    ``cert`` and ``key`` are path templates: ``{name}`` becomes the role's certificate common
    name (``plant-<I>``, ``autopilot-<I>``, ``router``), ``{role}`` and ``{instance}`` its parts, so
    one ``link.toml`` serves every process. Relative paths are relative to the working directory.
    """

    enabled: bool = param(False, doc="TLS on every plant-link endpoint (tls/HOST:PORT locators)")
    root_ca: str = param("", doc="PEM file of the CA that signs every plant-link certificate (the only trusted root)")
    cert: str = param("", doc="PEM certificate of this process; template with {name}, {role}, {instance}")
    key: str = param("", doc="PEM (PKCS#8) private key of this process; template like cert")
    mtls: bool = param(True, doc="mutual TLS: both ends show a certificate of the CA (needed by access control)")
    verify_name: bool = param(True, doc="check that the listening side's certificate names the host connected to")

    def validate(self) -> None:
        import os

        from autopilot.plant_link.security import template_error

        if not self.enabled:
            return
        for key in ("root_ca", "cert", "key"):
            value = getattr(self, key)
            if not value.strip():
                raise ConfigError(f"link.tls.enabled is true but link.tls.{key} is empty", key=f"link.tls.{key}")
            why = template_error(value) if key != "root_ca" else None
            if why:
                raise ConfigError(f"{value!r}: {why}", key=f"link.tls.{key}")
            # a template is checked for each process when its session opens (the role is known then)
            if "{" not in value and not os.path.isfile(os.path.expanduser(value)):
                raise ConfigError(f"file {value!r} does not exist", key=f"link.tls.{key}")


@dataclass(frozen=True)
class LinkAccessConfig:
    """Access control by key expression (``docs/plant-link.md`` "Security"): a plant may only
    publish sensors, truth and clock of its own instance and read its commands and SIM settings,
    an autopilot the reverse; enforced by the router when routed, by both peers otherwise."""

    enabled: bool = param(False, doc="enforce the per-role, per-instance policy (needs link.tls with mtls)")
    instances: int = param(1, lo=1, hi=1000, doc="router: serve instances 0..instances-1 (sitl-router --instances)")


@dataclass(frozen=True)
class LinkConfig:
    """zenoh plant link between ``sitl`` and ``autopilot``."""

    listen_host: str = param("127.0.0.1", doc="host the plant listens on (loopback by default)")
    base_port: int = param(7447, lo=1024, hi=65000, doc="zenoh TCP port of instance 0; instance I uses base_port + I")
    key_prefix: str = param("quad", doc="key space root; keys are <key_prefix>/<instance>/...")
    command_timeout_s: float = param(0.25, unit="s", lo=0.001, hi=60.0, doc="free-running mode only (never lockstep): cut motors after no command for this long")
    lockstep_resend_s: float = param(0.2, unit="s", lo=0.001, hi=60.0, doc="lockstep: resend the sensor frame if unanswered this long")
    publish_truth: bool = param(True, doc="publish ground truth on <prefix>/<i>/truth")
    low_latency: bool = param(True, doc="zenoh low-latency unicast transport (both ends and any router must agree)")
    router: str = param("", doc="zenoh router endpoint both ends connect to as clients, e.g. tcp/10.0.0.1:7446 "
                                "(empty: direct peer link, the plant listens)")
    tls: LinkTlsConfig = LinkTlsConfig()
    access: LinkAccessConfig = LinkAccessConfig()

    def validate(self) -> None:
        import re

        router = self.router.strip()
        if router and not re.fullmatch(r"(tcp|tls)/[^/\s]+:\d{1,5}", router):
            raise ConfigError(f"{router!r} is not a zenoh endpoint tcp/HOST:PORT or tls/HOST:PORT", key="link.router")
        if router and (router.startswith("tls/") != self.tls.enabled):
            raise ConfigError(f"{router!r}: use a tls/ endpoint exactly when link.tls.enabled is true",
                              key="link.router")
        if self.access.enabled and not (self.tls.enabled and self.tls.mtls):
            raise ConfigError("access control identifies peers by their certificate: it needs "
                              "link.tls.enabled = true and link.tls.mtls = true", key="link.access.enabled")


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
