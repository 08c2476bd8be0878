"""Compiled (numba) kernels of the MPC steps: the small fixed-size algebra around the OSQP calls.

A step of either MPC is a few tens of tiny-vector operations (3..12 elements) around one OSQP
solve; in numpy each costs a microsecond of call overhead, in plain Python floats about as much
per element. These kernels do them in one compiled call each:

- :func:`step_data`: (q, l, u) = k0 + K w with the finiteness check of w (mpc_core);
- :func:`finish_plan`: rate box, cumulative sum, input box and the polytope check of an OSQP
  answer (mpc_core);
- :func:`attitude_step_data`: the attitude MPC's step data (state, held reference with the
  wrapped yaw, per-rotor bounds at the thrust, the polytope check of u(k-1), the
  relinearization test);
- :func:`position_step_data`: the same for the outer MPC with the attitude-lag model;
- :func:`zoh_top`, :func:`condense`: the model rebuild (zero-order hold by a Taylor series of the
  augmented matrix; Psi, Upsilon, Theta, Xi of Eq. 11).

Arithmetic is the same as the numpy/float code it replaces (no ``fastmath``); sums may associate
differently (last-bit differences). Compiled with ``cache=True`` (``__pycache__`` next to this
file), at construction of the controllers (:func:`warm_up`), never mid-flight. Without numba
(or with ``AUTOPILOT_NO_NUMBA=1``) the same functions run as plain Python (slowly, same results).

Pure math: no I/O, no clock in the kernels.
"""

from __future__ import annotations

import math
import os

import numpy as np

from autopilot.jit import jit, numba_enabled, warm_up_once

AVAILABLE = numba_enabled("AUTOPILOT_NO_NUMBA")

_TWO_PI = 2.0 * math.pi


_jit = jit(AVAILABLE)


@_jit
def step_data(K, k0, w, out):
    """out = k0 + K w; False (out untouched) when w is not finite."""
    s = 0.0
    for c in range(w.shape[0]):
        s += w[c] * w[c]
    if not math.isfinite(s):
        return False
    nr, nc = K.shape
    for r in range(nr):
        acc = 0.0
        for c in range(nc):
            acc += K[r, c] * w[c]
        out[r] = k0[r] + acc
    return True


@_jit
def finish_plan(z, u_prev, du_min, du_max, u_min, u_max, poly_t, lo, hi, tol, plan):
    """Plan (hu, nu) from OSQP's z: increments clipped to the rate box, summed onto u(k-1),
    clipped to the input box. False when z is not finite or the plan is clearly outside the
    polytope lo <= F u <= hi (tolerance ``tol`` of each range; F' = poly_t, nf = lo.size)."""
    hu, nu = plan.shape
    s = 0.0
    for k in range(z.shape[0]):
        s += z[k]
    if not math.isfinite(s):
        return False
    for i in range(nu):
        acc = u_prev[i]
        for j in range(hu):
            d = z[j * nu + i]
            if d < du_min[i]:
                d = du_min[i]
            elif d > du_max[i]:
                d = du_max[i]
            acc += d
            v = acc
            if v < u_min[i]:
                v = u_min[i]
            elif v > u_max[i]:
                v = u_max[i]
            plan[j, i] = v
    for k in range(lo.shape[0]):
        ft = tol * abs(hi[k] - lo[k]) + 1e-9
        lim_lo = lo[k] - ft
        lim_hi = hi[k] + ft
        for j in range(hu):
            f = 0.0
            for i in range(nu):
                f += plan[j, i] * poly_t[i, k]
            if f < lim_lo or f > lim_hi:
                return False
    return True


