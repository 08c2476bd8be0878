"""Inner attitude MPC: paper Eq. 3 linearized at the current rates, discretized at the inner period.

State x = (phi, theta, psi, p, q, r): ZYX Euler angles and body rates; inputs u = (U2, U3, U4);
outputs y = (phi, theta, psi, p, q, r). The rate outputs have reference 0 and a small weight
(damping; the yaw rate is weighted as the issue asks).

Rate dynamics: Eq. 3 written for the body rates (Euler's equations of the rigid body, which
Eq. 3 approximates with Euler-angle rates), with w0 = Omega_1 - Omega_2 + Omega_3 - Omega_4 of
the last command held over the horizon::

    p_dot = ax q r + jx q w0 + U2 / Ixx,   ax = (Iyy - Izz)/Ixx, jx = J/Ixx
    q_dot = ay p r - jy p w0 + U3 / Iyy,   ay = (Izz - Ixx)/Iyy, jy = J/Iyy
    r_dot = az p q + U4 / Izz,             az = (Ixx - Iyy)/Izz

Angle kinematics: (phi, theta, psi)_dot = W(phi, theta) (p, q, r). Using body rates with the
exact kinematics keeps the prediction right when yawing while tilted (the Euler-rate form of
Eq. 3 left a steady roll offset in the prototype). Both are linearized (first-order Taylor) at the
current angles and rates: x_dot = Ac x + Bc u + cc, discretized with zero-order hold by a
6th-order series of the augmented matrix [[Ac, Bc, cc], [0, 0, 0]].

The model is rebuilt (condensed, new P and A values pushed into OSQP) when the linearization
point has moved by more than ``controller.inner.relinearize_tolerance`` (rad, rad/s) since the
last rebuild; 0 relinearizes every step.

Constraints: |U2|, |U3| <= 7.2, |U4| <= 1.5 N m (box), Delta-u box, and per rotor
Omega_min^2 <= Omega_i^2 <= Omega_max^2 for the current U1 as linear constraints on (U2, U3, U4)
(clipping rotor speeds afterwards caused thrust spikes and fly-aways); |phi|, |theta| <= pi/4 as
soft output limits. The yaw reference is unwrapped next to the measured yaw, so the yaw error is
wrapped to (-pi, pi]; no limit on psi enters the QP.

Pure math: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.configuration.schema import ControllerConfig, VehicleParams
from autopilot.control import kernels as _k
from autopilot.control.mixer import Mixer
from autopilot.control.mpc_core import CondensedMpc, MpcResult, SoftOutputLimit

NU, NY = 3, 6
_ZERO3 = np.zeros(NU)
_ZERO3.flags.writeable = False


def _zoh_series(m: np.ndarray, dt: float, order: int = 6) -> np.ndarray:
    """exp(m dt) by a truncated Taylor series (m dt small)."""
    md = m * dt
    out = np.eye(m.shape[0]) + md
    term = md
    for k in range(2, order + 1):
        term = term @ md / k
        out = out + term
    return out


@dataclass
class AttitudeCommand:
    torques_nm: np.ndarray  # (U2, U3, U4)
    result: MpcResult


class AttitudeMpc:
    def __init__(self, vehicle: VehicleParams, controller: ControllerConfig) -> None:
        cfg = controller.inner
        self.dt = 1.0 / controller.inner_rate_hz
        v = vehicle
        self.ixx, self.iyy, self.izz = v.ixx_kg_m2, v.iyy_kg_m2, v.izz_kg_m2
        self.jr = v.rotor_inertia_kg_m2
        self.ax = (self.iyy - self.izz) / self.ixx
        self.ay = (self.izz - self.ixx) / self.iyy
        self.az = (self.ixx - self.iyy) / self.izz
        self.jx = self.jr / self.ixx
        self.jy = self.jr / self.iyy
        self.mixer = Mixer(v.thrust_coeff_n_s2, v.drag_coeff_nm_s2, v.arm_length_m, v.omega_max_rad_s)
        self.u_max = np.array([v.max_roll_torque_nm, v.max_pitch_torque_nm, v.max_yaw_torque_nm])
        self.w_min = cfg.min_rotor_speed_rad_s ** 2
        self.w_max = v.omega_max_rad_s ** 2
        self.hp, self.hu = cfg.prediction_horizon, cfg.control_horizon
        q = np.array(list(cfg.angle_weight) + list(cfg.rate_weight))
        lim = cfg.angle_limit_rad
        self.angle_limit_rad = lim
        du = np.array(cfg.du_max_nm)
        # Optional actuator model: the torques follow the commands with the rotors' first-order
        # lag (time constant T); the lagged torques are 3 extra states, estimated open loop from
        # the commands (rotor speeds are not measured). T = 0 gives Eq. 3 alone.
        self.motor_tau_s = controller.inner.motor_time_constant_s
        self.nx = nx = 9 if self.motor_tau_s > 0.0 else 6
        self._C = np.eye(NY, nx)
        self._lag_decay = math.exp(-self.dt / self.motor_tau_s) if self.motor_tau_s > 0.0 else 0.0
        self.torque_est = np.zeros(NU)
        # Relinearize (new P and A values, refactorization) only when the linearization point
        # (phi, theta, p, q, r, jx w0) moved by more than this; 0: every step.
        self.relin_tol = cfg.relinearize_tolerance
        self._c = None
        self.relinearizations = 0
        self.mpc = CondensedMpc(
            nx, NU, NY, self.hp, self.hu, q, np.array(cfg.du_weight),
            -self.u_max, self.u_max, -du, du,
            soft_outputs=(SoftOutputLimit(0, -lim, lim), SoftOutputLimit(1, -lim, lim)),
            slack_weight_quadratic=cfg.slack_weight_quadratic,
            slack_weight_linear=cfg.slack_weight_linear,
            poly_matrix=self.mixer.M_inv[:, 1:],
            soft_steps=list(range(self.hp - 1, -1, -cfg.soft_limit_stride)),
            osqp_settings=controller.solver.osqp_settings(),
            reference_map=np.kron(np.ones((self.hp, 1)), np.eye(NY, 3)),  # (phi, theta, psi)_r held
        )
        # Rotor rows of M_inv for the compiled step data (Omega_i^2 per N of U1, per (U2, U3, U4)).
        self._m_thrust_a = np.ascontiguousarray(self.mixer.M_inv[:, 0])
        self._m_torque_a = np.ascontiguousarray(self.mixer.M_inv[:, 1:])
        self._lin_arr = np.full(6, np.nan)  # linearization point as an array (NaN: none yet)
        self._point = np.zeros(6)
        self._aug = np.zeros((nx + NU + 1, nx + NU + 1))
        tcol = 6 if nx == 9 else nx  # columns the rate rows take the torques from
        self._aug[3, tcol + 0] = 1.0 / self.ixx
        self._aug[4, tcol + 1] = 1.0 / self.iyy
        self._aug[5, tcol + 2] = 1.0 / self.izz
        if nx == 9:
            for k in range(3):
                self._aug[6 + k, 6 + k] = -1.0 / self.motor_tau_s
                self._aug[6 + k, nx + k] = 1.0 / self.motor_tau_s
        self.u_prev = np.zeros(NU)

    def reset(self) -> None:
        self.u_prev = np.zeros(NU)
        self.torque_est = np.zeros(NU)
        self._lin_arr[:] = np.nan
        self.mpc.reset()

    def discrete_model(self, euler_rad: np.ndarray, body_rates: np.ndarray,
                       omega_rotor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, c) of the linearized, discretized model at the current angles and body rates."""
        phi, theta = float(euler_rad[0]), float(euler_rad[1])
        p, q, r = (float(v) for v in body_rates)
        sf, cf = math.sin(phi), math.cos(phi)
        ct = math.cos(theta)
        st = math.sin(theta)
        tt = st / ct
        m = self._aug
        qs_rc = q * sf + r * cf
        qc_rs = q * cf - r * sf
        # kinematics rows 0..2: d/d(phi, theta) and d/d(p, q, r)
        m[0, 0] = qc_rs * tt
        m[0, 1] = qs_rc / (ct * ct)
        m[0, 3], m[0, 4], m[0, 5] = 1.0, sf * tt, cf * tt
        m[1, 0] = -qs_rc
        m[1, 3], m[1, 4], m[1, 5] = 0.0, cf, -sf
        m[2, 0] = qc_rs / ct
        m[2, 1] = qs_rc * st / (ct * ct)
        m[2, 3], m[2, 4], m[2, 5] = 0.0, sf / ct, cf / ct
        # rate rows 3..5
        m[3, 4] = self.ax * r + self.jx * omega_rotor
        m[3, 5] = self.ax * q
        m[4, 3] = self.ay * r - self.jy * omega_rotor
        m[4, 5] = self.ay * p
        m[5, 3] = self.az * q
        m[5, 4] = self.az * p
        # affine terms f(x0) - J x0
        m[0, -1] = -(m[0, 0] * phi + m[0, 1] * theta)
        m[1, -1] = -(m[1, 0] * phi)
        m[2, -1] = -(m[2, 0] * phi + m[2, 1] * theta)
        m[3, -1] = -self.ax * q * r
        m[4, -1] = -self.ay * p * r
        m[5, -1] = -self.az * p * q
        nx = self.nx
        if _k.AVAILABLE:
            e = _k.zoh_top(m, nx, self.dt, 6, 0, np.empty((nx, m.shape[0])))
        else:
            e = _zoh_series(m, self.dt)
        return e[:nx, :nx], e[:nx, nx:nx + NU], e[:nx, -1]

    def rotor_bounds(self, u1_n: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of M_inv[:, 1:] (U2, U3, U4) so that w_min <= Omega_i^2 <= w_max at thrust U1."""
        base = self.mixer.M_inv[:, 0] * u1_n
        return self.w_min - base, self.w_max - base

    def step(self, euler_rad: np.ndarray, body_rates_rad_s: np.ndarray, ref_euler_rad: np.ndarray,
             u1_n: float, omega_rotor_sum: float = 0.0) -> AttitudeCommand:
        """One inner step.

        Args:
            euler_rad: measured (phi, theta, psi).
            body_rates_rad_s: measured body rates (p, q, r).
            ref_euler_rad: (phi_r, theta_r, psi_r), held over the horizon.
            u1_n: the collective thrust this step will fly with (for the rotor limits).
            omega_rotor_sum: Omega_1 - Omega_2 + Omega_3 - Omega_4 (rad/s) of the last command.
        """
        mpc = self.mpc
        e = euler_rad if type(euler_rad) is np.ndarray else np.asarray(euler_rad, float)
        w = body_rates_rad_s if type(body_rates_rad_s) is np.ndarray else np.asarray(body_rates_rad_s, float)
        rf = ref_euler_rad if type(ref_euler_rad) is np.ndarray else np.asarray(ref_euler_rad, float)
        # state, held reference (yaw unwrapped next to psi), rotor bounds at this thrust, the
        # relinearization test and the rotor-bound check of u(k-1): one compiled call
        flags = _k.attitude_step_data(
            e, w, rf, float(u1_n), self.jx * float(omega_rotor_sum), self.u_prev, self.torque_est,
            self._lin_arr, self.relin_tol, self._m_thrust_a, self._m_torque_a, self.w_min, self.w_max,
            self.mixer.u1_max, self._point, mpc.w_x, mpc.w_r, mpc.w_lo, mpc.w_hi)
        if flags & 1:
            A, B, c = self.discrete_model(e, w, omega_rotor_sum)
            mpc.set_model(A, B, self._C)
            self._c = c
            self._lin_arr[:] = self._point
            self.relinearizations += 1
        mpc.w_c[:] = self._c
        if flags & 2:
            mpc.w_u[:] = mpc.clamp(self.u_prev, self.u_prev, mpc.w_lo.copy(), mpc.w_hi.copy(),
                                   safe_u=np.zeros(NU))
        else:
            mpc.w_u[:] = self.u_prev
        res = mpc.solve_prepared(safe_u=_ZERO3)
        self.u_prev = res.u.copy()
        # open-loop actuator state: the torque reached at the end of this period
        g = self._lag_decay
        te = self.torque_est.tolist()
        ul = res.u.tolist()
        self.torque_est = np.array([g * te[0] + (1.0 - g) * ul[0], g * te[1] + (1.0 - g) * ul[1],
                                    g * te[2] + (1.0 - g) * ul[2]])
        return AttitudeCommand(torques_nm=res.u.copy(), result=res)

    def _poly_violated(self, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
        f = self.mixer.M_inv[:, 1:] @ u
        return bool((f < lo).any() or (f > hi).any())
