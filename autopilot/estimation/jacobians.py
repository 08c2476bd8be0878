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
    p' = p + (v dt + a dt^2 / 2)
    v' = v + a dt
    q' = q (x) Exp(w dt), normalised
    bg, ba, d, bb: random walks (unchanged by the mean propagation)

Its exact error-state Jacobian (:func:`transition_matrix`) is tested against finite differences
of :func:`propagate` through :func:`inject` / :func:`difference`. :func:`propagate_step`,
:func:`transition_matrix`, :func:`inject`, :func:`reset_covariance` and the measurement models
are what the filter runs: its reference (numpy/filterpy) path calls them, and its compiled
kernels (:mod:`autopilot.estimation.kernels`) are tested against them to rounding.
The rotation and quaternion math is :mod:`autopilot.frames`' (re-exported here under the names
this module has always had).

Disturbance: the IMU mechanization already contains the true acceleration, so the disturbance
does not enter the prediction (that would count it twice). It is observed through a
pseudo-measurement of the body specific force given the commanded collective thrust U1 (see
:func:`h_specific_force`): f_meas = e3 U1 / m_nom + R^T d + ba + noise, which is the definition
of ``NavState.disturbance_accel_m_s2`` rotated into the body frame plus the accelerometer bias.
The full Jacobian is given (and tested); the filter uses its d block only
(:func:`H_disturbance_from_R`, see :mod:`autopilot.estimation.disturbance`).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import numpy as np

from autopilot.frames import (  # noqa: F401  (re-exported: the error-state model's SO(3) toolbox)
    quat_conj,
    quat_exp,
    quat_log,
    quat_multiply,
    quat_normalize,
    quat_times_exp,
    quat_to_rotation,
    skew,
    so3_exp,
    so3_exp_and_right_jacobian,
    so3_right_jacobian,
    wrap_pi,
)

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


class NominalLike(Protocol):
    """Anything with the nominal state's attributes: a :class:`Nominal`, or the filter itself
    (its nominal state lives in attributes of these names), so the filter evaluates these
    functions on its own state without building a tuple per call."""

    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    bg: np.ndarray
    ba: np.ndarray
    d: np.ndarray
    bb: float


#: ``frames.quat_multiply`` (the filter's historical name for its scalar Hamilton product)
quat_multiply_fast = quat_multiply


# ---- nominal propagation and its Jacobian -------------------------------------------------


class Propagated(NamedTuple):
    """One IMU step: the nominal state after it and what its transition matrix needs."""

    x: Nominal
    R: np.ndarray       # body->world rotation before the step
    f_body: np.ndarray  # bias-corrected specific force (m/s^2, body)
    w_body: np.ndarray  # bias-corrected angular rate (rad/s, body)


def propagate_step(x: NominalLike, gyro: np.ndarray, accel: np.ndarray, dt: float, g: float) -> Propagated:
    """One IMU step of the nominal state (the mechanization above; gyro rad/s and accel m/s^2 in
    the body frame, dt s, g m/s^2), with the rotation and corrected inputs used for it.

    This is the filter's prediction of the nominal state (its compiled kernel computes the same
    expressions in the same order). bg, ba, d are the input arrays (a random walk's mean does not
    move); callers that modify the result in place must copy them."""
    R = quat_to_rotation(x.q)
    w = gyro - x.bg
    f = accel - x.ba
    a = R @ f
    a[2] -= g
    p = x.p + (x.v * dt + (0.5 * dt * dt) * a)
    v = x.v + a * dt
    q = quat_times_exp(x.q, w * dt)
    return Propagated(Nominal(p, v, q, x.bg, x.ba, x.d, x.bb), R, f, w)


def propagate(x: Nominal, gyro: np.ndarray, accel: np.ndarray, dt: float, g: float) -> Nominal:
    """One IMU step of the nominal state (:func:`propagate_step`), a new state (no shared arrays)."""
    n = propagate_step(x, gyro, accel, dt, g).x
    return n._replace(bg=n.bg.copy(), ba=n.ba.copy(), d=n.d.copy())


_I3 = np.eye(3)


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
    RSf = R @ skew(f_body)
    E, Jr = so3_exp_and_right_jacobian(w_body * dt)
    h = 0.5 * dt * dt
    F[0:3, 3:6] = _I3 * dt
    F[0:3, 6:9] = RSf * (-h)
    F[0:3, 12:15] = R * (-h)
    F[3:6, 6:9] = RSf * (-dt)
    F[3:6, 12:15] = R * (-dt)
    F[6:9, 6:9] = E.T
    F[6:9, 9:12] = Jr * (-dt)
    return F