@_jit
def attitude_step_data(euler, rates, ref, u1, jw0, u_prev, torque_est, lin_point, relin_tol,
                       m_thrust, m_torque, w_min, w_max, u1_max, point, wx, wr, wlo, whi):
    """Step data of the attitude MPC (see :meth:`AttitudeMpc.step`).

    Writes the state (phi, theta, psi, p, q, r[, lagged torques]) to ``wx``, the held reference
    (phi_r, theta_r, psi_r unwrapped next to psi) to ``wr``, the rotor bounds at thrust ``u1`` to
    ``wlo``/``whi`` and the linearization point to ``point``. Returns 1 (relinearize: no point
    yet, lin_point[0] is NaN, or it moved by more than relin_tol) + 2 (u(k-1) violates the rotor
    bounds).
    """
    phi, theta, psi = euler[0], euler[1], euler[2]
    p, q, r = rates[0], rates[1], rates[2]
    point[0] = phi
    point[1] = theta
    point[2] = p
    point[3] = q
    point[4] = r
    point[5] = jw0
    flags = 0
    if math.isnan(lin_point[0]):
        flags = 1
    else:
        m = 0.0
        for k in range(6):
            d = abs(point[k] - lin_point[k])
            if d > m:
                m = d
        if m > relin_tol:
            flags = 1
    wx[0] = phi
    wx[1] = theta
    wx[2] = psi
    wx[3] = p
    wx[4] = q
    wx[5] = r
    for k in range(wx.shape[0] - 6):
        wx[6 + k] = torque_est[k]
    wr[0] = ref[0]
    wr[1] = ref[1]
    a = np.fmod(ref[2] - psi + math.pi, _TWO_PI)  # autopilot.frames.wrap_pi (C fmod)
    if a <= 0.0:
        a += _TWO_PI
    wr[2] = psi + (a - math.pi)
    if u1 < 0.0:
        u1 = 0.0
    elif u1 > u1_max:
        u1 = u1_max
    nf = m_thrust.shape[0]
    lo_max = -1e300
    hi_min = 1e300
    for k in range(nf):
        wlo[k] = w_min - m_thrust[k] * u1
        whi[k] = w_max - m_thrust[k] * u1
        lo_max = max(lo_max, wlo[k])
        hi_min = min(hi_min, whi[k])
    if lo_max > 0.0 or hi_min < 0.0:
        # the thrust itself is outside the rotor box (w_min too high): zero torques only
        for k in range(nf):
            wlo[k] = min(wlo[k], 0.0)
            whi[k] = max(whi[k], 0.0)
    for k in range(nf):
        f = m_torque[k, 0] * u_prev[0] + m_torque[k, 1] * u_prev[1] + m_torque[k, 2] * u_prev[2]
        if f < wlo[k] or f > whi[k]:
            flags |= 2
            break
    return flags


@_jit
def zoh_top(m, nx, dt, order, squarings, out):
    """Rows 0..nx-1 of exp(m dt) for an augmented matrix m whose rows nx.. are zero
    ([[Ac, Bc, ...], [0, 0, ...]]): Taylor series of order ``order`` of exp(m dt / 2^s), squared
    s = ``squarings`` times. out: (nx, n). Only the top block row is ever formed."""
    n = m.shape[0]
    h = dt / (2.0 ** squarings)
    term = np.empty((nx, n))
    nxt = np.empty((nx, n))
    for i in range(nx):
        for j in range(n):
            v = m[i, j] * h
            term[i, j] = v
            out[i, j] = v
        out[i, i] += 1.0
    for k in range(2, order + 1):
        for i in range(nx):
            for j in range(n):
                acc = 0.0
                for l in range(nx):
                    acc += term[i, l] * m[l, j]
                nxt[i, j] = acc * h / k
        for i in range(nx):
            for j in range(n):
                term[i, j] = nxt[i, j]
                out[i, j] += nxt[i, j]
    for _ in range(squarings):
        # [[E1, E2], [0, I]]^2 = [[E1 E1, E1 E2 + E2], [0, I]]
        for i in range(nx):
            for j in range(n):
                acc = 0.0
                for l in range(nx):
                    acc += out[i, l] * out[l, j]
                if j >= nx:
                    acc += out[i, j]
                nxt[i, j] = acc
        for i in range(nx):
            for j in range(n):
                out[i, j] = nxt[i, j]
    return out


