"""Outer translational MPC: paper Eq. 2 by successive linearization, discretized at the outer period.

State x = (x, x_dot, y, y_dot, z, z_dot) (world ENU), inputs u = (U1, phi_r, theta_r), outputs
(x, y, z) (plus the velocities with the attitude-lag model, see below). psi_r comes from the reference; the model uses the measured psi. The attitude
references are treated as the attitude (the inner loop is much faster).

Every outer step linearizes the acceleration a(u) of Eq. 2 around the last inputs u0 = u(k-1)
and the measured psi::

    a(u) ~ a(u0) + Ja (u - u0) + d,        d = estimated disturbance acceleration (world)

where d enters only when ``controller.disturbance_compensation`` is true (false: the paper's
controller exactly). With compensation the model's thrust is also scaled by the estimated thrust
gain (``NavState.thrust_gain``, ``autopilot.estimation.thrust_gain``): Eq. 2 is evaluated with
the mass m / gain, so the model's gain from U1 and from the attitude references to the
acceleration is the vehicle's, not Table 1's (across the +-40 % envelope it differs by up to 2.3x). With the double integrator the zero-order-hold discretization is exact:
A is constant, B = [dt^2/2; dt] (x) Ja, c = [dt^2/2; dt] (x) (a(u0) - Ja u0 + d - g e3 ...).
Because A is constant, Psi and Xi are precomputed and only Theta and Upsilon (linear in B) are
rebuilt each step.

Attitude lag (beyond the paper, ``controller.outer.attitude_time_constant_s`` > 0): the outer
model gets the attitude (phi, theta) as two more states that follow the references with a
first-order lag, phi_dot = (phi_r - phi) / T, which is what the inner loop (plus the motor lag)
delivers. The accelerations are then linearized around the measured attitude and the last U1, A
changes with the linearization point and the generic condensing of ``mpc_core`` is used. The
model is rebuilt when (U1 / m g, phi, theta, psi) moved by more than
``controller.outer.relinearize_tolerance`` since the last rebuild (0: every step); d enters the
affine term every step. With this model the outputs also include the velocities, weighted by
``controller.outer.velocity_weight`` against the preview's velocity (central differences of
r(k+i)); this damps the initial 1 m transient of the paper start (settling to 2 cm in ~1.9 s
instead of ~4.4 s, peak tilt 0.52 instead of 0.76 rad). T = 0 gives the paper's outer model (attitude references act
instantly, relinearized every step).

Limits: U1 in [thrust_min, vehicle.max_total_thrust_n], |phi_r|, |theta_r| <= pi/4 (Eq. 18 as
corrected), |Delta U1| and |Delta phi_r|, |Delta theta_r| <= du_max per step (the attitude
reference rate limit; large steps tumbled the vehicle in the prototype).

Pure math: no I/O, no clock.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.configuration.schema import ControllerConfig, VehicleParams
from autopilot.control import kernels as _k
from autopilot.control.mpc_core import CondensedMpc, MpcResult
from autopilot.control.prediction import prediction_matrices

NX, NU, NY = 6, 3, 3
_ZERO2, _ZERO3, _ZERO8, _ZERO83 = np.zeros(2), np.zeros(3), np.zeros(8), np.zeros((8, 3))


def _f64(v) -> np.ndarray:
    """v as a float64 array (no copy when it already is one)."""
    return v if type(v) is np.ndarray and v.dtype == np.float64 else np.asarray(v, float)
_C = np.zeros((NY, NX))
_C[0, 0] = _C[1, 2] = _C[2, 4] = 1.0


def accel_and_jacobian(u: np.ndarray, psi: float, mass_kg: float, g: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2 accelerations a(U1, phi, theta; psi) (3,) and their Jacobian (3, 3) w.r.t. u."""
    u1, phi, theta = float(u[0]), float(u[1]), float(u[2])
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    k = u1 / mass_kg
    ex = sp * sf + cp * st * cf
    ey = -cp * sf + sp * st * cf
    ez = ct * cf
    a = np.array([ex * k, ey * k, ez * k - g])
    jac = np.array([
        [ex / mass_kg, (sp * cf - cp * st * sf) * k, cp * ct * cf * k],
        [ey / mass_kg, (-cp * cf - sp * st * sf) * k, sp * ct * cf * k],
        [ez / mass_kg, -ct * sf * k, -st * cf * k],
    ])
    return a, jac


