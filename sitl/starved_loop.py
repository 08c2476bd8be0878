"""In-process model of a free-running plant and an autopilot that cannot always keep up.

The plant runs at real time (``sitl --free-running`` at 1x): a sensor frame every frame period,
whether or not the autopilot answered, holding the last rotor command that arrived. The
autopilot's loop costs simulated *wall* time per pass (a base cost per frame it handles, plus
stalls drawn from a seeded :class:`StallProfile`: what a ground-station flood or a busy machine
does to a Python process). Everything runs on one simulated clock, deterministically, so a test
can show what happens to the estimate and the commands when frames arrive late, pile up or are
skipped, without depending on this machine's speed.

Two loop policies:

- ``"newest"``: the autopilot's (``autopilot.loop_timing.plan_backlog``): older waiting frames
  go to the estimator only, the controllers run once on the newest frame;
- ``"fifo"``: every frame in arrival order from a bounded queue (what the autopilot did before;
  kept here to show that a stall profile is severe enough to matter).

    python -m sitl.starved_loop --policy newest --duration 20 --json
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from collections import deque  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402

import numpy as np  # noqa: E402

from autopilot.configuration import Config, ConfigError, add_config_arguments, config_from_args  # noqa: E402
from autopilot.flight_core import FlightCore  # noqa: E402
from autopilot.loop_timing import MAX_CATCHUP_FRAMES, OverrunLevel, OverrunMonitor, plan_backlog  # noqa: E402
from autopilot.navigation.reference import HoverReference  # noqa: E402


@dataclass(frozen=True)
class StallProfile:
    """Simulated cost of the autopilot's loop (seconds of wall time at 1x).

    Each pass costs ``control_s`` plus ``estimate_s`` per extra frame it estimates; between
    ``overload_start_s`` and ``overload_end_s`` every pass costs ``overload_factor`` times more;
    with probability ``stall_probability`` a pass is also stalled for a time uniform in
    ``stall_s`` (a thread holding the interpreter lock, a page fault, a busy core).
    """

    control_s: float = 0.0012
    estimate_s: float = 0.0003
    overload_start_s: float = 3.0
    overload_end_s: float = 13.0
    overload_factor: float = 4.0
    stall_probability: float = 0.03
    stall_s: tuple[float, float] = (0.005, 0.045)
    link_latency_s: float = 0.00025
    seed: int = 1


@dataclass
class StarvedResult:
    policy: str
    duration_s: float
    max_position_error_m: float       # truth vs the hover point, over the whole run
    final_position_error_m: float
    max_estimate_error_m: float       # estimate vs truth (position), over the whole run
    max_tilt_rad: float               # truth
    max_command_rad_s: float
    passes: int
    frames: int
    frames_skipped: int               # frames never controlled (overruns)
    frames_dropped: int               # frames never seen by the estimator
    max_answer_age_s: float           # frame time to command arrival at the plant
    overrun_reported: bool
    overrun_sustained: bool
    imu_gaps: int
    finite: bool

    def as_dict(self) -> dict:
        return asdict(self)


def run(config: Config, policy: str = "newest", duration_s: float = 20.0, seed: int = 0,
        stalls: StallProfile = StallProfile(), queue_size: int = 1024,
        max_catchup: int = MAX_CATCHUP_FRAMES) -> StarvedResult:
    """Hover at the scenario's start point for ``duration_s`` under ``stalls``."""
    from autopilot.estimation import make_estimator
    from sitl.plant import Plant

    if policy not in ("newest", "fifo"):
        raise ValueError(f"policy must be 'newest' or 'fifo', got {policy!r}")
    plant = Plant(config, seed=seed)
    ini = config.scenario.initial
    hover = np.asarray(ini.position_m, float)
    core = FlightCore(config, make_estimator(config), HoverReference(hover, float(ini.euler_rad[2])))
    fs = config.failsafe
    monitor = OverrunMonitor(window_s=1.0, max_fraction=fs.overrun_max_frac, sustain_s=fs.overrun_timeout_s)
    rng = np.random.default_rng(stalls.seed)
    period_s = plant.frame_period_us * 1e-6
    n_frames = int(round(duration_s / period_s))

    queue: deque = deque()               # (arrival_s, frame, truth)
    in_flight: deque = deque()           # (arrival_at_plant_s, omega, frame_t_s) in arrival order
    held = np.asarray(plant.command, float)
    busy_until = 0.0
    frame = plant.initial_frame()
    truth = plant.truth()
    queue.append((0.0, frame, truth))
    passes = skipped = dropped = 0
    max_pos_err = max_est_err = max_tilt = max_cmd = max_age = 0.0
    reported = sustained = False
    finite = True

    def autopilot_pass(now: float) -> float:
        """Serve what is waiting at ``now``; returns the time the pass ends."""
        nonlocal passes, skipped, dropped, max_est_err, max_cmd, reported, sustained
        if policy == "newest":
            waiting = list(queue)
            queue.clear()
            plan = plan_backlog(waiting, max_catchup)
            for _, f, _t in plan.estimate_only:
                core.observe(f)
            n_skipped, n_est = plan.skipped, len(plan.estimate_only)
            dropped += plan.dropped
            _, f, tr = plan.control
        else:
            _, f, tr = queue.popleft()
            n_skipped, n_est = 0, 0
        cost = stalls.control_s + n_est * stalls.estimate_s
        if stalls.overload_start_s <= now < stalls.overload_end_s:
            cost *= stalls.overload_factor
        if rng.random() < stalls.stall_probability:
            cost += rng.uniform(*stalls.stall_s)
        if policy == "newest":
            core.note_skipped_frames(n_skipped)
        cmd = core.step(f)
        status = monitor.record(f.t_us, n_skipped, cost)
        reported |= status.level >= OverrunLevel.OVERRUN
        sustained |= status.level == OverrunLevel.SUSTAINED
        skipped += n_skipped
        passes += 1
        end = now + cost
        omega = np.asarray(cmd.omega_rad_s, float)
        in_flight.append((end + stalls.link_latency_s, omega, f.t_us * 1e-6))
        max_cmd = max(max_cmd, float(np.max(np.abs(omega))))
        if core.nav is not None:
            max_est_err = max(max_est_err, float(np.linalg.norm(core.nav.pos_m - tr.pos_m)))
        return end

    for k in range(n_frames):
        t_frame = k * period_s
        # the autopilot works until the plant's next step
        while queue and max(busy_until, queue[0][0]) < t_frame + period_s:
            busy_until = autopilot_pass(max(busy_until, queue[0][0]))
        # the plant takes every command that has arrived by now (the newest wins) and steps
        while in_flight and in_flight[0][0] <= t_frame + period_s:
            arrival, omega, answered_s = in_flight.popleft()
            held = omega
            max_age = max(max_age, arrival - answered_s)
        frame = plant.advance(held)
        truth = plant.truth()
        queue.append(((k + 1) * period_s, frame, truth))
        while len(queue) > queue_size:
            queue.popleft()
            dropped += 1
            skipped += 1
        err = float(np.linalg.norm(truth.pos_m - hover))
        if not math.isfinite(err):
            finite = False
            break
        max_pos_err = max(max_pos_err, err)
        max_tilt = max(max_tilt, abs(float(truth.euler_rad[0])), abs(float(truth.euler_rad[1])))
    final_err = float(np.linalg.norm(plant.truth().pos_m - hover))
    return StarvedResult(
        policy=policy, duration_s=duration_s, max_position_error_m=max_pos_err, final_position_error_m=final_err,
        max_estimate_error_m=max_est_err, max_tilt_rad=max_tilt, max_command_rad_s=max_cmd, passes=passes,
        frames=n_frames, frames_skipped=skipped, frames_dropped=dropped, max_answer_age_s=max_age,
        overrun_reported=reported, overrun_sustained=sustained,
        imu_gaps=int(getattr(core.estimator, "imu_gaps", 0)), finite=finite,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.starved_loop", description=__doc__.split("\n\n")[0])
    add_config_arguments(p, scenario_default="paper-nominal")
    p.add_argument("--policy", choices=("newest", "fifo"), default="newest")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stall-seed", type=int, default=1)
    p.add_argument("--overload-factor", type=float, default=StallProfile.overload_factor)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        config = config_from_args(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    prof = StallProfile(seed=args.stall_seed, overload_factor=args.overload_factor)
    res = run(config, args.policy, args.duration, args.seed, prof)
    if args.json:
        print(json.dumps(res.as_dict()))
    else:
        for k, v in res.as_dict().items():
            print(f"{k:24s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
