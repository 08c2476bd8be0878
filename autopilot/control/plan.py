"""What the controllers plan: the outer MPC's predicted path and the inner MPC's predicted
attitude at their last steps, for telemetry (MAVLink TRAJECTORY_REPRESENTATION_WAYPOINTS, the
zenoh ``<prefix>/<I>/plan`` key; layouts in ``docs/mavlink.md`` and ``docs/plant-link.md``).

Frames: world ENU (m, m/s), ZYX Euler angles (phi, theta, psi) about world ENU / body FLU (rad).
Times: simulated microseconds of the plant clock. Pure data: no I/O, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class ControllerPlan:
    """Both MPCs' predictions at their last steps.

    Point k (0-based) of the outer arrays is the prediction for ``outer_t_us`` + (k + 1)
    ``outer_dt_s``; point k of the inner arrays for ``inner_t_us`` + (k + 1) ``inner_dt_s``.
    """

    outer_t_us: int  # the outer step that made the plan (simulated us)
    outer_dt_s: float  # outer MPC step (s)
    position_enu_m: np.ndarray  # (hp, 3) predicted positions
    velocity_enu_m_s: np.ndarray  # (hp, 3) predicted velocities
    reference_enu_m: np.ndarray  # (hp, 3) the reference positions the plan tracks
    outer_inputs: np.ndarray  # (hu, 3) planned (U1 N, phi_r rad, theta_r rad)
    yaw_rad: float  # the yaw reference (ENU, rad)
    inner_t_us: int  # the inner step (simulated us)
    inner_dt_s: float  # inner MPC step (s)
    attitude_rad: np.ndarray  # (hp_inner, 3) predicted (phi, theta, psi)
    body_rates_rad_s: np.ndarray  # (hp_inner, 3) predicted (p, q, r), body FLU
    inner_inputs: np.ndarray  # (hu_inner, 3) planned torques (U2, U3, U4) N m

    def decimated_indices(self, points: int) -> np.ndarray:
        """Indices of ``points`` outer predictions spread evenly over the horizon, the last at its
        end: round((i + 1) hp / points) - 1 for i = 0..points-1 (fewer when hp < points)."""
        hp = int(self.position_enu_m.shape[0])
        n = max(1, min(int(points), hp))
        return np.unique(np.rint((np.arange(1, n + 1) * hp) / n).astype(int) - 1)
