"""Outer translational MPC: Eq. 2 linearization, limits, preview, disturbance compensation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from autopilot.configuration import load_config
from autopilot.control.position_mpc import PositionMpc, accel_and_jacobian

CFG = load_config("paper-nominal")
V = CFG.vehicle
OUT = CFG.controller.outer
HOVER = V.mass_kg * V.gravity_m_s2


def _mpc(overrides=()) -> PositionMpc:
    cfg = load_config("paper-nominal", list(overrides)) if overrides else CFG
    return PositionMpc(cfg.vehicle, cfg.controller)


def test_eq2_accelerations_and_jacobian():
    u = np.array([7.0, 0.2, -0.1])
    psi = 0.7
    a, jac = accel_and_jacobian(u, psi, V.mass_kg, V.gravity_m_s2)
    phi, th = u[1], u[2]
    k = u[0] / V.mass_kg
    np.testing.assert_allclose(a, [
        (math.sin(psi) * math.sin(phi) + math.cos(psi) * math.sin(th) * math.cos(phi)) * k,
        (-math.cos(psi) * math.sin(phi) + math.sin(psi) * math.sin(th) * math.cos(phi)) * k,
        -V.gravity_m_s2 + math.cos(th) * math.cos(phi) * k,
    ])
    h = 1e-6
    for j in range(3):
        du = np.zeros(3)
        du[j] = h
        fd = (accel_and_jacobian(u + du, psi, V.mass_kg, V.gravity_m_s2)[0]
              - accel_and_jacobian(u - du, psi, V.mass_kg, V.gravity_m_s2)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, j], fd, rtol=1e-6, atol=1e-8)


def test_lag_model_is_zoh_of_linearization():
    mpc = _mpc()
    A, B, c, gd = mpc.discrete_lag_model(7.0, 0.1, -0.05, 0.3)
    e = expm(mpc._aug * mpc.dt)
    np.testing.assert_allclose(gd, e[:8, 11:14], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(A, e[:8, :8], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(B, e[:8, 8:11], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(c, e[:8, -1], rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("tau", [0.0, 0.04])
def test_hover_at_reference_holds_thrust_and_level(tau):
    mpc = _mpc([f"controller.outer.attitude_time_constant_s={tau}"])
    ref = np.tile([0.0, 0.0, 1.0], (mpc.hp, 1))
    for _ in range(3):
        res = mpc.step(np.array([0.0, 0.0, 1.0]), np.zeros(3), 0.3, ref, None, np.zeros(2))
    assert not res.fallback
    assert res.u[0] == pytest.approx(HOVER, abs=1e-3)
    assert abs(res.u[1]) < 1e-5 and abs(res.u[2]) < 1e-5


def test_direction_of_response_uses_measured_yaw():
    # target in world +x, vehicle yawed by 90 deg: body +x points to world +y, so moving to world
    # +x needs a roll (Eq. 2 with psi = pi/2: x_dd = sin(phi) U1/m, y_dd = sin(theta) cos(phi) U1/m)
    mpc = _mpc()
    ref = np.tile([1.0, 0.0, 0.0], (mpc.hp, 1))
    res = mpc.step(np.zeros(3), np.zeros(3), math.pi / 2, ref, None, np.zeros(2))
    assert res.u[1] > 0.0 and abs(res.u[2]) < 1e-3 * abs(res.u[1])
    mpc.reset()
    res = mpc.step(np.zeros(3), np.zeros(3), 0.0, ref, None, np.zeros(2))
    assert res.u[2] > 0.0 and abs(res.u[1]) < abs(res.u[2])


@settings(max_examples=60, deadline=None)
@given(
    pos=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    vel=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    att=st.lists(st.floats(-0.7, 0.7), min_size=2, max_size=2),
    psi=st.floats(-math.pi, math.pi),
    target=st.lists(st.floats(-20, 20), min_size=3, max_size=3),
    prev=st.tuples(st.floats(0.0, 125.0), st.floats(-0.78, 0.78), st.floats(-0.78, 0.78)),
    dist=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
)
def test_commands_finite_and_within_every_limit(pos, vel, att, psi, target, prev, dist):
    mpc = _mpc()
    mpc.u_prev = np.array(prev)
    ref = np.tile(target, (mpc.hp, 1)) + np.linspace(0, 1, mpc.hp)[:, None]
    res = mpc.step(np.array(pos), np.array(vel), psi, ref, np.array(dist), np.array(att))
    u = res.u
    assert np.all(np.isfinite(u))
    lim = OUT.angle_limit_rad
    assert -1e-9 <= u[0] <= V.max_total_thrust_n + 1e-9
    assert abs(u[1]) <= lim + 1e-9 and abs(u[2]) <= lim + 1e-9
    du = u - np.array(prev)
    assert abs(du[0]) <= OUT.du_max_thrust_n * (1 + 1e-3)
    assert abs(du[1]) <= OUT.du_max_angle_rad * (1 + 1e-3)
    assert abs(du[2]) <= OUT.du_max_angle_rad * (1 + 1e-3)


def test_injected_failure_fallback_within_limits():
    mpc = _mpc()
    ref = np.tile([3.0, 0.0, 2.0], (mpc.hp, 1))
    ok = mpc.step(np.zeros(3), np.zeros(3), 0.0, ref, None, np.zeros(2))
    mpc.mpc.inject_failure = True
    fb = mpc.step(np.zeros(3), np.zeros(3), 0.0, ref, None, np.zeros(2))
    assert fb.fallback and not ok.fallback
    assert np.all(np.isfinite(fb.u))
    assert np.all(np.abs(fb.u - ok.u) <= np.array([OUT.du_max_thrust_n, OUT.du_max_angle_rad, OUT.du_max_angle_rad]) + 1e-12)


def test_disturbance_enters_prediction_only_when_compensating():
    d = np.array([0.0, 0.0, -2.0])  # vehicle weaker than modelled
    ref = np.tile([0.0, 0.0, 0.0], (OUT.prediction_horizon, 1))
    on = _mpc(["controller.disturbance_compensation=true"])
    off = _mpc(["controller.disturbance_compensation=false"])
    for _ in range(40):
        r_on = on.step(np.zeros(3), np.zeros(3), 0.0, ref, d, np.zeros(2))
        r_off = off.step(np.zeros(3), np.zeros(3), 0.0, ref, d, np.zeros(2))
    # at rest on the reference, compensation raises thrust by m |d_z|; the paper's controller does not
    assert r_on.u[0] == pytest.approx(HOVER + V.mass_kg * 2.0, rel=1e-3)
    assert r_off.u[0] == pytest.approx(HOVER, rel=1e-3)


def test_preview_is_used():
    # same current reference, different future: the command differs (preview of r(k+i))
    mpc_a, mpc_b = _mpc(), _mpc()
    hp = mpc_a.hp
    still = np.zeros((hp, 3))
    moving = np.zeros((hp, 3))
    moving[:, 0] = np.linspace(0.0, 0.5, hp)
    ra = mpc_a.step(np.zeros(3), np.zeros(3), 0.0, still, None, np.zeros(2))
    rb = mpc_b.step(np.zeros(3), np.zeros(3), 0.0, moving, None, np.zeros(2))
    assert abs(ra.u[2]) < 1e-6 and rb.u[2] > 1e-3
