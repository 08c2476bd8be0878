"""Plant: frame counter and timestamps, hover, ground, wind, uncertainty, seeding."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.configuration import load_config
from autopilot.samples import SensorFrame, TruthState
from sitl.plant import Plant


def cfg(scenario="paper-nominal", *overrides):
    return load_config(scenario, list(overrides))


def hover(p):
    return np.full(4, p.vehicle.omega_hover_rad_s)


def frames_equal(a: SensorFrame, b: SensorFrame) -> bool:
    if (a.frame, a.t_us, a.imu.t_us) != (b.frame, b.t_us, b.imu.t_us):
        return False
    if not (np.array_equal(a.imu.gyro_rad_s, b.imu.gyro_rad_s) and np.array_equal(a.imu.accel_m_s2, b.imu.accel_m_s2)):
        return False
    if (a.position is None) != (b.position is None) or (a.heading is None) != (b.heading is None):
        return False
    if a.position is not None and not np.array_equal(a.position.pos_m, b.position.pos_m):
        return False
    return a.heading is None or a.heading.psi_rad == b.heading.psi_rad


def test_frame_counter_and_timestamps():
    p = Plant(cfg())
    assert p.frame_period_us == 4000 and p.steps_per_frame == 4
    f0 = p.initial_frame()
    assert (f0.frame, f0.t_us, f0.imu.t_us) == (0, 0, 0)
    assert f0.position is not None and f0.position.t_us == 0
    assert f0.heading is not None and f0.baro is None
    assert p.initial_frame() is f0
    got_pos = []
    for k in range(1, 26):
        f = p.advance(hover(p))
        assert f.frame == k == p.frame
        assert f.t_us == 4000 * k == p.t_us == f.imu.t_us
        assert p.truth().t_us == f.t_us
        if f.position is not None:
            got_pos.append(k)
            assert f.position.t_us == f.t_us  # 50 Hz divides 250 Hz: sampled at the frame end
            assert f.heading is not None and f.heading.t_us == f.t_us
        else:
            assert f.heading is None
    assert got_pos == [5, 10, 15, 20, 25]


def test_position_latency_through_plant():
    p = Plant(cfg("paper-nominal", "sensors.position.latency_s=0.006"))
    assert p.initial_frame().position is None
    frames = [p.advance(hover(p)) for _ in range(12)]
    with_pos = [(f.frame, f.position.t_us) for f in frames if f.position is not None]
    # measured at 0, 20 ms, 40 ms; delivered 6 ms later: in frames 2 (8 ms), 7 (28 ms)
    assert with_pos == [(2, 0), (7, 20000), (12, 40000)]


@pytest.mark.parametrize("model", ["rigid-body", "paper"])
def test_hover_stays_put(model):
    p = Plant(cfg("paper-nominal", f"scenario.plant.model={model}"))
    for _ in range(500):
        p.advance(hover(p))
    t = p.truth()
    assert isinstance(t, TruthState)
    np.testing.assert_allclose(t.pos_m, 0.0, atol=1e-9)
    np.testing.assert_allclose(t.euler_rad, (0.0, 0.0, 0.5), atol=1e-12)
    np.testing.assert_allclose(t.omega_rad_s, p.vehicle.omega_hover_rad_s)
    assert not t.on_ground


def test_imu_reads_gravity_at_rest_and_free_fall_reads_zero():
    p = Plant(cfg("ground-start"))
    assert p.on_ground
    acc = np.array([p.advance(np.zeros(4)).imu.accel_m_s2 for _ in range(500)])
    # the mean includes the turn-on bias (sigma 0.05 m/s^2 per axis)
    np.testing.assert_allclose(acc.mean(axis=0), (0, 0, 9.81), atol=0.25)
    p = Plant(cfg("paper-nominal", "sensors.imu.accel_bias_initial_m_s2=0", "sensors.imu.accel_noise_m_s2=0",
                  "sensors.imu.accel_bias_walk_m_s2_sqrt_s=0", "scenario.initial.rotors_spinning=false",
                  "scenario.plant.motor_time_constant_s=0"))
    f = p.advance(np.zeros(4))
    np.testing.assert_allclose(f.imu.accel_m_s2, 0.0, atol=1e-12)
    assert p.truth().vel_m_s[2] == pytest.approx(-9.81 * 0.004)


def test_ground_start_takes_off_and_lands():
    p = Plant(cfg("ground-start"))
    t = p.truth()
    assert t.on_ground and np.all(t.omega_rad_s == 0.0) and t.pos_m[2] == 0.0
    for _ in range(250):
        p.advance(1.1 * hover(p))
    t = p.truth()
    assert not t.on_ground and t.pos_m[2] > 0.3
    for _ in range(500):
        p.advance(np.zeros(4))
    t = p.truth()
    assert t.on_ground and t.pos_m[2] == 0.0 and np.all(t.vel_m_s == 0.0)


def test_same_seed_identical_different_seed_different():
    c = cfg("paper-disturbed")
    a, b, d = Plant(c, seed=5), Plant(c, seed=5), Plant(c, seed=6)
    assert frames_equal(a.initial_frame(), b.initial_frame())
    assert not frames_equal(a.initial_frame(), d.initial_frame())
    fa = [a.advance(hover(a)) for _ in range(100)]
    fb = [b.advance(hover(b)) for _ in range(100)]
    fd = [d.advance(hover(d)) for _ in range(100)]
    assert all(frames_equal(x, y) for x, y in zip(fa, fb))
    np.testing.assert_array_equal(a.truth().pos_m, b.truth().pos_m)
    assert not frames_equal(fa[-1], fd[-1])
    assert not np.array_equal(a.truth().wind_m_s, d.truth().wind_m_s)


def test_reset_reproduces_the_run():
    p = Plant(cfg("paper-disturbed"), seed=11)
    f0 = p.initial_frame()
    run1 = [p.advance(hover(p)) for _ in range(50)]
    t1 = p.truth()
    p.reset()
    assert (p.frame, p.t_us) == (0, 0)
    assert frames_equal(p.initial_frame(), f0)
    run2 = [p.advance(hover(p)) for _ in range(50)]
    assert all(frames_equal(x, y) for x, y in zip(run1, run2))
    np.testing.assert_array_equal(p.truth().pos_m, t1.pos_m)


def test_uncertainty_scale():
    c = cfg("paper-uncertain")
    p = Plant(c)
    nominal = c.vehicle
    assert nominal.mass_kg == 0.65 and nominal.thrust_coeff_n_s2 == 3.1e-5  # controller's copy untouched
    v = p.vehicle
    assert v.mass_kg == pytest.approx(0.65 * 1.4)
    assert v.thrust_coeff_n_s2 == pytest.approx(3.1e-5 * 0.6)
    assert v.drag_coeff_nm_s2 == pytest.approx(7.5e-7 * 0.6)
    assert v.ixx_kg_m2 == pytest.approx(7.5e-3 * 1.4) and v.izz_kg_m2 == pytest.approx(1.3e-2 * 1.4)
    assert v.rotor_inertia_kg_m2 == pytest.approx(6e-5 * 1.4)
    assert v.arm_length_m == nominal.arm_length_m
    # the motor speed limit is a property of the motors: unchanged
    assert v.omega_max_rad_s == pytest.approx(nominal.omega_max_rad_s)
    assert p.omega_max_rad_s == pytest.approx(nominal.omega_max_rad_s)
    # initial rotors at the plant's hover speed: it hovers; the nominal hover speed sinks
    assert p.truth().omega_rad_s[0] == pytest.approx(v.omega_hover_rad_s)
    for _ in range(250):
        p.advance(hover(p))
    assert abs(p.truth().pos_m[2]) < 1e-9
    p.reset()
    for _ in range(250):
        p.advance(np.full(4, nominal.omega_hover_rad_s))
    assert p.truth().pos_m[2] < -1.0


def test_uncertainty_random_draw_bounds_and_seed():
    c = cfg("paper-nominal", "scenario.uncertainty.mode=random", "scenario.uncertainty.random_percent=20")
    names = ("mass", "arm_length", "thrust_coeff", "drag_coeff", "ixx", "iyy", "izz", "rotor_inertia")
    draws = np.array([[getattr(Plant(c, seed=s).uncertainty_factors, n) for n in names] for s in range(60)])
    assert draws.min() >= 0.8 and draws.max() <= 1.2
    assert draws.min() < 0.85 and draws.max() > 1.15  # spread over the whole interval
    assert len({tuple(r) for r in draws}) == 60  # per seed, and per parameter
    assert np.abs(np.corrcoef(draws.T)[np.triu_indices(8, 1)]).max() < 0.6
    a, b = Plant(c, seed=3), Plant(c, seed=3)
    assert a.vehicle == b.vehicle
    a.reset()
    assert a.vehicle == b.vehicle
    assert Plant(c, seed=3).vehicle.mass_kg == pytest.approx(0.65 * a.uncertainty_factors.mass)
    assert c.vehicle.mass_kg == 0.65


def test_command_clipping_and_rejection():
    p = Plant(cfg("paper-nominal", "scenario.plant.motor_time_constant_s=0"))
    p.advance(np.array([5000.0, -3.0, 400.0, 400.0]))
    np.testing.assert_allclose(p.truth().omega_rad_s, (p.omega_max_rad_s, 0.0, 400.0, 400.0))
    assert p.rejected_commands == 0
    p.advance(np.array([np.nan, 400.0, np.inf, 400.0]))
    assert p.rejected_commands == 1
    np.testing.assert_allclose(p.truth().omega_rad_s, (0.0, 400.0, 0.0, 400.0))
    assert np.all(np.isfinite(p.truth().pos_m))
    with pytest.raises(ValueError):
        p.advance(np.zeros(3))


def test_wind_drag_pushes_downwind():
    p = Plant(cfg("paper-wind", "scenario.wind.turbulence.sigma_m_s=[0,0,0]"))
    np.testing.assert_allclose(p.truth().wind_m_s, (2.0, 0.0, 0.0))
    np.testing.assert_allclose(p.truth().aero_force_n, (0.5, 0.0, 0.0))  # 0.25 N s/m * 2 m/s
    for _ in range(250):
        p.advance(hover(p))
    t = p.truth()
    assert t.pos_m[0] > 0.3 and abs(t.pos_m[1]) < 1e-9
    assert 0 < t.aero_force_n[0] < 0.5


def test_gust_appears_in_truth_wind():
    p = Plant(cfg("paper-wind", "scenario.wind.turbulence.sigma_m_s=[0,0,0]", "scenario.wind.mean_m_s=[0,0,0]",
                  "scenario.wind.drag.linear_n_s_m=[0,0,0]"))
    gust = p.config.scenario.wind.gusts[0]
    peak_frame = int(round((gust.start_s + gust.duration_s / 2) / (p.frame_period_us * 1e-6)))
    winds = []
    for _ in range(peak_frame):
        p.advance(hover(p))
        winds.append(p.truth().wind_m_s[0])
    assert p.t_us == int((gust.start_s + gust.duration_s / 2) * 1e6)
    assert max(winds[: int(round(gust.start_s / 0.004))]) == 0.0
    assert winds[int(round((gust.start_s + gust.duration_s / 4) / 0.004)) - 1] == pytest.approx(gust.peak_m_s / 2)
    assert winds[-1] == pytest.approx(gust.peak_m_s, rel=1e-6)


def test_turbulence_in_plant_has_configured_sigma_scale():
    p = Plant(cfg("paper-wind", "scenario.wind.turbulence.length_scale_m=[2,2,2]",
                  "scenario.wind.turbulence.min_airspeed_m_s=4", "scenario.wind.mean_m_s=[0,0,0]"), seed=2)
    w = []
    for _ in range(5000):  # 20 s, correlation time 0.5 s
        p.advance(hover(p))
        w.append(p.truth().wind_m_s)
    w = np.array(w)
    np.testing.assert_allclose(w.std(axis=0), 0.5, rtol=0.35)


@pytest.mark.parametrize("scenario", ["paper-nominal", "ground-disturbed"])
def test_server_fast_encoders_match_the_protocol_encoders(scenario):
    """sitl.server's per-frame encoders give exactly the bytes of autopilot.plant_link's."""
    from autopilot import plant_link as pl
    from sitl.server import encode_sensor_frame_fast, encode_truth_fast

    p = Plant(cfg(scenario), seed=2)
    frames = [p.initial_frame()]
    for k in range(60):
        frames.append(p.advance(hover(p) * (1.2 if k < 30 else 0.8)))
        f = frames[-1]
        assert encode_sensor_frame_fast(f, 3, 0xABCDEF) == pl.encode_sensor_frame(f, instance=3, epoch=0xABCDEF)
        t = p.truth()
        assert encode_truth_fast(p.truth_values(), p.t_us, p.on_ground, f.frame, 3, 9) == \
            pl.encode_truth(t, frame=f.frame, instance=3, epoch=9)
    assert any(f.position is not None for f in frames) and any(f.position is None for f in frames)
    bad = frames[-1]
    bad.imu.gyro_rad_s[0] = np.nan
    with pytest.raises(pl.NonFiniteValue):
        encode_sensor_frame_fast(bad, 0, 1)
    with pytest.raises(pl.NonFiniteValue):
        encode_truth_fast((np.inf,) + p.truth_values()[1:], p.t_us, False, 1, 0, 1)


@pytest.mark.parametrize("scenario", ["paper-nominal", "paper-disturbed", "ground-start", "ground-disturbed"])
def test_compiled_kernel_matches_the_python_models(scenario):
    """The numba frame kernel (sitl.kernels) and the pure-Python models give the same run:
    take-off, gusts/turbulence/drag, touchdown, slow sensors."""
    from sitl import kernels

    if not kernels.AVAILABLE:
        pytest.skip("numba not available")
    a, b = Plant(cfg(scenario), seed=5), Plant(cfg(scenario), seed=5)
    b.use_kernel = False
    assert a.use_kernel
    rng = np.random.default_rng(0)
    h = a.vehicle.omega_hover_rad_s
    for k in range(1500):
        scale = 1.15 if k < 400 else (0.97 if k < 1000 else 0.0)
        c = h * scale * (1.0 + 0.01 * rng.standard_normal(4))
        fa, fb = a.advance(c), b.advance(c)
        assert frames_equal(fa, fb), k
        if k % 50 == 0 or k > 1400:
            ta, tb = a.truth(), b.truth()
            assert ta.on_ground == tb.on_ground
            for name in ("pos_m", "vel_m_s", "quat_wxyz", "body_rates_rad_s", "omega_rad_s", "wind_m_s",
                         "aero_force_n"):
                np.testing.assert_allclose(getattr(ta, name), getattr(tb, name), rtol=1e-12, atol=1e-12,
                                           err_msg=f"{name} frame {k}")
    assert a.truth_values() == tuple(np.concatenate([getattr(a.truth(), n) for n in (
        "pos_m", "vel_m_s", "quat_wxyz", "euler_rad", "body_rates_rad_s", "euler_rates_rad_s", "omega_rad_s",
        "wind_m_s", "aero_force_n")]).tolist())


def test_server_fast_command_decoder_matches_the_protocol_decoder():
    from autopilot import plant_link as pl
    from autopilot.samples import RotorCommand
    from sitl.server import decode_command_fast

    good = pl.encode_rotor_command(RotorCommand(7, 28000, np.array([1.0, 2.0, 3.5, 400.0])), instance=2, epoch=11,
                                   plant_epoch=12, flags=pl.FLAG_HELLO)
    a, b = decode_command_fast(good, 2), pl.decode_rotor_command(good, instance=2)
    assert (a.epoch, a.instance, a.plant_epoch, a.flags, a.command.frame, a.command.t_us) == \
        (b.epoch, b.instance, b.plant_epoch, b.flags, b.command.frame, b.command.t_us)
    np.testing.assert_array_equal(a.command.omega_rad_s, b.command.omega_rad_s)
    with pytest.raises(pl.WrongInstance):
        decode_command_fast(good, 3)
    bad = bytearray(good)
    bad[-8:] = np.array([np.nan]).tobytes()
    with pytest.raises(pl.NonFiniteValue):
        decode_command_fast(bytes(bad), 2)
    with pytest.raises(pl.WrongSize):
        decode_command_fast(good[:-1], 2)
