"""The navigation state the flight controller flies on, and the estimator interface.

A state estimator (the EKF of ``autopilot.estimation``, or the truth pass-through used for
debugging) turns sensor frames into a :class:`NavState`. Frames: world ENU, body FLU, ZYX Euler
angles (see ``autopilot.frames``).

``thrust_gain`` and ``disturbance_accel_m_s2`` are what the controller's nominal translational
model (paper Eq. 2 with Table 1 values) does not explain:

    a_true = thrust_gain * R(phi, theta, psi) e3 * U1 / m_nominal - g e3 + disturbance_accel_m_s2

``thrust_gain`` (dimensionless, 1: Table 1) is the multiplicative part of the thrust-model error
(b/m of the vehicle over Table 1's, ``autopilot.estimation.thrust_gain``); the disturbance
acceleration (world, m/s^2) the additive part: wind and drag forces divided by the nominal mass,
plus any thrust error the gain does not carry (all of it when no gain is estimated: gain 1).
The outer MPC flies on both when ``controller.disturbance_compensation`` is true.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from autopilot.samples import SensorFrame, TruthState

if TYPE_CHECKING:  # autopilot.estimation imports this module (its package builds the EKF)
    from autopilot.estimation.health import AidingStatus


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
    thrust_gain: float = 1.0
    pos_std_m: float = 0.0
    vel_std_m_s: float = 0.0
    converged: bool = True
    healthy: bool = True


@dataclass(frozen=True, slots=True)
class ImuGapCounts:
    """IMU gaps an estimator bridged since its start: ``bridged`` (covariance inflated),
    ``resets`` (too long: position and velocity re-initialised from the next fix) and the length
    of the last one (s)."""

    bridged: int = 0
    resets: int = 0
    last_gap_s: float = 0.0


class StateEstimator(Protocol):
    """Anything that turns sensor frames into navigation states, and the hints the flight core
    gives it (:class:`~autopilot.flight_core.FlightCore` is the only caller).

    ``collective_thrust_n`` is U1 as last commanded by the controller (N, nominal model); the
    estimator uses it to separate the disturbance from the commanded thrust. ``truth`` is only
    given to (and only read by) the truth pass-through.

    Every estimator implements every method explicitly; one that has no use for a hint (the
    truth pass-through) says so with a documented no-op, and one that reports no aiding returns
    None from :meth:`aiding`.
    """

    def update(
        self, frame: SensorFrame, collective_thrust_n: float, truth: TruthState | None = None
    ) -> NavState: ...

    def reset(self) -> None: ...

    def set_ground_contact(self, resting: bool, touching: bool | None = None) -> None:
        """Ground contact from the land detector, before each update: ``resting`` (landed:
        zero-velocity update, no disturbance learning) or only ``touching`` (a spool-up before
        lift-off: no disturbance learning)."""
        ...

    def set_touchdown_expected(self, expected: bool) -> None:
        """A landing close to the ground: the vertical velocity may stop at any moment."""
        ...

    def note_late_commands(self) -> None:
        """The loop skipped frames: the rotors ran late or held older commands, so the commanded
        thrust does not explain the motion for a while (no disturbance learning)."""
        ...

    def aiding(self) -> "AidingStatus | None":
        """Which inputs the estimator works with now (None: it reports none)."""
        ...

    def imu_gap_counts(self) -> ImuGapCounts | None:
        """The IMU gaps bridged so far (None: the estimator bridges none)."""
        ...
