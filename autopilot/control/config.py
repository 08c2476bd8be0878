"""The controller's configuration section ``[controller]``: the cascade MPC of paper Section 3
(rates, horizons, weights, limits, the disturbance observer used on truth, OSQP settings).

Frozen dataclasses of the configuration machinery (:mod:`autopilot.config_loader`); the
composition point :class:`autopilot.configuration.Config` holds them; ``config/controller.toml``
documents every key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.config_loader import ConfigError, param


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
