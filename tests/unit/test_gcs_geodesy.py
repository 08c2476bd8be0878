"""The ground tools' geodesy (pymap3d) agrees with the autopilot's local frame: a waypoint the
ground station writes at (east, north) is flown at (east, north), at any range."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.geodesy import HomeGeodesy
from gcs_tools.geodesy import enu_to_latlon, latlon_to_enu

HOMES = [(47.397742, 8.545594, 488.0), (-33.9, 151.2, 5.0), (0.0, 179.999, 0.0), (69.6, 18.9, 1200.0)]


@pytest.mark.parametrize("home", HOMES)
@pytest.mark.parametrize("range_m", [1.0, 1000.0, 10_000.0])
def test_agrees_with_the_autopilot_local_frame(home, range_m: float) -> None:
    lat0, lon0, alt0 = home
    frame = HomeGeodesy(lat0, lon0, alt0)
    rng = np.random.default_rng(int(range_m))
    for ang in rng.uniform(0.0, 2.0 * np.pi, 8):
        e, n = range_m * np.cos(ang), range_m * np.sin(ang)
        lat, lon = enu_to_latlon(e, n, lat0, lon0, alt0)
        g = frame.enu_to_global(np.array([e, n, 3.0]))
        # same latitude/longitude as the autopilot's inverse (1e-10 deg ~ 1e-5 m)
        assert abs(float(lat) - g.lat_deg) < 1e-10 and abs(((float(lon) - g.lon_deg + 180) % 360) - 180) < 1e-10
        # and the forward maps agree to a micrometre
        ge, gn = latlon_to_enu(g.lat_deg, g.lon_deg, lat0, lon0, alt0)
        pe, pn, _ = frame.global_to_enu(float(lat), float(lon), alt0)
        assert abs(float(ge) - e) < 1e-6 and abs(float(gn) - n) < 1e-6
        assert abs(pe - e) < 1e-6 and abs(pn - n) < 1e-6


def test_vectorised_round_trip_and_scale() -> None:
    lat0, lon0, alt0 = 47.397742, 8.545594, 488.0
    e = np.array([1.0, -0.3, 2500.0])
    n = np.array([0.0, 2.0, -800.0])
    lat, lon = enu_to_latlon(e, n, lat0, lon0, alt0)
    e2, n2 = latlon_to_enu(lat, lon, lat0, lon0, alt0)
    np.testing.assert_allclose(e2, e, atol=1e-8)
    np.testing.assert_allclose(n2, n, atol=1e-8)
    # a thousandth of a degree of latitude is ~111.18 m at 47 deg (WGS-84 meridional arc)
    _, n1 = latlon_to_enu(lat0 + 1e-3, lon0, lat0, lon0, alt0)
    assert float(n1) == pytest.approx(111.18, abs=0.05)
