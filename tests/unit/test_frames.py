"""Frame conversions: Euler / quaternion / rotation round trips, rates, ENU<->NED, FLU<->FRD."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot import frames as fr

angle = st.floats(-math.pi + 1e-6, math.pi - 1e-6)
tilt = st.floats(-1.5, 1.5)  # away from gimbal lock


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


ENU_TO_NED = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def test_wrap_pi():
    assert fr.wrap_pi(0.0) == 0.0
    assert fr.wrap_pi(math.pi) == pytest.approx(math.pi)
    assert fr.wrap_pi(-math.pi) == pytest.approx(math.pi)  # (-pi, pi]
    assert fr.wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert fr.wrap_pi(-7.0) == pytest.approx(-7.0 + 2 * math.pi)
    assert fr.wrap_pi(100.0) == pytest.approx(math.remainder(100.0, 2 * math.pi))


def test_rotation_is_zyx_product():
    phi, theta, psi = 0.3, -0.4, 2.0
    np.testing.assert_allclose(fr.euler_to_rotation(phi, theta, psi), rz(psi) @ ry(theta) @ rx(phi), atol=1e-14)


def test_positive_angles_follow_flu_axes():
    # positive roll lifts the left (+y) side, positive pitch lowers the nose (+x), positive yaw turns left
    y_left = fr.euler_to_rotation(0.2, 0, 0) @ [0, 1, 0]
    assert y_left[2] > 0
    nose = fr.euler_to_rotation(0, 0.2, 0) @ [1, 0, 0]
    assert nose[2] < 0
    nose = fr.euler_to_rotation(0, 0, 0.2) @ [1, 0, 0]
    assert nose[1] > 0


@settings(max_examples=200, deadline=None)
@given(angle, tilt, angle)
def test_euler_quat_rotation_round_trips(phi, theta, psi):
    q = fr.euler_to_quat(phi, theta, psi)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    np.testing.assert_allclose(fr.quat_to_rotation(q), fr.euler_to_rotation(phi, theta, psi), atol=1e-12)
    np.testing.assert_allclose(fr.quat_to_euler(q), [phi, theta, psi], atol=1e-9)
    np.testing.assert_allclose(fr.rotation_to_euler(fr.euler_to_rotation(phi, theta, psi)), [phi, theta, psi], atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(angle, tilt, angle, angle, tilt, angle)
def test_quat_multiply_composes_rotations(a1, a2, a3, b1, b2, b3):
    qa, qb = fr.euler_to_quat(a1, a2, a3), fr.euler_to_quat(b1, b2, b3)
    np.testing.assert_allclose(
        fr.quat_to_rotation(fr.quat_multiply(qa, qb)),
        fr.quat_to_rotation(qa) @ fr.quat_to_rotation(qb),
        atol=1e-12,
    )


@settings(max_examples=100, deadline=None)
@given(angle, tilt, st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_body_euler_rates_round_trip(phi, theta, pqr):
    er = fr.body_rates_to_euler_rates(phi, theta, np.array(pqr))
    np.testing.assert_allclose(fr.euler_rates_to_body_rates(phi, theta, er), pqr, atol=1e-8 / math.cos(theta) ** 2)


def test_euler_rates_match_numerical_derivative_of_rotation():
    # R_dot = R [w]x with w the body rates
    e = np.array([0.3, -0.2, 1.1])
    de = np.array([0.5, -0.7, 0.9])
    h = 1e-6
    r0 = fr.euler_to_rotation(*(e - h * de))
    r1 = fr.euler_to_rotation(*(e + h * de))
    rdot = (r1 - r0) / (2 * h)
    w_hat = fr.euler_to_rotation(*e).T @ rdot
    w = np.array([w_hat[2, 1], w_hat[0, 2], w_hat[1, 0]])
    np.testing.assert_allclose(fr.euler_rates_to_body_rates(e[0], e[1], de), w, atol=1e-6)


def test_enu_ned_vectors_both_ways():
    v = np.array([1.0, 2.0, 3.0])  # 1 m east, 2 m north, 3 m up
    np.testing.assert_array_equal(fr.enu_to_ned(v), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(fr.ned_to_enu(fr.enu_to_ned(v)), v)
    np.testing.assert_array_equal(fr.ned_to_enu(np.array([2.0, 1.0, -3.0])), v)
    np.testing.assert_array_equal(fr.enu_to_ned(v), ENU_TO_NED @ v)


def test_flu_frd_vectors_both_ways():
    v = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(fr.flu_to_frd(v), [1.0, -2.0, -3.0])
    np.testing.assert_array_equal(fr.frd_to_flu(fr.flu_to_frd(v)), v)


@settings(max_examples=200, deadline=None)
@given(angle, tilt, angle)
def test_euler_enu_flu_to_ned_frd_matches_rotation_conjugation(phi, theta, psi):
    r_enu = fr.euler_to_rotation(phi, theta, psi)  # FLU body -> ENU world
    r_ned = ENU_TO_NED @ r_enu @ FLU_TO_FRD.T  # FRD body -> NED world
    expected = fr.rotation_to_euler(r_ned)  # NED ZYX convention has the same formula
    got = fr.euler_enu_flu_to_ned_frd(np.array([phi, theta, psi]))
    d = got - expected
    d[2] = fr.wrap_pi(d[2])
    np.testing.assert_allclose(d, 0.0, atol=1e-9)
    back = fr.euler_ned_frd_to_enu_flu(got)
    d = back - [phi, theta, psi]
    d[2] = fr.wrap_pi(d[2])
    np.testing.assert_allclose(d, 0.0, atol=1e-9)


def test_heading_examples_ned():
    # nose pointing north: ENU psi = pi/2, NED yaw = 0; nose east: ENU psi = 0, NED yaw = pi/2
    assert fr.euler_enu_flu_to_ned_frd(np.array([0, 0, math.pi / 2]))[2] == pytest.approx(0.0)
    assert fr.euler_enu_flu_to_ned_frd(np.array([0, 0, 0.0]))[2] == pytest.approx(math.pi / 2)
    # nose-down in the paper's theta (> 0) is a negative NED pitch
    assert fr.euler_enu_flu_to_ned_frd(np.array([0, 0.1, 0]))[1] == pytest.approx(-0.1)
