"""Atmosphere: 1-cosine gusts, Dryden turbulence statistics and discretisation, drag."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from autopilot.configuration.schema import DragConfig, GustConfig, TurbulenceConfig, WindConfig
from sitl.atmosphere import Atmosphere, DrydenTurbulence, Gusts, _SecondOrder, drag_force, gust_speed


def test_gust_shape():
    g = GustConfig(start_s=20.0, duration_s=2.0, peak_m_s=3.0, direction=(1.0, 0.0, 0.0))
    assert gust_speed(g, 19.999) == 0.0
    assert gust_speed(g, 20.0) == 0.0
    assert gust_speed(g, 20.5) == pytest.approx(1.5)
    assert gust_speed(g, 21.0) == pytest.approx(3.0)  # peak at mid-duration
    assert gust_speed(g, 21.5) == pytest.approx(1.5)
    assert gust_speed(g, 22.0) == pytest.approx(0.0, abs=1e-12)
    assert gust_speed(g, 22.001) == 0.0
    ts = np.linspace(19, 23, 4001)
    v = np.array([gust_speed(g, t) for t in ts])
    assert v.max() == pytest.approx(3.0) and ts[v.argmax()] == pytest.approx(21.0)
    assert np.all(v >= 0) and np.all(v[(ts < 20) | (ts > 22)] == 0)
    # 1-cosine: v(t) = peak/2 (1 - cos(2 pi tau / T))
    inside = (ts >= 20) & (ts <= 22)
    np.testing.assert_allclose(v[inside], 1.5 * (1 - np.cos(np.pi * (ts[inside] - 20))), atol=1e-12)


def test_gusts_sum_along_unit_directions():
    gs = Gusts([
        GustConfig(start_s=1.0, duration_s=2.0, peak_m_s=2.0, direction=(3.0, 4.0, 0.0)),
        GustConfig(start_s=1.5, duration_s=1.0, peak_m_s=-1.0, direction=(0.0, 0.0, 1.0)),
    ])
    np.testing.assert_allclose(gs.wind(0.5), 0.0)
    np.testing.assert_allclose(gs.wind(2.0), (1.2, 1.6, -1.0), atol=1e-12)
    np.testing.assert_allclose(gs.wind(3.5), 0.0)


def test_mean_wind_and_gust_in_atmosphere():
    cfg = WindConfig(mean_m_s=(2.0, 0.0, 0.0),
                     gusts=(GustConfig(start_s=1.0, duration_s=2.0, peak_m_s=3.0, direction=(1.0, 0.0, 0.0)),))
    atm = Atmosphere(cfg, 0.004, np.random.default_rng(0))
    np.testing.assert_allclose(atm.wind(0.0), (2.0, 0.0, 0.0))
    np.testing.assert_allclose(atm.wind(2.0), (5.0, 0.0, 0.0))
    atm.step_turbulence((0.0, 0.0, 0.0))  # no turbulence configured: nothing changes
    np.testing.assert_allclose(atm.wind(0.0), (2.0, 0.0, 0.0))


def _run_turbulence(seed, n, dt=0.01, sigma=(0.5, 0.8, 0.3), L=(5.0, 5.0, 2.0), v=10.0):
    cfg = TurbulenceConfig(sigma_m_s=sigma, length_scale_m=L, min_airspeed_m_s=1.0)
    t = DrydenTurbulence(cfg, dt, np.random.default_rng(seed))
    t.set_airspeed(v, force=True)
    return np.array([t.step() for _ in range(n)])


def test_turbulence_std_matches_sigma():
    # T = L / V = 0.5 s, 0.5 s, 0.2 s; 600 s of samples: ~1000 correlation times
    x = _run_turbulence(1, 60000)
    np.testing.assert_allclose(x.std(axis=0), (0.5, 0.8, 0.3), rtol=0.1)
    # standard error of the mean is about sigma sqrt(2 T / 600 s) = 0.04 sigma
    assert np.all(np.abs(x.mean(axis=0)) < 0.2 * np.array((0.5, 0.8, 0.3)))


def test_turbulence_first_order_autocorrelation():
    x = _run_turbulence(2, 60000)[:, 0]
    lag = 50  # 0.5 s = one correlation time of the u filter
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)


def test_turbulence_starts_stationary():
    # many short runs: the std at the first sample is already sigma
    first = np.array([_run_turbulence(s, 1)[0] for s in range(800)])
    np.testing.assert_allclose(first.std(axis=0), (0.5, 0.8, 0.3), rtol=0.12)


def test_second_order_discretisation_is_exact():
    T, dt = 0.7, 0.05
    f = _SecondOrder(1.0)
    f.set_coeffs(T, dt)
    # continuous model in the scaled state (unit stationary output variance): x' = A x + B n, B = (1/sqrt(T), 0)
    A = np.array([[-1.0, 0.0], [1.0, -1.0]]) / T
    B = np.array([[1.0 / math.sqrt(T)], [0.0]])
    # Van Loan: exact discrete noise covariance
    M = np.block([[-A, B @ B.T], [np.zeros((2, 2)), A.T]]) * dt
    E = expm(M)
    phi = E[2:, 2:].T
    qd = phi @ E[:2, 2:]
    np.testing.assert_allclose(phi, [[f.e, 0.0], [f.ea, f.e]], rtol=1e-12)
    L = np.array([[f.l11, 0.0], [f.l21, f.l22]])
    np.testing.assert_allclose(L @ L.T, qd, rtol=1e-9, atol=1e-14)
    # the stationary covariance used at start-up is a fixed point; output variance 1
    P = np.array([[0.5, 0.25], [0.25, 0.25]])
    np.testing.assert_allclose(phi @ P @ phi.T + qd, P, atol=1e-12)
    c = np.array([math.sqrt(3), 1 - math.sqrt(3)])
    assert c @ P @ c == pytest.approx(1.0)


def test_airspeed_floor_and_coefficient_update():
    cfg = TurbulenceConfig(sigma_m_s=(1.0, 1.0, 1.0), length_scale_m=(200.0, 200.0, 50.0), min_airspeed_m_s=1.0)
    t = DrydenTurbulence(cfg, 0.004, np.random.default_rng(0))
    assert t.airspeed_m_s == 1.0
    t.set_airspeed(0.1)
    assert t.airspeed_m_s == 1.0
    t.set_airspeed(1.03)  # within 5 %: coefficients kept
    assert t.airspeed_m_s == 1.0
    t.set_airspeed(5.0)
    assert t.airspeed_m_s == 5.0
    assert t._u.a == pytest.approx(math.exp(-0.004 * 5.0 / 200.0))


def test_turbulence_seeded():
    a = _run_turbulence(7, 200)
    b = _run_turbulence(7, 200)
    c = _run_turbulence(8, 200)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.01


def test_zero_sigma_means_no_turbulence():
    t = DrydenTurbulence(TurbulenceConfig(), 0.004, np.random.default_rng(0))
    assert not t.enabled
    assert t.step() == (0.0, 0.0, 0.0)


def test_drag_force():
    cfg = DragConfig(linear_n_s_m=(0.25, 0.5, 1.0), quadratic_n_s2_m2=(0.1, 0.0, 0.2))
    np.testing.assert_allclose(drag_force(cfg, (2.0, -1.0, -3.0)),
                               (-(0.5 + 0.4), 0.5, 3.0 + 0.2 * 9.0), atol=1e-12)
    atm = Atmosphere(WindConfig(mean_m_s=(2.0, 0.0, 0.0), drag=cfg), 0.004, np.random.default_rng(0))
    w = atm.wind(0.0)
    # moving with the air: no drag; at rest in a 2 m/s wind: pushed downwind
    np.testing.assert_allclose(atm.drag((2.0, 0.0, 0.0), w), 0.0, atol=0)
    fx = atm.drag((0.0, 0.0, 0.0), w)[0]
    assert fx == pytest.approx(0.25 * 2.0 + 0.1 * 4.0)
    np.testing.assert_allclose(atm.drag((0.0, 0.0, 0.0), w), drag_force(cfg, (-2.0, 0.0, 0.0)))
    assert not Atmosphere(WindConfig(), 0.004, np.random.default_rng(0)).has_drag
