"""Error-state model of the EKF: nominal propagation, error-state Jacobians, measurement models.

Pure functions, no I/O. Frames: world ENU (z up), body FLU; quaternions (w, x, y, z) mapping
body -> world (``autopilot.frames``).

Nominal state (:class:`Nominal`)::

    p   world position (m)               v   world velocity (m/s)
    q   attitude quaternion body->world  bg  gyro bias (rad/s, body)
    ba  accel bias (m/s^2, body)         d   disturbance acceleration (m/s^2, world)
    bb  barometer bias (m)

Error state (19 elements, indices below): dp, dv, dtheta, dbg, dba, dd, dbb, with the attitude
error defined locally (right perturbation, body frame): R_true = R_hat Exp(dtheta). This keeps the
filter valid at any attitude (no Euler-angle singularity inside the filter).

Discrete IMU mechanization over one IMU period dt, with w = gyro - bg and f = accel - ba
(specific force, body)::

    a  = R f - g e3
    p' = p + v dt + a dt^2 / 2
    v' = v + a dt
    q' = q (x) Exp(w dt)
    bg, ba, d, bb: random walks (unchanged by the mean propagation)

Its exact error-state Jacobian (:func:`transition_matrix`) is tested against finite differences
of :func:`propagate` through :func:`inject` / :func:`difference`.

Disturbance: the IMU mechanization already contains the true acceleration, so the disturbance
does not enter the prediction (that would count it twice). It is observed through a
pseudo-measurement of the body specific force given the commanded collective thrust U1 (see
:func:`h_specific_force`): f_meas = e3 U1 / m_nom + R^T d + ba + noise, which is the definition
of ``NavState.disturbance_accel_m_s2`` rotated into the body frame plus the accelerometer bias.
The full Jacobian is given (and tested); the filter uses its d block only (see ``ekf``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from autopilot.frames import quat_multiply, quat_to_rotation, wrap_pi

# Error-state layout.
N_ERR = 19
IP = slice(0, 3)
IV = slice(3, 6)
ITH = slice(6, 9)
IBG = slice(9, 12)
IBA = slice(12, 15)
ID = slice(15, 18)
IBB = 18

E1 = np.array([1.0, 0.0, 0.0])
E3 = np.array([0.0, 0.0, 1.0])


class Nominal(NamedTuple):
    """Nominal (full) state of the error-state EKF."""

    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    bg: np.ndarray
    ba: np.ndarray
    d: np.ndarray
    bb: float


# ---- SO(3) helpers ----------------------------------------------------------------------------


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x such that [v]x u = v x u."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix Exp(phi) (Rodrigues)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:
        # second-order series
        s, c = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
    else:
        a = math.sqrt(a2)
        s, c = math.sin(a) / a, (1.0 - math.cos(a)) / a2
    return np.array(
        [
            [1.0 - c * (y * y + z * z), -s * z + c * x * y, s * y + c * x * z],
            [s * z + c * x * y, 1.0 - c * (x * x + z * z), -s * x + c * y * z],
            [-s * y + c * x * z, s * x + c * y * z, 1.0 - c * (x * x + y * y)],
        ]
    )


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian Jr(phi): Exp(phi + dphi) ~= Exp(phi) Exp(Jr(phi) dphi)."""
    a2 = float(phi @ phi)
    K = skew(phi)
    if a2 < 1e-10:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    a = math.sqrt(a2)
    return np.eye(3) - (1.0 - math.cos(a)) / a2 * K + (a - math.sin(a)) / (a2 * a) * (K @ K)


