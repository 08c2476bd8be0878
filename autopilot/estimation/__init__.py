"""State estimation: the error-state EKF on filterpy (IMU-driven prediction, position / heading /
baro updates, world-frame disturbance acceleration for the outer MPC).

- :mod:`.jacobians`  nominal propagation, analytic error-state Jacobians, measurement models
- :mod:`.alignment`  ground alignment at rest and the air start at a known pose
- :mod:`.health`     :class:`EkfHealth` / :class:`SensorHealth` telemetry snapshots
- :mod:`.ekf`        :class:`ErrorStateEkf` (a ``StateEstimator``) and :func:`make_estimator`
"""

from autopilot.estimation.ekf import ErrorStateEkf, make_estimator
from autopilot.estimation.health import EkfHealth, SensorHealth

__all__ = ["EkfHealth", "ErrorStateEkf", "SensorHealth", "make_estimator"]
