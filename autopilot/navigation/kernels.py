"""Compiled (numba) kernel of a trajectory leg: speed profile s(tau) and arc-length Hermite path.

A reference preview is one to a few tens of time points; in numpy each of the ~60 small-array
operations of :meth:`SpeedProfile.evaluate` and :meth:`HermitePath.evaluate` costs a microsecond
or more of call overhead (a single-point preview cost about 160 us, every frame of the control
loop). :func:`leg_states` does the same arithmetic per point in one compiled call.

Same arithmetic as the numpy reference in ``autopilot.navigation.trajectory`` (no fastmath);
powers are written as products and sums may associate differently, so results agree to the last
bits, not bit for bit (the unit tests compare the two). Compiled with ``cache=True`` and loaded
by :func:`warm_up` when a trajectory module is imported, never mid-flight. Without numba (or with
``AUTOPILOT_NO_NUMBA=1``) the callers keep the numpy code.

Pure math: no I/O, no clock.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.jit import jit, numba_enabled, warm_up_once

AVAILABLE = numba_enabled("AUTOPILOT_NO_NUMBA")

_jit = jit(AVAILABLE)


@_jit
def _speed_at(c, seg, u):
    """|dP/du| of segment ``seg`` at ``u`` (c: (m, 4, 3) cubic coefficients)."""
    acc = 0.0
    for k in range(3):
        d = c[seg, 1, k] + u * (2.0 * c[seg, 2, k] + 3.0 * u * c[seg, 3, k])
        acc += d * d
    return math.sqrt(acc)


@_jit
def _last_at_or_before(table, x):
    """``searchsorted(table, x, side="right") - 1`` clipped to [0, len - 1] (ascending table)."""
    lo, hi = 0, table.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if table[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return min(max(lo - 1, 0), table.shape[0] - 1)


@_jit
def leg_states(tau_s, t0, s0, v0, v1, ramp_T, duration_s, s_scale, c, node_s, node_seg, node_u,
               length_m, gl_x, gl_w, pos, vel, acc):
    """Position, velocity, acceleration (ENU, m, m/s, m/s^2) of a path leg at leg times ``tau_s``.

    Profile phases (t0, s0, v0, v1, ramp_T) and ``duration_s``, ``s_scale`` as in
    ``SpeedProfile``; ``c``, ``node_s``, ``node_seg``, ``node_u``, ``length_m`` as in
    ``HermitePath``; ``gl_x``, ``gl_w``: Gauss-Legendre nodes and weights on [0, 1]. Writes rows
    of ``pos``, ``vel``, ``acc`` (each (n, 3)).
    """
    n_ph = t0.shape[0]
    n_gl = gl_x.shape[0]
    for r in range(tau_s.shape[0]):
        # -- speed profile: (s, v, a) at tau --
        tau = min(max(tau_s[r], 0.0), duration_s)
        if n_ph == 0:
            s = v = a = 0.0
        else:
            i = _last_at_or_before(t0, tau)
            T = ramp_T[i]
            x = min(max((tau - t0[i]) / T, 0.0), 1.0)
            va, dv = v0[i], v1[i] - v0[i]
            x2 = x * x
            x3 = x2 * x
            s = s0[i] + va * T * x + dv * T * (x3 - 0.5 * (x2 * x2))
            v = va + dv * (3.0 * x2 - 2.0 * x3)
            a = dv * (6.0 * x - 6.0 * x2) / T
            if tau >= duration_s:
                v = 0.0
                a = 0.0
            s = s * s_scale
        # -- arc length -> (segment, u), Newton on the quadrature arc length --
        s = min(max(s, 0.0), length_m)
        j = _last_at_or_before(node_s, s)
        seg = node_seg[j]
        u_j = node_u[j]
        s_j = node_s[j]
        sp = max(_speed_at(c, seg, u_j), 1e-12)
        u = min(max(u_j + (s - s_j) / sp, u_j), 1.0)
        for _ in range(4):
            du = u - u_j
            quad = 0.0
            for q in range(n_gl):
                quad += _speed_at(c, seg, u_j + du * gl_x[q]) * gl_w[q]
            arc = s_j + du * quad
            sp = max(_speed_at(c, seg, u), 1e-12)
            u = min(max(u - (arc - s) / sp, 0.0), 1.0)
        # -- derivatives, unit tangent, curvature vector d2P/ds2 --
        dp0 = c[seg, 1, 0] + u * (2.0 * c[seg, 2, 0] + 3.0 * u * c[seg, 3, 0])
        dp1 = c[seg, 1, 1] + u * (2.0 * c[seg, 2, 1] + 3.0 * u * c[seg, 3, 1])
        dp2 = c[seg, 1, 2] + u * (2.0 * c[seg, 2, 2] + 3.0 * u * c[seg, 3, 2])
        nrm = max(math.sqrt(dp0 * dp0 + dp1 * dp1 + dp2 * dp2), 1e-12)
        tx, ty, tz = dp0 / nrm, dp1 / nrm, dp2 / nrm
        dd0 = 2.0 * c[seg, 2, 0] + 6.0 * u * c[seg, 3, 0]
        dd1 = 2.0 * c[seg, 2, 1] + 6.0 * u * c[seg, 3, 1]
        dd2 = 2.0 * c[seg, 2, 2] + 6.0 * u * c[seg, 3, 2]
        proj = tx * dd0 + ty * dd1 + tz * dd2
        n2 = nrm * nrm
        k0, k1, k2 = (dd0 - tx * proj) / n2, (dd1 - ty * proj) / n2, (dd2 - tz * proj) / n2
        for k in range(3):
            pos[r, k] = c[seg, 0, k] + u * (c[seg, 1, k] + u * (c[seg, 2, k] + u * c[seg, 3, k]))
        vel[r, 0], vel[r, 1], vel[r, 2] = tx * v, ty * v, tz * v
        vv = v * v
        acc[r, 0], acc[r, 1], acc[r, 2] = tx * a + k0 * vv, ty * a + k1 * vv, tz * a + k2 * vv


@warm_up_once(AVAILABLE)
def warm_up() -> None:
    """Compile (first run on this machine) or load the cached kernel now, not mid-flight."""
    c = np.zeros((1, 4, 3))
    c[0, 1, 0] = 1.0
    f1 = np.zeros(1)
    out = np.zeros((1, 3))
    leg_states(np.zeros(1), f1, f1, f1, np.ones(1), np.ones(1), 1.0, 1.0, c, np.zeros(1),
               np.zeros(1, dtype=np.int64), np.zeros(1), 1.0, np.full(5, 0.5), np.full(5, 0.2),
               out, out.copy(), out.copy())