class PositionMpc:
    def __init__(self, vehicle: VehicleParams, controller: ControllerConfig) -> None:
        cfg = controller.outer
        self.dt = 1.0 / controller.outer_rate_hz
        self.mass = vehicle.mass_kg
        self.g = vehicle.gravity_m_s2
        self.hp, self.hu = cfg.prediction_horizon, cfg.control_horizon
        self.compensate = controller.disturbance_compensation
        lim = cfg.angle_limit_rad
        self.u_min = np.array([cfg.thrust_min_n, -lim, -lim])
        self.u_max = np.array([vehicle.max_total_thrust_n, lim, lim])
        du = np.array([cfg.du_max_thrust_n, cfg.du_max_angle_rad, cfg.du_max_angle_rad])
        self.att_tau = cfg.attitude_time_constant_s
        self.nx = nx = 8 if self.att_tau > 0.0 else NX
        # With the attitude-lag model the outputs are (x, y, z, vx, vy, vz): the velocity rows
        # (weight ``velocity_weight``, reference from the preview) damp large transients; a zero
        # weight gives the paper's cost on positions only.
        self.ny = ny = 6 if nx == 8 else NY
        q = np.array(cfg.position_weight) if ny == NY else np.r_[cfg.position_weight, cfg.velocity_weight]
        # Lag model: the velocity references are np.gradient(r, dt, axis=0) of the position preview,
        # a constant linear map; with the positions it maps r (hp*3,) to the (hp*6,) output
        # reference, folded into the QP's step map (mpc_core reference_map).
        hp = self.hp
        if hp > 1:
            dmat = np.gradient(np.eye(hp), self.dt, axis=0)
        else:
            dmat = np.zeros((1, 1))
        ref_map = np.zeros((hp, 6, hp, 3))
        for i in range(hp):
            ref_map[i, :3, i, :] = np.eye(3)
            for j in range(hp):
                if dmat[i, j] != 0.0:
                    ref_map[i, 3:, j, :] = dmat[i, j] * np.eye(3)
        self._ref_map = ref_map.reshape(hp * 6, hp * 3)
        self.mpc = CondensedMpc(
            nx, NU, ny, self.hp, self.hu, q, np.array(cfg.du_weight),
            self.u_min, self.u_max, -du, du,
            osqp_settings=controller.solver.osqp_settings(),
            reference_map=self._ref_map if nx == 8 else None,
        )
        dt = self.dt
        A = np.eye(NX)
        for k in (0, 2, 4):
            A[k, k + 1] = dt
        self.A = A
        # B = G Ja with G (6, 3) mapping accelerations to the discrete state increment.
        G = np.zeros((NX, 3))
        for i, k in enumerate((0, 2, 4)):
            G[k, i] = 0.5 * dt * dt
            G[k + 1, i] = dt
        self.G = G
        psi, _, _, xi = prediction_matrices(A, np.zeros((NX, NU)), _C, self.hp, self.hu)
        self._psi, self._xi = psi, xi
        self._xig = xi @ G  # (hp*ny, 3): maps an acceleration held over the horizon
        hp, hu = self.hp, self.hu
        # Theta block (i, j) = T_{i-j}: gather index into T (hp, ny, nu) stacked
        self._C8 = np.zeros((6, 8))
        self._C8[0, 0] = self._C8[1, 2] = self._C8[2, 4] = 1.0
        self._C8[3, 1] = self._C8[4, 3] = self._C8[5, 5] = 1.0
        # augmented [[Ac, Bc, Bd, cc], 0]: states 8, inputs 3, disturbance 3, affine 1
        self._aug = np.zeros((8 + NU + 3 + 1, 8 + NU + 3 + 1))
        for i, k in enumerate((0, 2, 4)):
            self._aug[k, k + 1] = 1.0
            self._aug[k + 1, 8 + NU + i] = 1.0
        if self.att_tau > 0.0:
            self._aug[6, 6] = self._aug[7, 7] = -1.0 / self.att_tau
            self._aug[6, 8 + 1] = self._aug[7, 8 + 2] = 1.0 / self.att_tau
        # Relinearize when (U1 / m g, phi, theta, psi) moved by more than this; 0: every step.
        self.relin_tol = cfg.relinearize_tolerance
        # Eq. 2's mass in the model: m / thrust gain (m without compensation: the paper's model)
        self.model_mass_kg = self.mass
        self._u1_scale = self.mass * self.g
        self._lin_point = None
        self._lin = None
        self._lin_arr = np.full(4, np.nan)  # (U1 / m g, phi, theta, psi) of the model (NaN: none)
        self._point = np.zeros(4)
        self.relinearizations = 0
        self.u_prev = np.array([self.mass * self.g, 0.0, 0.0])

    def set_thrust_gain(self, gain: float) -> None:
        """The estimated thrust gain (actual / nominal thrust per N) the model flies on from the
        next step; ignored (1.0) without disturbance compensation or when not finite and > 0."""
        g = float(gain)
        if not (self.compensate and math.isfinite(g) and g > 0.0):
            g = 1.0
        self.model_mass_kg = self.mass / g
        self._u1_scale = self.model_mass_kg * self.g  # U1 / m g of the linearization point: T/W

    def reset(self, u_prev: np.ndarray | None = None) -> None:
        """Forget the Delta-u memory; u(k-1) becomes ``u_prev`` or the hover of the model."""
        hover = self.model_mass_kg * self.g
        self.u_prev = np.array([hover, 0.0, 0.0]) if u_prev is None else np.asarray(u_prev, float).copy()
        self.mpc.reset()
        self._lin_point = None
        self._lin_arr[:] = np.nan

    def condense(self, jac: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Psi, Upsilon, Theta, Xi for B = G jac (A constant)."""
        hp, hu = self.hp, self.hu
        t = (self._xig @ jac)  # (hp*ny, nu): T_i = Xi_i G Ja
        t3 = t.reshape(hp, NY, NU)
        theta = np.zeros((hp, NY, hu, NU))
        for j in range(hu):
            theta[j:, :, j, :] = t3[: hp - j]
        return self._psi, t, theta.reshape(hp * NY, hu * NU), self._xi

    def step(self, pos_m: np.ndarray, vel_m_s: np.ndarray, psi_rad: float, ref_pos_m: np.ndarray,
             disturbance_accel_m_s2: np.ndarray | None = None,
             attitude_rad: np.ndarray | None = None, thrust_gain: float = 1.0) -> MpcResult:
        """One outer step. ``ref_pos_m`` is r(k+1..k+Hp), shape (Hp, 3); ``attitude_rad`` the
        measured (phi, theta) (used by the attitude-lag model only); ``thrust_gain`` the
        estimated thrust gain (used with disturbance compensation only, see
        :meth:`set_thrust_gain`)."""
        self.set_thrust_gain(thrust_gain)
        d = None
        if self.compensate and disturbance_accel_m_s2 is not None:
            d = np.asarray(disturbance_accel_m_s2, float)
        if self.nx == 8:
            return self._step_lag(pos_m, vel_m_s, psi_rad, ref_pos_m, d, attitude_rad)
        u0 = self.u_prev
        a0, jac = accel_and_jacobian(u0, psi_rad, self.model_mass_kg, self.g)
        acc_aff = a0 - jac @ u0
        if d is not None:
            acc_aff = acc_aff + d
        c = self.G @ acc_aff
        psi_m, ups, theta, xi = self.condense(jac)
        self.mpc.set_condensed(psi_m, ups, theta, xi)
        x = np.array([pos_m[0], vel_m_s[0], pos_m[1], vel_m_s[1], pos_m[2], vel_m_s[2]])
        res = self.mpc.solve(x, u0, ref_pos_m, c)
        self.u_prev = res.u.copy()
        return res

    def predicted_path(self, res: MpcResult) -> tuple[np.ndarray, np.ndarray]:
        """Predicted positions and velocities (hp, 3 each; world ENU, m and m/s) for steps
        k+1..k+hp of the step that returned ``res`` (valid until the next step): the model's
        own outputs (the velocity outputs with the attitude-lag model; without it the velocities
        are differences of the predicted positions)."""
        y = self.mpc.predict(res.plan)
        if y.shape[1] >= 6:
            return y[:, :3].copy(), y[:, 3:6].copy()
        pos = y[:, :3].copy()
        return pos, np.gradient(pos, self.dt, axis=0) if len(pos) > 1 else np.zeros_like(pos)

    def discrete_lag_model(self, u1_n: float, phi: float, theta: float, psi: float
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, c, Gd) of the 8-state model linearized at (U1, phi, theta) and discretized (ZOH).

        The disturbance acceleration d enters as c + Gd d (Gd: ZOH of d held over a step).
        """
        x0 = np.array([u1_n, phi, theta])
        a0, jac = accel_and_jacobian(x0, psi, self.model_mass_kg, self.g)
        m = self._aug
        for i, k in enumerate((1, 3, 5)):
            m[k, 6] = jac[i, 1]
            m[k, 7] = jac[i, 2]
            m[k, 8] = jac[i, 0]
            m[k, -1] = a0[i] - jac[i] @ x0
        # exp(m dt): 6th-order series of exp(m dt / 2), squared once
        if _k.AVAILABLE:
            e = _k.zoh_top(m, 8, self.dt, 6, 1, np.empty((8, m.shape[0])))
            return e[:8, :8], e[:8, 8:8 + NU], e[:8, -1], e[:8, 8 + NU:8 + NU + 3]
        md = m * (0.5 * self.dt)
        e = np.eye(m.shape[0]) + md
        term = md
        for k in range(2, 7):
            term = term @ md / k
            e = e + term
        e = e @ e
        return e[:8, :8], e[:8, 8:8 + NU], e[:8, -1], e[:8, 8 + NU:8 + NU + 3]

    def _step_lag(self, pos_m, vel_m_s, psi_rad, ref_pos_m, d, attitude_rad) -> MpcResult:
        u0 = self.u_prev
        mpc = self.mpc
        use_att = attitude_rad is not None
        use_d = d is not None
        att = _f64(attitude_rad) if use_att else _ZERO2
        dd = _f64(d) if use_d else _ZERO3
        c0, gd = self._lin if self._lin is not None else (_ZERO8, _ZERO83)
        # state, u(k-1), c + Gd d and the relinearization test: one compiled call
        if _k.position_step_data(_f64(pos_m), _f64(vel_m_s), att, use_att, float(psi_rad), u0,
                                 self._u1_scale, self._lin_arr, self.relin_tol, c0, gd, dd, use_d,
                                 self._point, mpc.w_x, mpc.w_u, mpc.w_c):
            pt = self._point
            A, B, c, gd = self.discrete_lag_model(float(u0[0]), float(pt[1]), float(pt[2]), float(pt[3]))
            mpc.set_model(A, B, self._C8)
            # contiguous copies: the compiled step takes C-contiguous arrays only (a strided
            # slice would be a new signature, i.e. a JIT compile in flight)
            self._lin = (np.ascontiguousarray(c), np.ascontiguousarray(gd))
            self._lin_arr[:] = pt
            self._lin_point = tuple(pt.tolist())
            self.relinearizations += 1
            wc = mpc.w_c
            if use_d:
                np.dot(gd, dd, out=wc)
                wc += c
            else:
                wc[:] = c
        mpc.w_r[:] = np.asarray(ref_pos_m, float).reshape(-1)  # velocities: the reference map
        res = mpc.solve_prepared()
        self.u_prev = res.u.copy()
        return res
