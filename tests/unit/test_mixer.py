"""Mixer: inversion of paper Eq. 4 and the saturation priority (thrust, roll/pitch, then yaw)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.configuration.schema import VehicleParams
from autopilot.control.mixer import Mixer

V = VehicleParams()


def _mixer() -> Mixer:
    return Mixer(V.thrust_coeff_n_s2, V.drag_coeff_nm_s2, V.arm_length_m, V.omega_max_rad_s)


def test_eq4_by_hand():
    m = _mixer()
    b, d, l = V.thrust_coeff_n_s2, V.drag_coeff_nm_s2, V.arm_length_m
    om = np.array([300.0, 310.0, 320.0, 290.0])
    w = om ** 2
    expected = [b * w.sum(), b * l * (w[1] - w[3]), b * l * (w[2] - w[0]), d * (w[0] - w[1] + w[2] - w[3])]
    np.testing.assert_allclose(m.wrench(om), expected, rtol=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(100.0, 900.0), min_size=4, max_size=4))
def test_round_trip_inside_limits(speeds):
    m = _mixer()
    om = np.array(speeds)
    out, sat = m.mix(m.wrench(om))
    assert not sat
    np.testing.assert_allclose(out, om, rtol=1e-9)


def test_hover_is_four_equal_speeds():
    m = _mixer()
    out, sat = m.mix(np.array([V.mass_kg * V.gravity_m_s2, 0.0, 0.0, 0.0]))
    assert not sat
    np.testing.assert_allclose(out, V.omega_hover_rad_s)


@settings(max_examples=200, deadline=None)
@given(st.floats(-50.0, 200.0), st.floats(-10.0, 10.0), st.floats(-10.0, 10.0), st.floats(-3.0, 3.0))
def test_any_input_gives_speeds_in_range(u1, u2, u3, u4):
    m = _mixer()
    out, _ = m.mix(np.array([u1, u2, u3, u4]))
    assert np.all(np.isfinite(out))
    assert np.all(out >= 0.0) and np.all(out <= m.omega_max_rad_s * (1 + 1e-12))


def test_priority_yaw_dropped_before_roll_and_thrust():
    m = _mixer()
    u1 = V.mass_kg * V.gravity_m_s2
    # roll torque that fits alone, plus a yaw torque that cannot fit with it
    u = np.array([u1, 0.6, 0.0, 0.15])
    out, sat = m.mix(u)
    assert sat
    got = m.wrench(out)
    np.testing.assert_allclose(got[0], u1, rtol=1e-9)      # thrust kept
    np.testing.assert_allclose(got[1], 0.6, rtol=1e-9)     # roll kept
    assert 0.0 <= got[3] < 0.15                            # yaw reduced, same sign


def test_priority_roll_pitch_scaled_keeping_direction():
    m = _mixer()
    u1 = V.mass_kg * V.gravity_m_s2
    out, sat = m.mix(np.array([u1, 3.0, -1.5, 0.0]))
    assert sat
    got = m.wrench(out)
    np.testing.assert_allclose(got[0], u1, rtol=1e-9)
    assert got[1] > 0 and got[2] < 0
    np.testing.assert_allclose(got[1] / got[2], -2.0, rtol=1e-9)
    assert np.min(out) == 0.0 or np.isclose(np.min(out), 0.0, atol=1e-6)


def test_non_finite_input_is_safe():
    m = _mixer()
    out, _ = m.mix(np.array([np.nan, 0.0, np.inf, 0.0]))
    assert np.all(np.isfinite(out)) and np.all(out >= 0.0)
