"""SIM settings in the in-process plant (``sitl.plant.Plant.set_sim``): what each one does.

Each effect is checked against the physics it must produce or against a twin plant with the
same seed and no setting (the random streams stay aligned, so the difference is the effect).
Both integration paths are covered where the effect lives in the dynamics: the compiled
rigid-body kernel and the pure-Python paper model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.configuration import load_config
from sitl.plant import Plant

MODELS = ["rigid-body", "paper"]
G = 9.81
PERIOD_S = 0.004


def plant(scenario: str = "paper-nominal", *overrides: str, seed: int = 0, model: str = "rigid-body") -> Plant:
    return Plant(load_config(scenario, [f"scenario.plant.model={model}", *overrides]), seed=seed)


def hover(p: Plant) -> np.ndarray:
    return np.full(4, p.vehicle.omega_hover_rad_s)


def run(p: Plant, n: int, cmd=None) -> list:
    cmd = hover(p) if cmd is None else cmd
    return [p.advance(cmd) for _ in range(n)]


def sets(p: Plant, **settings: float) -> None:
    for name, value in settings.items():
        assert p.set_sim(name, value) is None, name


# ---- when a setting takes effect -----------------------------------------------------------------

def test_a_setting_takes_effect_at_the_next_frame_and_is_named_there_once():
    p = plant()
    run(p, 3)
    sets(p, SIM_WIND_SPD=4.0, SIM_GPS_DISABLE=1)
    assert p.truth().wind_m_s.tolist() == [0.0, 0.0, 0.0] and p.sim_event == ""
    run(p, 1)
    assert p.sim_event == "SIM_WIND_SPD=4;SIM_GPS_DISABLE=1"
    assert p.truth().wind_m_s == pytest.approx([0.0, -4.0, 0.0], abs=1e-12)   # from the north
    run(p, 1)
    assert p.sim_event == ""
    assert p.sim_values["SIM_WIND_SPD"] == 4.0 and p.sim_values["SIM_GPS_DISABLE"] == 1.0


def test_a_refused_setting_changes_nothing():
    p = plant()
    assert "unknown SIM setting" in p.set_sim("SIM_NOPE", 1.0)
    assert "outside" in p.set_sim("SIM_MASS_SCALE", 10.0)
    assert "not finite" in p.set_sim("SIM_WIND_SPD", math.nan)
    twin = plant()
    for a, b in zip(run(p, 20), run(twin, 20)):
        assert np.array_equal(a.imu.accel_m_s2, b.imu.accel_m_s2) and p.sim_event == ""
    assert np.array_equal(p.truth_values(), twin.truth_values())


# ---- weather ------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_wind_speed_and_direction_set_the_mean_air_velocity_and_its_drag(model):
    p = plant(model=model)
    sets(p, SIM_WIND_SPD=5.0, SIM_WIND_DIR=90.0, SIM_DRAG_LIN=0.5)  # from the east: towards -x
    run(p, 1)
    t = p.truth()
    assert t.wind_m_s == pytest.approx([-5.0, 0.0, 0.0], abs=1e-12)
    # Drag on the air-relative velocity: c (w - v), about 2.5 N towards -x from rest.
    np.testing.assert_allclose(t.aero_force_n, 0.5 * (t.wind_m_s - t.vel_m_s), atol=1e-12)
    assert t.aero_force_n[0] == pytest.approx(-2.5, rel=0.01)
    run(p, 50)
    assert p.truth().vel_m_s[0] < -0.05 and abs(p.truth().vel_m_s[1]) < 1e-9  # blown west
    sets(p, SIM_WIND_DIR=180.0)   # the speed stays 5 m/s, from the south now
    run(p, 1)
    assert p.truth().wind_m_s == pytest.approx([0.0, 5.0, 0.0], abs=1e-12)


def test_wind_keeps_the_scenarios_vertical_part():
    p = plant("paper-nominal", "scenario.wind.mean_m_s=[1,0,0.5]")
    sets(p, SIM_WIND_SPD=2.0, SIM_WIND_DIR=0.0)
    run(p, 1)
    assert p.truth().wind_m_s == pytest.approx([0.0, -2.0, 0.5], abs=1e-12)


def test_drag_zero_removes_the_scenarios_drag():
    p = plant("paper-wind")
    run(p, 5)
    assert np.linalg.norm(p.truth().aero_force_n) > 0.1
    sets(p, SIM_DRAG_LIN=0.0)
    run(p, 1)
    assert p.truth().aero_force_n.tolist() == [0.0, 0.0, 0.0]


def test_turbulence_intensity_scales_the_same_realisation():
    """paper-wind has sigma 0.5 m/s: doubling it doubles the turbulence from the next frame on
    (the filter states are kept, so it is the twin's realisation times two), 0 removes it."""
    p, twin = plant("paper-wind"), plant("paper-wind")
    run(p, 10), run(twin, 10)
    mean = np.array([2.0, 0.0, 0.0])
    sets(p, SIM_WIND_TURB=1.0)
    for _ in range(10):
        p.advance(hover(p)), twin.advance(hover(twin))
        turb, turb_twin = p.truth().wind_m_s - mean, twin.truth().wind_m_s - mean
        assert np.all(np.abs(turb_twin) > 0)
        np.testing.assert_allclose(turb, 2.0 * turb_twin, rtol=1e-9)
    sets(p, SIM_WIND_TURB=0.0)
    run(p, 3)
    assert p.truth().wind_m_s.tolist() == mean.tolist()


def test_turbulence_switched_on_starts_continuous():
    p = plant()
    run(p, 5)
    sets(p, SIM_WIND_TURB=3.0)
    winds = [p.advance(hover(p)) and p.truth().wind_m_s for _ in range(500)]
    steps = np.abs(np.diff(np.array(winds), axis=0))
    assert np.abs(winds[0]).max() < 0.5, "no jump to a stationary draw"
    assert steps.max() < 0.5, "continuous from frame to frame"
    assert np.abs(np.array(winds[-50:])).max() > 0.05, "it builds up"


def test_a_gust_starts_now_with_the_current_direction_and_length():
    p = plant()
    run(p, 100)                                             # t = 0.4 s
    sets(p, SIM_GUST_DIR=90.0, SIM_GUST_LEN=1.0, SIM_GUST_SPD=3.0)   # from the east, 1 s, peak 3 m/s
    winds = [p.advance(hover(p)) and p.truth().wind_m_s.copy() for _ in range(260)]
    # Frame j after the set ends at tau = j * 4 ms after the gust start (the frame start).
    for j in (1, 50, 125, 200):
        tau = j * PERIOD_S
        speed = 1.5 * (1.0 - math.cos(2.0 * math.pi * tau / 1.0))
        assert winds[j - 1] == pytest.approx([-speed, 0.0, 0.0], abs=1e-9), j
    assert winds[124][0] == pytest.approx(-3.0)             # the peak at mid-length
    assert all(w.tolist() == [0.0, 0.0, 0.0] for w in winds[251:]), "over after 1 s"
    # Setting the speed again starts another one; 0 starts none.
    sets(p, SIM_GUST_SPD=0.0)
    run(p, 10)
    assert p.truth().wind_m_s.tolist() == [0.0, 0.0, 0.0]


# ---- motors and mass ----------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_motor_off_removes_that_rotors_thrust(model):
    p, twin = plant(model=model), plant(model=model)
    sets(p, SIM_ENGINE_FAIL=0b0001, SIM_ENGINE_MUL=0.0)    # motor 1 (front) off
    run(p, 50), run(twin, 50)                              # 0.2 s = 10 motor time constants
    om = p.truth().omega_rad_s
    h = p.vehicle.omega_hover_rad_s
    assert om[0] < 1e-3 * h
    assert om[1:] == pytest.approx([h, h, h], rel=1e-12)
    b = p.vehicle.thrust_coeff_n_s2
    assert b * np.sum(om ** 2) == pytest.approx(0.75 * p.vehicle.mass_kg * G, rel=1e-3)
    # The vehicle sinks and drops its nose towards the dead front rotor: U3 = b l (O3^2 - O1^2) > 0
    # about body +y (left), theta > 0 is nose down (docs/plant-link.md).
    t, tt = p.truth(), twin.truth()
    assert t.vel_m_s[2] < -0.2 and abs(tt.vel_m_s[2]) < 1e-9
    assert t.euler_rad[1] > 0.01 and abs(tt.euler_rad[1]) < 1e-12


def test_motor_multiplier_scales_thrust_of_the_masked_motors_only():
    p = plant()
    sets(p, SIM_ENGINE_FAIL=0b1010, SIM_ENGINE_MUL=0.5)    # motors 2 and 4 at half thrust
    run(p, 60)
    om = p.truth().omega_rad_s
    h = p.vehicle.omega_hover_rad_s
    assert om ** 2 == pytest.approx([h * h, 0.5 * h * h, h * h, 0.5 * h * h], rel=1e-4)  # 12 motor lags
    sets(p, SIM_ENGINE_FAIL=0)                             # mask cleared: all motors back
    run(p, 60)
    assert p.truth().omega_rad_s == pytest.approx([h] * 4, rel=1e-4)


def test_a_multiplier_without_a_mask_changes_nothing():
    p, twin = plant(), plant()
    sets(p, SIM_ENGINE_MUL=0.0)
    run(p, 20), run(twin, 20)
    assert np.array_equal(p.truth_values(), twin.truth_values())


@pytest.mark.parametrize("model", MODELS)
def test_mass_scale_changes_the_acceleration(model):
    p = plant(model=model)
    sets(p, SIM_MASS_SCALE=2.0)                            # hover thrust now carries half the weight
    run(p, 50)
    t = p.truth()
    assert t.vel_m_s[2] == pytest.approx(-0.5 * G * 0.2, rel=1e-9)   # a = (m g - 2 m g) / (2 m)
    assert p.vehicle.mass_kg == load_config("paper-nominal").vehicle.mass_kg   # the scenario's
    sets(p, SIM_MASS_SCALE=1.0)
    v = p.truth().vel_m_s[2]
    run(p, 25)
    assert p.truth().vel_m_s[2] == pytest.approx(v, abs=1e-9)        # back in balance


@pytest.mark.parametrize("model", MODELS)
def test_inertia_scale_halves_the_angular_acceleration(model):
    rates = []
    for k in (1.0, 2.0):
        p = plant(model=model)
        sets(p, SIM_INERTIA_SCL=k)
        h = p.vehicle.omega_hover_rad_s
        run(p, 5, np.array([h, h + 5.0, h, h - 5.0]))      # a roll torque
        rates.append(p.truth().body_rates_rad_s[0])
    assert rates[0] > 0.01 and rates[1] == pytest.approx(0.5 * rates[0], rel=1e-9)


# ---- sensors ------------------------------------------------------------------------------------

def _presence(frames) -> tuple[int, int, int]:
    return (sum(f.position is not None for f in frames), sum(f.heading is not None for f in frames),
            sum(f.baro is not None for f in frames))


def test_sensor_disables_clear_each_presence_and_clear_again():
    p = plant("paper-nominal", "sensors.baro.enabled=true")
    assert _presence(run(p, 100)) == (20, 20, 8)
    sets(p, SIM_GPS_DISABLE=1)
    assert _presence(run(p, 100)) == (0, 20, 8)
    sets(p, SIM_GPS_DISABLE=0, SIM_MAG_DISABLE=1)
    assert _presence(run(p, 100)) == (20, 0, 8)
    sets(p, SIM_MAG_DISABLE=0, SIM_BARO_DISABLE=1)
    assert _presence(run(p, 100)) == (20, 20, 0)
    sets(p, SIM_BARO_DISABLE=0)
    assert _presence(run(p, 100)) == (20, 20, 8)


def test_a_sensor_back_on_continues_its_own_random_stream():
    """The disabled sensor keeps measuring: the fixes after it returns are the twin's."""
    p, twin = plant(), plant()
    sets(p, SIM_GPS_DISABLE=1)
    run(p, 50), run(twin, 50)
    sets(p, SIM_GPS_DISABLE=0)
    a, b = run(p, 10), run(twin, 10)
    fixes = [(x.position.pos_m, y.position.pos_m) for x, y in zip(a, b) if y.position is not None]
    assert len(fixes) == 2 and all(np.array_equal(x, y) for x, y in fixes)


def test_imu_off_reads_exactly_zero():
    p = plant()
    run(p, 5)
    sets(p, SIM_IMU_FAIL=1)
    for f in run(p, 20):
        assert f.imu.gyro_rad_s.tolist() == [0.0] * 3 and f.imu.accel_m_s2.tolist() == [0.0] * 3
        assert f.imu.t_us == f.t_us
    sets(p, SIM_IMU_FAIL=0)
    f = run(p, 1)[0]
    assert f.imu.accel_m_s2[2] == pytest.approx(G, abs=0.5)   # a working accelerometer again


def test_imu_stuck_repeats_the_last_good_sample():
    p = plant()
    last_good = run(p, 5)[-1].imu
    sets(p, SIM_IMU_FAIL=2)
    h = p.vehicle.omega_hover_rad_s
    for f in run(p, 30, np.array([h, h + 20.0, h, h - 20.0])):   # the vehicle rolls: the IMU does not see it
        assert np.array_equal(f.imu.gyro_rad_s, last_good.gyro_rad_s)
        assert np.array_equal(f.imu.accel_m_s2, last_good.accel_m_s2)
        assert f.imu.t_us == f.t_us
    assert abs(p.truth().body_rates_rad_s[0]) > 0.1


def test_imu_garbage_is_uniform_within_the_ranges_and_seeded():
    imu_cfg = load_config("paper-nominal").sensors.imu
    samples = []
    for _ in range(2):
        p = plant(seed=3)
        run(p, 5)
        sets(p, SIM_IMU_FAIL=3)
        samples.append(np.array([np.r_[f.imu.gyro_rad_s, f.imu.accel_m_s2] for f in run(p, 400)]))
    a = samples[0]
    assert np.array_equal(a, samples[1]), "the same seed gives the same garbage"
    gyro, accel = a[:, :3], a[:, 3:]
    assert np.abs(gyro).max() <= imu_cfg.gyro_range_rad_s and np.abs(accel).max() <= imu_cfg.accel_range_m_s2
    assert np.abs(gyro).max() > 0.8 * imu_cfg.gyro_range_rad_s          # spread over the range
    assert np.abs(accel).max() > 0.8 * imu_cfg.accel_range_m_s2
    assert abs(gyro.mean()) < 0.1 * imu_cfg.gyro_range_rad_s               # uniform about 0
    assert len({tuple(r) for r in a}) == len(a), "a new value every frame"


def test_imu_failures_leave_the_physics_and_other_streams_alone():
    p, twin = plant(), plant()
    sets(p, SIM_IMU_FAIL=3)
    run(p, 50), run(twin, 50)
    assert np.array_equal(p.truth_values(), twin.truth_values())
    sets(p, SIM_IMU_FAIL=0)
    a, b = run(p, 1)[0], run(twin, 1)[0]
    assert np.array_equal(a.imu.gyro_rad_s, b.imu.gyro_rad_s), "the noise stream went on while failed"


def test_added_biases_are_added_in_body_axes():
    p, twin = plant(), plant()
    run(p, 3), run(twin, 3)
    sets(p, SIM_GYR_BIAS_X=0.1, SIM_GYR_BIAS_Y=-0.2, SIM_GYR_BIAS_Z=0.3,
         SIM_ACC_BIAS_X=1.0, SIM_ACC_BIAS_Y=-2.0, SIM_ACC_BIAS_Z=0.5)
    for a, b in zip(run(p, 20), run(twin, 20)):
        np.testing.assert_allclose(a.imu.gyro_rad_s - b.imu.gyro_rad_s, [0.1, -0.2, 0.3], atol=1e-12)
        np.testing.assert_allclose(a.imu.accel_m_s2 - b.imu.accel_m_s2, [1.0, -2.0, 0.5], atol=1e-12)


def test_noise_factor_scales_the_white_noise():
    """Same seed, factors 0, 1 and 3: the noise parts are 0, n and 3 n (biases and truth equal)."""
    gyro, accel = {}, {}
    for k in (0.0, 1.0, 3.0):
        p = plant()
        sets(p, SIM_IMU_NOISE=k)
        frames = run(p, 30)
        gyro[k] = np.array([f.imu.gyro_rad_s for f in frames])
        accel[k] = np.array([f.imu.accel_m_s2 for f in frames])
    n_gyro, n_accel = gyro[1.0] - gyro[0.0], accel[1.0] - accel[0.0]
    assert np.std(n_gyro) == pytest.approx(load_config("paper-nominal").sensors.imu.gyro_noise_rad_s, rel=0.4)
    np.testing.assert_allclose(gyro[3.0] - gyro[0.0], 3.0 * n_gyro, atol=1e-12)
    np.testing.assert_allclose(accel[3.0] - accel[0.0], 3.0 * n_accel, atol=1e-12)


# ---- reset ---------------------------------------------------------------------------------------

def test_settings_survive_a_reset_and_frame_0_names_them():
    p = plant()
    run(p, 10)
    sets(p, SIM_GPS_DISABLE=1, SIM_WIND_SPD=3.0, SIM_WIND_DIR=270.0, SIM_MASS_SCALE=1.5, SIM_GUST_SPD=5.0)
    run(p, 10)
    p.reset()
    f0 = p.initial_frame()
    assert f0.position is None and f0.heading is not None
    assert p.sim_event == "SIM_GPS_DISABLE=1;SIM_WIND_SPD=3;SIM_WIND_DIR=270;SIM_MASS_SCALE=1.5"
    assert p.truth().wind_m_s == pytest.approx([3.0, 0.0, 0.0], abs=1e-12)  # no gust: it was an event
    run(p, 50)
    assert p.truth().vel_m_s[2] < -0.2                      # still heavy
    assert p.sim_event == ""


def test_without_settings_the_plant_is_unchanged_by_the_feature():
    """A scenario value sent as a setting (what the autopilot does after a restart for values
    equal to the scenario's) leaves the run as it was."""
    p, twin = plant("paper-wind"), plant("paper-wind")
    sets(p, SIM_ENGINE_MUL=1.0, SIM_ENGINE_FAIL=0, SIM_MASS_SCALE=1.0, SIM_INERTIA_SCL=1.0, SIM_IMU_FAIL=0,
         SIM_IMU_NOISE=1.0, SIM_GPS_DISABLE=0, SIM_GYR_BIAS_X=0.0, SIM_DRAG_LIN=0.25)
    for a, b in zip(run(p, 100), run(twin, 100)):
        assert np.array_equal(a.imu.accel_m_s2, b.imu.accel_m_s2)
    assert np.array_equal(p.truth_values(), twin.truth_values())
