"""Inner attitude MPC: model, limits (box, rate, per-rotor), yaw wrap, fallback."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from autopilot.configuration import load_config
from autopilot.control.attitude_mpc import AttitudeMpc

CFG = load_config("paper-nominal")
V = CFG.vehicle
HOVER_U1 = V.mass_kg * V.gravity_m_s2


def _mpc(overrides=()) -> AttitudeMpc:
    cfg = load_config("paper-nominal", list(overrides)) if overrides else CFG
    return AttitudeMpc(cfg.vehicle, cfg.controller)


def _nonlinear_rhs(x, u, w0, v=V):
    """Eq. 3 for body rates + exact ZYX kinematics + first-order torque lag (tau)."""
    phi, theta, psi, p, q, r = x[:6]
    tq = x[6:9]
    tau = CFG.controller.inner.motor_time_constant_s
    ixx, iyy, izz, j = v.ixx_kg_m2, v.iyy_kg_m2, v.izz_kg_m2, v.rotor_inertia_kg_m2
    sf, cf, tt, ct = math.sin(phi), math.cos(phi), math.tan(theta), math.cos(theta)
    return np.array([
        p + (q * sf + r * cf) * tt, q * cf - r * sf, (q * sf + r * cf) / ct,
        ((iyy - izz) * q * r + j * q * w0 + tq[0]) / ixx,
        ((izz - ixx) * p * r - j * p * w0 + tq[1]) / iyy,
        ((ixx - iyy) * p * q + tq[2]) / izz,
        *((u - tq) / tau),
    ])


def test_discrete_model_is_zoh_of_linearization_and_matches_nonlinear_step():
    mpc = _mpc()
    euler = np.array([0.1, -0.2, 0.4])
    rates = np.array([0.5, -0.3, 0.8])
    w0 = 35.0
    A, B, c = mpc.discrete_model(euler, rates, w0)
    # against scipy's matrix exponential of the same augmented matrix
    e = expm(mpc._aug * mpc.dt)
    np.testing.assert_allclose(A, e[:9, :9], rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(B, e[:9, 9:12], rtol=1e-6, atol=1e-10)
    # against an RK4 integration of the nonlinear model from the linearization point
    x0 = np.r_[euler, rates, 0.01, -0.02, 0.005]
    u = np.array([0.05, -0.03, 0.01])
    x, h = x0.copy(), mpc.dt / 20
    for _ in range(20):
        k1 = _nonlinear_rhs(x, u, w0)
        k2 = _nonlinear_rhs(x + h / 2 * k1, u, w0)
        k3 = _nonlinear_rhs(x + h / 2 * k2, u, w0)
        k4 = _nonlinear_rhs(x + h * k3, u, w0)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(A @ x0 + B @ u + c, x, atol=2e-6)


def _rotor_w(mpc, u1, torques):
    return mpc.mixer.squared_speeds(np.r_[u1, torques])


@settings(max_examples=60, deadline=None)
@given(
    phi=st.floats(-0.7, 0.7), theta=st.floats(-0.7, 0.7), psi=st.floats(-math.pi, math.pi),
    rates=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    ref=st.lists(st.floats(-0.78, 0.78), min_size=2, max_size=2), psi_r=st.floats(-math.pi, math.pi),
    u1=st.floats(0.0, 125.0), prev=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
)
def test_commands_finite_and_within_every_limit(phi, theta, psi, rates, ref, psi_r, u1, prev):
    mpc = _mpc()
    mpc.u_prev = np.array(prev) * mpc.u_max
    lo, hi = mpc.rotor_bounds(u1)
    prev_feasible = not mpc._poly_violated(mpc.u_prev, lo, hi)
    u_prev = mpc.u_prev.copy()
    cmd = mpc.step(np.array([phi, theta, psi]), np.array(rates), np.array([*ref, psi_r]), u1, 0.0)
    tq = cmd.torques_nm
    assert np.all(np.isfinite(tq))
    assert np.all(np.abs(tq) <= mpc.u_max + 1e-9)
    w = _rotor_w(mpc, u1, tq)
    tol = 1e-3 * mpc.w_max
    assert np.all(w >= -tol) and np.all(w <= mpc.w_max + tol)
    du_max = np.array(CFG.controller.inner.du_max_nm)
    if prev_feasible:  # the rate box is relative to the previous command (rotor limits win)
        assert np.all(np.abs(tq - u_prev) <= du_max * (1 + 1e-3))


@settings(max_examples=30, deadline=None)
@given(u1=st.floats(0.0, 125.0), prev=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
def test_injected_failure_fallback_finite_and_within_limits(u1, prev):
    mpc = _mpc()
    mpc.step(np.zeros(3), np.zeros(3), np.array([0.2, -0.1, 0.3]), HOVER_U1, 0.0)
    mpc.u_prev = np.array(prev) * mpc.u_max
    mpc.mpc.inject_failure = True
    cmd = mpc.step(np.array([0.1, 0.0, 0.0]), np.zeros(3), np.array([0.2, -0.1, 0.3]), u1, 0.0)
    assert cmd.result.fallback
    tq = cmd.torques_nm
    assert np.all(np.isfinite(tq)) and np.all(np.abs(tq) <= mpc.u_max + 1e-12)
    w = _rotor_w(mpc, u1, tq)
    assert np.all(w >= -1e-6 * mpc.w_max) and np.all(w <= mpc.w_max * (1 + 1e-9))


def test_hover_torques_respect_rotor_limits_not_just_the_box():
    mpc = _mpc()
    cmd = mpc.step(np.zeros(3), np.zeros(3), np.array([0.7, 0.0, 0.0]), HOVER_U1, 0.0)
    # the box allows 7.2 N m; at hover thrust the rotors allow at most l U1 ~ 1.47 N m of roll
    # (rotor 2 carrying everything, 4 stopped; 0.73 N m with zero yaw torque)
    u2, _, u4 = cmd.torques_nm
    assert 0.0 < u2 <= V.arm_length_m * HOVER_U1 * (1 + 1e-3)
    w = _rotor_w(mpc, HOVER_U1, cmd.torques_nm)
    assert np.all(w >= -1e-3 * mpc.w_max)


def test_roll_and_pitch_errors_give_correct_torque_signs():
    mpc = _mpc()
    cmd = mpc.step(np.zeros(3), np.zeros(3), np.array([0.1, -0.1, 0.0]), HOVER_U1, 0.0)
    assert cmd.torques_nm[0] > 0.0 and cmd.torques_nm[1] < 0.0


def test_yaw_error_is_wrapped_short_way_round():
    mpc = _mpc()
    # measured psi just above -pi, reference just below +pi: the short way is negative
    cmd = mpc.step(np.array([0.0, 0.0, -math.pi + 0.1]), np.zeros(3), np.array([0.0, 0.0, math.pi - 0.1]),
                   HOVER_U1, 0.0)
    assert cmd.torques_nm[2] < 0.0
    mpc.reset()
    cmd = mpc.step(np.array([0.0, 0.0, math.pi - 0.1]), np.zeros(3), np.array([0.0, 0.0, -math.pi + 0.1]),
                   HOVER_U1, 0.0)
    assert cmd.torques_nm[2] > 0.0


def test_paper_model_without_lag_is_six_states():
    mpc = _mpc(["controller.inner.motor_time_constant_s=0"])
    assert mpc.nx == 6
    cmd = mpc.step(np.zeros(3), np.zeros(3), np.array([0.1, 0.0, 0.0]), HOVER_U1, 0.0)
    assert cmd.torques_nm[0] > 0.0
