"""Analytic EKF Jacobians against central finite differences at random states; the nominal
propagation against exact motion (scipy rotations); the error-reset Jacobian.

The error state is perturbed through ``inject`` and the result compared through ``difference``,
so the test checks exactly the manifold (local attitude error) convention the filter uses.
``propagate_step`` / ``inject`` / the measurement models are what the filter runs (its reference
path calls them; its compiled kernels are checked against them in test_ekf_kernels.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot.estimation import jacobians as J
from autopilot.frames import (
    quat_multiply,
    quat_normalize,
    quat_to_euler,
    quat_to_rotation,
    skew,
    so3_exp_and_right_jacobian,
    so3_right_jacobian,
)

G = 9.81


def random_nominal(rng: np.random.Generator, any_attitude: bool = True) -> J.Nominal:
    q = rng.standard_normal(4) if any_attitude else np.array([1.0, *(0.2 * rng.standard_normal(3))])
    q = quat_normalize(q)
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
        R = quat_to_rotation(quat_normalize(rng.standard_normal(4)))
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
        a, b = quat_normalize(rng.standard_normal(4)), quat_normalize(rng.standard_normal(4))
        np.testing.assert_allclose(J.quat_multiply_fast(a, b), quat_multiply(a, b), atol=1e-15)
        E, Jr = so3_exp_and_right_jacobian(phi)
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


def test_propagate_matches_exact_motion_at_constant_rate_and_specific_force() -> None:
    """Zero biases, constant body rate w and world acceleration a: the attitude step is exact
    (q Exp(w dt), scipy), and p, v follow the constant-acceleration kinematics exactly."""
    rng = np.random.default_rng(21)
    for _ in range(200):
        x = random_nominal(rng)._replace(bg=np.zeros(3), ba=np.zeros(3))
        dt = float(rng.choice([0.001, 0.004, 0.02]))
        gyro = rng.normal(0, 2.0, 3)
        a_world = rng.normal(0, 3.0, 3)
        R0 = Rotation.from_quat(x.q, scalar_first=True)
        accel = R0.inv().apply(a_world + np.array([0.0, 0.0, G]))  # specific force, body
        out = J.propagate_step(x, gyro, accel, dt, G)
        x1 = out.x
        ref_q = (R0 * Rotation.from_rotvec(gyro * dt)).as_quat(scalar_first=True)
        np.testing.assert_allclose(x1.q * np.sign(x1.q @ ref_q), ref_q, atol=1e-14)
        np.testing.assert_allclose(x1.v, x.v + a_world * dt, atol=1e-12)
        np.testing.assert_allclose(x1.p, x.p + x.v * dt + 0.5 * a_world * dt * dt, atol=1e-12)
        np.testing.assert_allclose(out.R, R0.as_matrix(), atol=1e-14)
        np.testing.assert_array_equal(out.f_body, accel)
        np.testing.assert_array_equal(out.w_body, gyro)
        assert (x1.bg is x.bg) and (x1.d is x.d) and x1.bb == x.bb  # random walks: the mean stays
        xc = J.propagate(x, gyro, accel, dt, G)
        assert xc.bg is not x.bg and np.array_equal(xc.bg, x.bg)  # propagate: no shared arrays
        for a, b in zip(xc, x1):
            np.testing.assert_array_equal(a, b)


def test_propagate_subtracts_the_biases() -> None:
    rng = np.random.default_rng(22)
    x = random_nominal(rng)
    gyro, accel = rng.normal(0, 1, 3), rng.normal(0, 5, 3)
    a = J.propagate_step(x, gyro, accel, 0.004, G)
    b = J.propagate_step(x._replace(bg=np.zeros(3), ba=np.zeros(3)), gyro - x.bg, accel - x.ba, 0.004, G)
    for u, w in zip(a.x[:3], b.x[:3]):
        np.testing.assert_array_equal(u, w)


def test_inject_is_a_local_attitude_increment() -> None:
    rng = np.random.default_rng(23)
    for _ in range(100):
        x = random_nominal(rng)
        dx = rng.normal(0, 0.3, J.N_ERR)
        y = J.inject(x, dx)
        ref = (Rotation.from_quat(x.q, scalar_first=True) * Rotation.from_rotvec(dx[J.ITH])).as_quat(scalar_first=True)
        np.testing.assert_allclose(y.q * np.sign(y.q @ ref), ref, atol=1e-14)
        np.testing.assert_array_equal(y.p, x.p + dx[J.IP])
        np.testing.assert_array_equal(y.d, x.d + dx[J.ID])
        assert y.bb == x.bb + dx[J.IBB]


@pytest.mark.parametrize("seed", range(10))
def test_reset_jacobian_is_the_first_order_error_map(seed: int) -> None:
    """After injecting dtheta, an error e about the old estimate becomes e' = (old (+) e) (-) new;
    de'/de at e = 0 is Jr(dtheta), which G = I - [dtheta]x / 2 matches to O(|dtheta|^2)."""
    rng = np.random.default_rng(30 + seed)
    x = random_nominal(rng)
    dth = rng.normal(0, 1, 3) * rng.choice([1e-3, 1e-2, 0.1])
    dx = np.zeros(J.N_ERR)
    dx[J.ITH] = dth
    x_new = J.inject(x, dx)

    def err_after(e_th: np.ndarray) -> np.ndarray:
        e = np.zeros(J.N_ERR)
        e[J.ITH] = dth + e_th  # the true state, seen from the old estimate
        return J.difference(J.inject(x, e), x_new)[J.ITH]

    eps = 1e-6
    M = np.column_stack([(err_after(eps * u) - err_after(-eps * u)) / (2 * eps) for u in np.eye(3)])
    np.testing.assert_allclose(M, so3_right_jacobian(dth), atol=1e-8)
    G = J.reset_jacobian_attitude(dth)
    assert np.abs(G - M).max() <= 0.2 * float(dth @ dth) + 1e-8
    P = np.eye(J.N_ERR) + 0.1 * np.ones((J.N_ERR, J.N_ERR))
    P0 = P.copy()
    J.reset_covariance(P, dth)
    GG = np.eye(J.N_ERR)
    GG[6:9, 6:9] = G
    np.testing.assert_allclose(P, GG @ P0 @ GG.T, atol=1e-15)
    np.testing.assert_array_equal(P, P.T)


def test_measurement_models_from_R_are_the_nominal_ones() -> None:
    rng = np.random.default_rng(24)
    for _ in range(50):
        x = random_nominal(rng)
        R = quat_to_rotation(x.q)
        assert J.h_heading_from_R(R) == J.h_heading(x)
        u = float(rng.uniform(0, 20))
        np.testing.assert_array_equal(J.h_specific_force_from_R(R, x.d, x.ba, u), J.h_specific_force(x, u))
        # the decoupled update's Jacobian is exactly the d block of the full one
        full = J.H_specific_force_from_R(R, x.d)
        dec = J.H_disturbance_from_R(R)
        np.testing.assert_array_equal(dec[:, J.ID], full[:, J.ID])
        assert not np.any(np.delete(dec, np.r_[15:18], axis=1))
        np.testing.assert_allclose(full[:, J.ITH], skew(R.T @ x.d), atol=0)
        np.testing.assert_allclose(J.H_velocity(), fd_jacobian(J.h_velocity, x, 3), atol=1e-8)