def quat_exp(phi: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector phi."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    a = math.sqrt(x * x + y * y + z * z)
    if a < 1e-8:
        k = 0.5 - a * a / 48.0
        return np.array([1.0 - a * a / 8.0, k * x, k * y, k * z])
    k = math.sin(0.5 * a) / a
    return np.array([math.cos(0.5 * a), k * x, k * y, k * z])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector of the unit quaternion q (shortest rotation)."""
    w = float(q[0])
    xyz = np.asarray(q[1:4], dtype=float)
    if w < 0.0:
        w, xyz = -w, -xyz
    n = math.sqrt(float(xyz @ xyz))
    if n < 1e-12:
        return 2.0 * xyz
    return 2.0 * math.atan2(n, w) / n * xyz


def quat_multiply_fast(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (same as ``frames.quat_multiply``, scalar arithmetic)."""
    aw, ax, ay, az = float(a[0]), float(a[1]), float(a[2]), float(a[3])
    bw, bx, by, bz = float(b[0]), float(b[1]), float(b[2]), float(b[3])
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    n = math.sqrt(float(q @ q))
    q = q / n
    return q if q[0] >= 0.0 else -q


# ---- nominal propagation and its Jacobian -------------------------------------------------


def propagate(x: Nominal, gyro: np.ndarray, accel: np.ndarray, dt: float, g: float) -> Nominal:
    """One IMU step of the nominal state (reference implementation; the filter inlines it)."""
    R = quat_to_rotation(x.q)
    w = gyro - x.bg
    f = accel - x.ba
    a = R @ f - g * E3
    p = x.p + x.v * dt + 0.5 * dt * dt * a
    v = x.v + a * dt
    q = quat_normalize(quat_multiply(x.q, quat_exp(w * dt)))
    return Nominal(p, v, q, x.bg.copy(), x.ba.copy(), x.d.copy(), x.bb)


_I3 = np.eye(3)


def _exp_and_jr(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Exp(phi), Jr(phi)) from one skew matrix: Exp = I + s K + c K^2, Jr = I - c K + e K^2."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    a2 = x * x + y * y + z * z
    if a2 < 1e-8:
        s, c, e = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0, 1.0 / 6.0 - a2 / 120.0
    else:
        a = math.sqrt(a2)
        sa, ca = math.sin(a), math.cos(a)
        s, c, e = sa / a, (1.0 - ca) / a2, (a - sa) / (a2 * a)
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    K2 = K @ K
    return _I3 + s * K + c * K2, _I3 - c * K + e * K2


def transition_matrix(
    R: np.ndarray, f_body: np.ndarray, w_body: np.ndarray, dt: float, out: np.ndarray | None = None
) -> np.ndarray:
    """Error-state transition matrix F of :func:`propagate` (exact for the discrete map).

    Non-zero blocks besides the identity (rows: dp', dv', dth'; R, f, w before the step)::

        dp'/dv = I dt            dp'/dth = -R [f]x dt^2/2    dp'/dba = -R dt^2/2
        dv'/dth = -R [f]x dt     dv'/dba = -R dt
        dth'/dth = Exp(w dt)^T   dth'/dbg = -Jr(w dt) dt

    Args:
        R: body->world rotation of the nominal state before the step.
        f_body: bias-corrected specific force (accel - ba).
        w_body: bias-corrected angular rate (gyro - bg).
        dt: step (s).
        out: optional 19x19 buffer that is the identity outside these blocks (reused by the
            filter to avoid allocations); its blocks are overwritten.
    """
    F = np.eye(N_ERR) if out is None else out
    fx, fy, fz = float(f_body[0]), float(f_body[1]), float(f_body[2])
    RSf = R @ np.array([[0.0, -fz, fy], [fz, 0.0, -fx], [-fy, fx, 0.0]])
    E, Jr = _exp_and_jr(w_body * dt)
    h = 0.5 * dt * dt
    F[0:3, 3:6] = _I3 * dt
    F[0:3, 6:9] = RSf * (-h)
    F[0:3, 12:15] = R * (-h)
    F[3:6, 6:9] = RSf * (-dt)
    F[3:6, 12:15] = R * (-dt)
    F[6:9, 6:9] = E.T
    F[6:9, 9:12] = Jr * (-dt)
    return F


def inject(x: Nominal, dx: np.ndarray) -> Nominal:
    """x (+) dx: apply an error-state vector to the nominal state."""
    q = quat_normalize(quat_multiply(x.q, quat_exp(dx[ITH])))
    return Nominal(
        x.p + dx[IP], x.v + dx[IV], q, x.bg + dx[IBG], x.ba + dx[IBA], x.d + dx[ID], x.bb + float(dx[IBB])
    )


def difference(xa: Nominal, xb: Nominal) -> np.ndarray:
    """xa (-) xb: the error state dx with xa = xb (+) dx."""
    dx = np.zeros(N_ERR)
    dx[IP] = xa.p - xb.p
    dx[IV] = xa.v - xb.v
    dx[ITH] = quat_log(quat_multiply(quat_conj(xb.q), xa.q))
    dx[IBG] = xa.bg - xb.bg
    dx[IBA] = xa.ba - xb.ba
    dx[ID] = xa.d - xb.d
    dx[IBB] = xa.bb - xb.bb
    return dx


def reset_jacobian_attitude(dtheta: np.ndarray) -> np.ndarray:
    """Attitude block G of the error reset after injecting dtheta: P_th <- G P_th G^T."""
    return np.eye(3) - 0.5 * skew(dtheta)


# ---- measurement models -------------------------------------------------------------------


def h_position(x: Nominal, age_s: float = 0.0) -> np.ndarray:
    """Position fix taken ``age_s`` before the state time (first-order back-propagation)."""
    return x.p - age_s * x.v


def H_position(age_s: float = 0.0) -> np.ndarray:
    H = np.zeros((3, N_ERR))
    H[0:3, 0:3] = np.eye(3)
    if age_s:
        H[0:3, 3:6] = -age_s * np.eye(3)
    return H


def h_heading(x: Nominal) -> float:
    """Yaw psi of the ZYX Euler angles of R(q): atan2(R10, R00)."""
    R = quat_to_rotation(x.q)
    return math.atan2(R[1, 0], R[0, 0])


def H_heading_from_R(R: np.ndarray) -> np.ndarray:
    """Jacobian of psi = atan2(R10, R00) w.r.t. the error state, with R_true = R Exp(dtheta).

    d(R e1)/d(dtheta) = -R [e1]x, and d psi = (R00 dR10 - R10 dR00) / (R00^2 + R10^2).
    """
    (r00, r01, r02), (r10, r11, r12) = R[0].tolist(), R[1].tolist()
    # dcol = -R [e1]x: rows (0, -R[i, 2], R[i, 1]) (the products with 0 and +-1 are exact)
    den = r00 * r00 + r10 * r10
    H = np.zeros((1, N_ERR))
    H[0, 6] = (r00 * -0.0 - r10 * -0.0) / den
    H[0, 7] = (r00 * -r12 - r10 * -r02) / den
    H[0, 8] = (r00 * r11 - r10 * r01) / den
    return H


def H_heading(x: Nominal) -> np.ndarray:
    return H_heading_from_R(quat_to_rotation(x.q))


def h_baro(x: Nominal) -> float:
    """Barometric altitude: z + baro bias."""
    return float(x.p[2]) + x.bb


def H_baro() -> np.ndarray:
    H = np.zeros((1, N_ERR))
    H[0, 2] = 1.0
    H[0, IBB] = 1.0
    return H


def h_specific_force(x: Nominal, thrust_accel_m_s2: float) -> np.ndarray:
    """Accelerometer reading predicted from the nominal thrust model and the disturbance.

    ``thrust_accel_m_s2`` = U1 / m_nominal. From a = R e3 U1/m + d - g e3 (NavState definition)
    and f = R^T (a + g e3) + ba:  f = e3 U1/m + R^T d + ba.
    """
    R = quat_to_rotation(x.q)
    return thrust_accel_m_s2 * E3 + R.T @ x.d + x.ba


def H_specific_force_from_R(R: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Jacobian of :func:`h_specific_force`: R_true^T d = (I - [dth]x) R^T d -> [R^T d]x dth."""
    H = np.zeros((3, N_ERR))
    H[:, 6:9] = skew(R.T @ d)
    H[:, 12:15] = np.eye(3)
    H[:, 15:18] = R.T
    return H


def H_specific_force(x: Nominal) -> np.ndarray:
    return H_specific_force_from_R(quat_to_rotation(x.q), x.d)


def heading_residual(z: np.ndarray, hz: np.ndarray) -> np.ndarray:
    """Innovation of a heading measurement, wrapped to (-pi, pi]."""
    return np.array([wrap_pi(float(z[0]) - float(hz[0]))])
