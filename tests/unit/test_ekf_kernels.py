"""The EKF's compiled kernels against the straightforward numpy / filterpy path on random data.

``ErrorStateEkf._fast`` selects the compiled path (``autopilot.estimation.kernels``); with it
off the filter runs filterpy's ``ExtendedKalmanFilter.predict``-equivalent numpy products and
``ExtendedKalmanFilter.update`` itself, and the error-state model's ``propagate_step`` /
``transition_matrix`` / ``inject`` / ``reset_covariance`` (the functions test_ekf_jacobians.py
checks against finite differences and exact motion). Both must agree to rounding; the kernels
are also checked against those functions directly, without the filter around them.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from autopilot.configuration import load_config
from autopilot.estimation import jacobians as J
from autopilot.estimation import kernels as K
from autopilot.estimation.ekf import ErrorStateEkf
from autopilot.samples import HeadingSample, ImuSample, PositionSample, SensorFrame

pytestmark = pytest.mark.skipif(not K.AVAILABLE, reason="numba not available")


def _random_spd(rng: np.random.Generator, n: int = J.N_ERR) -> np.ndarray:
    A = rng.standard_normal((n, n)) * rng.uniform(0.01, 1.0, n)
    return A @ A.T + 1e-6 * np.eye(n)


def _random_filter(rng: np.random.Generator) -> ErrorStateEkf:
    ekf = ErrorStateEkf(load_config("paper-nominal"), start="air")
    ekf.update(SensorFrame(0, 0, ImuSample(0, np.zeros(3), np.array([0.0, 0.0, 9.81]))), 0.0)
    ekf.p = rng.standard_normal(3)
    ekf.v = rng.standard_normal(3)
    q = rng.standard_normal(4)
    ekf.q = q / np.linalg.norm(q)
    ekf.bg = 0.01 * rng.standard_normal(3)
    ekf.ba = 0.1 * rng.standard_normal(3)
    ekf.d = rng.standard_normal(3)
    ekf.bb = float(rng.standard_normal())
    ekf.kf.P = _random_spd(rng)
    return ekf


def _state(ekf: ErrorStateEkf) -> np.ndarray:
    return np.concatenate([ekf.p, ekf.v, ekf.q, ekf.bg, ekf.ba, ekf.d, [ekf.bb], ekf.kf.x, ekf.kf.P.ravel()])


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("touchdown", [False, True])
def test_predict_kernel_equals_numpy_filterpy_predict(seed: int, touchdown: bool) -> None:
    rng = np.random.default_rng(seed)
    fast = _random_filter(rng)
    fast.kf.x = 1e-3 * rng.standard_normal(J.N_ERR)  # x = F x exercised too (zero in flight)
    fast.touchdown_expected = touchdown
    ref = copy.deepcopy(fast)
    ref._fast = False
    gyro, accel = rng.standard_normal(3), 9.81 * rng.standard_normal(3)
    dt = float(rng.choice([0.004, 1e-4, 0.02]))
    if seed % 5 == 0:
        gyro = 1e-7 * gyro  # the small-angle branches
    x0, P0 = fast.kf.x.copy(), fast.kf.P.copy()
    fast._predict_step(gyro, accel, dt)
    ref._predict_step(gyro, accel, dt)
    np.testing.assert_allclose(_state(fast), _state(ref), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast.kf.F, ref.kf.F, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(fast.kf.P, fast.kf.P.T)
    # and filterpy's own predict() with the same F and Q (then the filter's symmetrisation)
    kf = ExtendedKalmanFilter(dim_x=J.N_ERR, dim_z=3)
    kf.x, kf.P, kf.F, kf.Q, kf.B = x0, P0, ref.kf.F.copy(), ref.kf.Q.copy(), 0.0
    kf.predict()
    if touchdown:
        kf.P[5, 5] += 0.15 * dt
    np.testing.assert_allclose(fast.kf.x, kf.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(fast.kf.P, 0.5 * (kf.P + kf.P.T), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("kind", ["position", "position_latency", "heading", "specific_force", "baro"])
def test_gated_update_kernel_equals_filterpy_update(seed: int, kind: str) -> None:
    rng = np.random.default_rng(100 + seed)
    fast = _random_filter(rng)
    ref = copy.deepcopy(fast)
    ref._fast = False
    m = 1 if kind in ("heading", "baro") else 3
    if kind == "position":
        H = J.H_position(0.0)
    elif kind == "position_latency":
        H = J.H_position(float(rng.uniform(0.001, 0.1)))
    elif kind == "heading":
        H = J.H_heading_from_R(rng.standard_normal((3, 3)))
    elif kind == "baro":
        H = J.H_baro()
    else:
        H = np.zeros((3, J.N_ERR))
        H[:, 15:18] = rng.standard_normal((3, 3))
    R = _random_spd(rng, m)
    hx = rng.standard_normal(m)
    z = hx + 0.1 * rng.standard_normal(m)
    res = J.heading_residual if kind == "heading" else None
    ok_f = fast._gated_update(fast.stats["position"], z, H, hx, R, 1e12, residual=res)
    ok_r = ref._gated_update(ref.stats["position"], z, H, hx, R, 1e12, residual=res)
    assert ok_f and ok_r
    assert fast.stats["position"].nis == pytest.approx(ref.stats["position"].nis, rel=1e-10, abs=1e-12)
    np.testing.assert_allclose(_state(fast), _state(ref), rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(fast.kf.P, fast.kf.P.T)
    assert not np.any(fast.kf.x)


def test_gate_rejects_singular_innovation_covariance_like_linalg_error() -> None:
    rng = np.random.default_rng(7)
    fast = _random_filter(rng)
    ref = copy.deepcopy(fast)
    ref._fast = False
    H = np.zeros((3, J.N_ERR))  # S = R = 0: singular
    for f in (fast, ref):
        assert not f._gated_update(f.stats["position"], np.ones(3), H, np.zeros(3), np.zeros((3, 3)), 10.0)
        assert f.stats["position"].nis == math.inf


@pytest.mark.parametrize("seed", range(10))
def test_spd_check_agrees_with_cholesky(seed: int) -> None:
    rng = np.random.default_rng(seed)
    L = np.empty((J.N_ERR, J.N_ERR))
    P = _random_spd(rng)
    assert K.spd_check(P, L)
    np.testing.assert_allclose(np.tril(L), np.linalg.cholesky(P), rtol=1e-10, atol=1e-12)
    w, V = np.linalg.eigh(P)
    w[rng.integers(J.N_ERR)] = -abs(w[0]) - 1e-3  # indefinite
    Pn = (V * w) @ V.T
    Pn = 0.5 * (Pn + Pn.T)
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(Pn)
    assert not K.spd_check(Pn, L)
    P[3, 3] = np.nan
    assert not K.spd_check(P, L)


def test_filter_flight_same_with_and_without_kernels() -> None:
    """A short noisy hover with fixes: the compiled and the numpy/filterpy filter agree."""
    cfg = load_config("paper-nominal")
    a, b = ErrorStateEkf(cfg, start="air"), ErrorStateEkf(cfg, start="air")
    b._fast = False
    rng = np.random.default_rng(3)
    u1 = cfg.vehicle.mass_kg * cfg.vehicle.gravity_m_s2
    for k in range(500):
        t = 4000 * (k + 1)
        imu = ImuSample(t, 0.01 * rng.standard_normal(3), np.array([0.0, 0.0, 9.81]) + 0.05 * rng.standard_normal(3))
        pos = PositionSample(t, 0.02 * rng.standard_normal(3)) if k % 5 == 0 else None
        head = HeadingSample(t, 0.01 * float(rng.standard_normal())) if k % 5 == 0 else None
        frame = SensorFrame(k, t, imu, pos, head)
        na, nb = a.update(frame, u1), b.update(frame, u1)
        for f in ("pos_m", "vel_m_s", "quat_wxyz", "euler_rad", "body_rates_rad_s", "disturbance_accel_m_s2"):
            np.testing.assert_allclose(getattr(na, f), getattr(nb, f), rtol=1e-9, atol=1e-12)
        assert (na.healthy, na.converged) == (nb.healthy, nb.converged)
    np.testing.assert_allclose(a.kf.P, b.kf.P, rtol=1e-9, atol=1e-15)
    assert {k: (s.accepted, s.rejected) for k, s in a.stats.items()} == \
        {k: (s.accepted, s.rejected) for k, s in b.stats.items()}


@pytest.mark.parametrize("seed", range(20))
def test_predict_kernel_is_propagate_step_and_transition_matrix(seed: int) -> None:
    """What flies (the compiled predict) against the tested error-state model, no filter."""
    rng = np.random.default_rng(200 + seed)
    q = rng.standard_normal(4)
    x = J.Nominal(rng.standard_normal(3), rng.standard_normal(3), q / np.linalg.norm(q),
                  0.01 * rng.standard_normal(3), 0.1 * rng.standard_normal(3), np.zeros(3), 0.0)
    gyro = rng.standard_normal(3) * (1e-7 if seed % 5 == 0 else 2.0)
    accel = 9.81 * rng.standard_normal(3)
    dt = float(rng.choice([0.004, 1e-4, 0.02]))
    p, v, qk = x.p.copy(), x.v.copy(), x.q.copy()
    P = _random_spd(rng)
    P0 = P.copy()
    F = np.eye(J.N_ERR)
    Q = np.diag(rng.uniform(0, 1e-4, J.N_ERR))
    ex = np.zeros(J.N_ERR)
    K.predict_step(p, v, qk, x.bg, x.ba, gyro, accel, dt, 9.81, ex, P, Q, F, np.empty((J.N_ERR, J.N_ERR)),
                   np.empty(J.N_ERR), 0.0)
    ref = J.propagate_step(x, gyro, accel, dt, 9.81)
    np.testing.assert_allclose(p, ref.x.p, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(v, ref.x.v, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(qk, ref.x.q)  # the same frames scalar variants, compiled
    F_ref = J.transition_matrix(ref.R, ref.f_body, ref.w_body, dt)
    np.testing.assert_allclose(F, F_ref, rtol=1e-13, atol=1e-15)
    P_ref = F_ref @ P0 @ F_ref.T + Q
    np.testing.assert_allclose(P, 0.5 * (P_ref + P_ref.T), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(20))
def test_update_kernel_is_filterpy_update_inject_and_reset(seed: int) -> None:
    """What flies (the compiled update) against filterpy's update, ``J.inject`` and
    ``J.reset_covariance``, no filter."""
    rng = np.random.default_rng(300 + seed)
    q = rng.standard_normal(4)
    x = J.Nominal(rng.standard_normal(3), rng.standard_normal(3), q / np.linalg.norm(q),
                  0.01 * rng.standard_normal(3), 0.1 * rng.standard_normal(3), rng.standard_normal(3),
                  float(rng.standard_normal()))
    P = _random_spd(rng)
    m = 3 if seed % 2 else 1
    H = rng.standard_normal((m, J.N_ERR)) * (rng.random((m, J.N_ERR)) < 0.3)
    Rm = _random_spd(rng, m)
    hx = rng.standard_normal(m)
    z = hx + 0.1 * rng.standard_normal(m)
    kf = ExtendedKalmanFilter(dim_x=J.N_ERR, dim_z=m)
    kf.x, kf.P = np.zeros(J.N_ERR), P.copy()
    kf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: hx, R=Rm)
    dx = kf.x.copy()
    x_ref = J.inject(x, dx)
    P_ref = kf.P.copy()
    J.reset_covariance(P_ref, dx[J.ITH])
    p, v, qk, bg, ba, d = (a.copy() for a in x[:6])
    y = z - hx
    PHT, S, SI = np.empty((J.N_ERR, m)), np.empty((m, m)), np.empty((m, m))
    Pk, ex = P.copy(), np.zeros(J.N_ERR)
    K.gate(Pk, H, Rm, y, PHT, S, SI)
    dbb = K.joseph_update_inject(Pk, ex, H, Rm, y, PHT, SI, p, v, qk, bg, ba, d, np.empty((J.N_ERR, m)),
                                 np.empty((J.N_ERR, J.N_ERR)), np.empty((J.N_ERR, J.N_ERR)), np.empty(J.N_ERR))
    for got, want in zip((p, v, qk, bg, ba, d, x.bb + dbb), x_ref):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Pk, P_ref, rtol=1e-10, atol=1e-12)
    assert not np.any(ex)