@_jit
def condense(A, B, C, hp, hu, psi, ups, theta, xi):
    """Psi, Upsilon (= T_i stacked), Theta, Xi of prediction.prediction_matrices, in place."""
    ny, nx = C.shape
    nu = B.shape[1]
    cap = np.empty((ny, nx))  # C A^i
    acc = np.zeros((ny, nx))  # sum_{m<i} C A^m
    for r in range(ny):
        for c in range(nx):
            cap[r, c] = C[r, c]
    nxt = np.empty((ny, nx))
    for i in range(hp):
        row0 = i * ny
        for r in range(ny):
            for c in range(nx):
                acc[r, c] += cap[r, c]
                xi[row0 + r, c] = acc[r, c]
        for r in range(ny):
            for c in range(nx):
                v = 0.0
                for l in range(nx):
                    v += cap[r, l] * A[l, c]
                nxt[r, c] = v
        for r in range(ny):
            for c in range(nx):
                cap[r, c] = nxt[r, c]
                psi[row0 + r, c] = nxt[r, c]
        for r in range(ny):
            for c in range(nu):
                v = 0.0
                for l in range(nx):
                    v += acc[r, l] * B[l, c]
                ups[row0 + r, c] = v
    # Theta block (i, j) = T_{i+1-j} for prediction step i+1 > j, else 0
    for i in range(hp):
        for j in range(hu):
            for r in range(ny):
                for c in range(nu):
                    if i + 1 > j:
                        theta[i * ny + r, j * nu + c] = ups[(i - j) * ny + r, c]
                    else:
                        theta[i * ny + r, j * nu + c] = 0.0


