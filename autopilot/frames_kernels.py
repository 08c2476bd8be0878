"""Compiled (numba) scalar variants of :mod:`autopilot.frames`, for the other kernels to call.

No formula is written here: each function below is ``autopilot.frames``' own scalar variant
(``*_s``), compiled with the project's recipe (:func:`autopilot.jit.jit`: ``cache=True``, no
``fastmath``). The plant's frame kernel (:mod:`sitl.kernels`) and the EKF's kernels
(:mod:`autopilot.estimation.kernels`) call these instead of writing R(q), the quaternion
exponential etc. a second time; numba links the callee into the caller's machine code, where
LLVM inlines it, so a call costs nothing. The Python code (the plant's models, the EKF's
reference path) calls the uncompiled originals, so both evaluate the same expressions in the
same order (``tests/unit/test_frames.py`` checks compiled == Python bit for bit).

The scalar variants call each other (e.g. :func:`~autopilot.frames.quat_times_exp_s` calls
``quat_exp_s``, ``quat_multiply_s``, ``quat_normalize_s``); every one of them is registered with
``numba.extending.register_jitable`` so that such a call inside compiled code is compiled too,
while the Python function itself stays plain Python.

Compiled whenever a kernel that calls them is: the plant's (``SITL_NO_NUMBA``) or the
autopilot's (``AUTOPILOT_NO_NUMBA``); with both disabled (or without numba) the names below are
the plain Python functions. :func:`warm_up` compiles / loads them at start-up (``scripts/setup.sh``
fills the cache); the calling kernels compile their own copies at their own warm-up, never
mid-flight. Numba's cache of a *calling* kernel does not notice an edit of ``frames.py``: after
changing a scalar variant, the kernel-vs-Python equivalence tests fail until the stale
``__pycache__/*.nbi`` / ``*.nbc`` of ``sitl/`` and ``autopilot/estimation/`` are deleted.
"""

from __future__ import annotations

from autopilot import frames as _fr
from autopilot.jit import jit, numba_enabled, warm_up_once

AVAILABLE = numba_enabled("SITL_NO_NUMBA") or numba_enabled("AUTOPILOT_NO_NUMBA")

#: the scalar variants of autopilot.frames (compiled below, in the same order); ``wrap_pi`` is
#: not among them (numba has no ``math.fmod``; the control kernel uses ``np.fmod``)
SCALAR_VARIANTS = (
    _fr.quat_to_rotation_s, _fr.quat_body_z_s, _fr.rotate_s, _fr.rotate_inverse_s,
    _fr.quat_to_yaw_s, _fr.quat_to_euler_s, _fr.euler_to_quat_s, _fr.euler_to_rotation_s,
    _fr.body_rates_to_euler_rates_s, _fr.euler_rates_to_body_rates_s, _fr.quat_multiply_s,
    _fr.quat_derivative_s, _fr.quat_normalize_s, _fr.quat_exp_s, _fr.quat_times_exp_s,
    _fr.so3_coefficients_s,
)

if AVAILABLE:
    from numba.extending import register_jitable

    for _fn in SCALAR_VARIANTS:
        register_jitable(_fn)

_jit = jit(AVAILABLE)

quat_to_rotation_s = _jit(_fr.quat_to_rotation_s)
quat_body_z_s = _jit(_fr.quat_body_z_s)
rotate_s = _jit(_fr.rotate_s)
rotate_inverse_s = _jit(_fr.rotate_inverse_s)
quat_to_yaw_s = _jit(_fr.quat_to_yaw_s)
quat_to_euler_s = _jit(_fr.quat_to_euler_s)
euler_to_quat_s = _jit(_fr.euler_to_quat_s)
euler_to_rotation_s = _jit(_fr.euler_to_rotation_s)
body_rates_to_euler_rates_s = _jit(_fr.body_rates_to_euler_rates_s)
euler_rates_to_body_rates_s = _jit(_fr.euler_rates_to_body_rates_s)
quat_multiply_s = _jit(_fr.quat_multiply_s)
quat_derivative_s = _jit(_fr.quat_derivative_s)
quat_normalize_s = _jit(_fr.quat_normalize_s)
quat_exp_s = _jit(_fr.quat_exp_s)
quat_times_exp_s = _jit(_fr.quat_times_exp_s)
so3_coefficients_s = _jit(_fr.so3_coefficients_s)

COMPILED = (
    quat_to_rotation_s, quat_body_z_s, rotate_s, rotate_inverse_s, quat_to_yaw_s,
    quat_to_euler_s, euler_to_quat_s, euler_to_rotation_s, body_rates_to_euler_rates_s,
    euler_rates_to_body_rates_s, quat_multiply_s, quat_derivative_s, quat_normalize_s, quat_exp_s,
    quat_times_exp_s, so3_coefficients_s,
)

@warm_up_once(AVAILABLE)
def warm_up() -> None:
    """Compile (first run on this machine) or load the cached functions now, for float64
    arguments; returns the seconds taken."""
    r = quat_to_rotation_s(1.0, 0.0, 0.0, 0.0)
    quat_body_z_s(1.0, 0.0, 0.0, 0.0)
    rotate_s(r, 0.0, 0.0, 1.0)
    rotate_inverse_s(r, 0.0, 0.0, 1.0)
    quat_to_yaw_s(1.0, 0.0, 0.0, 0.0)
    quat_to_euler_s(1.0, 0.0, 0.0, 0.0)
    euler_to_quat_s(0.0, 0.0, 0.0)
    euler_to_rotation_s(0.0, 0.0, 0.0)
    body_rates_to_euler_rates_s(0.0, 0.0, 0.0, 0.0, 0.0)
    euler_rates_to_body_rates_s(0.0, 0.0, 0.0, 0.0, 0.0)
    quat_multiply_s(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    quat_derivative_s(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    quat_normalize_s(1.0, 0.0, 0.0, 0.0)
    quat_exp_s(0.0, 0.0, 0.0)
    quat_times_exp_s(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    so3_coefficients_s(0.0)
