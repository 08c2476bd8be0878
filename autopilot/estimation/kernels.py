"""Compiled (numba) kernels of the EKF's fixed-size hot path (pure math, no I/O).

:func:`predict_step` is :meth:`ErrorStateEkf._predict_step` in one call: the strapdown
mechanization of the nominal state (:func:`autopilot.estimation.jacobians.propagate_step`, in
place on p, v, q), the transition matrix blocks of
:func:`autopilot.estimation.jacobians.transition_matrix` (into the filter's ``kf.F`` buffer,
identity outside the blocks) and filterpy's ``predict()`` equations x = F x, P = F P F^T + Q in
place on ``kf.x`` / ``kf.P`` (the products skip the entries of F that are structurally zero:
rows 9..18 of F are the identity, columns 15..18 of rows 0..8 are zero), then the optional
touchdown noise and the symmetrisation ``P = (P + P^T) / 2``.

:func:`gate` and :func:`joseph_update_inject` are the measurement update: ``S = H P H^T + R``,
the NIS ``y^T S^-1 y`` (S inverted by Gauss-Jordan with partial pivoting, m <= 3; an exactly
singular S gives an infinite NIS, as ``LinAlgError`` did), then filterpy's
``ExtendedKalmanFilter.update`` equations (K = P H^T S^-1, x = x + K y, Joseph form
P = (I - K H) P (I - K H)^T + K R K^T; the products skip the columns of I - K H that are
structurally zero, i.e. outside H's non-zero columns and the diagonal), the error injection
into the nominal state (:func:`autopilot.estimation.jacobians.inject`) and the attitude reset
P_th <- G P_th G^T with G = I - [dth/2]x (:func:`~autopilot.estimation.jacobians.reset_covariance`),
symmetrisation and x = 0.

R(q), the quaternion step q (x) Exp(theta) and the SO(3) series coefficients are the compiled
scalar variants of :mod:`autopilot.frames` (:mod:`autopilot.frames_kernels`), the functions the
reference path calls uncompiled.

:func:`spd_check` is the Cholesky test of ``np.linalg.cholesky`` (True iff the factorisation of
the symmetric matrix succeeds with positive pivots) without building the factor's copy.

Everything is written in plain loops without ``fastmath``; the results equal the numpy/filterpy
path to rounding (summation order differs from BLAS), see ``tests/unit/test_ekf_kernels.py``.
Compiled with ``cache=True`` (``__pycache__`` next to this file): the first process on a machine
pays the JIT compile, later processes load the cached machine code. :func:`warm_up` is called
when an :class:`~autopilot.estimation.ekf.ErrorStateEkf` is built, never mid-flight. With
``AUTOPILOT_NO_NUMBA=1`` (or without numba) the filter runs its numpy/filterpy path instead.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot import frames_kernels as FK
from autopilot.jit import jit, numba_enabled, warm_up_once

AVAILABLE = numba_enabled("AUTOPILOT_NO_NUMBA")

N = 19


_jit = jit(AVAILABLE)


@_jit
def _symmetrize(P):
    """P = (P + P^T) / 2 in place (the diagonal as (P_ii + P_ii) / 2, bit for bit as before)."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            sym = (P[i, j] + P[j, i]) * 0.5
            P[i, j] = sym
            P[j, i] = sym
        P[i, i] = (P[i, i] + P[i, i]) * 0.5


