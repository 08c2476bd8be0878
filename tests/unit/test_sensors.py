"""Sensors: noise statistics, bias random walk, saturation, latency, wrapping, seeding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.configuration.schema import BaroConfig, HeadingSensorConfig, ImuConfig, PositionSensorConfig
from sitl.sensors import BaroSensor, HeadingSensor, ImuSensor, PositionSensor

PLANT_HZ = 1000.0


def imu(seed=0, **kw):
    return ImuSensor(ImuConfig(**kw), PLANT_HZ, np.random.default_rng(seed))


def test_imu_divider():
    assert imu().divider == 4
    assert ImuSensor(ImuConfig(rate_hz=1000.0), PLANT_HZ, np.random.default_rng(0)).divider == 1


def test_imu_white_noise_statistics():
    s = imu(gyro_bias_initial_rad_s=0.0, gyro_bias_walk_rad_s_sqrt_s=0.0,
            accel_bias_initial_m_s2=0.0, accel_bias_walk_m_s2_sqrt_s=0.0,
            gyro_noise_rad_s=0.01, accel_noise_m_s2=0.05)
    g, a = [], []
    for k in range(10000):
        smp = s.measure(k * 4000, (0.1, -0.2, 0.3), (0.0, 0.0, 9.81))
        g.append(smp.gyro_rad_s)
        a.append(smp.accel_m_s2)
    g, a = np.array(g), np.array(a)
    np.testing.assert_allclose(g.mean(axis=0), (0.1, -0.2, 0.3), atol=4 * 0.01 / 100)
    np.testing.assert_allclose(g.std(axis=0), 0.01, rtol=0.05)
    np.testing.assert_allclose(a.mean(axis=0), (0.0, 0.0, 9.81), atol=4 * 0.05 / 100)
    np.testing.assert_allclose(a.std(axis=0), 0.05, rtol=0.05)
    # axes independent
    c = np.corrcoef(g.T)
    assert np.abs(c[np.triu_indices(3, 1)]).max() < 0.05


def test_imu_initial_bias_draw():
    b = np.array([imu(seed=s, gyro_bias_initial_rad_s=0.005, accel_bias_initial_m_s2=0.05).gyro_bias
                  for s in range(2000)])
    np.testing.assert_allclose(b.std(axis=0), 0.005, rtol=0.08)
    a = np.array([imu(seed=s).accel_bias for s in range(2000)])
    np.testing.assert_allclose(a.std(axis=0), 0.05, rtol=0.08)


def test_imu_bias_random_walk_grows_as_sqrt_t():
    walk_g, walk_a = 1e-3, 2e-3
    sensors = [imu(seed=s, gyro_bias_initial_rad_s=0.0, accel_bias_initial_m_s2=0.0,
                   gyro_bias_walk_rad_s_sqrt_s=walk_g, accel_bias_walk_m_s2_sqrt_s=walk_a) for s in range(300)]
    n1, n2 = 63, 250  # 0.25 s and 1 s at 250 Hz (the second is 4x longer: spread 2x wider)
    spread = {}
    for k in range(1, n2 + 1):
        for s in sensors:
            s.measure(0, (0, 0, 0), (0, 0, 0))
        if k in (n1, n2):
            spread[k] = (np.array([s.gyro_bias for s in sensors]).std(axis=0),
                         np.array([s.accel_bias for s in sensors]).std(axis=0))
    np.testing.assert_allclose(spread[n2][0], walk_g * math.sqrt(1.0), rtol=0.15)
    np.testing.assert_allclose(spread[n2][1], walk_a * math.sqrt(1.0), rtol=0.15)
    ratio = spread[n2][0] / spread[n1][0]
    np.testing.assert_allclose(ratio, math.sqrt(n2 / n1), rtol=0.2)


def test_imu_saturation():
    s = imu(gyro_noise_rad_s=0.0, accel_noise_m_s2=0.0, gyro_bias_initial_rad_s=0.0, accel_bias_initial_m_s2=0.0)
    smp = s.measure(0, (100.0, -100.0, 1.0), (500.0, 0.0, -500.0))
    np.testing.assert_allclose(smp.gyro_rad_s, (34.9, -34.9, 1.0))
    np.testing.assert_allclose(smp.accel_m_s2, (156.9, 0.0, -156.9))
    assert smp.t_us == 0


def test_imu_seeded():
    a = [imu(seed=3).measure(k, (0, 0, 0), (0, 0, 9.81)).gyro_rad_s for k in range(5)]
    b = [imu(seed=3).measure(k, (0, 0, 0), (0, 0, 9.81)).gyro_rad_s for k in range(5)]
    c = [imu(seed=4).measure(k, (0, 0, 0), (0, 0, 9.81)).gyro_rad_s for k in range(5)]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    assert np.abs(np.array(a) - np.array(c)).max() > 1e-4


def test_position_noise_and_rate():
    p = PositionSensor(PositionSensorConfig(noise_m=0.02), PLANT_HZ, np.random.default_rng(0))
    assert p.divider == 20 and p.latency_steps == 0
    xs = []
    for k in range(5000):
        p.measure(k * 20, k * 20000, (1.0, 2.0, 3.0))
        s = p.deliver(k * 20)
        assert s is not None and s.t_us == k * 20000
        xs.append(s.pos_m)
    xs = np.array(xs)
    np.testing.assert_allclose(xs.mean(axis=0), (1.0, 2.0, 3.0), atol=0.002)
    np.testing.assert_allclose(xs.std(axis=0), 0.02, rtol=0.05)


def test_position_latency_in_whole_steps():
    p = PositionSensor(PositionSensorConfig(noise_m=0.0, latency_s=0.0104), PLANT_HZ, np.random.default_rng(0))
    assert p.latency_steps == 10
    p.measure(20, 20000, (1.0, 0.0, 0.0))
    for step in range(20, 30):
        assert p.deliver(step) is None
    s = p.deliver(30)
    assert s is not None and s.t_us == 20000  # stamped with the measurement time
    np.testing.assert_array_equal(s.pos_m, (1.0, 0.0, 0.0))
    assert p.deliver(31) is None
    # two due at once: the newest is delivered
    p.measure(40, 40000, (2.0, 0, 0))
    p.measure(41, 41000, (3.0, 0, 0))
    assert p.deliver(60).pos_m[0] == 3.0


def test_heading_noise_and_wrap():
    h = HeadingSensor(HeadingSensorConfig(noise_rad=0.02), PLANT_HZ, np.random.default_rng(0))
    assert h.divider == 20
    vals = np.array([h.measure(0, math.pi - 0.001).psi_rad for _ in range(4000)])
    assert np.all(vals <= math.pi) and np.all(vals > -math.pi)
    assert (vals < 0).any()  # some samples wrapped across +-pi
    err = np.angle(np.exp(1j * (vals - (math.pi - 0.001))))
    assert err.mean() == pytest.approx(0.0, abs=0.002)
    assert err.std() == pytest.approx(0.02, rel=0.06)


def test_baro_noise_and_bias_walk():
    cfg = BaroConfig(enabled=True, noise_m=0.1, bias_walk_m_sqrt_s=0.0)
    b = BaroSensor(cfg, PLANT_HZ, np.random.default_rng(0))
    assert b.divider == 50
    v = np.array([b.measure(0, 5.0).alt_m for _ in range(5000)])
    assert v.mean() == pytest.approx(5.0, abs=0.006)
    assert v.std() == pytest.approx(0.1, rel=0.05)
    # bias walk: spread over many sensors after 4 s (80 samples at 20 Hz) is walk * sqrt(4 s)
    cfg = BaroConfig(enabled=True, noise_m=0.0, bias_walk_m_sqrt_s=0.01)
    sensors = [BaroSensor(cfg, PLANT_HZ, np.random.default_rng(s)) for s in range(1000)]
    for _ in range(80):
        for s in sensors:
            s.measure(0, 0.0)
    assert np.std([s.bias_m for s in sensors]) == pytest.approx(0.01 * 2.0, rel=0.1)
