"""Compiled (numba) kernel of the plant's hot loop: one sensor frame of the rigid-body model.

:func:`rb_frame` does what :meth:`sitl.plant.Plant.advance` does between the turbulence step and
the sensors, for ``scenario.plant.model = "rigid-body"``: the wind and drag at the frame start,
then per integration step the ground-contact logic of :class:`sitl.dynamics.QuadrotorDynamics`,
one RK4 step of :class:`sitl.dynamics.RigidBodyModel` (exact rotor lag, quaternion
renormalised), and the wind (mean + turbulence + 1-cosine gusts) and drag at the step end; at
the frame end the ideal accelerometer reading (specific force, body frame). The arithmetic is
written in the same order as the Python models (no ``fastmath``), so results agree with them to
the last bit or to a few ulp (libm ``sin``/``cos``/``atan2``); the rotation and quaternion math
(thrust axis, attitude kinematics, normalisation, levelling, R^T for the specific force, Euler
angles and rates) are the compiled scalar variants of :mod:`autopilot.frames`
(:mod:`autopilot.frames_kernels`), the very functions the Python models call. The unit tests of
the plant run on this kernel and ``tests/unit/test_plant.py`` cross-checks it against the
Python models.

Compiled with ``cache=True`` (``__pycache__`` next to this file): the first process on a machine
pays the JIT compile (about 2-4 s), later processes load the cached machine code (~0.3 s plus
the numba import). :func:`warm_up` compiles/loads at process start (``Plant`` calls it), never
mid-flight. Set ``SITL_NO_NUMBA=1`` (or uninstall numba) to run the pure-Python models instead.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot import frames_kernels as FK
from autopilot.jit import jit, numba_enabled, warm_up_once

AVAILABLE = numba_enabled("SITL_NO_NUMBA")

# Parameter vector layout (float64).
P_M, P_G, P_B, P_BL, P_D, P_IXX, P_IYY, P_IZZ, P_J, P_TAU, P_EHALF, P_EFULL, P_DT = range(13)
P_CL = 13      # 3 linear drag coefficients
P_CQ = 16      # 3 quadratic drag coefficients
P_HAS_DRAG = 19
P_GROUND = 20
P_MEAN = 21    # 3 mean wind components
P_SIZE = 24
# Gust table columns: start, end, duration, peak, dx, dy, dz
G_COLS = 7


_jit = jit(AVAILABLE)


def _deriv(x, U1, U2, U3, U4, Or, f0, f1, f2, P, out):
    m = P[P_M]
    a = U1 / m
    jo = P[P_J] * Or
    ixx, iyy, izz = P[P_IXX], P[P_IYY], P[P_IZZ]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    p, q, r = x[10], x[11], x[12]
    zx, zy, zz = FK.quat_body_z_s(qw, qx, qy, qz)
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = zx * a + f0 / m
    out[4] = zy * a + f1 / m
    out[5] = zz * a + f2 / m - P[P_G]
    out[6], out[7], out[8], out[9] = FK.quat_derivative_s(qw, qx, qy, qz, p, q, r)
    out[10] = ((iyy - izz) * q * r + jo * q + U2) / ixx
    out[11] = ((izz - ixx) * r * p - jo * p + U3) / iyy
    out[12] = ((ixx - iyy) * p * q + U4) / izz


_deriv = _jit(_deriv)


def _inputs(o1, o2, o3, o4, b, bl, dd):
    """Rotor speeds (rad/s) -> U1 (N), U2, U3, U4 (N m) and the gyroscopic sum o1 - o2 + o3 - o4
    (the paper's Eq. 4 mixer, as ``RigidBodyModel.inputs``)."""
    s1, s2, s3, s4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    return b * (s1 + s2 + s3 + s4), bl * (s2 - s4), bl * (s3 - s1), dd * (s1 - s2 + s3 - s4), o1 - o2 + o3 - o4


_inputs = _jit(_inputs)


def _aero(x, t_s, turb, P, G, wind, aero):
    """Wind (mean + turbulence + gusts) at ``t_s`` and the drag on the state's velocity."""
    gx = 0.0
    gy = 0.0
    gz = 0.0
    for i in range(G.shape[0]):
        if G[i, 0] <= t_s <= G[i, 1]:
            tau = t_s - G[i, 0]
            dur = G[i, 2]
            s = 0.0
            if not (tau < 0.0 or tau > dur):
                s = 0.5 * G[i, 3] * (1.0 - math.cos(2.0 * math.pi * tau / dur))
            gx += s * G[i, 4]
            gy += s * G[i, 5]
            gz += s * G[i, 6]
    wind[0] = P[P_MEAN] + turb[0] + gx
    wind[1] = P[P_MEAN + 1] + turb[1] + gy
    wind[2] = P[P_MEAN + 2] + turb[2] + gz
    if P[P_HAS_DRAG] != 0.0:
        for i in range(3):
            v = x[3 + i] - wind[i]
            aero[i] = -(P[P_CL + i] * v + P[P_CQ + i] * abs(v) * v)
    else:
        aero[0] = 0.0
        aero[1] = 0.0
        aero[2] = 0.0


_aero = _jit(_aero)


# Work vector layout (float64, one array so the kernel call converts few arguments).
W_X, W_OM, W_CMD, W_TURB, W_WIND, W_AERO, W_SF, W_EULER, W_EULER_RATES = 0, 13, 17, 21, 24, 27, 30, 33, 36
W_SIZE = 39


def _lagged_inputs(om, c1, c2, c3, c4, P, u):
    """The inputs (U1..U4, gyroscopic sum) at an integration step's start, middle and end into
    the rows of ``u`` (3, 5), the rotor speeds ``om`` following the command ``c`` with the exact
    first-order lag (``RigidBodyModel``); returns the rotor speeds at the step end."""
    b, bl, dd = P[P_B], P[P_BL], P[P_D]
    e_half, e_full = P[P_EHALF], P[P_EFULL]
    o1, o2, o3, o4 = om[0], om[1], om[2], om[3]
    if P[P_TAU] <= 0.0 or (o1 == c1 and o2 == c2 and o3 == c3 and o4 == c4):
        e1, e2, e3, e4 = c1, c2, c3, c4
        u[0, 0], u[0, 1], u[0, 2], u[0, 3], u[0, 4] = _inputs(e1, e2, e3, e4, b, bl, dd)
        for j in range(5):
            u[1, j] = u[0, j]
            u[2, j] = u[0, j]
    else:  # motor lag: inputs at the step's start, middle and end
        u[0, 0], u[0, 1], u[0, 2], u[0, 3], u[0, 4] = _inputs(o1, o2, o3, o4, b, bl, dd)
        u[1, 0], u[1, 1], u[1, 2], u[1, 3], u[1, 4] = _inputs(
            c1 + (o1 - c1) * e_half, c2 + (o2 - c2) * e_half, c3 + (o3 - c3) * e_half, c4 + (o4 - c4) * e_half,
            b, bl, dd)
        e1 = c1 + (o1 - c1) * e_full
        e2 = c2 + (o2 - c2) * e_full
        e3 = c3 + (o3 - c3) * e_full
        e4 = c4 + (o4 - c4) * e_full
        u[2, 0], u[2, 1], u[2, 2], u[2, 3], u[2, 4] = _inputs(e1, e2, e3, e4, b, bl, dd)
    return e1, e2, e3, e4


_lagged_inputs = _jit(_lagged_inputs)


def _rk4_step(x, u, f0, f1, f2, P, k, xt):
    """One classical RK4 step of ``P[P_DT]`` of the rigid body, in place on ``x``: inputs ``u``
    (rows: step start, middle, end), the force ``f`` held; the quaternion renormalised. ``k``
    (4, 13) and ``xt`` (13) are scratch."""
    h = P[P_DT]
    h2 = 0.5 * h
    k1, k2, k3, k4 = k[0], k[1], k[2], k[3]
    _deriv(x, u[0, 0], u[0, 1], u[0, 2], u[0, 3], u[0, 4], f0, f1, f2, P, k1)
    for i in range(13):
        xt[i] = x[i] + h2 * k1[i]
    _deriv(xt, u[1, 0], u[1, 1], u[1, 2], u[1, 3], u[1, 4], f0, f1, f2, P, k2)
    for i in range(13):
        xt[i] = x[i] + h2 * k2[i]
    _deriv(xt, u[1, 0], u[1, 1], u[1, 2], u[1, 3], u[1, 4], f0, f1, f2, P, k3)
    for i in range(13):
        xt[i] = x[i] + h * k3[i]
    _deriv(xt, u[2, 0], u[2, 1], u[2, 2], u[2, 3], u[2, 4], f0, f1, f2, P, k4)
    h6 = h / 6.0
    for i in range(13):
        x[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    x[6], x[7], x[8], x[9] = FK.quat_normalize_s(x[6], x[7], x[8], x[9])


_rk4_step = _jit(_rk4_step)


def _held_on_ground(om, c1, c2, c3, c4, f2, P):
    """On the ground: while the thrust and the vertical force ``f2`` do not lift the vehicle, the
    rotors spin towards the command over the step and the body stays (True); else False (lift-off,
    nothing changed) (``QuadrotorDynamics``' ground contact)."""
    o1, o2, o3, o4 = om[0], om[1], om[2], om[3]
    thrust = P[P_B] * (o1 * o1 + o2 * o2 + o3 * o3 + o4 * o4)
    if not thrust + f2 <= P[P_M] * P[P_G]:  # not `>`: a NaN lifts off
        return False
    e_full = P[P_EFULL]
    om[0] = c1 + (o1 - c1) * e_full
    om[1] = c2 + (o2 - c2) * e_full
    om[2] = c3 + (o3 - c3) * e_full
    om[3] = c4 + (o4 - c4) * e_full
    return True


_held_on_ground = _jit(_held_on_ground)


def _level_on_ground(x):
    """Touchdown: at rest on the ground, level, yaw kept (``RigidBodyModel.levelled``)."""
    psi = FK.quat_to_yaw_s(x[6], x[7], x[8], x[9])
    x[2] = 0.0
    x[3] = 0.0
    x[4] = 0.0
    x[5] = 0.0
    x[6], x[7], x[8], x[9] = FK.euler_to_quat_s(0.0, 0.0, psi)
    x[10] = 0.0
    x[11] = 0.0
    x[12] = 0.0


_level_on_ground = _jit(_level_on_ground)


def _frame_end_outputs(W, x, om, aero, on_ground, P):
    """The frame end's specific force (body; ``QuadrotorDynamics.specific_force_body``) into
    ``W[W_SF:]`` and the Euler angles and rates (``RigidBodyModel.euler`` / ``euler_rates``, for
    the truth) into ``W[W_EULER:]``, ``W[W_EULER_RATES:]``."""
    m = P[P_M]
    w, qx, qy, qz = x[6], x[7], x[8], x[9]
    rot = FK.quat_to_rotation_s(w, qx, qy, qz)
    if on_ground:
        v0, v1, v2 = 0.0, 0.0, P[P_G]
    else:
        v0, v1, v2 = aero[0], aero[1], aero[2]
    fb0, fb1, fb2 = FK.rotate_inverse_s(rot, v0, v1, v2)
    phi, th, psi = FK.quat_to_euler_s(w, qx, qy, qz)
    W[W_EULER] = phi
    W[W_EULER + 1] = th
    W[W_EULER + 2] = psi
    W[W_EULER_RATES], W[W_EULER_RATES + 1], W[W_EULER_RATES + 2] = FK.body_rates_to_euler_rates_s(
        phi, th, x[10], x[11], x[12])
    if on_ground:
        W[W_SF], W[W_SF + 1], W[W_SF + 2] = fb0, fb1, fb2
    else:
        o1, o2, o3, o4 = om[0], om[1], om[2], om[3]
        thrust = P[P_B] * (o1 * o1 + o2 * o2 + o3 * o3 + o4 * o4)
        W[W_SF] = fb0 / m
        W[W_SF + 1] = fb1 / m
        W[W_SF + 2] = fb2 / m + thrust / m


_frame_end_outputs = _jit(_frame_end_outputs)


def rb_frame(W, P, G, step0, n_steps, on_ground, states):
    """One frame of ``n_steps`` rigid-body steps holding the (already clipped) command.

    ``W`` (work vector, :data:`W_SIZE` floats): in/out the state ``W[W_X:W_X+13]`` and rotor
    speeds ``W[W_OM:W_OM+4]``; in the command ``W[W_CMD:]`` (4) and turbulence ``W[W_TURB:]``
    (3); out the wind and drag force at the frame end ``W[W_WIND:]``, ``W[W_AERO:]`` (3 each)
    and the specific force (body) ``W[W_SF:]`` (3), the Euler angles and their rates at the
    frame end ``W[W_EULER:]``, ``W[W_EULER_RATES:]`` (3 each, for the truth). ``states[i]``: the state after step i.
    ``step0``: integration steps before this frame (wind time). Returns the ground-contact flag
    (1 on the ground) after the frame.

    Per step: held on the ground (rotors spin up, nothing moves), or one RK4 step with the lagged
    rotor inputs and a touchdown check; then the wind and drag at the step end.
    """
    x = W[W_X:W_X + 13]
    om = W[W_OM:W_OM + 4]
    cmd = W[W_CMD:W_CMD + 4]
    turb = W[W_TURB:W_TURB + 3]
    wind = W[W_WIND:W_WIND + 3]
    aero = W[W_AERO:W_AERO + 3]
    dt = P[P_DT]
    ground_enabled = P[P_GROUND] != 0.0
    k = np.empty((4, 13))
    xt = np.empty(13)
    u = np.empty((3, 5))
    _aero(x, step0 * dt, turb, P, G, wind, aero)
    c1, c2, c3, c4 = cmd[0], cmd[1], cmd[2], cmd[3]
    for n in range(n_steps):
        f0, f1, f2 = aero[0], aero[1], aero[2]
        if not (on_ground and _held_on_ground(om, c1, c2, c3, c4, f2, P)):
            on_ground = 0
            e1, e2, e3, e4 = _lagged_inputs(om, c1, c2, c3, c4, P, u)
            _rk4_step(x, u, f0, f1, f2, P, k, xt)
            om[0], om[1], om[2], om[3] = e1, e2, e3, e4
            if ground_enabled and x[2] < 0.0:
                _level_on_ground(x)
                on_ground = 1
        for i in range(13):
            states[n, i] = x[i]
        _aero(x, (step0 + n + 1) * dt, turb, P, G, wind, aero)
    _frame_end_outputs(W, x, om, aero, on_ground, P)
    return on_ground


rb_frame = _jit(rb_frame)


def params_vector(model, atmosphere, ground_enabled: bool) -> np.ndarray:
    """The kernel's parameter vector for a :class:`sitl.dynamics.RigidBodyModel` and an
    :class:`sitl.atmosphere.Atmosphere`."""
    P = np.zeros(P_SIZE)
    P[P_M], P[P_G], P[P_B], P[P_BL], P[P_D] = model.m, model.g, model.b, model.bl, model.d
    P[P_IXX], P[P_IYY], P[P_IZZ], P[P_J] = model.ixx, model.iyy, model.izz, model.j
    P[P_TAU], P[P_EHALF], P[P_EFULL], P[P_DT] = model.tau_s, model._e_half, model._e_full, model.dt_s
    P[P_CL:P_CL + 3] = atmosphere._cl
    P[P_CQ:P_CQ + 3] = atmosphere._cq
    P[P_HAS_DRAG] = 1.0 if atmosphere.has_drag else 0.0
    P[P_GROUND] = 1.0 if ground_enabled else 0.0
    P[P_MEAN:P_MEAN + 3] = atmosphere.mean
    return P


def gust_table(gusts) -> np.ndarray:
    """The kernel's gust table for an :class:`sitl.atmosphere.Gusts`."""
    G = np.zeros((len(gusts.gusts), G_COLS))
    for i, (g, (t0, t1), d) in enumerate(zip(gusts.gusts, gusts._windows, gusts._dirs)):
        G[i] = (t0, t1, g.duration_s, g.peak_m_s, d[0], d[1], d[2])
    return G


@warm_up_once(AVAILABLE)
def warm_up() -> None:
    """Compile (first run on this machine) or load the cached kernel now; returns seconds taken."""
    P = np.zeros(P_SIZE)
    P[P_M] = P[P_IXX] = P[P_IYY] = P[P_IZZ] = 1.0
    P[P_DT] = 1e-3
    W = np.zeros(W_SIZE)
    W[W_X + 6] = 1.0
    rb_frame(W, P, np.zeros((0, G_COLS)), 0, 1, 0, np.zeros((1, 13)))
