"""Geodesy: WGS-84 home <-> local ENU, both ways, and MAVLink int quantisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.geodesy import (
    WGS84_A_M,
    WGS84_E2,
    HomeGeodesy,
    ecef_to_geodetic,
    geodetic_to_ecef,
)

HOME = (47.397742, 8.545594, 488.0)


@pytest.fixture(scope="module")
def frame() -> HomeGeodesy:
    return HomeGeodesy(*HOME)


def test_home_is_origin(frame: HomeGeodesy) -> None:
    np.testing.assert_allclose(frame.global_to_enu(*HOME), 0.0, atol=1e-9)
    g = frame.enu_to_global(np.zeros(3))
    assert (g.lat_deg, g.lon_deg, g.alt_amsl_m) == pytest.approx(HOME, abs=1e-12)


def test_ecef_known_values() -> None:
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 0.0, 0.0), [WGS84_A_M, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(geodetic_to_ecef(90.0, 0.0, 0.0)[2], WGS84_A_M * (1 - 1 / 298.257223563), atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 90.0, 100.0), [0.0, WGS84_A_M + 100.0, 0.0], atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.floats(-85.0, 85.0), st.floats(-180.0, 180.0), st.floats(-500.0, 20000.0))
def test_ecef_round_trip(lat: float, lon: float, h: float) -> None:
    lat2, lon2, h2 = ecef_to_geodetic(geodetic_to_ecef(lat, lon, h))
    assert lat2 == pytest.approx(lat, abs=1e-10)
    assert math.isclose(math.cos(math.radians(lon2 - lon)), 1.0, abs_tol=1e-15)
    assert h2 == pytest.approx(h, abs=1e-6)


def test_north_and_east_distances_match_radii_of_curvature(frame: HomeGeodesy) -> None:
    lat0 = math.radians(HOME[0])
    s2 = math.sin(lat0) ** 2
    m_radius = WGS84_A_M * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5  # meridian
    n_radius = WGS84_A_M / math.sqrt(1 - WGS84_E2 * s2)  # prime vertical
    d = 1e-4  # deg, ~11 m: first-order formulas are exact to well below 1 mm
    north = frame.global_to_enu(HOME[0] + d, HOME[1], HOME[2])
    east = frame.global_to_enu(HOME[0], HOME[1] + d, HOME[2])
    h0 = HOME[2]  # distances are measured on the surface at home height
    assert north[1] == pytest.approx((m_radius + h0) * math.radians(d), abs=1e-4)
    assert abs(north[0]) < 1e-6
    assert east[0] == pytest.approx((n_radius + h0) * math.cos(lat0) * math.radians(d), abs=1e-4)
    assert abs(east[1]) < 1e-3  # meridian convergence: a tiny northing


def test_altitude_is_height_above_home_at_any_distance(frame: HomeGeodesy) -> None:
    # No curvature drop: 10 m above home is z = 10 m even 5 km away.
    far = frame.global_to_enu(HOME[0] + 0.03, HOME[1] - 0.04, HOME[2] + 10.0)
    assert math.hypot(far[0], far[1]) > 3000.0
    assert far[2] == pytest.approx(10.0, abs=1e-9)
    rel = frame.global_rel_to_enu(HOME[0] + 0.03, HOME[1] - 0.04, 10.0)
    np.testing.assert_allclose(rel, far, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.floats(-20000.0, 20000.0), st.floats(-20000.0, 20000.0), st.floats(-50.0, 2000.0))
def test_enu_global_round_trip(e: float, n: float, u: float) -> None:
    frame = HomeGeodesy(*HOME)
    p = np.array([e, n, u])
    g = frame.enu_to_global(p)
    np.testing.assert_allclose(frame.global_to_enu(g.lat_deg, g.lon_deg, g.alt_amsl_m), p, atol=1e-6)
    lat, lon, rel = frame.enu_to_global_rel(p)
    np.testing.assert_allclose(frame.global_rel_to_enu(lat, lon, rel), p, atol=1e-6)


@pytest.mark.parametrize("home", [HOME, (-35.363261, 149.165230, 584.0), (0.0, 179.9999, 0.0), (70.0, -20.0, 10.0)])
@pytest.mark.parametrize("relative", [True, False])
def test_helix_survives_int_quantisation_within_1cm(home: tuple[float, float, float], relative: bool) -> None:
    frame = HomeGeodesy(*home)
    t = np.arange(0.0, 8 * math.pi, 0.1)
    helix = np.stack([np.cos(t / 2), np.sin(t / 2), 5.0 + t / 10], axis=1)
    worst = 0.0
    for p in helix:
        lat_e7, lon_e7, alt = frame.enu_to_global_int(p, relative_alt=relative)
        assert isinstance(lat_e7, int) and isinstance(lon_e7, int)
        alt32 = float(np.float32(alt))  # MISSION_ITEM_INT z is a float32
        back = frame.global_int_to_enu(lat_e7, lon_e7, alt32, relative_alt=relative)
        worst = max(worst, float(np.linalg.norm(back - p)))
    assert worst < 0.01
    assert worst > 1e-4  # quantisation really happened


def test_longitude_wraps_across_antimeridian() -> None:
    frame = HomeGeodesy(0.0, 179.9999, 0.0)
    g = frame.enu_to_global(np.array([100.0, 0.0, 0.0]))
    assert -180.0 < g.lon_deg < -179.99
    np.testing.assert_allclose(frame.global_to_enu(g.lat_deg, g.lon_deg, 0.0), [100.0, 0.0, 0.0], atol=1e-6)


def test_distance_to_home(frame: HomeGeodesy) -> None:
    g = frame.enu_to_global(np.array([3.0, 4.0, 7.0]))
    assert frame.distance_to_home_m(g.lat_deg, g.lon_deg) == pytest.approx(5.0, abs=1e-6)


@pytest.mark.parametrize("bad", [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (float("nan"), 0.0, 0.0), (0.0, 0.0, float("inf")), (89.95, 0.0, 0.0)])
def test_bad_home_is_rejected(bad: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError):
        HomeGeodesy(*bad)


def test_from_config() -> None:
    from autopilot.configuration.schema import HomeConfig

    frame = HomeGeodesy.from_config(HomeConfig())
    assert frame.home.lat_deg == pytest.approx(HomeConfig().lat_deg)
