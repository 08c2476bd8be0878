"""Home geodesy: WGS-84 geodetic coordinates <-> the project's local ENU frame.

The local frame (README "Conventions") is ENU with its origin at home (``[home]`` lat_deg,
lon_deg, alt_m AMSL; parameters HOME_*) and its ground plane z = 0 at home altitude. A
:class:`HomeGeodesy` is immutable: a home change (disarmed only) builds a new one, which the MAVLink
server, its telemetry and the mission store take over together (``autopilot.process``). The simulator's world is flat,
so the map is chosen to keep altitudes meaningful everywhere:

- horizontal: ``(east, north)`` are the exact WGS-84 ECEF -> ENU coordinates (about the home
  point) of the point's footprint on the ellipsoid surface at home height, i.e. of
  ``(lat, lon, h_home)``. Directions and distances are exact to the precision of the ellipsoid
  (no small-angle or flat-earth approximation) and the map is invertible exactly;
- vertical: ``up = alt - home_alt`` (altitude difference), so "10 m above home" is z = 10 m at
  any horizontal distance (a pure ECEF -> ENU map would put it 7.8 cm lower 1 km away because of
  the earth's curvature, below the simulator's flat ground at ground level).

Altitudes: MAVLink global frames carry either altitude AMSL (MAV_FRAME_GLOBAL, GLOBAL_INT) or
altitude above home (GLOBAL_RELATIVE_ALT, GLOBAL_RELATIVE_ALT_INT). The project identifies AMSL
with ellipsoidal height (no geoid model): home altitude and every absolute altitude use the same
datum, so only differences matter and the choice cancels out.

Quantisation: MISSION_ITEM_INT and GLOBAL_POSITION_INT carry lat/lon as int32 deg * 1e7 (about
1.1 cm in latitude); :func:`HomeGeodesy.enu_to_global_int` rounds to nearest, so a round trip
errs by at most ~0.8 cm horizontally. The float MISSION_ITEM carries lat/lon as float32 degrees,
whose resolution is ~0.4 m at mid latitudes: prefer the INT message.

Pure math: no I/O, no clock reads. Common layer (``docs/architecture.md`` "Layers"): the launcher
(``sitl.fleet``, ``sitl.sim_vehicle``) places homes with it, the flight software maps missions and
telemetry with it; the ``[home]`` section (:class:`HomeConfig`) is declared here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.config_loader import param

# WGS-84 ellipsoid
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared

DEG_E7 = 1.0e7  # MAVLink int lat/lon scale


@dataclass(frozen=True)
class HomeConfig:
    """Home: the origin of the local frame, for geodesy at the MAVLink boundary. Parameters
    HOME_LAT, HOME_LON, HOME_ALT change it while disarmed only (``autopilot.process``)."""

    lat_deg: float = param(47.397742, unit="deg", lo=-90.0, hi=90.0, doc="home latitude (WGS-84)")
    lon_deg: float = param(8.545594, unit="deg", lo=-180.0, hi=180.0, doc="home longitude (WGS-84)")
    alt_m: float = param(488.0, unit="m", lo=-1000.0, hi=10000.0, doc="home altitude AMSL")


@dataclass(frozen=True)
class GeoPoint:
    """A WGS-84 position: latitude, longitude (deg) and altitude AMSL (m)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


def geodetic_to_ecef(lat_deg: float, lon_deg: float, h_m: float) -> np.ndarray:
    """WGS-84 geodetic (lat, lon in deg, ellipsoidal height in m) -> ECEF (m)."""
    lat = math.radians(lat_deg)
    lon = math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    return np.array(
        [(n + h_m) * cl * math.cos(lon), (n + h_m) * cl * math.sin(lon), (n * (1.0 - WGS84_E2) + h_m) * sl]
    )


