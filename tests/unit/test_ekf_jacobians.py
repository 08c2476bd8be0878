"""Analytic EKF Jacobians against central finite differences at random states.

The error state is perturbed through ``inject`` and the result compared through ``difference``,
so the test checks exactly the manifold (local attitude error) convention the filter uses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.estimation import jacobians as J
from autopilot.frames import quat_multiply, quat_to_euler, quat_to_rotation

G = 9.81


def random_nominal(rng: np.random.Generator, any_attitude: bool = True) -> J.Nominal:
    q = rng.standard_normal(4) if any_attitude else np.array([1.0, *(0.2 * rng.standard_normal(3))])
    q = J.quat_normalize(q)
    return J.Nominal(
        p=rng.normal(0, 5, 3), v=rng.normal(0, 2, 3), q=q,
        bg=rng.normal(0, 0.01, 3), ba=rng.normal(0, 0.1, 3), d=rng.normal(0, 1.0, 3),
        bb=float(rng.normal(0, 0.5)),
    )


def fd_jacobian(fun, x: J.Nominal, out_dim: int, eps: float = 1e-6) -> np.ndarray:
    """d fun(x (+) dx) / d dx by central differences; fun returns a vector."""
    cols = []
    for j in range(J.N_ERR):
        dx = np.zeros(J.N_ERR)
        dx[j] = eps
        cols.append((fun(J.inject(x, dx)) - fun(J.inject(x, -dx))) / (2 * eps))
    return np.array(cols).T.reshape(out_dim, J.N_ERR)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), dt=st.sampled_from([0.001, 0.004, 0.02]))
def test_transition_matrix_matches_finite_differences(seed: int, dt: float) -> None:
    rng = np.random.default_rng(seed)
    x = random_nominal(rng)
    gyro = rng.normal(0, 3.0, 3)  # up to several rad/s: the exact Exp / Jr blocks matter
    accel = rng.normal(0, 5.0, 3) + np.array([0, 0, G])
    x1 = J.propagate(x, gyro, accel, dt, G)

    def step(xp: J.Nominal) -> np.ndarray:
        return J.difference(J.propagate(xp, gyro, accel, dt, G), x1)

    F_fd = fd_jacobian(step, x, J.N_ERR)
    R = quat_to_rotation(x.q)
    F = J.transition_matrix(R, accel - x.ba, gyro - x.bg, dt)
    np.testing.assert_allclose(F, F_fd, atol=2e-7, rtol=1e-5)


def test_transition_matrix_buffer_reuse_gives_same_result() -> None:
    rng = np.random.default_rng(3)
    buf = np.eye(J.N_ERR)
    for _ in range(5):
        R = quat_to_rotation(J.quat_normalize(rng.standard_normal(4)))
        f, w = rng.normal(0, 5, 3), rng.normal(0, 2, 3)
        np.testing.assert_array_equal(J.transition_matrix(R, f, w, 0.004, out=buf),
                                      J.transition_matrix(R, f, w, 0.004))


@pytest.mark.parametrize("seed", range(20))
def test_measurement_jacobians_match_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = random_nominal(rng, any_attitude=seed % 2 == 0)
    age = float(rng.uniform(0, 0.05))
    np.testing.assert_allclose(J.H_position(age), fd_jacobian(lambda s: J.h_position(s, age), x, 3),
                               atol=1e-8)
    np.testing.assert_allclose(J.H_baro(), fd_jacobian(lambda s: np.array([J.h_baro(s)]), x, 1), atol=1e-8)
    u = float(rng.uniform(0, 20))
    np.testing.assert_allclose(J.H_specific_force(x),
                               fd_jacobian(lambda s: J.h_specific_force(s, u), x, 3), atol=1e-7)
    R = quat_to_rotation(x.q)
    if math.hypot(R[0, 0], R[1, 0]) > 0.1:  # heading defined away from +-90 deg pitch
        h_fd = fd_jacobian(lambda s: np.array([J.h_heading(s)]), x, 1)
        np.testing.assert_allclose(J.H_heading(x), h_fd, atol=1e-6)


def test_heading_model_is_the_zyx_yaw() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        x = random_nominal(rng, any_attitude=False)
        assert J.h_heading(x) == pytest.approx(quat_to_euler(x.q)[2], abs=1e-12)


def test_so3_helpers_round_trip_and_agree() -> None:
    rng = np.random.default_rng(11)
    for _ in range(100):
        phi = rng.normal(0, 1.0, 3)
        q = J.quat_exp(phi)
        np.testing.assert_allclose(quat_to_rotation(q), J.so3_exp(phi), atol=1e-12)
        np.testing.assert_allclose(J.quat_log(q), phi if np.linalg.norm(phi) < math.pi else J.quat_log(q),
                                   atol=1e-10)
        a, b = J.quat_normalize(rng.standard_normal(4)), J.quat_normalize(rng.standard_normal(4))
        np.testing.assert_allclose(J.quat_multiply_fast(a, b), quat_multiply(a, b), atol=1e-15)
        E, Jr = J._exp_and_jr(phi)
        np.testing.assert_allclose(E, J.so3_exp(phi), atol=1e-12)
        np.testing.assert_allclose(Jr, J.so3_right_jacobian(phi), atol=1e-12)
    # tiny angles use the series branch and stay accurate
    for s in (0.0, 1e-9, 1e-6):
        phi = np.array([s, -2 * s, 0.5 * s])
        np.testing.assert_allclose(J.so3_exp(phi), np.eye(3) + J.skew(phi), atol=1e-12)
        np.testing.assert_allclose(J.quat_log(J.quat_exp(phi)), phi, atol=1e-15)


def test_right_jacobian_definition() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        phi = rng.normal(0, 1.0, 3)
        dphi = 1e-6 * rng.standard_normal(3)
        lhs = J.so3_exp(phi + dphi)
        rhs = J.so3_exp(phi) @ J.so3_exp(J.so3_right_jacobian(phi) @ dphi)
        np.testing.assert_allclose(lhs, rhs, atol=1e-11)


def test_inject_difference_are_inverse() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        x = random_nominal(rng)
        dx = rng.normal(0, 0.3, J.N_ERR)
        np.testing.assert_allclose(J.difference(J.inject(x, dx), x), dx, atol=1e-10)
