"""Frame conversions, rotation and quaternion math: the one module that owns them.

Conventions (README "Conventions"): world ENU (z up), body FLU (x forward, y left, z up), Euler angles
(phi, theta, psi) in the ZYX order of the paper's Eq. 2, R = Rz(psi) Ry(theta) Rx(phi) mapping
body vectors to world vectors, quaternions scalar-first (w, x, y, z) representing the same R.
Angles in rad, rates in rad/s. MAVLink uses NED/FRD; :func:`enu_to_ned` and friends convert at
the MAVLink boundary only.

Every formula is written once, in a *scalar variant* (suffix ``_s``: float arguments, a tuple
result; a rotation matrix is a row-major 9-tuple ``(r00, r01, r02, r10, ..., r22)``). The array
functions (numpy in, numpy out) are built on them, the plant's Python models call them directly
(numpy calls on 3-vectors cost about a microsecond each, too slow at 1 kHz), and
:mod:`autopilot.frames_kernels` compiles these same functions with numba for the plant's and the
EKF's kernels. So the Python and the compiled paths evaluate the same expressions in the same
order, and agree to the last bit (no ``fastmath``). The scalar variants use only :mod:`math`,
arithmetic and calls of other scalar variants, so numba can compile them.

Pure math: no I/O, no clock reads.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi

#: |phi|^2 (rad^2) below which the SO(3) coefficients use their Taylor series (the closed forms
#: lose digits to cancellation there).
SO3_SERIES_BELOW_RAD2 = 1e-8
#: |phi| (rad) below which the quaternion exponential uses its Taylor series.
QUAT_EXP_SERIES_BELOW_RAD = 1e-8
#: |cos theta| floor of the Euler-rate conversion (gimbal lock at theta = +-pi/2).
GIMBAL_COS_FLOOR = 1e-9

Rot9 = tuple  # (r00, r01, r02, r10, r11, r12, r20, r21, r22), row-major


def _floats(v) -> list:
    """The entries of a small vector as Python floats (``tolist`` for a float array: one call
    instead of one numpy scalar per entry; same values)."""
    if type(v) is np.ndarray and v.dtype == np.float64 and v.ndim == 1:
        return v.tolist()
    return [float(x) for x in v]


def _mat(r: Rot9) -> np.ndarray:
    return np.array(r).reshape(3, 3)


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle (rad) to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


# ---- scalar variants (the formulas) ---------------------------------------------------------


def quat_to_rotation_s(w: float, x: float, y: float, z: float) -> Rot9:
    """Unit quaternion (w, x, y, z) -> body -> world rotation matrix R (row-major 9-tuple)."""
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )


def quat_body_z_s(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """The body z axis in the world frame (the thrust direction): the third column of
    :func:`quat_to_rotation_s`, the same expressions, without computing the other six."""
    return 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)


def rotate_s(r: Rot9, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
    """R v: a body vector in the world frame."""
    return (r[0] * vx + r[1] * vy + r[2] * vz,
            r[3] * vx + r[4] * vy + r[5] * vz,
            r[6] * vx + r[7] * vy + r[8] * vz)


def rotate_inverse_s(r: Rot9, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
    """R^T v: a world vector in the body frame."""
    return (r[0] * vx + r[3] * vy + r[6] * vz,
            r[1] * vx + r[4] * vy + r[7] * vz,
            r[2] * vx + r[5] * vy + r[8] * vz)


def quat_to_yaw_s(w: float, x: float, y: float, z: float) -> float:
    """Yaw psi (rad, (-pi, pi]) of the ZYX Euler angles of a unit quaternion: atan2(R10, R00)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_to_euler_s(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Unit quaternion -> ZYX Euler angles (phi, theta, psi), psi in (-pi, pi]."""
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    # clamped: a quaternion a few ulp off unit length must not make asin fail
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    return phi, theta, quat_to_yaw_s(w, x, y, z)


def euler_to_quat_s(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles -> unit quaternion (w, x, y, z)."""
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (cf * ct * cp + sf * st * sp, sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp, cf * ct * sp - sf * st * cp)


def euler_to_rotation_s(phi: float, theta: float, psi: float) -> Rot9:
    """R = Rz(psi) Ry(theta) Rx(phi): body -> world rotation matrix (row-major 9-tuple)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
        sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
        -st, ct * sf, ct * cf,
    )


def body_rates_to_euler_rates_s(phi: float, theta: float, p: float, q: float,
                                r: float) -> tuple[float, float, float]:
    """Body rates (p, q, r) -> ZYX Euler angle rates (phi_dot, theta_dot, psi_dot).

    Singular at theta = +-pi/2 (gimbal lock): |cos theta| is floored at
    :data:`GIMBAL_COS_FLOOR` so the result stays finite; the flight envelope stays far from it.
    """
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    if abs(ct) < GIMBAL_COS_FLOOR:
        ct = math.copysign(GIMBAL_COS_FLOOR, ct)
    tt = math.sin(theta) / ct
    return p + (q * sf + r * cf) * tt, q * cf - r * sf, (q * sf + r * cf) / ct


def euler_rates_to_body_rates_s(phi: float, theta: float, dphi: float, dtheta: float,
                                dpsi: float) -> tuple[float, float, float]:
    """ZYX Euler angle rates -> body rates (p, q, r)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return dphi - st * dpsi, cf * dtheta + sf * ct * dpsi, -sf * dtheta + cf * ct * dpsi


def quat_multiply_s(aw: float, ax: float, ay: float, az: float,
                    bw: float, bx: float, by: float, bz: float) -> tuple[float, float, float, float]:
    """Hamilton product a (x) b (rotation b first, then a)."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_derivative_s(w: float, x: float, y: float, z: float, p: float, q: float,
                      r: float) -> tuple[float, float, float, float]:
    """Attitude kinematics q_dot = q (x) (0, omega) / 2 for body rates omega = (p, q, r) (rad/s)."""
    return (-0.5 * (x * p + y * q + z * r),
            0.5 * (w * p + y * r - z * q),
            0.5 * (w * q - x * r + z * p),
            0.5 * (w * r + x * q - y * p))


def quat_normalize_s(w: float, x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """q / |q| (the sign is kept)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


def quat_exp_s(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """Unit quaternion Exp(phi) of the rotation vector phi = (x, y, z) (rad)."""
    a = math.sqrt(x * x + y * y + z * z)
    if a < QUAT_EXP_SERIES_BELOW_RAD:
        k = 0.5 - a * a / 48.0
        return 1.0 - a * a / 8.0, k * x, k * y, k * z
    k = math.sin(0.5 * a) / a
    return math.cos(0.5 * a), k * x, k * y, k * z


def quat_times_exp_s(w: float, x: float, y: float, z: float, tx: float, ty: float,
                     tz: float) -> tuple[float, float, float, float]:
    """q (x) Exp(theta), normalised: q turned by the body-frame rotation vector theta (rad).

    The strapdown attitude step (theta = omega dt) and the EKF's attitude error injection."""
    bw, bx, by, bz = quat_exp_s(tx, ty, tz)
    nw, nx, ny, nz = quat_multiply_s(w, x, y, z, bw, bx, by, bz)
    return quat_normalize_s(nw, nx, ny, nz)


def so3_coefficients_s(angle_sq: float) -> tuple[float, float, float]:
    """(s, c, e) with Exp(phi) = I + s K + c K^2 and Jr(phi) = I - c K + e K^2, K = [phi]x,
    for ``angle_sq`` = |phi|^2: s = sin a / a, c = (1 - cos a) / a^2, e = (a - sin a) / a^3."""
    if angle_sq < SO3_SERIES_BELOW_RAD2:
        return 1.0 - angle_sq / 6.0, 0.5 - angle_sq / 24.0, 1.0 / 6.0 - angle_sq / 120.0
    a = math.sqrt(angle_sq)
    sa, ca = math.sin(a), math.cos(a)
    return sa / a, (1.0 - ca) / angle_sq, (a - sa) / (angle_sq * a)


# ---- array functions ------------------------------------------------------------------------


def euler_to_rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi): body -> world rotation matrix (3x3)."""
    return _mat(euler_to_rotation_s(float(phi), float(theta), float(psi)))


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """ZYX Euler angles -> unit quaternion (w, x, y, z)."""
    return np.array(euler_to_quat_s(float(phi), float(theta), float(psi)))


def quat_to_euler(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> ZYX Euler angles (phi, theta, psi), psi in (-pi, pi]."""
    return np.array(quat_to_euler_s(*_floats(q_wxyz)))


def quat_to_rotation(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> body -> world rotation matrix."""
    return _mat(quat_to_rotation_s(*_floats(q_wxyz)))


def rotation_to_euler(rot: np.ndarray) -> np.ndarray:
    """Body -> world rotation matrix -> ZYX Euler angles (phi, theta, psi), psi in (-pi, pi]."""
    r = np.asarray(rot, dtype=float)
    phi = math.atan2(r[2, 1], r[2, 2])
    theta = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    psi = math.atan2(r[1, 0], r[0, 0])
    return np.array([phi, theta, psi])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    return np.array(quat_multiply_s(*_floats(a), *_floats(b)))


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (w, -x, -y, -z): the inverse rotation of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_normalize(q: np.ndarray, canonical: bool = False) -> np.ndarray:
    """q / |q|; with ``canonical`` also the sign with w >= 0 (q and -q are the same rotation)."""
    n = np.array(quat_normalize_s(*_floats(q)))
    return -n if canonical and n[0] < 0.0 else n


def quat_exp(phi: np.ndarray) -> np.ndarray:
    """Unit quaternion Exp(phi) of the rotation vector phi (rad)."""
    return np.array(quat_exp_s(*_floats(phi)))


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of the unit quaternion q: the shortest rotation, |phi| <= pi."""
    w = float(q[0])
    xyz = np.asarray(q[1:4], dtype=float)
    if w < 0.0:
        w, xyz = -w, -xyz
    n = math.sqrt(float(xyz @ xyz))
    if n < 1e-12:
        return 2.0 * xyz
    return 2.0 * math.atan2(n, w) / n * xyz


def quat_times_exp(q: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """q (x) Exp(theta), normalised (see :func:`quat_times_exp_s`)."""
    return np.array(quat_times_exp_s(*_floats(q), *_floats(theta)))


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x such that [v]x u = v x u."""
    x, y, z = _floats(v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


_I3 = np.eye(3)


def so3_exp_and_right_jacobian(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Exp(phi), Jr(phi)) from one skew matrix (see :func:`so3_coefficients_s`); the right
    Jacobian satisfies Exp(phi + dphi) ~= Exp(phi) Exp(Jr(phi) dphi)."""
    x, y, z = _floats(phi)
    s, c, e = so3_coefficients_s(x * x + y * y + z * z)
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    K2 = K @ K
    return _I3 + s * K + c * K2, _I3 - c * K + e * K2


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix Exp(phi) of the rotation vector phi (rad), Rodrigues' formula."""
    return so3_exp_and_right_jacobian(phi)[0]


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian Jr(phi) of SO(3): Exp(phi + dphi) ~= Exp(phi) Exp(Jr(phi) dphi)."""
    return so3_exp_and_right_jacobian(phi)[1]


def body_rates_to_euler_rates(phi: float, theta: float, pqr: np.ndarray) -> np.ndarray:
    """Body rates (p, q, r) -> ZYX Euler angle rates (see :func:`body_rates_to_euler_rates_s`)."""
    return np.array(body_rates_to_euler_rates_s(float(phi), float(theta), *_floats(pqr)))


def euler_rates_to_body_rates(phi: float, theta: float, euler_rates: np.ndarray) -> np.ndarray:
    """ZYX Euler angle rates -> body rates (p, q, r)."""
    return np.array(euler_rates_to_body_rates_s(float(phi), float(theta), *_floats(euler_rates)))


# ---- MAVLink boundary: ENU/FLU <-> NED/FRD --------------------------------------------------


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """World vector ENU (x east, y north, z up) -> NED (x north, y east, z down)."""
    return np.array([v_enu[1], v_enu[0], -v_enu[2]])


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """World vector NED -> ENU (the map is its own inverse up to the axis order)."""
    return np.array([v_ned[1], v_ned[0], -v_ned[2]])


def flu_to_frd(v_flu: np.ndarray) -> np.ndarray:
    """Body vector FLU (forward, left, up) -> FRD (forward, right, down)."""
    return np.array([v_flu[0], -v_flu[1], -v_flu[2]])


def frd_to_flu(v_frd: np.ndarray) -> np.ndarray:
    """Body vector FRD -> FLU."""
    return np.array([v_frd[0], -v_frd[1], -v_frd[2]])


def euler_enu_flu_to_ned_frd(euler_rad: np.ndarray) -> np.ndarray:
    """Attitude as (roll, pitch, yaw) of FLU-in-ENU -> (roll, pitch, yaw) of FRD-in-NED.

    Roll keeps its sign, pitch flips (nose-up is positive in both conventions, but the paper's
    theta about the left-pointing y axis is nose-down positive), yaw becomes pi/2 - psi.
    """
    phi, theta, psi = (float(v) for v in euler_rad)
    return np.array([phi, -theta, wrap_pi(math.pi / 2 - psi)])


def euler_ned_frd_to_enu_flu(euler_rad: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_enu_flu_to_ned_frd`."""
    roll, pitch, yaw = (float(v) for v in euler_rad)
    return np.array([roll, -pitch, wrap_pi(math.pi / 2 - yaw)])
