"""Compiled kernels (numba) are compiled or loaded when the components are built, never in
flight: after construction, flying must not add a signature to any dispatcher (a new signature
is a JIT compile of ~1 s inside a control step; a strided array where the warm-up used a
contiguous one was such a case)."""

from __future__ import annotations

import importlib

import pytest

from autopilot.configuration import load_config
from autopilot.flight_core import FlightCore
from autopilot.navigation.reference import HelixReference
from sitl.plant import Plant

KERNEL_MODULES = ("autopilot.control.kernels", "autopilot.estimation.kernels", "autopilot.frames_kernels",
                  "autopilot.navigation.kernels", "sitl.kernels")


def _signatures() -> dict[str, int]:
    out = {}
    for name in KERNEL_MODULES:
        try:
            mod = importlib.import_module(name)
        except ImportError:
            continue
        for attr in dir(mod):
            fn = getattr(mod, attr)
            if hasattr(fn, "signatures") and hasattr(fn, "py_func"):
                out[f"{name}.{attr}"] = len(fn.signatures)
    return out


@pytest.mark.parametrize("scenario,estimator", [("paper-disturbed", "ekf"), ("paper-uncertain", "truth")])
def test_flying_compiles_nothing(scenario, estimator) -> None:
    from autopilot.control.truth_estimator import TruthEstimator
    from autopilot.estimation import make_estimator

    cfg = load_config(scenario)
    plant = Plant(cfg, 0)
    est = TruthEstimator(cfg) if estimator == "truth" else make_estimator(cfg)
    core = FlightCore(cfg, est, HelixReference())
    before = _signatures()
    frame, truth = plant.initial_frame(), plant.truth()
    for _ in range(1500):  # 6 s: outer relinearizations, gusts, both MPCs' paths
        cmd = core.step(frame, truth if estimator == "truth" else None)
        frame = plant.advance(cmd.omega_rad_s)
        truth = plant.truth()
    after = _signatures()
    grown = {k: (before.get(k, 0), v) for k, v in after.items() if v != before.get(k, 0)}
    assert not grown, f"compiled in flight: {grown}"
