"""The navigation state the flight controller flies on, and the estimator interface.

A state estimator (the EKF of ``autopilot.estimation``, or the truth pass-through used for
debugging) turns sensor frames into a :class:`NavState`. Frames: world ENU, body FLU, ZYX Euler
angles (see ``autopilot.frames``).

``disturbance_accel_m_s2`` is the world-frame acceleration not explained by the controller's
nominal translational model (paper Eq. 2 with Table 1 values):

    a_true = R(phi, theta, psi) e3 * U1 / m_nominal - g e3 + disturbance_accel_m_s2

so it lumps wind and drag forces (divided by the nominal mass) and thrust-to-weight errors.
The outer MPC adds it to its prediction when ``controller.disturbance_compensation`` is true.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from autopilot.samples import SensorFrame, TruthState


@dataclass(frozen=True, slots=True)
class NavState:
    """Estimated vehicle state at ``t_us`` (simulated microseconds)."""

    t_us: int
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    euler_rad: np.ndarray
    quat_wxyz: np.ndarray
    body_rates_rad_s: np.ndarray
    disturbance_accel_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pos_std_m: float = 0.0
    vel_std_m_s: float = 0.0
    converged: bool = True
    healthy: bool = True


class StateEstimator(Protocol):
    """Anything that turns sensor frames into navigation states.

    ``collective_thrust_n`` is U1 as last commanded by the controller (N, nominal model); the
    estimator uses it to separate the disturbance from the commanded thrust. ``truth`` is only
    given to (and only read by) the truth pass-through.
    """

    def update(
        self, frame: SensorFrame, collective_thrust_n: float, truth: TruthState | None = None
    ) -> NavState: ...

    def reset(self) -> None: ...