@_jit
def qp_model(H, G, R, phi, theta, r_diag, p_flat, soft_rows, rows_soft_hi, rows_soft_lo,
             a_theta_pos, a_theta_src, m0, r0, neg_ref, K, px, ax):
    """The model-dependent QP data of mpc_core.CondensedMpc.set_condensed.

    In: H = Qt' Theta (ndu, ndu; R is added to its diagonal here), G = Qt' [Psi Upsilon Xi],
    R = Qt' S (or Qt'), phi = [Psi Upsilon Xi], theta. Out: sigma (returned); px[:p_flat.size] =
    2 sigma H at p_flat; K rows 0..ndu-1: 2 sigma G at columns m0.., -2 sigma R (neg_ref) at
    r0..; soft rows of K: -phi at the constrained rows; ax at a_theta_pos from Theta's soft rows.
    """
    ndu = H.shape[0]
    dmax = 0.0
    for i in range(ndu):
        H[i, i] += r_diag[i]
        if H[i, i] > dmax:
            dmax = H[i, i]
    sigma = 1.0 / max(2.0 * dmax, 1e-300)
    ks = 2.0 * sigma
    for k in range(p_flat.shape[0]):
        f = p_flat[k]
        px[k] = H[f // ndu, f % ndu] * ks
    nm = G.shape[1]
    for i in range(ndu):
        for c in range(nm):
            K[i, m0 + c] = G[i, c] * ks
    sr = -ks if neg_ref else ks
    for i in range(ndu):
        for c in range(R.shape[1]):
            K[i, r0 + c] = R[i, c] * sr
    for k in range(soft_rows.shape[0]):
        src = soft_rows[k]
        for c in range(nm):
            v = -phi[src, c]
            K[rows_soft_hi[k], m0 + c] = v
            K[rows_soft_lo[k], m0 + c] = v
    nd = theta.shape[1]
    for k in range(a_theta_pos.shape[0]):
        f = a_theta_src[k]
        ax[a_theta_pos[k]] = theta[soft_rows[f // nd], f % nd]
    return sigma


@_jit
def position_step_data(pos, vel, att, use_att, psi, u_prev, u1_scale, lin_point, relin_tol,
                       c0, gd, d, use_d, point, wx, wu, wc):
    """Step data of the outer MPC with the attitude-lag model (see PositionMpc._step_lag).

    Writes x = (x, vx, y, vy, z, vz, phi, theta) to ``wx`` (phi, theta measured, or u(k-1)'s
    references without ``use_att``), u(k-1) to ``wu``, the affine term c0 + Gd d (c0 without
    ``use_d``) to ``wc`` and the linearization point (U1 / m g, phi, theta, psi) to ``point``.
    Returns True when the model must be rebuilt (no point yet: lin_point[0] NaN, or it moved by
    more than relin_tol); ``wc`` must then be written again with the new model's c0 and Gd.
    """
    if use_att:
        phi = att[0]
        theta = att[1]
    else:
        phi = u_prev[1]
        theta = u_prev[2]
    point[0] = u_prev[0] / u1_scale
    point[1] = phi
    point[2] = theta
    point[3] = psi
    relin = math.isnan(lin_point[0])
    if not relin:
        m = 0.0
        for k in range(4):
            e = abs(point[k] - lin_point[k])
            if e > m:
                m = e
        relin = m > relin_tol
    for k in range(3):
        wx[2 * k] = pos[k]
        wx[2 * k + 1] = vel[k]
        wu[k] = u_prev[k]
    wx[6] = phi
    wx[7] = theta
    for i in range(wc.shape[0]):
        v = 0.0
        if use_d:
            for k in range(d.shape[0]):
                v += gd[i, k] * d[k]
        wc[i] = v + c0[i]
    return relin


@warm_up_once(AVAILABLE)
def warm_up() -> None:
    """Compile (first run on this machine) or load the cached kernels now, not mid-flight."""
    K = np.zeros((2, 3))
    out = np.zeros(2)
    step_data(K, np.zeros(2), np.zeros(3), out)
    e = np.zeros(0)
    finish_plan(np.zeros(2), np.zeros(1), -np.ones(1), np.ones(1), -np.ones(1), np.ones(1),
                np.zeros((1, 0)), e, e, 1e-3, np.zeros((2, 1)))
    finish_plan(np.zeros(2), np.zeros(1), -np.ones(1), np.ones(1), -np.ones(1), np.ones(1),
                np.zeros((1, 1)), np.zeros(1), np.ones(1), 1e-3, np.zeros((2, 1)))
    z3 = np.zeros(3)
    attitude_step_data(z3, z3, z3, 1.0, 0.0, z3, z3, np.full(6, np.nan), 0.05, np.zeros(4),
                       np.zeros((4, 3)), 0.0, 1.0, 10.0, np.zeros(6), np.zeros(9), z3,
                       np.zeros(4), np.zeros(4))
    zoh_top(np.zeros((4, 4)), 2, 0.1, 6, 1, np.zeros((2, 4)))
    z8 = np.zeros(8)
    position_step_data(z3, z3, np.zeros(2), True, 0.0, np.ones(3), 1.0, np.full(4, np.nan), 0.02,
                       z8, np.zeros((8, 3)), z3, True, np.zeros(4), z8, z3, z8)
    ii = np.zeros(1, dtype=np.int64)
    for soft in (np.zeros(0, dtype=np.int64), ii):
        qp_model(np.eye(1), np.zeros((1, 2)), np.zeros((1, 1)), np.zeros((1, 2)), np.zeros((1, 1)),
                 np.zeros(1), ii, soft, soft, soft, soft, soft, 0, 2, True, np.zeros((1, 3)),
                 np.zeros(1), np.zeros(1))
    condense(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), 3, 2, np.zeros((3, 2)), np.zeros((3, 1)),
             np.zeros((3, 2)), np.zeros((3, 2)))
