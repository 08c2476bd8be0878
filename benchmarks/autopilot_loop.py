"""``python -m benchmarks.autopilot_loop``: the autopilot's production frame path in one process.

An :class:`autopilot.process.AutopilotProcess` (commander, flight core, EKF, MAVLink
server with telemetry streaming to a UDP port nobody reads) is fed the frames of an in-process
``sitl.plant.Plant`` through its real loop entry (``_serve``), without zenoh and without ground
station traffic: the per-frame CPU cost of the flight software alone, free of the link, the
other process and machine load (deterministic: the same frames every run). It arms in GUIDED,
takes off to ``--alt`` and hovers; the measured window is the hover.

    python -m benchmarks.autopilot_loop [--frames 5000] [--scenario S] [--profile tottime] [--json]

Prints process CPU per frame (including the plant's step, reported apart) and the loop step's
thread CPU p50/p99, as text or ``--json``; ``--profile KEY`` adds a cProfile table sorted by KEY.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MAVLINK20", "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import pstats  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from autopilot.configuration import Config, add_config_arguments, config_from_args  # noqa: E402
from autopilot.modes import FlightMode  # noqa: E402
from autopilot.plant_link import SensorMessage  # noqa: E402
from autopilot.process import AutopilotProcess  # noqa: E402
from sitl.plant import Plant  # noqa: E402

FRAME_HZ = 250  # sensor frames per simulated second (the default IMU rate)


class _Link:
    """The plant link's answer side: keeps the last rotor command (rad/s)."""

    def __init__(self) -> None:
        self.omega_rad_s = np.zeros(4)

    def send_command(self, answering: SensorMessage, omega_rad_s) -> None:
        self.omega_rad_s = np.asarray(omega_rad_s, float)

    def publish_plan(self, payload: bytes) -> None:
        """The plan publication (encoded by the process, not sent anywhere here)."""
        self.plan_bytes = len(payload)


def run(config: Config, frames: int, alt_m: float, profile_sort: str | None) -> dict:
    """Arm, take off to ``alt_m`` (m), then measure ``frames`` hover frames (EKF on the plant's
    noisy sensors; truth is not carried in this harness)."""
    ap = AutopilotProcess(config, mavlink_urls=["udpout:127.0.0.1:9"], estimator="ekf")
    ap.server.start()
    plant = Plant(config, 0)
    link = _Link()
    state = {"frame": plant.initial_frame(), "plant_cpu_s": 0.0}
    epoch = 1

    def fly(n: int) -> None:
        frame = state["frame"]
        for _ in range(n):
            ap._serve(link, [SensorMessage(epoch, 0, frame)])
            c0 = time.process_time()
            frame = plant.advance(link.omega_rad_s)
            state["plant_cpu_s"] += time.process_time() - c0
        state["frame"] = frame

    try:
        fly(3 * FRAME_HZ)  # on the ground: alignment
        c = ap.commander
        for step, decision in (("mode", c.set_mode(FlightMode.GUIDED)), ("arm", c.arm())):
            if not decision.ok:
                raise RuntimeError(f"{step} refused: {decision.reason}")
        if not c.takeoff(alt_m).ok:
            raise RuntimeError("takeoff refused")
        fly(int(max(alt_m, 1.0) * 2.5 * FRAME_HZ))  # climb and settle
        ap.stats.step_cpu_s.clear()
        state["plant_cpu_s"] = 0.0
        prof = cProfile.Profile() if profile_sort else None
        t0 = time.process_time()
        if prof:
            prof.enable()
        fly(frames)
        if prof:
            prof.disable()
        cpu_s = time.process_time() - t0
    finally:
        ap.server.close()
    step = np.array(ap.stats.step_cpu_s) * 1e6
    out = {
        "frames": frames, "estimator": "ekf",
        "process_cpu_us_per_frame": cpu_s / frames * 1e6,
        "plant_cpu_us_per_frame": state["plant_cpu_s"] / frames * 1e6,
        "loop_step_cpu_us_p50": float(np.percentile(step, 50)),
        "loop_step_cpu_us_p99": float(np.percentile(step, 99)),
        "hover_alt_m": float(plant.truth().pos_m[2]),
        "profiled": bool(prof),
    }
    if prof:
        buf = io.StringIO()
        stats = pstats.Stats(prof, stream=buf).sort_stats(profile_sort)
        stats.print_stats(int(os.environ.get("PROFILE_ROWS", "40")))
        callers_of = os.environ.get("PROFILE_CALLERS")  # e.g. "preview": who calls it, how often
        if callers_of:
            stats.print_callers(callers_of)
        out["profile"] = buf.getvalue()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.autopilot_loop", description=__doc__.split("\n\n")[0])
    add_config_arguments(p, scenario_default="ground-start")
    p.add_argument("--frames", type=int, default=5000, help="measured hover frames (default 5000: 20 s simulated)")
    p.add_argument("--alt", type=float, default=5.0, help="takeoff altitude (m)")
    p.add_argument("--profile", metavar="KEY", default=None, help="cProfile the window, sorted by KEY (tottime, cumtime)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    res = run(config_from_args(args), args.frames, args.alt, args.profile)
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != "profile"}, indent=2))
    else:
        print(f"autopilot frame path in-process (EKF, {args.frames} hover frames"
              f"{', profiled' if args.profile else ''}): {res['process_cpu_us_per_frame'] - res['plant_cpu_us_per_frame']:.0f} us "
              f"CPU per frame (plant {res['plant_cpu_us_per_frame']:.0f} us apart), loop step p50 "
              f"{res['loop_step_cpu_us_p50']:.0f} us p99 {res['loop_step_cpu_us_p99']:.0f} us, hover at {res['hover_alt_m']:.2f} m")
    if args.profile:
        print(res["profile"], file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
