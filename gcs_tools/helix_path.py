"""Pure math for the paper's helix (Eq. 19): sampling and distance to the continuous curve.

No I/O, no MAVLink. Frame: the paper's world frame, ENU metres around home (x east, y north,
z up), with the helix raised by a start altitude above the ground::

    x(t) = cos(t / 2 + phi)      y(t) = sin(t / 2 + phi)      z(t) = t / 10 + start_alt_m

for the helix time ``t`` in seconds, ``0 <= t <= duration_s``, and the phase ``phi`` (``phase_deg``,
default 0: the paper's helix). The helix starts at (cos phi, sin phi, start_alt_m) = (1, 0,
start_alt_m) for the paper, turns counter-clockwise seen from above with radius 1 m, climbs
0.1 m/s and is flown at the constant speed |v| = sqrt(0.5^2 + 0.1^2) ~ 0.51 m/s. A phase rotates
the whole helix about the vertical axis through home (a fleet flies phase-shifted helices,
``gcs_tools.fleet``).

Latitude/longitude conversions are :mod:`gcs_tools.geodesy`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Speed along the helix (m/s): |d/dt (cos(t/2), sin(t/2), t/10)| = sqrt(0.25 + 0.01).
HELIX_SPEED_M_S: float = math.sqrt(0.5**2 + 0.1**2)


@dataclass(frozen=True, slots=True)
class Helix:
    """The paper's helix over ``0 <= t <= duration_s`` (s), raised by ``start_alt_m`` (m), rotated
    by ``phase_deg`` (deg, counter-clockwise seen from above) about the vertical through home."""

    duration_s: float = 60.0
    start_alt_m: float = 1.0
    phase_deg: float = 0.0

    def __post_init__(self) -> None:
        if not (self.duration_s > 0.0 and math.isfinite(self.duration_s)):
            raise ValueError(f"helix duration_s must be > 0, got {self.duration_s!r}")
        if not math.isfinite(self.start_alt_m):
            raise ValueError(f"helix start_alt_m must be finite, got {self.start_alt_m!r}")
        if not math.isfinite(self.phase_deg):
            raise ValueError(f"helix phase_deg must be finite, got {self.phase_deg!r}")

    @property
    def phase_rad(self) -> float:
        """The phase in radians."""
        return math.radians(self.phase_deg)

    def position_enu_m(self, t_s: np.ndarray | float) -> np.ndarray:
        """Helix point(s) at helix time(s) ``t_s`` (s): array (..., 3) ENU metres."""
        t = np.asarray(t_s, dtype=float)
        a = t / 2.0 + self.phase_rad
        return np.stack([np.cos(a), np.sin(a), t / 10.0 + self.start_alt_m], axis=-1)

    def velocity_enu_m_s(self, t_s: np.ndarray | float) -> np.ndarray:
        """Helix velocity at ``t_s`` (m/s, ENU), constant magnitude :data:`HELIX_SPEED_M_S`."""
        t = np.asarray(t_s, dtype=float)
        a = t / 2.0 + self.phase_rad
        return np.stack(
            [-0.5 * np.sin(a), 0.5 * np.cos(a), np.full_like(t, 0.1)], axis=-1
        )

    @property
    def start_enu_m(self) -> np.ndarray:
        """First point (cos phi, sin phi, start_alt_m); (1, 0, start_alt_m) for the paper's helix."""
        return self.position_enu_m(0.0)

    @property
    def end_enu_m(self) -> np.ndarray:
        """Last point, at t = duration_s."""
        return self.position_enu_m(self.duration_s)

    @property
    def length_m(self) -> float:
        """Arc length (m)."""
        return HELIX_SPEED_M_S * self.duration_s


