"""Truth pass-through estimator: NavState from the plant's TruthState (debugging, evaluation).

Implements the :class:`autopilot.estimator_interface.StateEstimator` protocol. Position, velocity,
attitude and body rates are copied from truth; ``disturbance_accel_m_s2`` is NOT read from the
plant but estimated by the small :class:`DisturbanceObserver` from the true velocity and the
commanded collective thrust, the way an estimator on board would have to. The flight core's
hints (ground contact, touchdown expected, late commands) are no-ops here: truth needs no ground
model, and the observer is not told (as before the protocol named them); :meth:`aiding` reports
nothing (None), so the commander sees the process's view of the sensors only.
"""

from __future__ import annotations

import numpy as np

from autopilot.configuration.schema import Config
from autopilot.control.disturbance_observer import DisturbanceObserver
from autopilot.estimator_interface import NavState
from autopilot.samples import SensorFrame, TruthState


def _copy(v) -> np.ndarray:
    """A float64 copy (``ndarray.copy`` when it already is one: half the cost of np.array)."""
    if type(v) is np.ndarray and v.dtype == np.float64:
        return v.copy()
    return np.array(v, float)


class TruthEstimator:
    """StateEstimator that flies on the true state (the flight core must pass ``truth``)."""

    def __init__(self, config: Config) -> None:
        obs = config.controller.observer
        v = config.vehicle
        self.observer = DisturbanceObserver(v.mass_kg, v.gravity_m_s2, obs.bandwidth_rad_s,
                                            obs.damping, obs.max_accel_m_s2)

    def reset(self) -> None:
        self.observer.reset()

    def set_ground_contact(self, resting: bool, touching: bool | None = None) -> None:
        """No-op: the true state needs no ground model."""

    def set_touchdown_expected(self, expected: bool) -> None:
        """No-op: the true vertical velocity needs no warning of a touchdown."""

    def note_late_commands(self) -> None:
        """No-op: the disturbance observer is not held after skipped frames."""

    def aiding(self) -> None:
        """None: the truth pass-through reports no aiding status."""
        return None

    def imu_gap_counts(self) -> None:
        """None: the truth pass-through reads no IMU, so it bridges no gap."""
        return None

    def update(self, frame: SensorFrame, collective_thrust_n: float,
               truth: TruthState | None = None) -> NavState:
        if truth is None:
            raise ValueError("TruthEstimator needs the plant's TruthState (fly on truth)")
        d = self.observer.update(truth.t_us, truth.vel_m_s, truth.euler_rad, collective_thrust_n)
        return NavState(
            t_us=truth.t_us,
            pos_m=_copy(truth.pos_m),
            vel_m_s=_copy(truth.vel_m_s),
            euler_rad=_copy(truth.euler_rad),
            quat_wxyz=_copy(truth.quat_wxyz),
            body_rates_rad_s=_copy(truth.body_rates_rad_s),
            disturbance_accel_m_s2=d,
        )
