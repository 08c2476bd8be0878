"""Frame conversions: Euler / quaternion / rotation round trips, rates, ENU<->NED, FLU<->FRD;
every conversion against scipy.spatial.transform.Rotation on random draws; the compiled scalar
variants (autopilot.frames_kernels) equal to the Python ones bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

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


# ---- every conversion against scipy.spatial.transform.Rotation (random draws) ---------------

N_DRAWS = 500


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def _random_quats(rng: np.random.Generator, n: int = N_DRAWS) -> np.ndarray:
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _random_euler(rng: np.random.Generator, n: int = N_DRAWS) -> np.ndarray:
    """(phi, theta, psi) with |theta| < pi/2 - 0.05 (away from gimbal lock)."""
    return np.column_stack([rng.uniform(-math.pi, math.pi, n), rng.uniform(-1.52, 1.52, n),
                            rng.uniform(-math.pi, math.pi, n)])


def _scipy_euler(e) -> Rotation:
    # ours: R = Rz(psi) Ry(theta) Rx(phi), i.e. intrinsic Z-Y-X with angles (psi, theta, phi)
    return Rotation.from_euler("ZYX", [e[2], e[1], e[0]])


def _same_rotation_quat(a: np.ndarray, b: np.ndarray, atol: float) -> None:
    """q and -q are the same rotation."""
    s = 1.0 if float(a @ b) >= 0.0 else -1.0
    np.testing.assert_allclose(a, s * b, atol=atol)


def test_quat_to_rotation_matches_scipy() -> None:
    for q in _random_quats(_rng(1)):
        ref = Rotation.from_quat(q, scalar_first=True).as_matrix()
        np.testing.assert_allclose(fr.quat_to_rotation(q), ref, atol=1e-14)
        np.testing.assert_allclose(np.array(fr.quat_to_rotation_s(*q)).reshape(3, 3), ref, atol=1e-14)


def test_euler_to_rotation_and_quat_match_scipy() -> None:
    for e in _random_euler(_rng(2)):
        ref = _scipy_euler(e)
        np.testing.assert_allclose(fr.euler_to_rotation(*e), ref.as_matrix(), atol=1e-14)
        _same_rotation_quat(fr.euler_to_quat(*e), ref.as_quat(scalar_first=True), atol=1e-14)


def test_quat_and_rotation_to_euler_match_scipy() -> None:
    rng = _rng(3)
    for q in _random_quats(rng):
        psi, theta, phi = Rotation.from_quat(q, scalar_first=True).as_euler("ZYX")
        if abs(theta) > 1.5:  # near gimbal lock the roll/yaw split is ill-conditioned
            continue
        np.testing.assert_allclose(fr.quat_to_euler(q), [phi, theta, psi], atol=1e-12)
        np.testing.assert_allclose(fr.rotation_to_euler(fr.quat_to_rotation(q)), [phi, theta, psi], atol=1e-12)
        assert fr.quat_to_yaw_s(*q) == fr.quat_to_euler(q)[2]


def test_quat_multiply_conj_normalize_match_scipy() -> None:
    rng = _rng(4)
    qs = _random_quats(rng, 2 * N_DRAWS)
    for a, b in zip(qs[:N_DRAWS], qs[N_DRAWS:]):
        ra, rb = Rotation.from_quat(a, scalar_first=True), Rotation.from_quat(b, scalar_first=True)
        _same_rotation_quat(fr.quat_multiply(a, b), (ra * rb).as_quat(scalar_first=True), atol=1e-14)
        _same_rotation_quat(fr.quat_conj(a), ra.inv().as_quat(scalar_first=True), atol=1e-15)
        k = rng.uniform(0.2, 5.0) * (1.0 if rng.random() < 0.5 else -1.0)
        n = fr.quat_normalize(k * a)
        np.testing.assert_allclose(n, math.copysign(1.0, k) * a, atol=1e-15)  # the sign is kept
        c = fr.quat_normalize(k * a, canonical=True)
        assert c[0] >= 0.0
        _same_rotation_quat(c, a, atol=1e-15)


def test_rotation_vector_maps_match_scipy() -> None:
    rng = _rng(5)
    for _ in range(N_DRAWS):
        # angles up to just below pi, plus the series branches of the small angles
        phi = rng.standard_normal(3)
        phi *= rng.choice([1e-10, 1e-6, 1e-3, 0.5, 2.0, 3.1]) / np.linalg.norm(phi)
        ref = Rotation.from_rotvec(phi)
        _same_rotation_quat(fr.quat_exp(phi), ref.as_quat(scalar_first=True), atol=1e-15)
        np.testing.assert_allclose(fr.so3_exp(phi), ref.as_matrix(), atol=1e-14)
        np.testing.assert_allclose(fr.quat_log(ref.as_quat(scalar_first=True)), phi, atol=1e-12)
        q = _random_quats(rng, 1)[0]
        # q (x) Exp(phi): phi is a body-frame (right) increment
        ref_q = (Rotation.from_quat(q, scalar_first=True) * ref).as_quat(scalar_first=True)
        _same_rotation_quat(fr.quat_times_exp(q, phi), ref_q, atol=1e-14)
        assert np.linalg.norm(fr.quat_times_exp(q, phi)) == pytest.approx(1.0, abs=1e-15)


def test_right_jacobian_against_scipy_exponential() -> None:
    rng = _rng(6)
    for _ in range(200):
        phi = rng.standard_normal(3) * rng.choice([1e-5, 0.3, 2.0])
        dphi = 1e-7 * rng.standard_normal(3)
        lhs = Rotation.from_rotvec(phi + dphi).as_matrix()
        rhs = Rotation.from_rotvec(phi).as_matrix() @ Rotation.from_rotvec(fr.so3_right_jacobian(phi) @ dphi).as_matrix()
        np.testing.assert_allclose(lhs, rhs, atol=1e-13)
        E, Jr = fr.so3_exp_and_right_jacobian(phi)
        np.testing.assert_array_equal(E, fr.so3_exp(phi))
        np.testing.assert_array_equal(Jr, fr.so3_right_jacobian(phi))


def test_skew_is_the_cross_product() -> None:
    rng = _rng(7)
    for _ in range(100):
        v, u = rng.standard_normal(3), rng.standard_normal(3)
        np.testing.assert_allclose(fr.skew(v) @ u, np.cross(v, u), atol=1e-15)


def test_rotate_and_body_axis_match_scipy() -> None:
    rng = _rng(8)
    for q in _random_quats(rng):
        rot = Rotation.from_quat(q, scalar_first=True)
        v = rng.standard_normal(3)
        r9 = fr.quat_to_rotation_s(*q)
        np.testing.assert_allclose(fr.rotate_s(r9, *v), rot.apply(v), atol=1e-14)
        np.testing.assert_allclose(fr.rotate_inverse_s(r9, *v), rot.inv().apply(v), atol=1e-14)
        # the thrust axis is exactly R's third column (same expressions)
        assert fr.quat_body_z_s(*q) == (r9[2], r9[5], r9[8])


def test_quat_derivative_is_the_attitude_kinematics() -> None:
    """q_dot = q (x) (0, w) / 2: integrating it over a short step matches q (x) Exp(w h)."""
    rng = _rng(9)
    h = 1e-6
    for q in _random_quats(rng, 100):
        w = rng.standard_normal(3) * 3.0
        qd = np.array(fr.quat_derivative_s(*q, *w))
        ref = Rotation.from_quat(q, scalar_first=True) * Rotation.from_rotvec(w * h)
        _same_rotation_quat(fr.quat_normalize(q + h * qd), ref.as_quat(scalar_first=True), atol=1e-11)
        np.testing.assert_allclose(qd, 0.5 * fr.quat_multiply(q, np.array([0.0, *w])), atol=1e-15)


def test_euler_rates_match_scipy_rotation_derivative() -> None:
    """Body rates w with R_dot = R [w]x, from scipy rotations at e +- h de."""
    rng = _rng(10)
    h = 1e-6
    for e in _random_euler(rng, 200):
        de = rng.standard_normal(3)
        rdot = (_scipy_euler(e + h * de).as_matrix() - _scipy_euler(e - h * de).as_matrix()) / (2 * h)
        w_hat = _scipy_euler(e).as_matrix().T @ rdot
        w = np.array([w_hat[2, 1], w_hat[0, 2], w_hat[1, 0]])
        np.testing.assert_allclose(fr.euler_rates_to_body_rates(e[0], e[1], de), w, atol=1e-7)
        np.testing.assert_allclose(fr.body_rates_to_euler_rates(e[0], e[1], w), de,
                                   atol=1e-7 / math.cos(e[1]) ** 2)


def test_euler_rates_stay_finite_at_gimbal_lock() -> None:
    er = fr.body_rates_to_euler_rates(0.1, math.pi / 2, np.array([0.1, 0.2, 0.3]))
    assert np.all(np.isfinite(er))


def test_ned_frd_attitude_matches_scipy() -> None:
    """The MAVLink attitude conversion against the conjugated rotation built with scipy."""
    assert np.linalg.det(ENU_TO_NED) == pytest.approx(1.0)  # both axis maps are proper rotations
    for e in _random_euler(_rng(11), 200):
        r_ned = ENU_TO_NED @ _scipy_euler(e).as_matrix() @ FLU_TO_FRD.T
        yaw, pitch, roll = Rotation.from_matrix(r_ned).as_euler("ZYX")
        got = fr.euler_enu_flu_to_ned_frd(e)
        d = got - [roll, pitch, yaw]
        d[2] = fr.wrap_pi(d[2])
        np.testing.assert_allclose(d, 0.0, atol=1e-9)


# ---- the scalar variants: the array functions and the compiled copies give the same bits ------


def test_array_functions_are_the_scalar_variants() -> None:
    rng = _rng(12)
    for q, e in zip(_random_quats(rng, 100), _random_euler(rng, 100)):
        np.testing.assert_array_equal(fr.quat_to_rotation(q), np.array(fr.quat_to_rotation_s(*q)).reshape(3, 3))
        np.testing.assert_array_equal(fr.quat_to_euler(q), fr.quat_to_euler_s(*q))
        np.testing.assert_array_equal(fr.euler_to_quat(*e), fr.euler_to_quat_s(*e))
        np.testing.assert_array_equal(fr.euler_to_rotation(*e), np.array(fr.euler_to_rotation_s(*e)).reshape(3, 3))


def _scalar_cases(rng: np.random.Generator):
    """(scalar variant, arguments) for every scalar variant, random arguments incl. small angles."""
    q = tuple(_random_quats(rng, 1)[0].tolist())
    q2 = tuple(_random_quats(rng, 1)[0].tolist())
    e = tuple(_random_euler(rng, 1)[0].tolist())
    v = tuple(rng.standard_normal(3).tolist())
    small = tuple((rng.standard_normal(3) * rng.choice([1e-12, 1e-9, 1e-5, 1.0])).tolist())
    r9 = fr.quat_to_rotation_s(*q)
    return [
        (fr.quat_to_rotation_s, q), (fr.quat_body_z_s, q), (fr.rotate_s, (r9, *v)),
        (fr.rotate_inverse_s, (r9, *v)), (fr.quat_to_yaw_s, q), (fr.quat_to_euler_s, q),
        (fr.euler_to_quat_s, e), (fr.euler_to_rotation_s, e), (fr.body_rates_to_euler_rates_s, e[:2] + v),
        (fr.euler_rates_to_body_rates_s, e[:2] + v), (fr.quat_multiply_s, q + q2),
        (fr.quat_derivative_s, q + v), (fr.quat_normalize_s, tuple(3.0 * c for c in q)),
        (fr.quat_exp_s, small), (fr.quat_times_exp_s, q + small),
        (fr.so3_coefficients_s, (float(np.dot(small, small)),)),
    ]


def test_compiled_scalar_variants_equal_python_bit_for_bit() -> None:
    from autopilot import frames_kernels as FK

    if not FK.AVAILABLE:
        pytest.skip("numba not available")
    assert len(FK.COMPILED) == len(FK.SCALAR_VARIANTS)
    compiled = {c.py_func: c for c in FK.COMPILED}
    rng = _rng(13)
    seen = set()
    for _ in range(50):
        for fn, args in _scalar_cases(rng):
            seen.add(fn)
            assert compiled[fn](*args) == fn(*args), fn.__name__
    assert seen == set(FK.SCALAR_VARIANTS)
