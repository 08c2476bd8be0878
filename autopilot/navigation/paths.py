"""Leg geometry: C1 piecewise cubic Hermite paths parametrized by arc length.

Centripetal Catmull-Rom tangents through the leg's points (no cusps or self-intersections,
through every point), quadratic end segments (Bessel end condition), exact straight lines for
two points. The arc-length map is tabulated by Gauss-Legendre quadrature and inverted by Newton's
method, so |dP/ds| = 1 to ~1e-12. Pure math: no I/O, no clock.
"""

from __future__ import annotations

import numpy as np

#: 5-point Gauss-Legendre nodes and weights on [0, 1] (arc-length quadrature).
GL_X, GL_W = np.polynomial.legendre.leggauss(5)
GL_X = 0.5 * (GL_X + 1.0)
GL_W = 0.5 * GL_W
#: Sub-intervals per segment of the arc-length table.
ARC_SUBDIV = 16


class HermitePath:
    """C1 piecewise cubic through ``points`` with derivative ``d0[i]``, ``d1[i]`` (per unit u) at
    the ends of segment i; parametrized by arc length."""

    def __init__(self, points: np.ndarray, d0: np.ndarray, d1: np.ndarray) -> None:
        p = np.asarray(points, float)
        self.points = p
        m = len(p) - 1
        self.n_segments = m
        p0, p1 = p[:-1], p[1:]
        # P(u) = c0 + c1 u + c2 u^2 + c3 u^3
        self._c = np.stack([p0, d0, 3 * (p1 - p0) - 2 * d0 - d1, 2 * (p0 - p1) + d0 + d1], axis=1)  # (m,4,3)
        # arc length tables: per segment, cumulative at ARC_SUBDIV sub-intervals
        u_nodes = np.linspace(0.0, 1.0, ARC_SUBDIV + 1)
        h = 1.0 / ARC_SUBDIV
        uq = u_nodes[:-1, None] + h * GL_X[None, :]  # (K,5)
        speeds = self._speed(np.repeat(np.arange(m), uq.size), np.tile(uq.ravel(), m)).reshape(m, ARC_SUBDIV, 5)
        sub = h * (speeds * GL_W).sum(axis=2)  # (m,K)
        seg_cum = np.concatenate([np.zeros((m, 1)), np.cumsum(sub, axis=1)], axis=1)  # (m,K+1)
        self.segment_lengths_m = seg_cum[:, -1].copy()
        self.seg_start_s = np.concatenate([[0.0], np.cumsum(self.segment_lengths_m)])
        self.length_m = float(self.seg_start_s[-1])
        # flat table of nodes: global s, segment index, u
        self._node_s = (self.seg_start_s[:-1, None] + seg_cum[:, :-1]).ravel()
        self._node_seg = np.repeat(np.arange(m), ARC_SUBDIV)
        self._node_u = np.tile(u_nodes[:-1], m)

    # -- constructors --
    @classmethod
    def line(cls, a: np.ndarray, b: np.ndarray) -> "HermitePath":
        a, b = np.asarray(a, float), np.asarray(b, float)
        c = b - a
        return cls(np.stack([a, b]), c[None], c[None])

    @classmethod
    def catmull_rom(cls, points: np.ndarray, start_dir: np.ndarray | None = None, alpha: float = 0.5) -> "HermitePath":
        """Centripetal (alpha = 0.5) Catmull-Rom through ``points`` (no two consecutive equal).

        The end segments are quadratic (Bessel end condition); a two-point path is a straight
        line. ``start_dir`` (if given) sets the direction at the start instead.
        """
        q = np.asarray(points, float)
        m = len(q) - 1
        chords = np.diff(q, axis=0)
        clen = np.linalg.norm(chords, axis=1)
        d = clen**alpha
        v = np.zeros_like(q)  # tangent w.r.t. the knot parameter
        v[0] = chords[0] / d[0]
        v[-1] = chords[-1] / d[-1]
        for i in range(1, m):
            v[i] = chords[i - 1] / d[i - 1] - (q[i + 1] - q[i - 1]) / (d[i - 1] + d[i]) + chords[i] / d[i]
        d0 = v[:-1] * d[:, None]
        d1 = v[1:] * d[:, None]
        if m == 1:
            d0[0] = d1[0] = chords[0]  # a straight line
        else:
            # Quadratic (Bessel) end segments: no cubic term, so the curve keeps the curvature of
            # the neighbouring points (a sampled circle stays on the circle to the ends).
            d0[0] = 2.0 * chords[0] - d1[0]
            d1[-1] = 2.0 * chords[-1] - d0[-1]
        if start_dir is not None:
            n = float(np.linalg.norm(start_dir))
            if n > 1e-9:
                d0[0] = np.asarray(start_dir, float) / n * clen[0]
        return cls(q, d0, d1)

    # -- evaluation --
    def _derivs(self, seg: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self._c[seg]  # (n,4,3)
        u = u[:, None]
        p = c[:, 0] + u * (c[:, 1] + u * (c[:, 2] + u * c[:, 3]))
        dp = c[:, 1] + u * (2 * c[:, 2] + 3 * u * c[:, 3])
        ddp = 2 * c[:, 2] + 6 * u * c[:, 3]
        return p, dp, ddp

    def _speed(self, seg: np.ndarray, u: np.ndarray) -> np.ndarray:
        c = self._c[seg]
        uu = u[:, None]
        dp = c[:, 1] + uu * (2 * c[:, 2] + 3 * uu * c[:, 3])
        return np.linalg.norm(dp, axis=1)

    def _locate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length -> (segment, u) with Newton refinement of the quadrature arc length."""
        s = np.clip(s, 0.0, self.length_m)
        j = np.clip(np.searchsorted(self._node_s, s, side="right") - 1, 0, self._node_s.size - 1)
        seg, u_j, s_j = self._node_seg[j], self._node_u[j], self._node_s[j]
        sp = np.maximum(self._speed(seg, u_j), 1e-12)
        u = np.clip(u_j + (s - s_j) / sp, u_j, 1.0)
        for _ in range(4):
            du = (u - u_j)[:, None]
            uq = u_j[:, None] + du * GL_X[None, :]
            spq = self._speed(np.repeat(seg, 5), uq.ravel()).reshape(-1, 5)
            arc = s_j + du[:, 0] * (spq * GL_W).sum(axis=1)
            sp = np.maximum(self._speed(seg, u), 1e-12)
            u = np.clip(u - (arc - s) / sp, 0.0, 1.0)
        return seg, u

    def evaluate(self, s: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration for arc length s, speed v, tangential accel a."""
        seg, u = self._locate(np.asarray(s, float))
        p, dp, ddp = self._derivs(seg, u)
        n = np.maximum(np.linalg.norm(dp, axis=1), 1e-12)[:, None]
        t = dp / n
        curv = (ddp - t * (t * ddp).sum(axis=1, keepdims=True)) / n**2  # d2P/ds2
        v = np.asarray(v, float)[:, None]
        a = np.asarray(a, float)[:, None]
        return p, t * v, t * a + curv * v * v

    def max_curvature(self, seg: int, samples: int = 9) -> float:
        u = np.linspace(0.0, 1.0, samples)
        _, dp, ddp = self._derivs(np.full(samples, seg), u)
        n = np.maximum(np.linalg.norm(dp, axis=1), 1e-12)
        return float(np.max(np.linalg.norm(np.cross(dp, ddp), axis=1) / n**3))
