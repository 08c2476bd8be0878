"""The one switch and compile recipe of the project's compiled kernels (numba).

``sitl.kernels`` (plant frame), ``autopilot.control.kernels`` (MPC step data),
``autopilot.estimation.kernels`` (EKF predict/update), ``autopilot.navigation.kernels``
(trajectory legs) and ``autopilot.frames_kernels`` (the rotation math they share, compiled from
``autopilot.frames``) each ask :func:`numba_enabled` whether to
compile, with their own environment variable to fall back to plain Python, and decorate their
kernels with :func:`jit`: ``cache=True`` (compiled once per machine, loaded from ``__pycache__``
afterwards), no fastmath (results equal to the Python reference), ``nogil``.
"""

from __future__ import annotations

import os
from typing import Callable, TypeVar

F = TypeVar("F", bound=Callable)

_OFF = ("1", "true", "yes")


def numba_enabled(disable_env_var: str) -> bool:
    """True unless ``disable_env_var`` is set to 1/true/yes or numba cannot be imported."""
    if os.environ.get(disable_env_var, "").lower() in _OFF:
        return False
    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency
        return False
    return True


def jit(enabled: bool) -> Callable[[F], F]:
    """The kernel decorator: numba's ``njit(cache=True, fastmath=False, nogil=True)`` when
    ``enabled``, else the function unchanged (the plain-Python fallback)."""
    if not enabled:
        return lambda fn: fn
    import numba

    return numba.njit(cache=True, fastmath=False, nogil=True)
