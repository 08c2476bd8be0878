"""Control: the paper's cascade MPC (Section 3) as pure math (no I/O, no clock).

- :mod:`.mpc_core`             condensed Delta-u MPC (Eq. 5-17) on a fixed-sparsity OSQP problem,
                               fallback (previous plan shifted, else hold)
- :mod:`.attitude_mpc`         inner attitude MPC (Eq. 3 linearized at the current rates,
                               per-rotor limits in the QP)
- :mod:`.position_mpc`         outer translational MPC (Eq. 2 by successive linearization,
                               preview, optional disturbance compensation)
- :mod:`.mixer`                U -> rotor speeds (Eq. 4 inverted, saturation priority)
- :mod:`.disturbance_observer` world-frame disturbance acceleration from velocity and thrust
- :mod:`.truth_estimator`      StateEstimator flying on the plant's truth (debugging, evaluation)

The scheduler that runs them from sample timestamps is :mod:`autopilot.flight_core`.
"""
