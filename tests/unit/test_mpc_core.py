"""Condensed MPC core: Eq. 10-16 against brute force, analytic optimum, limits and fallback."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.control.mpc_core import CondensedMpc, SoftOutputLimit
from autopilot.control.prediction import prediction_matrices


def _random_system(rng, nx, nu, ny, scale=0.6):
    A = rng.normal(size=(nx, nx)) * scale / np.sqrt(nx)
    B = rng.normal(size=(nx, nu))
    C = rng.normal(size=(ny, nx))
    return A, B, C


def _rollout(A, B, C, x0, u_prev, dU, c, hp):
    """Brute force: apply u(k+i) = u(k-1) + sum of increments (held after Hu), stack outputs."""
    x, u, ys = x0.copy(), u_prev.copy(), []
    for i in range(hp):
        if i < dU.shape[0]:
            u = u + dU[i]
        x = A @ x + B @ u + c
        ys.append(C @ x)
    return np.concatenate(ys)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    nx=st.integers(1, 6), nu=st.integers(1, 3), ny=st.integers(1, 4),
    hp=st.integers(1, 15), hu_frac=st.floats(0.0, 1.0),
)
def test_prediction_matrices_equal_brute_force_rollout(seed, nx, nu, ny, hp, hu_frac):
    rng = np.random.default_rng(seed)
    hu = max(1, int(round(hu_frac * hp)))
    A, B, C = _random_system(rng, nx, nu, ny)
    psi, ups, theta, xi = prediction_matrices(A, B, C, hp, hu)
    assert psi.shape == (hp * ny, nx) and ups.shape == (hp * ny, nu)
    assert theta.shape == (hp * ny, hu * nu) and xi.shape == (hp * ny, nx)
    x0, u_prev = rng.normal(size=nx), rng.normal(size=nu)
    dU, c = rng.normal(size=(hu, nu)), rng.normal(size=nx)
    y_brute = _rollout(A, B, C, x0, u_prev, dU, c, hp)
    y_cond = psi @ x0 + ups @ u_prev + theta @ dU.ravel() + xi @ c
    np.testing.assert_allclose(y_cond, y_brute, rtol=1e-9, atol=1e-9)


def test_theta_is_block_lower_triangular_with_first_block_CB():
    rng = np.random.default_rng(1)
    A, B, C = _random_system(rng, 4, 2, 2)
    _, _, theta, _ = prediction_matrices(A, B, C, 6, 3)
    np.testing.assert_allclose(theta[0:2, 0:2], C @ B)
    assert np.all(theta[0:2, 2:] == 0.0)
    np.testing.assert_allclose(theta[2:4, 0:2], C @ (A @ B + B))
    np.testing.assert_allclose(theta[2:4, 2:4], C @ B)


def _mpc(nx, nu, ny, hp, hu, **kw):
    kw.setdefault("u_min", [-1e3] * nu)
    kw.setdefault("u_max", [1e3] * nu)
    return CondensedMpc(nx, nu, ny, hp, hu, np.linspace(1.0, 2.0, ny), np.full(nu, 0.3),
                        osqp_settings=dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000), **kw)


@pytest.mark.parametrize("seed", range(5))
def test_unconstrained_solution_equals_analytic(seed):
    rng = np.random.default_rng(seed)
    nx, nu, ny, hp, hu = 4, 2, 2, 8, 3
    A, B, C = _random_system(rng, nx, nu, ny)
    mpc = _mpc(nx, nu, ny, hp, hu, soft_outputs=[SoftOutputLimit(0, -1e6, 1e6)])
    mpc.set_model(A, B, C)
    x0, u_prev, c = rng.normal(size=nx), rng.normal(size=nu), rng.normal(size=nx) * 0.1
    ref = rng.normal(size=(hp, ny))
    res = mpc.solve(x0, u_prev, ref, c)
    assert not res.fallback
    psi, ups, theta, xi = prediction_matrices(A, B, C, hp, hu)
    q = np.diag(mpc.q_diag)
    E = ref.ravel() - psi @ x0 - ups @ u_prev - xi @ c                     # Eq. 13
    G = 2.0 * theta.T @ q @ E                                              # Eq. 16
    H = theta.T @ q @ theta + np.diag(mpc.r_diag)
    du_star = np.linalg.solve(H, G) / 2.0
    np.testing.assert_allclose(mpc.hessian, H, rtol=1e-12)
    np.testing.assert_allclose(res.du.ravel(), du_star, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(res.u, u_prev + du_star[:nu], atol=1e-6)


def test_box_and_rate_limits_hold_when_active():
    rng = np.random.default_rng(3)
    A, B, C = _random_system(rng, 3, 2, 2)
    mpc = _mpc(3, 2, 2, 10, 4, u_min=[-0.5, -0.2], u_max=[0.5, 0.3], du_min=[-0.05, -0.1], du_max=[0.05, 0.1])
    mpc.set_model(A, B, C)
    u_prev = np.array([0.1, 0.0])
    res = mpc.solve(np.zeros(3), u_prev, np.full((10, 2), 50.0))  # unreachable reference
    assert not res.fallback
    plan = np.vstack([u_prev, res.plan])
    assert np.all(plan >= np.array([-0.5, -0.2]) - 1e-9) and np.all(plan <= np.array([0.5, 0.3]) + 1e-9)
    steps = np.diff(plan, axis=0)
    assert np.all(np.abs(steps[:, 0]) <= 0.05 + 1e-6) and np.all(np.abs(steps[:, 1]) <= 0.1 + 1e-6)


def test_soft_output_limit_keeps_qp_feasible_and_uses_slack():
    # double integrator already moving fast past an output limit: hard limits would be infeasible
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    C = np.array([[1.0, 0.0]])
    mpc = CondensedMpc(2, 1, 1, 10, 3, [1.0], [0.1], [-1.0], [1.0],
                       soft_outputs=[SoftOutputLimit(0, -0.5, 0.5)])
    mpc.set_model(A, B, C)
    res = mpc.solve(np.array([0.45, 3.0]), np.array([0.0]), np.full((10, 1), 2.0))
    assert not res.fallback
    assert res.slack[0] > 0.0
    assert res.u[0] == pytest.approx(-1.0, abs=1e-3)  # brakes as hard as it may


def test_polytope_constraint_holds():
    rng = np.random.default_rng(4)
    A, B, C = _random_system(rng, 4, 2, 2)
    F = np.array([[1.0, 1.0], [1.0, -1.0]])
    mpc = _mpc(4, 2, 2, 8, 2, poly_matrix=F)
    mpc.set_model(A, B, C)
    lo, hi = np.array([-0.3, -0.2]), np.array([0.3, 0.2])
    res = mpc.solve(rng.normal(size=4), np.zeros(2), np.full((8, 2), 10.0), poly_lo=lo, poly_hi=hi)
    assert not res.fallback
    f = res.plan @ F.T
    assert np.all(f >= lo - 1e-4) and np.all(f <= hi + 1e-4)


def test_injected_failure_gives_shifted_plan_within_limits():
    rng = np.random.default_rng(5)
    A, B, C = _random_system(rng, 3, 2, 2)
    mpc = _mpc(3, 2, 2, 8, 3, u_min=[-1.0, -1.0], u_max=[1.0, 1.0], du_min=[-0.2, -0.2], du_max=[0.2, 0.2])
    mpc.set_model(A, B, C)
    ok = mpc.solve(np.zeros(3), np.zeros(2), np.full((8, 2), 3.0))
    assert not ok.fallback
    mpc.inject_failure = True
    fb = mpc.solve(np.zeros(3), ok.u, np.full((8, 2), 3.0))
    assert fb.fallback
    np.testing.assert_allclose(fb.u, ok.plan[1])  # previous plan shifted by one step
    fb2 = mpc.solve(np.zeros(3), fb.u, np.full((8, 2), 3.0))
    assert fb2.fallback and np.all(np.isfinite(fb2.u))
    np.testing.assert_allclose(fb2.u, fb.u)  # then hold


def test_fallback_on_non_finite_input_is_finite_and_in_limits():
    rng = np.random.default_rng(6)
    A, B, C = _random_system(rng, 3, 2, 2)
    mpc = _mpc(3, 2, 2, 6, 2, u_min=[0.0, -1.0], u_max=[2.0, 1.0])
    mpc.set_model(A, B, C)
    res = mpc.solve(np.array([np.nan, 0.0, 0.0]), np.array([1.0, 0.0]), np.zeros((6, 2)))
    assert res.fallback
    assert np.all(np.isfinite(res.u))
    assert np.all(res.u >= [0.0, -1.0]) and np.all(res.u <= [2.0, 1.0])


def test_bad_dimensions_rejected():
    with pytest.raises(ValueError):
        CondensedMpc(2, 1, 1, 3, 4, [1.0], [1.0], [-1.0], [1.0])
    with pytest.raises(ValueError):
        CondensedMpc(2, 1, 1, 3, 2, [1.0], [1.0], [1.0], [-1.0])


def test_soft_limits_on_a_subset_of_steps():
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    C = np.array([[1.0, 0.0]])
    mpc = CondensedMpc(2, 1, 1, 10, 3, [1.0], [0.1], [-1.0], [1.0],
                       soft_outputs=[SoftOutputLimit(0, -0.5, 0.5)], soft_steps=[3, 6, 9])
    assert mpc.m == 3 + 2 * 3 + 1  # u box, soft rows, slack >= 0 (no rate rows: rate box infinite)
    mpc.set_model(A, B, C)
    res = mpc.solve(np.array([0.0, 0.0]), np.array([0.0]), np.full((10, 1), 2.0))
    assert not res.fallback
    psi, ups, theta, _ = prediction_matrices(A, B, C, 10, 3)
    y = psi @ np.zeros(2) + theta @ res.du.ravel()
    assert np.all(y[[3, 6, 9]] <= 0.5 + res.slack[0] + 1e-4)
    with pytest.raises(ValueError):
        CondensedMpc(2, 1, 1, 10, 3, [1.0], [0.1], [-1.0], [1.0],
                     soft_outputs=[SoftOutputLimit(0, -0.5, 0.5)], soft_steps=[10])
