"""Truth pass-through estimator: NavState from the plant's TruthState (debugging, evaluation).

Implements the :class:`autopilot.nav_state.StateEstimator` protocol. Position, velocity,
attitude and body rates are copied from truth; ``disturbance_accel_m_s2`` is NOT read from the
plant but estimated by the small :class:`DisturbanceObserver` from the true velocity and the
commanded collective thrust, the way an estimator on board would have to.
"""

from __future__ import annotations

import numpy as np

from autopilot.configuration.schema import Config
from autopilot.control.disturbance_observer import DisturbanceObserver
from autopilot.nav_state import NavState
from autopilot.samples import SensorFrame, TruthState


class TruthEstimator:
    """StateEstimator that flies on the true state (the flight core must pass ``truth``)."""

    def __init__(self, config: Config) -> None:
        obs = config.controller.observer
        v = config.vehicle
        self.observer = DisturbanceObserver(v.mass_kg, v.gravity_m_s2, obs.bandwidth_rad_s,
                                            obs.damping, obs.max_accel_m_s2)

    def reset(self) -> None:
        self.observer.reset()

    def update(self, frame: SensorFrame, collective_thrust_n: float,
               truth: TruthState | None = None) -> NavState:
        if truth is None:
            raise ValueError("TruthEstimator needs the plant's TruthState (fly on truth)")
        d = self.observer.update(truth.t_us, truth.vel_m_s, truth.euler_rad, collective_thrust_n)
        return NavState(
            t_us=truth.t_us,
            pos_m=np.array(truth.pos_m, float),
            vel_m_s=np.array(truth.vel_m_s, float),
            euler_rad=np.array(truth.euler_rad, float),
            quat_wxyz=np.array(truth.quat_wxyz, float),
            body_rates_rad_s=np.array(truth.body_rates_rad_s, float),
            disturbance_accel_m_s2=d,
        )