def sample_times(duration_s: float, points: int | None = None, spacing_s: float | None = None) -> np.ndarray:
    """Helix times (s) of the waypoints, both ends included.

    Give either ``points`` (>= 2, evenly spaced) or ``spacing_s`` (s between waypoints; the last
    interval is shortened so the final waypoint is exactly at ``duration_s``). Default: one
    waypoint per second of helix time.
    """
    if points is not None and spacing_s is not None:
        raise ValueError("give either points or spacing_s, not both")
    if duration_s <= 0:
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    if points is not None:
        if points < 2:
            raise ValueError(f"points must be >= 2, got {points}")
        return np.linspace(0.0, duration_s, int(points))
    step = 1.0 if spacing_s is None else float(spacing_s)
    if not step > 0:
        raise ValueError(f"spacing_s must be > 0, got {spacing_s}")
    n = int(math.floor(duration_s / step + 1e-9))
    t = step * np.arange(n + 1)
    if duration_s - t[-1] > 1e-9 * max(1.0, duration_s):
        t = np.append(t, duration_s)
    return t


def distance_to_helix(
    points_enu_m: np.ndarray, helix: Helix, grid_step_s: float = 0.1, chunk: int = 2048
) -> tuple[np.ndarray, np.ndarray]:
    """Distance (m) from each point to the nearest point of the continuous helix segment.

    ``points_enu_m``: array (N, 3) or (3,) of ENU positions (m) in the helix frame.
    Returns ``(distance_m, t_nearest_s)``, each of shape (N,) (or scalars for one point), where
    ``t_nearest_s`` in [0, duration_s] is the helix time of the nearest point.

    Method: squared distance on a grid of helix times (``grid_step_s``), then a golden-section
    refinement in the two grid cells around the best grid point. The squared distance's
    curvature in t is at most r/2 + 1/50 per s^2, so the grid value is within about 0.5*(r/2)*(dt)^2
    of a basin minimum; picking the wrong basin can only happen when two basins are within that
    (sub-millimetre) margin of each other, so the result is exact to well below a millimetre.
    """
    p = np.asarray(points_enu_m, dtype=float)
    single = p.ndim == 1
    p = np.atleast_2d(p)
    if p.shape[-1] != 3:
        raise ValueError(f"points must have 3 coordinates, got shape {p.shape}")
    n_grid = max(2, int(math.ceil(helix.duration_s / grid_step_s)) + 1)
    tg = np.linspace(0.0, helix.duration_s, n_grid)
    dt = tg[1] - tg[0]
    hg = helix.position_enu_m(tg)  # (G, 3)
    dist = np.empty(len(p))
    tbest = np.empty(len(p))

    phi = helix.phase_rad

    def d2(t: np.ndarray, q: np.ndarray) -> np.ndarray:
        return (
            (np.cos(t / 2.0 + phi) - q[:, 0]) ** 2
            + (np.sin(t / 2.0 + phi) - q[:, 1]) ** 2
            + (t / 10.0 + helix.start_alt_m - q[:, 2]) ** 2
        )

    invphi = (math.sqrt(5.0) - 1.0) / 2.0
    for s in range(0, len(p), chunk):
        q = p[s : s + chunk]
        g = ((q[:, None, :] - hg[None, :, :]) ** 2).sum(axis=-1)  # (n, G)
        i = np.argmin(g, axis=1)
        lo = np.clip(tg[i] - dt, 0.0, helix.duration_s)
        hi = np.clip(tg[i] + dt, 0.0, helix.duration_s)
        a, b = lo.copy(), hi.copy()
        for _ in range(40):  # bracket shrinks by 0.618^40 ~ 4e-9
            c = b - invphi * (b - a)
            d = a + invphi * (b - a)
            left = d2(c, q) < d2(d, q)
            b = np.where(left, d, b)
            a = np.where(left, a, c)
        tm = 0.5 * (a + b)
        cand_t = np.stack([tm, lo, hi, tg[i]], axis=1)
        cand_d = np.stack([d2(cand_t[:, k], q) for k in range(cand_t.shape[1])], axis=1)
        k = np.argmin(cand_d, axis=1)
        rows = np.arange(len(q))
        dist[s : s + chunk] = np.sqrt(np.maximum(cand_d[rows, k], 0.0))
        tbest[s : s + chunk] = cand_t[rows, k]
    if single:
        return float(dist[0]), float(tbest[0])  # type: ignore[return-value]
    return dist, tbest