@_jit
def predict_step(p, v, q, bg, ba, gyro, accel, dt, g, x, P, Q, F, FP, xt, vz_psd_dt):
    """One IMU step (see module docstring). ``vz_psd_dt`` > 0 adds to P[5, 5] (touchdown)."""
    w0 = gyro[0] - bg[0]
    w1 = gyro[1] - bg[1]
    w2 = gyro[2] - bg[2]
    f0 = accel[0] - ba[0]
    f1 = accel[1] - ba[1]
    f2 = accel[2] - ba[2]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    rot = FK.quat_to_rotation_s(qw, qx, qy, qz)
    a0, a1, a2 = FK.rotate_s(rot, f0, f1, f2)
    a2 -= g
    h = 0.5 * dt * dt
    p[0] += v[0] * dt + h * a0
    p[1] += v[1] * dt + h * a1
    p[2] += v[2] * dt + h * a2
    v[0] += a0 * dt
    v[1] += a1 * dt
    v[2] += a2 * dt
    # q <- q (x) Exp(w dt), normalised
    px, py, pz = w0 * dt, w1 * dt, w2 * dt
    q[0], q[1], q[2], q[3] = FK.quat_times_exp_s(qw, qx, qy, qz, px, py, pz)
    # transition matrix blocks (jacobians.transition_matrix / frames.so3_exp_and_right_jacobian)
    s, c, e = FK.so3_coefficients_s(px * px + py * py + pz * pz)
    K = np.empty((3, 3))
    K[0, 0], K[0, 1], K[0, 2] = 0.0, -pz, py
    K[1, 0], K[1, 1], K[1, 2] = pz, 0.0, -px
    K[2, 0], K[2, 1], K[2, 2] = -py, px, 0.0
    Sf = np.empty((3, 3))
    Sf[0, 0], Sf[0, 1], Sf[0, 2] = 0.0, -f2, f1
    Sf[1, 0], Sf[1, 1], Sf[1, 2] = f2, 0.0, -f0
    Sf[2, 0], Sf[2, 1], Sf[2, 2] = -f1, f0, 0.0
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = rot[0], rot[1], rot[2]
    R[1, 0], R[1, 1], R[1, 2] = rot[3], rot[4], rot[5]
    R[2, 0], R[2, 1], R[2, 2] = rot[6], rot[7], rot[8]
    for i in range(3):
        for j in range(3):
            k2 = K[i, 0] * K[0, j] + K[i, 1] * K[1, j] + K[i, 2] * K[2, j]
            rsf = R[i, 0] * Sf[0, j] + R[i, 1] * Sf[1, j] + R[i, 2] * Sf[2, j]
            eye = 1.0 if i == j else 0.0
            F[i, 3 + j] = eye * dt
            F[i, 6 + j] = rsf * (-h)
            F[i, 12 + j] = R[i, j] * (-h)
            F[3 + i, 6 + j] = rsf * (-dt)
            F[3 + i, 12 + j] = R[i, j] * (-dt)
            F[6 + j, 6 + i] = eye + s * K[i, j] + c * k2   # Exp(w dt)^T
            F[6 + i, 9 + j] = (eye - c * K[i, j] + e * k2) * (-dt)
    # x = F x (B u = 0)
    for i in range(N):
        xt[i] = x[i]
    for i in range(9):
        acc = 0.0
        for k in range(15):
            acc += F[i, k] * xt[k]
        x[i] = acc
    # FP = F P (rows >= 9 of F are e_i; columns >= 15 of rows < 9 are zero)
    for i in range(9):
        for j in range(N):
            FP[i, j] = 0.0
        for k in range(15):
            fik = F[i, k]
            if fik != 0.0:
                for j in range(N):
                    FP[i, j] += fik * P[k, j]
    for i in range(9, N):
        for j in range(N):
            FP[i, j] = P[i, j]
    # P = FP F^T + Q
    for i in range(N):
        for j in range(9):
            acc = 0.0
            for k in range(15):
                acc += FP[i, k] * F[j, k]
            P[i, j] = acc + Q[i, j]
        for j in range(9, N):
            P[i, j] = FP[i, j] + Q[i, j]
    if vz_psd_dt > 0.0:
        P[5, 5] += vz_psd_dt
    _symmetrize(P)


@_jit
def _invert_small(S, SI):
    """SI = S^-1 (m x m, Gauss-Jordan with partial pivoting); False if exactly singular."""
    m = S.shape[0]
    A = np.empty((m, 2 * m))
    for i in range(m):
        for j in range(m):
            A[i, j] = S[i, j]
            A[i, m + j] = 1.0 if i == j else 0.0
    for col in range(m):
        piv = col
        best = abs(A[col, col])
        for r in range(col + 1, m):
            if abs(A[r, col]) > best:
                best = abs(A[r, col])
                piv = r
        if best == 0.0:
            return False
        if piv != col:
            for j in range(2 * m):
                tmp = A[col, j]
                A[col, j] = A[piv, j]
                A[piv, j] = tmp
        d = A[col, col]
        for j in range(2 * m):
            A[col, j] /= d
        for r in range(m):
            if r != col:
                fac = A[r, col]
                if fac != 0.0:
                    for j in range(2 * m):
                        A[r, j] -= fac * A[col, j]
    for i in range(m):
        for j in range(m):
            SI[i, j] = A[i, m + j]
    return True


@_jit
def gate(P, H, R, y, PHT, S, SI):
    """PHT = P H^T, S = H PHT + R, SI = S^-1; returns the NIS y^T S^-1 y (inf if singular)."""
    m = H.shape[0]
    for i in range(N):
        for r in range(m):
            acc = 0.0
            for k in range(N):
                hrk = H[r, k]
                if hrk != 0.0:
                    acc += P[i, k] * hrk
            PHT[i, r] = acc
    for r in range(m):
        for c in range(m):
            acc = 0.0
            for k in range(N):
                hrk = H[r, k]
                if hrk != 0.0:
                    acc += hrk * PHT[k, c]
            S[r, c] = acc + R[r, c]
    if not _invert_small(S, SI):
        return math.inf
    nis = 0.0
    for r in range(m):
        acc = 0.0
        for c in range(m):
            acc += SI[r, c] * y[c]
        nis += y[r] * acc
    return nis


