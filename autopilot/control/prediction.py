"""The prediction matrices of the condensed MPC (paper Eq. 10-11, derived here because Eq. 12 is
garbled in print), for the model x(k+1) = A x(k) + B u(k) + c, y(k) = C x(k)::

    Y = Psi x(k) + Upsilon u(k-1) + Theta dU(k) + Xi c

    Psi     row block i (i = 1..Hp)           = C A^i
    Upsilon row block i                       = sum_{m=0}^{i-1} C A^m B                 (= T_i)
    Theta   block (i, j) (j = 0..Hu-1)        = T_{i-j} for i > j, else 0
    Xi      row block i                       = sum_{m=0}^{i-1} C A^m

Compiled (``autopilot.control.kernels.condense``) when numba is available, else numpy. The QP
they condense into is :mod:`autopilot.control.mpc_core`'s. Pure math: no I/O, no clock.
"""

from __future__ import annotations

import numpy as np

from autopilot.control import kernels as _k


def _theta_gather(hp: int, hu: int) -> np.ndarray:
    """Index into [0; T_1; ..; T_hp] (blocks) giving Theta block (i, j) = T_{i-j} (0 if i <= j)."""
    i = np.arange(1, hp + 1)[:, None]
    j = np.arange(hu)[None, :]
    return np.where(i > j, i - j, 0)


_GATHER_CACHE: dict[tuple[int, int], np.ndarray] = {}


def theta_from_steps(t: np.ndarray, hp: int, hu: int) -> np.ndarray:
    """Theta (hp*ny, hu*nu) from the step-response blocks T_1..T_hp, t of shape (hp, ny, nu)."""
    key = (hp, hu)
    idx = _GATHER_CACHE.get(key)
    if idx is None:
        idx = _GATHER_CACHE[key] = _theta_gather(hp, hu)
    _, ny, nu = t.shape
    tp = np.concatenate([np.zeros((1, ny, nu)), t])
    blocks = tp[idx]  # (hp, hu, ny, nu)
    return blocks.transpose(0, 2, 1, 3).reshape(hp * ny, hu * nu)


def prediction_matrices(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, hp: int, hu: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Psi, Upsilon, Theta, Xi of Eq. 11 (plus Xi for the affine term), derived from Eq. 10.

    Shapes: Psi (hp*ny, nx), Upsilon (hp*ny, nu), Theta (hp*ny, hu*nu), Xi (hp*ny, nx).
    """
    ny, nx = C.shape
    nu = B.shape[1]
    if _k.AVAILABLE:
        psi = np.empty((hp * ny, nx))
        ups = np.empty((hp * ny, nu))
        theta = np.empty((hp * ny, hu * nu))
        xi = np.empty((hp * ny, nx))
        _k.condense(np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(B, dtype=float),
                    np.ascontiguousarray(C, dtype=float), hp, hu, psi, ups, theta, xi)
        return psi, ups, theta, xi
    cap = np.empty((hp + 1, ny, nx))  # C A^i, i = 0..hp
    cap[0] = C
    for i in range(1, hp + 1):
        np.matmul(cap[i - 1], A, out=cap[i])
    psi = cap[1:].reshape(hp * ny, nx)
    xi = np.cumsum(cap[:-1], axis=0).reshape(hp * ny, nx)  # sum_{m<i} C A^m, i = 1..hp
    t = xi @ B  # T_i stacked
    theta = theta_from_steps(t.reshape(hp, ny, nu), hp, hu)
    return psi, t, theta, xi