def inject(x: NominalLike, dx: np.ndarray) -> Nominal:
    """x (+) dx: apply an error-state vector to the nominal state (the attitude error is local:
    q (x) Exp(dtheta), normalised). The filter's error injection after every accepted update."""
    q = quat_times_exp(x.q, dx[ITH])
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
    """Attitude block G of the error reset after injecting dtheta: P_th <- G P_th G^T.

    The error left after the injection is e' = Jr(dtheta) e (first order in e), and
    Jr(dtheta) = I - [dtheta]x / 2 + O(|dtheta|^2)."""
    return np.eye(3) - 0.5 * skew(dtheta)


def reset_covariance(P: np.ndarray, dtheta: np.ndarray) -> None:
    """The error reset of the covariance after injecting ``dtheta``, in place:
    P <- G P G^T on the attitude rows / columns (:func:`reset_jacobian_attitude`), then
    symmetrised ``(P + P^T) / 2``."""
    G = reset_jacobian_attitude(dtheta)
    P[6:9, :] = G @ P[6:9, :]
    P[:, 6:9] = P[:, 6:9] @ G.T
    P += P.T
    P *= 0.5


# ---- measurement models -------------------------------------------------------------------
# The filter's updates evaluate these (the ``_from_R`` forms where it has R(q) already), so the
# finite-difference tests of ``tests/unit/test_ekf_jacobians.py`` check what flies.


def h_position(x: NominalLike, age_s: float = 0.0) -> np.ndarray:
    """Position fix (m, world) taken ``age_s`` before the state time (first-order back-propagation)."""
    return x.p - age_s * x.v


def H_position(age_s: float = 0.0) -> np.ndarray:
    H = np.zeros((3, N_ERR))
    H[0:3, 0:3] = np.eye(3)
    if age_s:
        H[0:3, 3:6] = -age_s * np.eye(3)
    return H


def h_velocity(x: NominalLike) -> np.ndarray:
    """World velocity (m/s): the zero-velocity pseudo-measurement on the ground (ZUPT)."""
    return x.v.copy()


def H_velocity() -> np.ndarray:
    H = np.zeros((3, N_ERR))
    H[:, IV] = np.eye(3)
    return H


def h_heading_from_R(R: np.ndarray) -> float:
    """Yaw psi (rad) of the ZYX Euler angles of the body->world rotation R: atan2(R10, R00)."""
    return math.atan2(R[1, 0], R[0, 0])


def h_heading(x: NominalLike) -> float:
    """Yaw psi of the ZYX Euler angles of R(q) (:func:`h_heading_from_R`)."""
    return h_heading_from_R(quat_to_rotation(x.q))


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


def h_baro(x: NominalLike) -> float:
    """Barometric altitude (m): z + baro bias."""
    return float(x.p[2]) + x.bb


def H_baro() -> np.ndarray:
    H = np.zeros((1, N_ERR))
    H[0, 2] = 1.0
    H[0, IBB] = 1.0
    return H


def h_specific_force_from_R(R: np.ndarray, d: np.ndarray, ba: np.ndarray,
                            thrust_accel_m_s2: float) -> np.ndarray:
    """Accelerometer reading (m/s^2, body) predicted from the nominal thrust model and the
    disturbance, for the body->world rotation R, disturbance d (world) and accel bias ba.

    ``thrust_accel_m_s2`` = U1 / m_nominal. From a = R e3 U1/m + d - g e3 (NavState definition)
    and f = R^T (a + g e3) + ba:  f = e3 U1/m + R^T d + ba.
    """
    return thrust_accel_m_s2 * E3 + R.T @ d + ba


def h_specific_force(x: NominalLike, thrust_accel_m_s2: float) -> np.ndarray:
    """:func:`h_specific_force_from_R` at the nominal state."""
    return h_specific_force_from_R(quat_to_rotation(x.q), x.d, x.ba, thrust_accel_m_s2)


def H_specific_force_from_R(R: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Jacobian of :func:`h_specific_force`: R_true^T d = (I - [dth]x) R^T d -> [R^T d]x dth."""
    H = np.zeros((3, N_ERR))
    H[:, 6:9] = skew(R.T @ d)
    H[:, 12:15] = np.eye(3)
    H[:, 15:18] = R.T
    return H


def H_specific_force(x: Nominal) -> np.ndarray:
    return H_specific_force_from_R(quat_to_rotation(x.q), x.d)


def H_disturbance_from_R(R: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The disturbance block of :func:`H_specific_force_from_R` alone (R^T in the d columns,
    zero elsewhere): the filter's decoupled ("consider") specific-force update, which treats
    attitude and accel bias as known. ``out``: a 3x19 buffer, zero outside the d columns."""
    H = np.zeros((3, N_ERR)) if out is None else out
    H[:, ID] = R.T
    return H


def heading_residual(z: np.ndarray, hz: np.ndarray) -> np.ndarray:
    """Innovation of a heading measurement, wrapped to (-pi, pi]."""
    return np.array([wrap_pi(float(z[0]) - float(hz[0]))])