@_jit
def joseph_update_inject(P, x, H, R, y, PHT, SI, p, v, q, bg, ba, d, K, IKH, T, dx):
    """filterpy's update with PHT / SI from :func:`gate`, then the injection (see module
    docstring). p, v, q, bg, ba, d are updated in place; returns the baro-bias increment."""
    m = H.shape[0]
    # K = PHT SI
    for i in range(N):
        for c in range(m):
            acc = 0.0
            for r in range(m):
                acc += PHT[i, r] * SI[r, c]
            K[i, c] = acc
    # x = x + K y
    for i in range(N):
        acc = 0.0
        for r in range(m):
            acc += K[i, r] * y[r]
        x[i] = x[i] + acc
    # IKH = I - K H; columns outside H's support are e_i
    nzc = np.zeros(N, dtype=np.bool_)
    for r in range(m):
        for k in range(N):
            if H[r, k] != 0.0:
                nzc[k] = True
    for i in range(N):
        for k in range(N):
            acc = 0.0
            if nzc[k]:
                for r in range(m):
                    acc += K[i, r] * H[r, k]
            IKH[i, k] = (1.0 if i == k else 0.0) - acc
    # T = IKH P
    for i in range(N):
        for j in range(N):
            T[i, j] = 0.0
        for k in range(N):
            if nzc[k] or k == i:
                a = IKH[i, k]
                if a != 0.0:
                    for j in range(N):
                        T[i, j] += a * P[k, j]
    # P = T IKH^T + K R K^T
    for i in range(N):
        for j in range(N):
            acc = 0.0
            for k in range(N):
                if nzc[k] or k == j:
                    acc += T[i, k] * IKH[j, k]
            krk = 0.0
            for r in range(m):
                kr = 0.0
                for c in range(m):
                    kr += K[i, c] * R[c, r]
                krk += kr * K[j, r]
            P[i, j] = acc + krk
    # injection into the nominal state
    for i in range(N):
        dx[i] = x[i]
    for i in range(3):
        p[i] += dx[i]
        v[i] += dx[3 + i]
        bg[i] += dx[9 + i]
        ba[i] += dx[12 + i]
        d[i] += dx[15 + i]
    tx, ty, tz = dx[6], dx[7], dx[8]
    q[0], q[1], q[2], q[3] = FK.quat_times_exp_s(q[0], q[1], q[2], q[3], tx, ty, tz)
    # attitude reset G = I - [dth/2]x: P[6:9, :] = G P[6:9, :]; P[:, 6:9] = P[:, 6:9] G^T
    G = np.empty((3, 3))
    G[0, 0], G[0, 1], G[0, 2] = 1.0, 0.5 * tz, -0.5 * ty
    G[1, 0], G[1, 1], G[1, 2] = -0.5 * tz, 1.0, 0.5 * tx
    G[2, 0], G[2, 1], G[2, 2] = 0.5 * ty, -0.5 * tx, 1.0
    for j in range(N):
        c0, c1, c2 = P[6, j], P[7, j], P[8, j]
        for i in range(3):
            T[i, j] = G[i, 0] * c0 + G[i, 1] * c1 + G[i, 2] * c2
    for j in range(N):
        P[6, j], P[7, j], P[8, j] = T[0, j], T[1, j], T[2, j]
    for i in range(N):
        c0, c1, c2 = P[i, 6], P[i, 7], P[i, 8]
        for j in range(3):
            T[0, j] = c0 * G[j, 0] + c1 * G[j, 1] + c2 * G[j, 2]
        P[i, 6], P[i, 7], P[i, 8] = T[0, 0], T[0, 1], T[0, 2]
    _symmetrize(P)
    for i in range(N):
        x[i] = 0.0
    return dx[18]


@_jit
def spd_check(P, L):
    """True iff the Cholesky factorisation of P (lower triangle read) succeeds; L is scratch."""
    n = P.shape[0]
    for j in range(n):
        acc = P[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not (acc > 0.0):  # also NaN
            return False
        ljj = math.sqrt(acc)
        L[j, j] = ljj
        for i in range(j + 1, n):
            acc = P[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / ljj
    return True


@warm_up_once(AVAILABLE)
def warm_up() -> None:
    """Compile (first run on this machine) or load the cached kernels now; returns seconds."""
    z3 = np.zeros(3)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    P = np.eye(N)
    F = np.eye(N)
    W = np.empty((N, N))
    x = np.zeros(N)
    predict_step(z3.copy(), z3.copy(), q.copy(), z3, z3, z3, np.array([0.0, 0.0, 9.81]), 0.004, 9.81,
                 x, P, np.zeros((N, N)), F, W, np.empty(N), 0.0)
    for m in (1, 3):
        H = np.zeros((m, N))
        H[0, 0] = 1.0
        R = np.eye(m)
        y = np.zeros(m)
        PHT, S, SI = np.empty((N, m)), np.empty((m, m)), np.empty((m, m))
        gate(P, H, R, y, PHT, S, SI)
        joseph_update_inject(P, x, H, R, y, PHT, SI, z3.copy(), z3.copy(), q.copy(), z3.copy(), z3.copy(),
                             z3.copy(), np.empty((N, m)), np.empty((N, N)), W, np.empty(N))
    spd_check(P, np.empty((N, N)))
    matrix_sum(P)


@_jit
def matrix_sum(P):
    """Sum of all entries (finite iff every entry is finite, barring overflow; as np.sum)."""
    acc = 0.0
    for i in range(P.shape[0]):
        for j in range(P.shape[1]):
            acc += P[i, j]
    return acc
