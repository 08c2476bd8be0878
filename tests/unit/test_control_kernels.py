"""The control kernels (``autopilot.control.kernels``) against their plain-Python / numpy paths.

In CI numba is installed, so the compiled kernels fly every test; without numba (or with
``AUTOPILOT_NO_NUMBA=1``) the same functions run as plain Python and the two model rebuilds
(``zoh_top``, ``condense``) take their numpy branches in the callers. These tests run those
fallbacks: each kernel against its own Python function (``py_func``) on random data, the two
numpy branches against the kernels, and a short closed-loop flight of both MPCs in a fresh
interpreter with ``AUTOPILOT_NO_NUMBA=1`` against the compiled one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autopilot.configuration import load_config
from autopilot.control import kernels as K
from autopilot.control import prediction
from autopilot.control.position_mpc import PositionMpc

pytestmark = pytest.mark.skipif(not K.AVAILABLE, reason="numba not available: nothing compiled to compare")
REPO = Path(__file__).resolve().parents[2]


def _both(name: str, *args):
    """Run kernel ``name`` compiled and as plain Python on copies of ``args``; both results and
    both argument lists (the kernels write their outputs in place)."""
    fn = getattr(K, name)
    a1 = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    a2 = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    return fn(*a1), fn.py_func(*a2), a1, a2


def _assert_same(a1: list, a2: list, rtol: float = 1e-12, atol: float = 1e-12) -> None:
    for x, y in zip(a1, a2):
        if isinstance(x, np.ndarray):
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol)


@pytest.mark.parametrize("seed", range(10))
def test_zoh_and_condense_kernels_equal_their_numpy_paths(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nx, nu, ny, hp, hu = 8, 3, 6, 12, 3
    m = np.zeros((nx + nu + 4, nx + nu + 4))
    m[:nx, :] = 0.5 * rng.standard_normal((nx, nx + nu + 4))
    r1, r2, a1, a2 = _both("zoh_top", m, nx, 0.02, 6, 1, np.empty((nx, m.shape[0])))
    _assert_same(a1, a2)
    # the numpy branch of PositionMpc.discrete_lag_model: the same series, squared once
    md = m * 0.01
    e = np.eye(m.shape[0]) + md
    term = md
    for k in range(2, 7):
        term = term @ md / k
        e = e + term
    np.testing.assert_allclose(r1, (e @ e)[:nx], rtol=1e-10, atol=1e-12)
    A = np.eye(nx) + 0.02 * rng.standard_normal((nx, nx))
    B = rng.standard_normal((nx, nu))
    C = rng.standard_normal((ny, nx))
    outs = [np.empty((hp * ny, nx)), np.empty((hp * ny, nu)), np.empty((hp * ny, hu * nu)), np.empty((hp * ny, nx))]
    _, _, c1, c2 = _both("condense", A, B, C, hp, hu, *outs)
    _assert_same(c1, c2, rtol=1e-10, atol=1e-10)
    # prediction_matrices' numpy branch (taken without numba) against the kernel
    compiled = prediction.prediction_matrices(A, B, C, hp, hu)
    try:
        K.AVAILABLE = False
        numpy_path = prediction.prediction_matrices(A, B, C, hp, hu)
    finally:
        K.AVAILABLE = True
    for x, y in zip(compiled, numpy_path):
        np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("seed", range(10))
def test_step_kernels_equal_their_python_functions(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    # step_data: (q, l, u) = k0 + K w with the finiteness check
    Km, k0, w = rng.standard_normal((20, 9)), rng.standard_normal(20), rng.standard_normal(9)
    r1, r2, a1, a2 = _both("step_data", Km, k0, w, np.empty(20))
    assert r1 == r2 and r1
    _assert_same(a1, a2)
    w[3] = np.nan
    assert not K.step_data(Km, k0, w, np.empty(20)) and not K.step_data.py_func(Km, k0, w, np.empty(20))
    # position_step_data: state, u(k-1), affine term and the relinearization test
    pos, vel, att = rng.standard_normal(3), rng.standard_normal(3), 0.1 * rng.standard_normal(2)
    u_prev = np.array([6.0 + rng.random(), 0.05 * rng.standard_normal(), 0.05 * rng.standard_normal()])
    lin = np.array([1.0, 0.0, 0.0, 0.3]) + 0.01 * rng.standard_normal(4)
    c0, gd, d = rng.standard_normal(8), rng.standard_normal((8, 3)), rng.standard_normal(3)
    for use_att in (True, False):
        for use_d in (True, False):
            r1, r2, a1, a2 = _both("position_step_data", pos, vel, att, use_att, 0.3, u_prev, 6.377, lin, 0.02,
                                   c0, gd, d, use_d, np.empty(4), np.empty(8), np.empty(3), np.empty(8))
            assert r1 == r2
            _assert_same(a1, a2)


def test_attitude_and_finish_kernels_equal_their_python_functions_in_flight() -> None:
    """The two kernels with the longest argument lists, on the arguments real MPC steps give
    them: each call of a short flight is replayed through the Python function."""
    from autopilot.flight_core import FlightCore
    from autopilot.control.truth_estimator import TruthEstimator
    from autopilot.navigation.reference import HelixReference
    from sitl.plant import Plant

    calls: dict[str, list] = {"attitude_step_data": [], "finish_plan": []}
    originals = {name: getattr(K, name) for name in calls}

    def recorder(name):
        fn = originals[name]

        def rec(*args):
            snap = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
            out = fn(*args)
            calls[name].append((snap, [a.copy() if isinstance(a, np.ndarray) else a for a in args], out))
            return out
        return rec

    cfg = load_config("paper-disturbed")
    try:
        for name in calls:
            setattr(K, name, recorder(name))
        plant = Plant(cfg, seed=0)
        core = FlightCore(cfg, TruthEstimator(cfg), HelixReference())
        frame = plant.initial_frame()
        for _ in range(250):
            frame = plant.advance(core.step(frame, plant.truth()).omega_rad_s)
    finally:
        for name, fn in originals.items():
            setattr(K, name, fn)
    for name, recorded in calls.items():
        assert recorded, f"{name} never ran"
        for before, after, out in recorded[::5]:
            args = [a.copy() if isinstance(a, np.ndarray) else a for a in before]
            assert getattr(K, name).py_func(*args) == out
            _assert_same(args, after, rtol=1e-9, atol=1e-9)


def _fly_json(no_numba: bool) -> dict:
    code = (
        "import json, numpy as np\n"
        "from autopilot.configuration import load_config\n"
        "from autopilot.control import kernels\n"
        "from autopilot.control.truth_estimator import TruthEstimator\n"
        "from autopilot.flight_core import FlightCore\n"
        "from autopilot.navigation.reference import HelixReference\n"
        "from sitl.plant import Plant\n"
        "cfg = load_config('paper-disturbed')\n"
        "plant = Plant(cfg, seed=3)\n"
        "core = FlightCore(cfg, TruthEstimator(cfg), HelixReference())\n"
        "frame = plant.initial_frame()\n"
        "for _ in range(500):\n"
        "    frame = plant.advance(core.step(frame, plant.truth()).omega_rad_s)\n"
        "t = plant.truth()\n"
        "print(json.dumps({'compiled': kernels.AVAILABLE, 'pos': t.pos_m.tolist(), 'u': core.u.tolist(),\n"
        "                  'relin_outer': core.outer.relinearizations}))\n"
    )
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    env.pop("AUTOPILOT_NO_NUMBA", None)
    if no_numba:
        env["AUTOPILOT_NO_NUMBA"] = "1"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_closed_loop_without_numba_flies_as_the_compiled_one() -> None:
    """2 s of paper-disturbed on truth (both MPCs, 500 inner and 100 outer steps) in a fresh
    interpreter with ``AUTOPILOT_NO_NUMBA=1`` and without: the same flight to rounding (the
    plant keeps its own compiled kernels in both)."""
    plain, compiled = _fly_json(True), _fly_json(False)
    assert plain["compiled"] is False and compiled["compiled"] is True
    np.testing.assert_allclose(plain["pos"], compiled["pos"], atol=1e-6)
    np.testing.assert_allclose(plain["u"], compiled["u"], atol=1e-4)
    assert plain["relin_outer"] == compiled["relin_outer"]


def test_position_mpc_model_rebuild_numpy_branch_equals_the_kernel() -> None:
    cfg = load_config("paper-nominal")
    mpc = PositionMpc(cfg.vehicle, cfg.controller)
    compiled = mpc.discrete_lag_model(7.0, 0.1, -0.05, 0.4)
    try:
        K.AVAILABLE = False
        numpy_path = mpc.discrete_lag_model(7.0, 0.1, -0.05, 0.4)
    finally:
        K.AVAILABLE = True
    for x, y in zip(compiled, numpy_path):
        np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-12)
