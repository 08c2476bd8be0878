"""Frame and attitude conversions: the one module that owns them.

Conventions (README "Conventions"): world ENU (z up), body FLU (x forward, y left, z up), Euler angles
(phi, theta, psi) in the ZYX order of the paper's Eq. 2, R = Rz(psi) Ry(theta) Rx(phi) mapping
body vectors to world vectors, quaternions scalar-first (w, x, y, z) representing the same R.
MAVLink uses NED/FRD; :func:`enu_to_ned` and friends convert at the MAVLink boundary only.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def _floats(v) -> list:
    """The entries of a small vector as Python floats (``tolist`` for a float array: one call
    instead of one numpy scalar per entry; same values)."""
    if type(v) is np.ndarray and v.dtype == np.float64 and v.ndim == 1:
        return v.tolist()
    return [float(x) for x in v]


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


def euler_to_rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi): body -> world rotation matrix (3x3)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """ZYX Euler angles -> unit quaternion (w, x, y, z)."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return np.array(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ]
    )


def quat_to_euler(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> ZYX Euler angles (phi, theta, psi), psi in (-pi, pi]."""
    w, x, y, z = _floats(q_wxyz)
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    theta = math.asin(s)
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([phi, theta, psi])


def quat_to_rotation(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> body -> world rotation matrix."""
    w, x, y, z = _floats(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_to_euler(rot: np.ndarray) -> np.ndarray:
    """Body -> world rotation matrix -> ZYX Euler angles (phi, theta, psi), psi in (-pi, pi]."""
    r = np.asarray(rot, dtype=float)
    phi = math.atan2(r[2, 1], r[2, 2])
    theta = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    psi = math.atan2(r[1, 0], r[0, 0])
    return np.array([phi, theta, psi])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def body_rates_to_euler_rates(phi: float, theta: float, pqr: np.ndarray) -> np.ndarray:
    """Body rates (p, q, r) -> ZYX Euler angle rates (phi_dot, theta_dot, psi_dot).

    Singular at theta = +-pi/2 (gimbal lock); callers in the flight envelope stay far from it.
    """
    p, q, r = (float(v) for v in pqr)
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    tt = math.tan(theta)
    return np.array([p + (q * sf + r * cf) * tt, q * cf - r * sf, (q * sf + r * cf) / ct])


def euler_rates_to_body_rates(phi: float, theta: float, euler_rates: np.ndarray) -> np.ndarray:
    """ZYX Euler angle rates -> body rates (p, q, r)."""
    dphi, dtheta, dpsi = (float(v) for v in euler_rates)
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return np.array([dphi - st * dpsi, cf * dtheta + sf * ct * dpsi, -sf * dtheta + cf * ct * dpsi])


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
