"""In-process closed loop: the plant and the flight-controller core stepped together, no IPC.

    python -m sitl.evaluate --scenario paper-nominal [--estimator truth|ekf] [--duration S]
        [--seed N] [--log FILE.csv] [--json] [--config DIR] [--set section.key=VALUE]...

The reference is the paper's timed helix (Eq. 19). Figures: position error |p - r(t)| over
t in [5 s, duration]: RMS and max; solver fallbacks; constraint violations; per-step cost of each
MPC (build plus solve, p50/p99, microseconds); real-time factor (simulated / wall-clock time of
the whole loop, plant included) and the same over this thread's CPU time
(``cpu_real_time_factor``, robust on a shared machine). ``--log`` writes the plant's truth-log columns plus
``ref_x_m, ref_y_m, ref_z_m, u1_n, u2_nm, u3_nm, u4_nm``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from autopilot.configuration import Config, ConfigError, add_config_arguments, config_from_args  # noqa: E402
from autopilot.flight_core import FlightCore  # noqa: E402
from autopilot.navigation.reference import HelixReference, HoverReference, ReferenceSource  # noqa: E402

EXTRA_COLUMNS = ("ref_x_m", "ref_y_m", "ref_z_m", "u1_n", "u2_nm", "u3_nm", "u4_nm")
ERROR_WINDOW_START_S = 5.0
#: Reference sources whose position is a pure function of time (exact types; a subclass may keep
#: state): their error figures are computed after the flight in one vectorized evaluation.
_PURE_REFERENCES = frozenset({HelixReference, HoverReference})


@dataclass
class EvaluationResult:
    scenario: str
    seed: int
    estimator: str
    duration_s: float
    disturbance_compensation: bool
    rms_error_m: float
    max_error_m: float
    final_error_m: float
    constraint_violations: int
    input_violations: int
    attitude_violations: int
    solver_fallbacks: int
    inner_fallbacks: int
    outer_fallbacks: int
    mixer_saturations: int
    inner_step_us_p50: float
    inner_step_us_p99: float
    outer_step_us_p50: float
    outer_step_us_p99: float
    real_time_factor: float
    wall_time_s: float
    cpu_real_time_factor: float  # simulated / this thread's CPU time of the loop (shared machines)
    finite: bool
    timing_clock: str
    min_z_m: float = float("nan")       # lowest plant height (world ENU z) of the flight
    max_tilt_rad: float = float("nan")  # largest tilt of the body z axis from vertical
    thrust_gain_estimate: float = float("nan")  # the estimator's thrust gain at the end (NavState.thrust_gain)
    thrust_gain_true: float = float("nan")      # the plant's: (b / b_nominal) / (m / m_nominal)


    def as_dict(self) -> dict:
        return dict(self.__dict__)


def true_thrust_gain(config: Config, plant) -> float:
    """The plant's thrust gain against the controller's Table 1 model (``NavState.thrust_gain``):
    thrust per N commanded over the nominal, per unit of mass over the nominal."""
    nom, v = config.vehicle, plant.vehicle
    return (v.thrust_coeff_n_s2 / nom.thrust_coeff_n_s2) / (v.mass_kg / nom.mass_kg)


def make_estimator(kind: str, config: Config):
    if kind == "truth":
        from autopilot.control.truth_estimator import TruthEstimator

        return TruthEstimator(config)
    if kind == "ekf":
        try:
            from autopilot.estimation import make_estimator as make_ekf  # type: ignore[attr-defined]
        except ImportError as exc:
            raise SystemExit(f"--estimator ekf: the EKF is not available yet ({exc})") from None
        return make_ekf(config)
    raise SystemExit(f"unknown estimator {kind!r}; choose truth or ekf")


def run(config: Config, estimator: str = "truth", duration_s: float | None = None, seed: int = 0,
        log_path: str | None = None, reference: ReferenceSource | None = None,
        timing_clock: str = "wall") -> EvaluationResult:
    """Fly ``config`` in one process and return the figures.

    ``timing_clock`` selects what the per-step MPC figures measure: ``wall``
    (``time.perf_counter``, includes preemption by other processes) or ``cpu``
    (``time.thread_time``, this thread's CPU time only; robust on a shared machine).
    """
    from sitl.plant import Plant

    duration = float(duration_s if duration_s is not None else config.scenario.duration_s)
    plant = Plant(config, seed=seed)
    ref = reference or HelixReference()
    clock = time.thread_time if timing_clock == "cpu" else time.perf_counter
    core = FlightCore(config, make_estimator(estimator, config), ref, clock=clock)
    fly_on_truth = estimator == "truth"
    n_frames = int(round(duration * 1e6 / plant.frame_period_us))
    log = None
    if log_path:
        from sitl.truth_log import TruthLogWriter

        log = TruthLogWriter(log_path, extra_columns=EXTRA_COLUMNS)
    sq_sum = 0.0
    n_err = 0
    max_err = 0.0
    err = float("nan")
    finite = True
    # A reference that is a pure function of time (exact types) is evaluated once, vectorized,
    # after the flight (same figures, none of its per-frame cost inside the loop); any other
    # reference (it may change as the flight goes on) is read every frame.
    batch = type(ref) in _PURE_REFERENCES
    pos_log = np.empty((n_frames, 3)) if batch else None
    t_log = np.empty(n_frames, dtype=np.int64) if batch else None
    n_done = 0
    min_z = math.inf
    min_cos_tilt = 1.0  # cos(tilt) = cos(phi) cos(theta): the body z axis against world up
    frame = plant.initial_frame()
    truth = plant.truth()
    wall0 = time.perf_counter()
    cpu0 = time.thread_time()
    try:
        for _ in range(n_frames):
            cmd = core.step(frame, truth if fly_on_truth else None)
            if log is not None:
                log.write(truth, extra=[*core.reference_m, *core.u])
            frame = plant.advance(cmd.omega_rad_s)
            truth = plant.truth()
            e = truth.euler_rad
            c_tilt = math.cos(float(e[0])) * math.cos(float(e[1]))
            if c_tilt < min_cos_tilt:
                min_cos_tilt = c_tilt
            z = float(truth.pos_m[2])
            if z < min_z:
                min_z = z
            if batch:
                p = truth.pos_m
                if not math.isfinite(float(p[0]) + float(p[1]) + z):
                    finite = False
                    break
                pos_log[n_done] = p
                t_log[n_done] = truth.t_us
                n_done += 1
                continue
            t_s = truth.t_us * 1e-6
            r = ref.preview(t_s, 0.0, 1)[0]
            err = float(np.linalg.norm(truth.pos_m - r))
            if not math.isfinite(err):
                finite = False
                break
            if t_s >= ERROR_WINDOW_START_S - 1e-9:
                sq_sum += err * err
                n_err += 1
                max_err = max(max_err, err)
    finally:
        if log is not None:
            log.close()
    cpu = time.thread_time() - cpu0
    if batch:
        err, sq_sum, n_err, max_err = _batch_errors(ref, t_log[:n_done], pos_log[:n_done], finite)
    wall = time.perf_counter() - wall0
    return _result(config, estimator, duration, seed, plant, core, timing_clock, wall, cpu,
                   err, sq_sum, n_err, max_err, finite, min_z, min_cos_tilt)


def _batch_errors(ref: ReferenceSource, t_us: np.ndarray, pos_m: np.ndarray, finite: bool
                  ) -> tuple[float, float, int, float]:
    """Tracking errors of a flight against a pure reference, in one vectorized evaluation: the
    final error, the sum of squares, the count and the max over t >= ERROR_WINDOW_START_S."""
    n_done = int(t_us.size)
    if not finite:
        return float("nan"), 0.0, 0, 0.0
    if not n_done:
        return float("nan"), 0.0, 0, 0.0
    t_s = t_us * 1e-6
    steps = np.diff(t_us)
    if n_done == 1 or np.all(steps == steps[0]):
        r = ref.preview(float(t_s[0]), float(steps[0]) * 1e-6 if n_done > 1 else 0.0, n_done)
    else:  # pragma: no cover - the plant's frames are evenly spaced
        r = np.array([ref.preview(float(t), 0.0, 1)[0] for t in t_s])
    errs = np.linalg.norm(pos_m - r, axis=1)
    win = errs[t_s >= ERROR_WINDOW_START_S - 1e-9]
    if not win.size:
        return float(errs[-1]), 0.0, 0, 0.0
    return float(errs[-1]), float(np.dot(win, win)), int(win.size), float(win.max())


def _result(config: Config, estimator: str, duration: float, seed: int, plant, core: FlightCore,
            timing_clock: str, wall: float, cpu: float, err: float, sq_sum: float, n_err: int,
            max_err: float, finite: bool, min_z: float, min_cos_tilt: float) -> EvaluationResult:
    """The figures of a finished flight."""
    c = core.counters
    tstats = core.timing.summary()
    sim_s = plant.t_us * 1e-6
    return EvaluationResult(
        scenario=config.scenario.name, seed=seed, estimator=estimator, duration_s=duration,
        disturbance_compensation=config.controller.disturbance_compensation,
        rms_error_m=math.sqrt(sq_sum / n_err) if n_err else float("nan"),
        max_error_m=max_err if n_err else float("nan"), final_error_m=err,
        constraint_violations=c.constraint_violations, input_violations=c.input_violations,
        attitude_violations=c.attitude_violations, solver_fallbacks=c.solver_fallbacks,
        inner_fallbacks=c.inner_fallbacks, outer_fallbacks=c.outer_fallbacks,
        mixer_saturations=c.mixer_saturations,
        real_time_factor=sim_s / wall if wall > 0 else float("inf"), wall_time_s=wall,
        cpu_real_time_factor=sim_s / cpu if cpu > 0 else float("inf"),
        finite=finite, timing_clock=timing_clock,
        min_z_m=min_z if math.isfinite(min_z) else float("nan"),
        max_tilt_rad=math.acos(max(-1.0, min(1.0, min_cos_tilt))) if math.isfinite(min_cos_tilt) else float("nan"),
        thrust_gain_estimate=float(core.nav.thrust_gain) if core.nav is not None else float("nan"),
        thrust_gain_true=true_thrust_gain(config, plant),
        **tstats,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl.evaluate", description=__doc__.split("\n\n")[0])
    add_config_arguments(parser, scenario_default="paper-nominal")
    parser.add_argument("--estimator", choices=("truth", "ekf"), default=None,
                        help="state source (default: estimator.kind of the configuration, 'ekf' as shipped)")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--log", default=None, metavar="FILE.csv")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--timing-clock", choices=("wall", "cpu"), default="wall",
                        help="per-step MPC timing: wall clock (default) or this thread's CPU time")
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    estimator = args.estimator or config.estimator.kind
    res = run(config, estimator, args.duration, args.seed, args.log, timing_clock=args.timing_clock)
    if args.json:
        print(json.dumps(res.as_dict()))
    else:
        for k, v in res.as_dict().items():
            print(f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
