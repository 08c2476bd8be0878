"""The ``[vehicle]`` section (``config/vehicle.toml``, paper Table 1): the nominal airframe.

Common layer (``docs/architecture.md`` "Layers"): both sides read it. The plant builds its truth
from it (scaled by ``scenario.uncertainty``, :meth:`VehicleParams.scaled`); the controller and the
estimator keep the nominal values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from autopilot.config_loader import param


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

    def scaled(self, factors: Any) -> "VehicleParams":
        """The same vehicle with m, l, b, d, Ixx, Iyy, Izz, J multiplied by ``factors`` (the
        plant's :class:`sitl.plant_config.UncertaintyScale`, or anything with its attributes)."""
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
