"""Condensed linear MPC in the Delta-u form of the paper (Eq. 5-17), solved with OSQP.

Model (Eq. 5, with an optional affine term ``c`` from successive linearization or a known
disturbance)::

    x(k+1) = A x(k) + B u(k) + c,      y(k) = C x(k)

Prediction (Eq. 10-11; :mod:`autopilot.control.prediction` builds the matrices)::

    Y = Psi x(k) + Upsilon u(k-1) + Theta dU(k) + Xi c

Cost (Eq. 6-7, 14-16): V = ||Y - Gamma||_Q^2 + ||dU||_R^2 = const - dU' G + dU' H dU with
E = Gamma - Psi x - Upsilon u(k-1) - Xi c (Eq. 13), G = 2 Theta' Q E, H = Theta' Q Theta + R.
OSQP minimises 0.5 z' P z + q' z, so P = 2 H, q = -G; the unconstrained optimum is H^-1 G / 2.

Constraints (Eq. 17), stacked over the control horizon:
- box on dU (rate limits) and on u = u(k-1) + cumulative dU;
- optional polytope F u(k+j) in [f_lo, f_hi] (bounds updated every step; used for the per-rotor
  limits of the attitude MPC);
- soft output limits y_min <= y <= y_max on selected outputs at selected prediction steps
  (default: every step), with one non-negative slack per constrained output, weighted heavily
  (quadratic + linear) in the cost, so the QP stays feasible.

Conditioning (what keeps OSQP at tens of iterations): the objective is scaled so that the
largest diagonal entry of its Hessian is 1 (the minimiser is unchanged), the slack penalties are
given relative to that scaling, and polytope rows are normalised to unit length.

The OSQP problem is set up once with a fixed sparsity pattern (the dense upper triangle of H
and the block-lower-triangular pattern of the constrained rows of Theta); every step updates
q, l, u and, when the model changed (:meth:`CondensedMpc.set_model`), the values of P and A.

Per-step data path (what keeps a step at a few tens of microseconds of Python): everything a
step changes, (q, l, u), is affine in the stacked step data
w = (x, u(k-1), c, r, poly_lo, poly_hi), so the model update precomputes one dense matrix K and
offset k0 and a step is one matrix-vector product (q, l, u) = k0 + K w into a preallocated buffer
whose slices go to OSQP without copies. The controllers write their data straight into the views
``w_x, w_u, w_c, w_r, w_lo, w_hi`` and call :meth:`CondensedMpc.solve_prepared`;
:meth:`CondensedMpc.solve` is the same with arguments. An optional ``reference_map`` S gives the
reference as Y_ref = S r for a short r (e.g. a reference held over the horizon), folded into K.
Non-finite step data never reaches OSQP (it selects the fallback).
Warm start is on. Anything but ``OSQP_SOLVED`` (or a non-finite or out-of-limit answer) selects
the fallback: the previous plan shifted by one step, else hold u(k-1), made to satisfy the input
and rate limits (and the polytope, moving towards a known safe input). A solved answer is
projected exactly onto the rate and input boxes (OSQP meets them only to its tolerance).

Pure math: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import numpy as np
import osqp
import scipy.sparse as sp

from autopilot.control import kernels as _k
from autopilot.control.prediction import prediction_matrices

_INF = 1e30
_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
#: Polytope check of a solved answer: reject beyond this fraction of each range.
_POLY_TOL = 1e-3
#: Status reported when the step data is not finite (OSQP is not called).
_NONFINITE = int(osqp.SolverStatus.OSQP_UNSOLVED)


@dataclass(frozen=True)
class SoftOutputLimit:
    """y_min <= y[index] <= y_max over the prediction horizon, softened by one slack."""

    index: int
    y_min: float
    y_max: float


@dataclass
class MpcResult:
    """One MPC step. ``u`` is the input to apply; ``plan`` the planned inputs (hu, nu)."""

    u: np.ndarray
    du: np.ndarray
    plan: np.ndarray
    status: int
    fallback: bool
    slack: np.ndarray = field(default_factory=lambda: np.zeros(0))
    iterations: int = 0


class _StepLayout(NamedTuple):
    """Offsets of the parts of the per-step data vector w of :class:`CondensedMpc`."""

    u: int  # u(k-1)
    c: int  # the model's constant term
    lo: int  # polytope lower bounds
    hi: int  # polytope upper bounds
    n: int  # length of w


class CondensedMpc:
    """Delta-u condensed MPC with a fixed-sparsity OSQP problem (see module docstring).

    Args:
        nx, nu, ny: state, input and output sizes.
        hp, hu: prediction and control horizons (1 <= hu <= hp).
        q_weight: output weights, shape (ny,) (same every step) or (hp, ny) (Q(i)).
        r_weight: Delta-u weights, shape (nu,) or (hu, nu) (R(i)).
        u_min, u_max: input box (nu,).
        du_min, du_max: Delta-u box per step (nu,); +-inf for none.
        soft_outputs: soft output limits.
        slack_weight_quadratic, slack_weight_linear: slack penalty rho s^2 + lam s, relative to
            the normalised objective (the objective is scaled so that the largest diagonal
            entry of its Hessian 2 H is 1; the slack terms are added after that scaling, which
            keeps the QP well conditioned for OSQP).
        poly_matrix: optional F (nf, nu) for F u(k+j) in [lo, hi], bounds given per solve.
        osqp_settings: extra OSQP settings (eps_abs, eps_rel, max_iter, ...).
        soft_steps: prediction steps (0-based) at which the soft output limits apply
            (default: all; fewer rows make the QP cheaper).
        reference_map: optional S (hp*ny, nr): the reference passed per step is r (nr,) and
            r(k+1..k+hp) = S r (default: the full (hp, ny) reference, S = I).
    """

    def __init__(
        self,
        nx: int,
        nu: int,
        ny: int,
        hp: int,
        hu: int,
        q_weight: np.ndarray,
        r_weight: np.ndarray,
        u_min: Sequence[float],
        u_max: Sequence[float],
        du_min: Sequence[float] | None = None,
        du_max: Sequence[float] | None = None,
        soft_outputs: Sequence[SoftOutputLimit] = (),
        slack_weight_quadratic: float = 1e3,
        slack_weight_linear: float = 1e2,
        poly_matrix: np.ndarray | None = None,
        osqp_settings: dict | None = None,
        soft_steps: Sequence[int] | None = None,
        reference_map: np.ndarray | None = None,
    ) -> None:
        if not (1 <= hu <= hp):
            raise ValueError(f"need 1 <= hu <= hp, got hu={hu}, hp={hp}")
        self.nx, self.nu, self.ny, self.hp, self.hu = nx, nu, ny, hp, hu
        self._store_weights(q_weight, r_weight)
        self._store_input_limits(u_min, u_max, du_min, du_max)
        self._store_polytope(poly_matrix)
        self.soft = tuple(soft_outputs)
        self.ns = len(self.soft)
        self.ndu = hu * nu
        self.nz = self.ndu + self.ns
        self._select_soft_rows(soft_steps)
        a_pattern = self._constraint_pattern()
        p_pattern = self._hessian_pattern(slack_weight_quadratic, slack_weight_linear)
        self._setup_solver(p_pattern, a_pattern, osqp_settings)
        layout = self._layout_step_data(reference_map)
        self._build_step_map(layout, slack_weight_linear)
        self._prepare_kernel_arrays()
        self._sigma = 1.0
        self._last_plan: np.ndarray | None = None
        self._have_model = False
        self.inject_failure = False  # tests: force the fallback path
        # Model products of the last model update.
        self._psi = self._ups = self._theta = self._xi = None
        self._H = None

    # ---- construction steps (in the order __init__ runs them) --------------------------------
    def _store_weights(self, q_weight: np.ndarray, r_weight: np.ndarray) -> None:
        """Q and R as diagonals over the horizons (a per-output weight repeats every step)."""
        hp, hu, ny, nu = self.hp, self.hu, self.ny, self.nu
        q = np.asarray(q_weight, float)
        self.q_diag = np.broadcast_to(q, (hp, ny)).reshape(hp * ny).copy()
        r = np.asarray(r_weight, float)
        self.r_diag = np.broadcast_to(r, (hu, nu)).reshape(hu * nu).copy()

    def _store_input_limits(self, u_min: Sequence[float], u_max: Sequence[float],
                            du_min: Sequence[float] | None, du_max: Sequence[float] | None) -> None:
        """The input box and the Delta-u box (which must contain 0), and the cumulative-sum
        matrix that maps Delta-u to inputs."""
        nu, hu = self.nu, self.hu
        self.u_min = np.asarray(u_min, float).copy()
        self.u_max = np.asarray(u_max, float).copy()
        if np.any(self.u_min > self.u_max):
            raise ValueError("u_min > u_max")
        self._u_span = np.maximum(self.u_max - self.u_min, 1e-9)
        self.du_min = np.full(nu, -np.inf) if du_min is None else np.asarray(du_min, float).copy()
        self.du_max = np.full(nu, np.inf) if du_max is None else np.asarray(du_max, float).copy()
        if np.any(self.du_min > 0) or np.any(self.du_max < 0):
            raise ValueError("the Delta-u box must contain 0")
        # Cumulative-sum matrix: u(k+j) = u(k-1) + sum_{m<=j} du(k+m).
        self._lcum = np.kron(np.tril(np.ones((hu, hu))), np.eye(nu))
        # Rate rows are redundant (and omitted) when the rate box is wider than the input box.
        span = self.u_max - self.u_min
        self._has_du_rows = bool(np.any(-self.du_min < span) or np.any(self.du_max < span))

    def _store_polytope(self, poly_matrix: np.ndarray | None) -> None:
        """The optional input polytope F u in [lo, hi], with its rows normalised."""
        nu = self.nu
        self.poly = None if poly_matrix is None else np.asarray(poly_matrix, float).copy()
        self.nf = 0 if self.poly is None else self.poly.shape[0]
        self._poly_t = None if self.poly is None else self.poly.T
        self._poly_t_c = np.zeros((nu, 0)) if self.poly is None else np.ascontiguousarray(self.poly.T)
        # Row scaling of the polytope (its rows can be ~1e5 for rotor-speed limits): the QP sees
        # F_k / ||F_k|| with bounds scaled alike.
        self._poly_scale = None if self.poly is None else 1.0 / np.maximum(np.linalg.norm(self.poly, axis=1), 1e-300)

    def _select_soft_rows(self, soft_steps: Sequence[int] | None) -> None:
        """Rows of Y that are soft-constrained: output s.index at the prediction steps in
        soft_steps (0-based: step i means y(k+i+1); default every step of the horizon)."""
        hp, ny, ns = self.hp, self.ny, self.ns
        steps = np.arange(hp) if soft_steps is None else np.unique(np.asarray(soft_steps, dtype=int))
        if steps.size == 0 or steps.min() < 0 or steps.max() >= hp:
            raise ValueError(f"soft_steps must lie in [0, {hp - 1}]")
        self._soft_steps = steps
        nss = steps.size
        self._soft_rows = np.array(
            [i * ny + s.index for s in self.soft for i in steps], dtype=int
        ).reshape(ns, nss) if ns else np.zeros((0, nss), dtype=int)
        self._soft_ymax = np.array([s.y_max for s in self.soft for _ in steps])
        self._soft_ymin = np.array([s.y_min for s in self.soft for _ in steps])

    def _constraint_pattern(self) -> sp.csc_matrix:
        """The constraint matrix A with its final sparsity (rows: Delta-u box, input box,
        polytope, soft output limits, slack >= 0); the row slices, the constant entries and
        which entries Theta_c fills at each model update. Returns A with zeros for Theta_c."""
        hu, nu, ns, ndu, nz = self.hu, self.nu, self.ns, self.ndu, self.nz
        steps = self._soft_steps
        nss = steps.size
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        src: list[np.ndarray] = []  # index into flattened Theta_c (-1: constant)
        r0 = 0

        def add_dense(block: np.ndarray, row0: int, col0: int) -> None:
            rr, cc = np.nonzero(block)
            rows.append(rr + row0)
            cols.append(cc + col0)
            vals.append(block[rr, cc])
            src.append(np.full(rr.size, -1))

        if self._has_du_rows:
            add_dense(np.eye(ndu), r0, 0)
            self._row_du = slice(r0, r0 + ndu)
            r0 += ndu
        add_dense(self._lcum, r0, 0)
        self._row_u = slice(r0, r0 + ndu)
        r0 += ndu
        if self.nf:
            self._poly_big = np.kron(np.tril(np.ones((hu, hu))), self.poly * self._poly_scale[:, None])
            add_dense(self._poly_big, r0, 0)
            self._row_poly = slice(r0, r0 + hu * self.nf)
            r0 += hu * self.nf
        if ns:
            nsr = ns * nss
            # Theta_c pattern: block row i (1..hp) has columns of blocks j < i.
            mask = np.zeros((nsr, ndu), dtype=bool)
            for k in range(nsr):
                i = steps[k % nss]  # step index 0..hp-1 (prediction step i+1)
                mask[k, : min(i + 1, hu) * nu] = True
            rr, cc = np.nonzero(mask)
            flat = rr * ndu + cc
            for sign, base in ((-1.0, r0), (1.0, r0 + nsr)):
                rows.append(rr + base)
                cols.append(cc)
                vals.append(np.zeros(rr.size))
                src.append(flat)
                srow = np.arange(nsr)
                rows.append(srow + base)
                cols.append(ndu + srow // nss)
                vals.append(np.full(nsr, sign))
                src.append(np.full(nsr, -1))
            self._row_soft_hi = slice(r0, r0 + nsr)
            self._row_soft_lo = slice(r0 + nsr, r0 + 2 * nsr)
            r0 += 2 * nsr
            add_dense(np.eye(ns), r0, ndu)
            self._row_slack = slice(r0, r0 + ns)
            r0 += ns
        self.m = r0
        rows_a = np.concatenate(rows)
        cols_a = np.concatenate(cols)
        vals_a = np.concatenate(vals)
        src_a = np.concatenate(src)
        order = np.arange(1, rows_a.size + 1, dtype=float)
        pat = sp.csc_matrix((order, (rows_a, cols_a)), shape=(self.m, nz))
        pat.sort_indices()
        perm = pat.data.astype(int) - 1  # CSC position -> entry index
        self._a_const = vals_a[perm].copy()
        src_csc = src_a[perm]
        self._a_theta_pos = np.nonzero(src_csc >= 0)[0]
        self._a_theta_src = src_csc[self._a_theta_pos]
        return sp.csc_matrix((self._a_const.copy(), pat.indices.copy(), pat.indptr.copy()), shape=(self.m, nz))

    def _hessian_pattern(self, slack_weight_quadratic: float, slack_weight_linear: float) -> sp.csc_matrix:
        """P's sparsity: the dense upper triangle of H, then the slack diagonal (and the slack
        penalty's linear term)."""
        ndu, ns, nz = self.ndu, self.ns, self.nz
        pr, pc = [], []
        for j in range(ndu):
            pr.extend(range(j + 1))
            pc.extend([j] * (j + 1))
        self._p_rows = np.array(pr, dtype=int)
        self._p_cols = np.array(pc, dtype=int)
        self._p_slack = np.full(ns, 2.0 * slack_weight_quadratic)
        indptr = np.concatenate([np.cumsum([0] + [j + 1 for j in range(ndu)]),
                                 self._p_rows.size + np.arange(1, ns + 1)])
        indices = np.concatenate([self._p_rows, ndu + np.arange(ns)])
        p_data = np.ones(indices.size)
        p_pattern = sp.csc_matrix((p_data, indices, indptr), shape=(nz, nz))
        self._q_slack = np.full(ns, float(slack_weight_linear))
        return p_pattern

    def _setup_solver(self, p_pattern: sp.csc_matrix, a_pattern: sp.csc_matrix, osqp_settings: dict | None) -> None:
        """OSQP set up once with placeholder data of the final sparsity (a valid convex problem);
        every later update only replaces values."""
        nz = self.nz
        # Defaults = config/controller.toml [controller.solver] (measured there).
        settings = dict(
            verbose=False, warm_starting=True, polishing=False, eps_abs=3e-6, eps_rel=3e-6,
            max_iter=4000, check_termination=2, adaptive_rho=True, adaptive_rho_interval=50,
        )
        settings.update(osqp_settings or {})
        self._settings = settings
        p0 = p_pattern.copy()
        p0.data = np.concatenate([np.where(self._p_rows == self._p_cols, 1.0, 0.0), self._p_slack])
        self._solver = osqp.OSQP()
        lo0 = np.full(self.m, -_INF)
        hi0 = np.full(self.m, _INF)
        self._solver.setup(p0, np.zeros(nz), a_pattern, lo0, hi0, **settings)
        self._raw = getattr(self._solver, "_solver", None)

    def _layout_step_data(self, reference_map: np.ndarray | None) -> _StepLayout:
        """The per-step data vector w = (x, u(k-1), c, r, poly_lo, poly_hi) with a view of each
        part, and the output vector (q, l, u) with its views; returns the offsets in w."""
        nx, nu, ny, hp, nz = self.nx, self.nu, self.ny, self.hp, self.nz
        if reference_map is None:
            self._ref_map = None
            nr = hp * ny
        else:
            self._ref_map = np.asarray(reference_map, float).copy()
            if self._ref_map.shape[0] != hp * ny:
                raise ValueError(f"reference_map needs {hp * ny} rows, got {self._ref_map.shape[0]}")
            nr = self._ref_map.shape[1]
        self.nr = nr
        nf = self.nf
        ox, ou, oc = 0, nx, nx + nu
        orr = oc + nx
        olo = orr + nr
        ohi = olo + nf
        nw = ohi + nf
        self._w = np.zeros(nw)
        self.w_x = self._w[ox:ou]
        self.w_u = self._w[ou:oc]
        self.w_c = self._w[oc:orr]
        self.w_r = self._w[orr:olo]
        self.w_lo = self._w[olo:ohi]
        self.w_hi = self._w[ohi:nw]
        self._w_model = slice(ox, orr)  # (x, u(k-1), c): the columns of [Psi Upsilon Xi]
        self._w_ref = slice(orr, olo)
        n_out = nz + 2 * self.m
        self._out = np.empty(n_out)
        self._q_view = self._out[:nz]
        self._l_view = self._out[nz:nz + self.m]
        self._u_view = self._out[nz + self.m:]
        return _StepLayout(u=ou, c=oc, lo=olo, hi=ohi, n=nw)

    def _build_step_map(self, layout: _StepLayout, slack_weight_linear: float) -> None:
        """The affine map (q, l, u) = k0 + K w of the parts that do not depend on the model:
        the Delta-u and input boxes, the polytope and the slack rows (the model's columns are
        filled by each model update)."""
        nu, hu, ns, ndu, nz, nf = self.nu, self.hu, self.ns, self.ndu, self.nz, self.nf
        ou, oc, olo, ohi, nw = layout
        n_out = nz + 2 * self.m
        k0 = np.zeros(n_out)
        K = np.zeros((n_out, nw))
        lo_off, hi_off = nz, nz + self.m
        if ns:
            k0[ndu:nz] = slack_weight_linear
        k0[lo_off:hi_off] = -_INF
        k0[hi_off:] = _INF
        tile_u = np.tile(np.arange(nu), hu)
        if self._has_du_rows:
            rd = np.arange(self._row_du.start, self._row_du.stop)
            k0[lo_off + rd] = np.maximum(self.du_min[tile_u], -_INF)
            k0[hi_off + rd] = np.minimum(self.du_max[tile_u], _INF)
        # input box: u_min - u(k-1) <= u(k-1 -> k+j) - u(k-1) <= u_max - u(k-1)
        ru = np.arange(self._row_u.start, self._row_u.stop)
        k0[lo_off + ru] = self.u_min[tile_u]
        k0[hi_off + ru] = self.u_max[tile_u]
        K[lo_off + ru, ou + tile_u] = -1.0
        K[hi_off + ru, ou + tile_u] = -1.0
        if nf:
            # polytope rows: s_k (F u(k+j))_k in s_k ([lo, hi]_k - (F u(k-1))_k)
            tile_f = np.tile(np.arange(nf), hu)
            rp = np.arange(self._row_poly.start, self._row_poly.stop)
            fs = (self.poly * self._poly_scale[:, None])[tile_f]  # (hu*nf, nu)
            k0[lo_off + rp] = 0.0
            k0[hi_off + rp] = 0.0
            K[lo_off + rp, ou:oc] = -fs
            K[hi_off + rp, ou:oc] = -fs
            K[lo_off + rp, olo + tile_f] = self._poly_scale[tile_f]
            K[hi_off + rp, ohi + tile_f] = self._poly_scale[tile_f]
        if ns:
            rs = np.arange(self._row_slack.start, self._row_slack.stop)
            k0[lo_off + rs] = 0.0
            self._rows_soft_hi = hi_off + np.arange(self._row_soft_hi.start, self._row_soft_hi.stop)
            self._rows_soft_lo = lo_off + np.arange(self._row_soft_lo.start, self._row_soft_lo.stop)
            k0[self._rows_soft_hi] = self._soft_ymax
            k0[self._rows_soft_lo] = self._soft_ymin
        self._k0 = k0
        self._K = K

    def _prepare_kernel_arrays(self) -> None:
        """The index arrays the compiled kernels take (int64), the kernels compiled, and the P
        and A value buffers that model updates fill."""
        ns, ndu = self.ns, self.ndu
        self._soft_rows_flat = self._soft_rows.ravel().astype(np.int64)
        self._k_soft_hi = self._rows_soft_hi.astype(np.int64) if ns else np.zeros(0, dtype=np.int64)
        self._k_soft_lo = self._rows_soft_lo.astype(np.int64) if ns else np.zeros(0, dtype=np.int64)
        self._a_theta_pos = self._a_theta_pos.astype(np.int64)
        self._a_theta_src = self._a_theta_src.astype(np.int64)
        _k.warm_up()
        self._p_flat = (self._p_rows * ndu + self._p_cols).astype(np.int64)  # P data = (2 sigma H).flat[_p_flat]
        self._px = np.empty(self._p_rows.size + ns)
        self._px[self._p_rows.size:] = self._p_slack
        self._ax = self._a_const.copy()

    # ------------------------------------------------------------------------------------------
    def set_model(self, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
        """Condense (A, B, C) and push new P and A values into OSQP (only when the model changed)."""
        psi, ups, theta, xi = prediction_matrices(A, B, C, self.hp, self.hu)
        self.set_condensed(psi, ups, theta, xi)

    def set_condensed(self, psi: np.ndarray, ups: np.ndarray, theta: np.ndarray, xi: np.ndarray) -> None:
        """Use precomputed prediction matrices (fast paths of the specific controllers)."""
        self._psi, self._ups, self._theta, self._xi = psi, ups, theta, xi
        nx, nu = self.nx, self.nu
        qt = theta * self.q_diag[:, None]
        qtt = qt.T
        H = qtt @ theta  # R is added by the kernel
        phi = np.empty((psi.shape[0], 2 * nx + nu))
        phi[:, :nx] = psi
        phi[:, nx:nx + nu] = ups
        phi[:, nx + nu:] = xi
        G = qtt @ phi
        Rm = qtt if self._ref_map is None else qtt @ self._ref_map
        # Scale the whole objective so that the largest diagonal entry of 2 sigma H is 1: the
        # minimiser is unchanged, OSQP's absolute tolerances become meaningful. Step map:
        # q = 2 sigma Qt' (Psi x + Upsilon u(k-1) + Xi c - S r); soft rows of (l, u):
        # y_lim - (Psi x + Upsilon u(k-1) + Xi c) at the constrained rows.
        px = self._px
        ax = self._ax if self.ns else None
        self._sigma = _k.qp_model(
            H, G, np.ascontiguousarray(Rm), phi, theta, self.r_diag, self._p_flat,
            self._soft_rows_flat, self._k_soft_hi, self._k_soft_lo, self._a_theta_pos,
            self._a_theta_src, self._w_model.start, self._w_ref.start, True, self._K, px, self._ax)
        self._H = H
        self._qt = qt
        if self._raw is not None:
            self._raw.update_data_mat(P_x=px, P_i=None, A_x=ax, A_i=None)
        elif ax is not None:  # pragma: no cover - public API path
            self._solver.update(Px=px, Ax=ax)
        else:  # pragma: no cover
            self._solver.update(Px=px)
        self._have_model = True

    @property
    def hessian(self) -> np.ndarray:
        """H of Eq. 16 for the current model."""
        return self._H

    def solve(
        self,
        x: np.ndarray,
        u_prev: np.ndarray,
        reference: np.ndarray,
        c: np.ndarray | None = None,
        poly_lo: np.ndarray | None = None,
        poly_hi: np.ndarray | None = None,
        safe_u: np.ndarray | None = None,
    ) -> MpcResult:
        """One MPC step with the model of the last :meth:`set_model`.

        Args:
            x: current state (nx,).
            u_prev: u(k-1) (nu,), assumed within the input box.
            reference: r(k+1..k+hp), shape (hp, ny) (or r (nr,) with a ``reference_map``).
            c: affine term of the model (nx,), or None.
            poly_lo, poly_hi: bounds of F u (nf,) for this step (required when F was given).
            safe_u: an input known to satisfy every hard limit, used by the fallback when the
                shifted plan violates the polytope (default: u_prev clipped to the box).
        """
        self.w_x[:] = x
        self.w_u[:] = u_prev
        if c is None:
            self.w_c.fill(0.0)
        else:
            self.w_c[:] = c
        self.w_r[:] = np.asarray(reference, float).reshape(-1)
        if self.nf:
            self.w_lo[:] = poly_lo
            self.w_hi[:] = poly_hi
        return self.solve_prepared(safe_u)

    def solve_prepared(self, safe_u: np.ndarray | None = None) -> MpcResult:
        """:meth:`solve` on the step data already written into ``w_x, w_u, w_c, w_r, w_lo, w_hi``."""
        if not self._have_model:
            raise RuntimeError("set_model() must be called before solve()")
        w = self._w
        hu, nu, ndu = self.hu, self.nu, self.ndu
        ok = False
        if not _k.step_data(self._K, self._k0, w, self._out):
            # non-finite data never reaches OSQP (it would poison the warm start)
            status, iters = _NONFINITE, 0
        else:
            raw = self._raw
            if raw is not None:
                raw.update_data_vec(q=self._q_view, l=self._l_view, u=self._u_view)
                raw.solve()
                info = raw.info
                status = info.status_val
                iters = info.iter
                z = raw.solution.x  # a fresh array on every access
            else:  # pragma: no cover - public API path
                self._solver.update(q=self._q_view, l=self._l_view, u=self._u_view)
                res = self._solver.solve(raise_error=False)
                status = int(res.info.status_val)
                iters = int(res.info.iter)
                z = np.array(res.x)
            if self.inject_failure:
                status = int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED)
            if status == _SOLVED:
                # OSQP meets the constraints to its tolerance: make the rate and input boxes
                # exact (rate box on the increments, then the input box; exact for the applied
                # input), then reject answers clearly outside the polytope.
                plan = np.empty((hu, nu))
                ok = _k.finish_plan(z, self.w_u, self.du_min, self.du_max, self.u_min, self.u_max,
                                    self._poly_t_c, self.w_lo, self.w_hi, _POLY_TOL, plan)
        if ok:
            self._last_plan = plan
            return MpcResult(u=plan[0].copy(), du=z[:ndu].reshape(hu, nu), plan=plan,
                             status=status, fallback=False, slack=z[ndu:], iterations=iters)
        u_prev = self.w_u.copy()
        poly_lo = self.w_lo.copy() if self.nf else None
        poly_hi = self.w_hi.copy() if self.nf else None
        uf = self.fallback(u_prev, poly_lo, poly_hi, safe_u)
        plan = np.tile(uf, (hu, 1))
        self._last_plan = plan
        return MpcResult(u=uf, du=np.zeros((hu, nu)), plan=plan, status=status, fallback=True,
                         iterations=iters)

    def predict(self, plan: np.ndarray) -> np.ndarray:
        """The predicted outputs Y(k+1..k+hp), shape (hp, ny), of the last step's data (``w_x``,
        ``w_u``, ``w_c``: valid until the next step) under the planned inputs ``plan`` (hu, nu)
        (e.g. :attr:`MpcResult.plan`; held after the control horizon), by Eq. 11:
        Y = Psi x + Upsilon u(k-1) + Theta dU + Xi c. Read-only (for telemetry); not used by the
        step itself."""
        if not self._have_model:
            raise RuntimeError("set_model() must be called before predict()")
        du = np.diff(np.vstack([self.w_u, np.asarray(plan, float).reshape(self.hu, self.nu)]), axis=0)
        y = self._psi @ self.w_x + self._ups @ self.w_u + self._theta @ du.reshape(-1) + self._xi @ self.w_c
        return y.reshape(self.hp, -1)

    def clamp(self, u: np.ndarray, u_prev: np.ndarray, poly_lo=None, poly_hi=None,
              safe_u: np.ndarray | None = None) -> np.ndarray:
        """Project ``u`` into the rate box around u_prev, the input box and the polytope.

        The polytope (hard physical limits) wins over the rate box: if the clipped point
        violates it, move along the segment to ``safe_u`` to the first feasible point.
        """
        u = np.minimum(np.maximum(u, u_prev + self.du_min), u_prev + self.du_max)
        u = np.minimum(np.maximum(u, self.u_min), self.u_max)
        if self.nf and poly_lo is not None:
            if safe_u is None:
                safe_u = np.minimum(np.maximum(u_prev, self.u_min), self.u_max)
            fu = self.poly @ u
            if np.any(fu < poly_lo) or np.any(fu > poly_hi):
                fs = self.poly @ safe_u
                d = fu - fs
                alpha = 1.0
                for k in range(self.nf):
                    if fu[k] > poly_hi[k] and d[k] > 0:
                        alpha = min(alpha, max(0.0, (poly_hi[k] - fs[k]) / d[k]))
                    elif fu[k] < poly_lo[k] and d[k] < 0:
                        alpha = min(alpha, max(0.0, (poly_lo[k] - fs[k]) / d[k]))
                u = safe_u + alpha * (u - safe_u)
        return u

    def fallback(self, u_prev: np.ndarray, poly_lo=None, poly_hi=None,
                 safe_u: np.ndarray | None = None) -> np.ndarray:
        """The previous plan shifted by one step (else hold u(k-1)), clamped to every limit."""
        cand = u_prev.copy()
        if self._last_plan is not None and self.hu > 1:
            cand = self._last_plan[1].copy()
            if not np.all(np.isfinite(cand)):
                cand = u_prev.copy()
        if not np.all(np.isfinite(cand)):
            cand = np.zeros(self.nu)
        u_prev_f = np.where(np.isfinite(u_prev), u_prev, 0.0)
        out = self.clamp(cand, u_prev_f, poly_lo, poly_hi, safe_u)
        if not np.all(np.isfinite(out)):
            out = np.minimum(np.maximum(np.zeros(self.nu), self.u_min), self.u_max)
        return out

    def reset(self) -> None:
        self._last_plan = None
