"""Dynamics: hand-derived cases for the paper model and the rigid-body model."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from autopilot import frames as fr
from autopilot.configuration.schema import PlantModelConfig, VehicleParams
from sitl.dynamics import PaperModel, QuadrotorDynamics, RigidBodyModel, make_model

V = VehicleParams()
WH = V.omega_hover_rad_s
MODELS = ("rigid-body", "paper")


def dyn(model="rigid-body", tau=0.0, ground=False, rate=1000.0, vehicle=V):
    m = make_model(vehicle, PlantModelConfig(model=model, integration_rate_hz=rate, motor_time_constant_s=tau,
                                             ground_enabled=ground))
    return QuadrotorDynamics(m, ground)


def run(d, cmd, seconds, f_ext=(0.0, 0.0, 0.0)):
    cmd = d.model.clip_command(cmd)
    for _ in range(int(round(seconds / d.model.dt_s))):
        d.step(cmd, f_ext)


def test_omega_limits_and_hover_speed():
    assert V.omega_max_rad_s == pytest.approx(1004.0, abs=1.0)
    assert WH == pytest.approx(math.sqrt(0.65 * 9.81 / (4 * 3.1e-5)))
    m = make_model(V, PlantModelConfig())
    assert m.clip_command([-5.0, 2000.0, float("nan"), 300.0]) == (0.0, V.omega_max_rad_s, 0.0, 300.0)


@pytest.mark.parametrize("model", MODELS)
def test_free_fall(model):
    d = dyn(model)
    d.set_state((1.0, 2.0, 0.0), (0.0, 0.0, 0.0), (0.1, -0.2, 0.3), (0.0,) * 4)
    run(d, (0.0,) * 4, 2.0)
    x = d.x
    assert x[2] == pytest.approx(-0.5 * 9.81 * 4.0, abs=1e-9)
    assert x[5] == pytest.approx(-9.81 * 2.0, abs=1e-9)
    assert x[0] == pytest.approx(1.0, abs=1e-12) and x[1] == pytest.approx(2.0, abs=1e-12)
    np.testing.assert_allclose(d.model.euler(x), (0.1, -0.2, 0.3), atol=1e-12)


def test_free_fall_with_initial_velocity():
    d = dyn()
    d.set_state((0, 0, 0), (1.0, -2.0, 3.0), (0, 0, 0), (0.0,) * 4)
    run(d, (0.0,) * 4, 1.0)
    np.testing.assert_allclose(d.x[:3], (1.0, -2.0, 3.0 - 0.5 * 9.81), atol=1e-9)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("tau", [0.0, 0.02])
def test_hover_stays_put(model, tau):
    d = dyn(model, tau=tau)
    d.set_state((0, 0, 5.0), (0, 0, 0), (0.0, 0.0, 0.5), (WH,) * 4)
    run(d, (WH,) * 4, 5.0)
    np.testing.assert_allclose(d.x[:6], (0, 0, 5.0, 0, 0, 0), atol=1e-9)
    np.testing.assert_allclose(d.model.euler(d.x), (0, 0, 0.5), atol=1e-12)
    np.testing.assert_allclose(d.model.body_rates(d.x), 0.0, atol=1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_pure_yaw_torque_turns_only_yaw(model):
    # O1 = O3 = a, O2 = O4 = c, a^2 + c^2 = 2 Wh^2: U1 = m g, U2 = U3 = 0, U4 = 2 d (a^2 - c^2)
    a = WH * 1.05
    c = math.sqrt(2 * WH**2 - a**2)
    d = dyn(model)
    d.set_state((0, 0, 0), (0, 0, 0), (0, 0, 0.2), (a, c, a, c))
    u = d.model.inputs((a, c, a, c))
    assert u[0] == pytest.approx(V.mass_kg * V.gravity_m_s2)
    assert u[1] == 0.0 and u[2] == 0.0 and u[3] > 0
    t = 1.0
    run(d, (a, c, a, c), t)
    rdot = u[3] / V.izz_kg_m2
    phi, theta, psi = d.model.euler(d.x)
    assert phi == pytest.approx(0.0, abs=1e-12) and theta == pytest.approx(0.0, abs=1e-12)
    assert psi == pytest.approx(fr.wrap_pi(0.2 + 0.5 * rdot * t * t), abs=1e-9)
    assert d.model.body_rates(d.x)[2] == pytest.approx(rdot * t, rel=1e-9)
    np.testing.assert_allclose(d.x[:6], 0.0, atol=1e-9)


def test_roll_and_pitch_torque_signs():
    # U2 > 0 (left rotor 2 faster than right rotor 4) lifts the left side: p_dot > 0;
    # U3 > 0 (rear rotor 3 faster than front rotor 1) lowers the nose: q_dot > 0 (theta grows)
    m = RigidBodyModel(V, 0.001, 0.0, V.omega_max_rad_s)
    x = m.make_state((0, 0, 0), (0, 0, 0), (0, 0, 0))
    hi, lo = math.sqrt(WH**2 + 2000.0), math.sqrt(WH**2 - 2000.0)  # same sum of squares: U4 = 0
    k = m.deriv(x, m.inputs((WH, hi, WH, lo)), (0, 0, 0))
    assert k[10] > 0 and k[11] == 0 and k[12] == pytest.approx(0.0, abs=1e-12)
    k = m.deriv(x, m.inputs((lo, WH, hi, WH)), (0, 0, 0))
    assert k[11] > 0 and k[10] == 0 and k[12] == pytest.approx(0.0, abs=1e-12)


def test_gyroscopic_terms_match_eq3():
    m = RigidBodyModel(V, 0.001, 0.0, V.omega_max_rad_s)
    om = (500.0, 400.0, 500.0, 400.0)  # Omega_r = 200, U2 = U3 = 0
    u = m.inputs(om)
    x = m.make_state((0, 0, 0), (0, 0, 0), (0, 0, 0), (0.3, -0.2, 0.0))
    k = m.deriv(x, u, (0, 0, 0))
    J, Or = V.rotor_inertia_kg_m2, 200.0
    assert k[10] == pytest.approx(J * (-0.2) * Or / V.ixx_kg_m2)  # + J q Or / Ixx
    assert k[11] == pytest.approx(-J * 0.3 * Or / V.iyy_kg_m2)  # - J p Or / Iyy
    # the paper model with the same (small-angle) rates has the same terms
    mp = PaperModel(V, 0.001, 0.0, V.omega_max_rad_s)
    xp = mp.make_state((0, 0, 0), (0, 0, 0), (0, 0, 0), (0.3, -0.2, 0.0))
    kp = mp.deriv(xp, u, (0, 0, 0))
    assert kp[9] == pytest.approx(k[10]) and kp[10] == pytest.approx(k[11])


def test_external_force_accelerates():
    for model in MODELS:
        d = dyn(model)
        d.set_state((0, 0, 0), (0, 0, 0), (0, 0, 0), (WH,) * 4)
        run(d, (WH,) * 4, 1.0, f_ext=(0.65, -1.3, 0.0))
        np.testing.assert_allclose(d.x[:3], (0.5, -1.0, 0.0), atol=1e-9)


def _compare(euler0, rates0, cmd, seconds=0.5):
    out = {}
    for model in MODELS:
        d = dyn(model)
        d.set_state((0, 0, 0), (0, 0, 0), euler0, cmd, body_rates=rates0)
        run(d, cmd, seconds)
        out[model] = (np.array(d.model.euler(d.x)), np.array(d.x[:3]))
    return out


def test_paper_and_rigid_body_translation_identical_for_same_attitude():
    e = (0.4, -0.3, 1.0)
    u = (1.1 * WH,) * 4
    mr = RigidBodyModel(V, 0.001, 0.0, 1000.0)
    mp = PaperModel(V, 0.001, 0.0, 1000.0)
    kr = mr.deriv(mr.make_state((0, 0, 0), (0, 0, 0), e), mr.inputs(u), (0.1, 0.2, 0.3))
    kp = mp.deriv(mp.make_state((0, 0, 0), (0, 0, 0), e), mp.inputs(u), (0.1, 0.2, 0.3))
    np.testing.assert_allclose(kr[3:6], kp[3:6], rtol=1e-12, atol=1e-12)


def test_paper_and_rigid_body_agree_for_small_angles_diverge_for_large():
    cmd = (WH - 0.5, WH + 0.25, WH + 0.5, WH - 0.25)  # small roll, pitch and yaw torques
    small = _compare((0.01, -0.01, 0.3), (0.0, 0.0, 0.0), cmd)
    large = _compare((0.9, -0.01, 0.3), (0.0, 0.0, 0.0), cmd)
    motion = np.abs(small["rigid-body"][0] - (0.01, -0.01, 0.3)).max()
    err_small = np.abs(small["rigid-body"][0] - small["paper"][0]).max()
    err_large = np.abs(large["rigid-body"][0] - large["paper"][0]).max()
    assert motion > 0.04
    assert err_small < 0.05 * motion  # second order in the angles and rates
    assert err_large > 10 * err_small
    # the expected difference at large roll: a body pitch rate q moves psi by q sin(phi)/cos(theta)
    # in the rigid body, while Eq. 3 keeps the pitch torque on theta alone
    e_r, e_p = large["rigid-body"][0], large["paper"][0]
    assert abs(e_r[2] - e_p[2]) > 0.3 * abs(e_p[1] + 0.01)


def test_rigid_body_euler_rates_consistent_with_frames():
    d = dyn()
    d.set_state((0, 0, 0), (0, 0, 0), (0.5, 0.3, -1.0), (WH,) * 4, body_rates=(0.4, -0.3, 0.7))
    phi, theta, _ = d.model.euler(d.x)
    np.testing.assert_allclose(
        d.model.euler_rates(d.x), fr.body_rates_to_euler_rates(phi, theta, np.array([0.4, -0.3, 0.7])), atol=1e-12
    )


@pytest.mark.parametrize("model", MODELS)
def test_rk4_error_shrinks_16x_when_step_halves(model):
    cls = RigidBodyModel if model == "rigid-body" else PaperModel
    cmd = (WH * 1.3, WH * 0.8, WH * 1.1, WH * 0.9)

    def solve(h):
        m = cls(V, h, 0.02, V.omega_max_rad_s)
        x = m.make_state((0, 0, 0), (0.5, 0, 0), (0.2, -0.1, 0.3), (1.0, -2.0, 0.5))
        om = (WH,) * 4
        for _ in range(int(round(0.4 / h))):
            x, om = m.step(x, om, cmd, (0.2, 0.0, -0.1))
        return np.array(x)

    ref = solve(0.4 / 1024)
    e1 = np.abs(solve(0.4 / 16) - ref).max()
    e2 = np.abs(solve(0.4 / 32) - ref).max()
    assert e1 > 1e-9
    assert 11.0 < e1 / e2 < 22.0


def test_quaternion_stays_normalised():
    d = dyn()
    d.set_state((0, 0, 0), (0, 0, 0), (0.3, 0.2, 0.1), (WH,) * 4, body_rates=(3.0, -2.0, 5.0))
    run(d, (WH * 1.2, WH * 0.9, WH, WH * 1.1), 2.0)
    assert np.linalg.norm(d.model.quat(d.x)) == pytest.approx(1.0, abs=1e-14)


def test_motor_lag_first_order():
    d = dyn(tau=0.02)
    d.set_state((0, 0, 10.0), (0, 0, 0), (0, 0, 0), (0.0,) * 4)
    cmd = (500.0, 400.0, 300.0, 200.0)
    run(d, cmd, 0.02)  # one time constant
    np.testing.assert_allclose(d.omega, np.array(cmd) * (1 - math.exp(-1)), rtol=1e-12)
    assert d.omega[0] / 500.0 == pytest.approx(0.632, abs=1e-3)
    run(d, cmd, 0.2)
    np.testing.assert_allclose(d.omega, cmd, rtol=1e-4)
    # spinning down follows the same lag
    run(d, (0.0,) * 4, 0.02)
    np.testing.assert_allclose(d.omega, np.array(cmd) * math.exp(-1), rtol=1e-3)


def test_no_motor_lag_when_tau_zero():
    d = dyn(tau=0.0)
    d.set_state((0, 0, 10.0), (0, 0, 0), (0, 0, 0), (0.0,) * 4)
    run(d, (WH,) * 4, 0.001)
    assert d.omega == (WH,) * 4
    assert d.x[5] == pytest.approx(0.0, abs=1e-12)  # full hover thrust from the first stage


def test_rotor_limits():
    d = dyn(tau=0.02)
    d.set_state((0, 0, 10.0), (0, 0, 0), (0, 0, 0), (0.0,) * 4)
    run(d, (5000.0, -100.0, 5000.0, -100.0), 1.0)
    assert max(d.omega) <= V.omega_max_rad_s + 1e-9
    assert d.omega[0] == pytest.approx(V.omega_max_rad_s, rel=1e-9)
    assert min(d.omega) >= 0.0


@pytest.mark.parametrize("model", MODELS)
def test_ground_rests_below_weight(model):
    d = dyn(model, tau=0.02, ground=True)
    d.set_state((1.0, 2.0, 0.0), (0, 0, 0), (0.1, 0.1, 0.7), (0.0,) * 4)
    assert d.on_ground
    np.testing.assert_allclose(d.model.euler(d.x), (0, 0, 0.7), atol=1e-12)  # levelled, yaw kept
    run(d, (0.95 * WH, 0.9 * WH, 1.0 * WH, 0.9 * WH), 2.0, f_ext=(0.5, -0.5, 0.0))  # torques and wind: no effect
    assert d.on_ground
    np.testing.assert_allclose(d.x[:6], (1.0, 2.0, 0, 0, 0, 0), atol=0)
    np.testing.assert_allclose(d.model.euler(d.x), (0, 0, 0.7), atol=1e-12)
    np.testing.assert_allclose(d.model.body_rates(d.x), 0.0, atol=0)
    np.testing.assert_allclose(d.specific_force_body(), (0, 0, 9.81), atol=1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_ground_take_off_and_land(model):
    d = dyn(model, tau=0.02, ground=True)
    d.set_state((0, 0, 0), (0, 0, 0), (0, 0, 0), (0.0,) * 4)
    run(d, (1.1 * WH,) * 4, 0.5)
    assert not d.on_ground
    assert d.x[2] > 0.05 and d.x[5] > 0.0
    z_peak = d.x[2]
    # motors off: falls back, touches down with zero velocity, stays
    steps = 0
    while not d.on_ground and steps < 5000:
        d.step((0.0,) * 4)
        steps += 1
    assert d.on_ground and steps > 10
    assert d.x[2] == 0.0
    np.testing.assert_allclose(d.x[3:6], 0.0, atol=0)
    run(d, (0.0,) * 4, 0.5)
    assert d.on_ground and d.x[2] == 0.0
    assert z_peak > 0


def test_ground_takes_off_only_above_weight():
    d = dyn(tau=0.0, ground=True)
    d.set_state((0, 0, 0), (0, 0, 0), (0, 0, 0), (0.0,) * 4)
    run(d, (WH,) * 4, 0.5)  # exactly the weight: stays
    assert d.on_ground
    run(d, (WH * 1.001,) * 4, 0.5)
    assert not d.on_ground and d.x[2] > 0


def test_ground_off_falls_through():
    d = dyn(ground=False)
    d.set_state((0, 0, 0), (0, 0, 0), (0, 0, 0), (0.0,) * 4)
    run(d, (0.0,) * 4, 0.1)
    assert d.x[2] < 0 and not d.on_ground


def test_scaled_vehicle_changes_hover_speed():
    v = replace(V, thrust_coeff_n_s2=V.thrust_coeff_n_s2 * 0.6)
    d = dyn(vehicle=v)
    d.set_state((0, 0, 0), (0, 0, 0), (0, 0, 0), (WH,) * 4)
    run(d, (WH,) * 4, 1.0)
    assert d.x[2] < -1.0  # the nominal hover speed no longer carries the weight
