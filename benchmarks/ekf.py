"""EKF timing benchmark (not a timed test): ``python -m benchmarks.ekf``.

Flies the plant with the cascade MPC on the EKF (or, with ``--no-core``, replays the plant's
sensors of a hover) and prints p50/p99 of the EKF prediction (one IMU sample), of one gated
measurement update (position, heading or specific force, including the gate and the error
injection) and of the whole ``update(frame)`` call, in microseconds.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from autopilot.configuration import add_config_arguments, config_from_args
from autopilot.estimation.ekf import ErrorStateEkf


class _TimedEkf(ErrorStateEkf):
    def __init__(self, *a, **kw) -> None:
        self.t_predict: list[float] = []
        self.t_update: list[float] = []
        super().__init__(*a, **kw)

    def _predict(self, frame) -> None:
        t0 = time.perf_counter()
        super()._predict(frame)
        self.t_predict.append(time.perf_counter() - t0)

    def _gated_update(self, *a, **kw) -> bool:
        t0 = time.perf_counter()
        ok = super()._gated_update(*a, **kw)
        self.t_update.append(time.perf_counter() - t0)
        return ok


def _pct(v: list[float]) -> dict[str, float]:
    a = np.asarray(v) * 1e6
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)), "n": int(a.size)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ekf", description=__doc__.split("\n\n")[0])
    add_config_arguments(parser, scenario_default="paper-nominal")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-core", action="store_true", help="hold hover rotor speeds instead of flying the MPC")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    cfg = config_from_args(args)
    from sitl.plant import Plant

    plant = Plant(cfg, args.seed)
    ekf = _TimedEkf(cfg)
    core = None
    if not args.no_core:
        from autopilot.flight_core import FlightCore
        from autopilot.navigation.reference import HelixReference

        core = FlightCore(cfg, ekf, HelixReference())
    hover = np.full(4, cfg.vehicle.omega_hover_rad_s)
    u1 = cfg.vehicle.mass_kg * cfg.vehicle.gravity_m_s2
    frame = plant.initial_frame()
    t_whole: list[float] = []
    for _ in range(int(round(args.duration * 1e6 / plant.frame_period_us))):
        if core is not None:
            t0 = time.perf_counter()
            cmd = core.step(frame)
            frame = plant.advance(cmd.omega_rad_s)
        else:
            t0 = time.perf_counter()
            ekf.update(frame, u1)
            t_whole.append(time.perf_counter() - t0)
            frame = plant.advance(hover)
    out = {"scenario": cfg.scenario.name, "predict": _pct(ekf.t_predict), "update": _pct(ekf.t_update)}
    if t_whole:
        out["update_frame"] = _pct(t_whole)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:14s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
