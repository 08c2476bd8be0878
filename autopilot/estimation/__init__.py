"""State estimation: the error-state EKF on filterpy (IMU-driven prediction, position / heading /
baro updates, world-frame disturbance acceleration for the outer MPC).

- :mod:`.jacobians`    nominal propagation, injection, analytic error-state Jacobians, measurement models
- :mod:`.core`         filter state, IMU prediction, gated update and error injection
- :mod:`.fusion`       position (latency, zero-velocity update, position reset), heading, baro
- :mod:`.disturbance`  the specific-force pseudo-measurement of the disturbance acceleration
- :mod:`.supervision`  gating statistics, input checks, IMU gaps, divergence, health
- :mod:`.kernels`      the compiled (numba) predict / update kernels
- :mod:`.alignment`    ground alignment at rest and the air start at a known pose
- :mod:`.health`       :class:`EkfHealth` / :class:`SensorHealth` telemetry snapshots
- :mod:`.ekf`          :class:`ErrorStateEkf` (a ``StateEstimator``) and :func:`make_estimator`
"""

from autopilot.estimation.ekf import ErrorStateEkf, make_estimator
from autopilot.estimation.health import EkfHealth, SensorHealth

__all__ = ["EkfHealth", "ErrorStateEkf", "SensorHealth", "make_estimator"]