def ecef_to_geodetic(ecef_m: np.ndarray) -> tuple[float, float, float]:
    """ECEF (m) -> WGS-84 geodetic (lat deg, lon deg, ellipsoidal height m).

    Bowring's initial guess refined by fixed-point iterations on the latitude; converges to
    better than 1e-12 rad (sub-micrometre) for points near the earth's surface.
    """
    x, y, z = (float(v) for v in ecef_m)
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    if p < 1e-9:  # on the polar axis
        lat = math.copysign(math.pi / 2.0, z)
        return math.degrees(lat), math.degrees(lon), abs(z) - WGS84_B_M
    theta = math.atan2(z * WGS84_A_M, p * WGS84_B_M)
    st, ct = math.sin(theta), math.cos(theta)
    lat = math.atan2(z + WGS84_EP2 * WGS84_B_M * st**3, p - WGS84_E2 * WGS84_A_M * ct**3)
    for _ in range(5):
        sl = math.sin(lat)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
        h = p / math.cos(lat) - n
        lat_new = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
        if abs(lat_new - lat) < 1e-14:
            lat = lat_new
            break
        lat = lat_new
    sl, cl = math.sin(lat), math.cos(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    if abs(cl) > 1e-3:
        h = p / cl - n
    else:
        h = z / sl - n * (1.0 - WGS84_E2)
    return math.degrees(lat), math.degrees(lon), h


class HomeGeodesy:
    """The map between WGS-84 and the local ENU frame around a fixed home (see the module
    docstring).

    Args:
        home_lat_deg, home_lon_deg: WGS-84 home position (deg).
        home_alt_m: home altitude AMSL (m); z = 0 there.
    """

    def __init__(self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float) -> None:
        for name, v, lim in (("home_lat_deg", home_lat_deg, 90.0), ("home_lon_deg", home_lon_deg, 180.0)):
            if not math.isfinite(v) or abs(v) > lim:
                raise ValueError(f"{name} = {v!r} out of range [-{lim:g}, {lim:g}]")
        if abs(home_lat_deg) > 89.9:
            raise ValueError("home too close to a pole for a local frame")
        if not math.isfinite(home_alt_m):
            raise ValueError(f"home_alt_m = {home_alt_m!r} must be finite")
        self.home = GeoPoint(float(home_lat_deg), float(home_lon_deg), float(home_alt_m))
        lat = math.radians(home_lat_deg)
        lon = math.radians(home_lon_deg)
        sl, cl = math.sin(lat), math.cos(lat)
        so, co = math.sin(lon), math.cos(lon)
        # Rows: east, north, up unit vectors in ECEF.
        self._r_enu_ecef = np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])
        self._origin_ecef = geodetic_to_ecef(home_lat_deg, home_lon_deg, home_alt_m)

    @classmethod
    def from_config(cls, home: object) -> "HomeGeodesy":
        """Build from a ``HomeConfig`` (anything with lat_deg, lon_deg, alt_m)."""
        return cls(home.lat_deg, home.lon_deg, home.alt_m)  # type: ignore[attr-defined]

    # ---- float degrees --------------------------------------------------------------------

    def global_to_enu(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
        """WGS-84 (lat, lon deg, altitude AMSL m) -> local ENU position (m)."""
        ecef = geodetic_to_ecef(lat_deg, lon_deg, self.home.alt_amsl_m)
        east, north, _ = self._r_enu_ecef @ (ecef - self._origin_ecef)
        return np.array([east, north, alt_amsl_m - self.home.alt_amsl_m])

    def global_rel_to_enu(self, lat_deg: float, lon_deg: float, alt_rel_m: float) -> np.ndarray:
        """WGS-84 (lat, lon deg) with altitude above home (m) -> local ENU (m)."""
        return self.global_to_enu(lat_deg, lon_deg, alt_rel_m + self.home.alt_amsl_m)

    def enu_to_global(self, pos_enu_m: np.ndarray) -> GeoPoint:
        """Local ENU (m) -> WGS-84 position with altitude AMSL (exact inverse of global_to_enu)."""
        east, north, up = (float(v) for v in pos_enu_m)
        h0 = self.home.alt_amsl_m
        # Find the point at height h0 whose ENU (east, north) match: solve for the ENU 'up'
        # coordinate u of that point (the curvature drop, about -(e^2 + n^2) / (2 R)).
        u = -(east * east + north * north) / (2.0 * WGS84_A_M)
        lat = lon = h = 0.0
        for _ in range(6):
            ecef = self._origin_ecef + self._r_enu_ecef.T @ np.array([east, north, u])
            lat, lon, h = ecef_to_geodetic(ecef)
            # The ENU 'up' axis is nearly the local normal there, so dh/du ~ 1; once h == h0 the
            # ECEF point is the footprint of (lat, lon) and its east/north are the given ones.
            if abs(h - h0) < 1e-9:
                break
            u -= h - h0
        return GeoPoint(lat, _wrap_lon_deg(lon), up + h0)

    def enu_to_global_rel(self, pos_enu_m: np.ndarray) -> tuple[float, float, float]:
        """Local ENU (m) -> (lat deg, lon deg, altitude above home m)."""
        g = self.enu_to_global(pos_enu_m)
        return g.lat_deg, g.lon_deg, g.alt_amsl_m - self.home.alt_amsl_m

    # ---- MAVLink int32 deg * 1e7 -------------------------------------------------------------

    def global_int_to_enu(self, lat_e7: int, lon_e7: int, alt_m: float, relative_alt: bool) -> np.ndarray:
        """MAVLink int lat/lon (deg * 1e7) and altitude (AMSL, or above home if ``relative_alt``)."""
        alt_amsl = alt_m + self.home.alt_amsl_m if relative_alt else alt_m
        return self.global_to_enu(lat_e7 / DEG_E7, lon_e7 / DEG_E7, alt_amsl)

    def enu_to_global_int(self, pos_enu_m: np.ndarray, relative_alt: bool) -> tuple[int, int, float]:
        """Local ENU (m) -> (lat_e7, lon_e7, alt m AMSL or above home), lat/lon rounded to nearest."""
        g = self.enu_to_global(pos_enu_m)
        alt = g.alt_amsl_m - self.home.alt_amsl_m if relative_alt else g.alt_amsl_m
        return int(round(g.lat_deg * DEG_E7)), int(round(g.lon_deg * DEG_E7)), alt

    def distance_to_home_m(self, lat_deg: float, lon_deg: float) -> float:
        """Horizontal distance (m) from home to a WGS-84 position."""
        e, n, _ = self.global_to_enu(lat_deg, lon_deg, self.home.alt_amsl_m)
        return math.hypot(e, n)


def _wrap_lon_deg(lon_deg: float) -> float:
    """Longitude to (-180, 180]."""
    lon = math.fmod(lon_deg + 180.0, 360.0)
    if lon <= 0.0:
        lon += 360.0
    return lon - 180.0
