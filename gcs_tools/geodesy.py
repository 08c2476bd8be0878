"""WGS-84 latitude/longitude <-> ENU metres around home for the ground tools, by pymap3d.

The same map as the vehicle's local frame (this project's autopilot; README "Conventions"):

- horizontal: ``(east, north)`` are the exact WGS-84 ECEF -> ENU coordinates about home of the
  point's footprint at home height, ``(lat, lon, alt_home)`` (``pymap3d.geodetic2enu``), so
  distances and directions are exact at any range;
- vertical: altitude differences (``up = alt - alt_home``), handled by the callers.

The inverse finds the footprint at home height whose ENU east/north are the given ones (the
ENU 'up' of that point is the earth's curvature drop, about -(e^2 + n^2) / (2 R)); three
fixed-point steps reach 1e-9 m. Agreement with the autopilot's conversion is a unit test.
"""

from __future__ import annotations

import numpy as np
import pymap3d

_WGS84 = pymap3d.Ellipsoid.from_name("wgs84")


def latlon_to_enu(lat_deg: np.ndarray | float, lon_deg: np.ndarray | float, lat0_deg: float, lon0_deg: float,
                  alt0_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(lat, lon) deg -> (east, north) m about home (lat0, lon0, alt0 AMSL m), at home height."""
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    e, n, _ = pymap3d.geodetic2enu(lat, lon, np.full_like(lat, alt0_m), lat0_deg, lon0_deg, alt0_m, ell=_WGS84)
    return np.asarray(e, dtype=float), np.asarray(n, dtype=float)


def enu_to_latlon(east_m: np.ndarray | float, north_m: np.ndarray | float, lat0_deg: float, lon0_deg: float,
                  alt0_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(east, north) m about home -> (lat, lon) deg: exact inverse of :func:`latlon_to_enu`."""
    e = np.asarray(east_m, dtype=float)
    n = np.asarray(north_m, dtype=float)
    up = -(e * e + n * n) / (2.0 * _WGS84.semimajor_axis)
    lat = lon = e
    for _ in range(4):
        lat, lon, h = pymap3d.enu2geodetic(e, n, up, lat0_deg, lon0_deg, alt0_m, ell=_WGS84)
        up = up - (np.asarray(h, dtype=float) - alt0_m)  # the ENU up axis is nearly the normal
    return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
