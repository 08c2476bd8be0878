"""The one switch and compile recipe of the project's compiled kernels (numba).

``sitl.kernels`` (plant frame), ``autopilot.control.kernels`` (MPC step data),
``autopilot.estimation.kernels`` (EKF predict/update), ``autopilot.navigation.kernels``
(trajectory legs) and ``autopilot.frames_kernels`` (the rotation math they share, compiled from
``autopilot.frames``) each ask :func:`numba_enabled` whether to
compile, with their own environment variable to fall back to plain Python, and decorate their
kernels with :func:`jit`: ``cache=True`` (compiled once per machine, loaded from ``__pycache__``
afterwards), no fastmath (results equal to the Python reference), ``nogil``; and each has a
``warm_up()`` made by :func:`warm_up_once`, called at construction so nothing compiles mid-flight.
"""

from __future__ import annotations

import functools
import os
import time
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


def warm_up_once(enabled: bool) -> Callable[[Callable[[], None]], Callable[[], float]]:
    """Decorator of a kernel module's warm-up body (calls of every kernel with the argument types
    flight uses): the decorated ``warm_up()`` runs the body once when ``enabled`` (compiling on a
    machine's first run, loading the cache afterwards) and returns the seconds it took; later
    calls, and every call with the kernels disabled, return 0.0 at once."""

    def decorate(body: Callable[[], None]) -> Callable[[], float]:
        done = False

        @functools.wraps(body)
        def warm_up() -> float:
            nonlocal done
            if not enabled or done:
                return 0.0
            t0 = time.perf_counter()  # compile/load time, reported by the callers' logs
            body()
            done = True
            return time.perf_counter() - t0

        return warm_up

    return decorate
