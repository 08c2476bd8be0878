"""``python -m benchmarks``: plant physics speed and lockstep round trips over zenoh.

Measures, on this machine:

1. plant physics: :meth:`sitl.plant.Plant.advance` frames/s and RK4 steps/s (in this process,
   hover command, scenario ``paper-nominal`` unless ``--scenario``);
2. codec: encode+decode time of a sensor frame and a rotor command;
3. zenoh transport only: ping-pong round trips between this process and a child echo process
   (no plant), the floor under any lockstep rate;
4. lockstep: a real ``sitl --lockstep`` child process and a minimal answering peer in this
   process (answers each new sensor frame with hover speeds from inside the zenoh callback):
   round trips/s and the latency from sending an answer to receiving the next frame (which
   includes one plant step), median and p99.

Prints a table; ``--json FILE`` (or ``-`` for stdout) also writes the figures as JSON.

``--stack`` instead measures the whole stack as a ground station sees it: a ``sitl --lockstep``
child and an ``autopilot`` child (free localhost ports, MAVLink on ``tcpin`` only), driven by
pymavlink (``gcs_tools.api``): wait for the vehicle, arm in GUIDED, take off to ``--alt`` and
hover ``--hover`` simulated seconds, then report

- the simulated/wall real-time factor while hovering (simulated time from the vehicle's
  ``time_boot_ms``), and over the whole flight (takeoff included);
- the autopilot's loop step p50/p99/max (its own ``LoopStats``, logged on SIGTERM);
- COMMAND_LONG -> COMMAND_ACK round trips (MAV_CMD_GET_MESSAGE_INTERVAL, ``--commands`` of
  them) while hovering: median and p99;
- the time to upload a 100-item mission (MISSION_COUNT .. MISSION_ACK) while hovering.

    python -m benchmarks --stack [--hover 40] [--estimator ekf|truth] [--json FILE]

``--all`` runs every figure the speed work is judged by, in one sitting, and prints one JSON
object (``summary`` first-level figures plus the detail of each part): plant and codec cost, zenoh
and lockstep round trips, the numba kernel's cold compile and warm load, the stack's hover factor
at ``--speedup max`` with per-process CPU per frame and frames answered, a 200,000-frame MAVLink
flood while hovering at 1x (loop p50/p99 of that window, truth deviation from SIM_STATE), the
helix main job, and ``sitl.evaluate`` on truth and on the EKF::

    python -m benchmarks --all --json bench.json

``--fleet-and-links`` runs the fleet and secured-link benchmarks (``benchmarks.signing``,
``benchmarks.router``, ``benchmarks.fleet``; each can also run alone) and prints their JSON::

    python -m benchmarks --fleet-and-links --json links.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402


from benchmarks.common import REPO_ROOT  # noqa: E402
from benchmarks.link import bench_lockstep, bench_transport  # noqa: E402
from benchmarks.plant import bench_codec, bench_plant  # noqa: E402
from benchmarks.stack import bench_evaluate, bench_helix, bench_jit, bench_stack, print_stack  # noqa: E402


def bench_autopilot_loop(frames: int = 5000) -> dict:
    """The autopilot's production frame path in one process (``benchmarks.autopilot_loop``), in a
    child process so its imports and kernels do not mix with this one's."""
    r = subprocess.run([sys.executable, "-m", "benchmarks.autopilot_loop", "--frames", str(frames), "--json"],
                       cwd=REPO_ROOT, capture_output=True, text=True, timeout=900)
    if r.returncode != 0:
        return {"exit_code": r.returncode, "stderr_tail": r.stderr[-1500:]}
    out = json.loads(r.stdout)
    out["cpu_us_per_frame"] = out["process_cpu_us_per_frame"] - out["plant_cpu_us_per_frame"]
    return out


def bench_all(seconds: float = 2.0) -> dict:
    """Every figure of the speed work in one run (see ``--all``)."""
    res: dict = {"python": sys.version.split()[0], "cpus": os.cpu_count(),
                 "machine_load_1min": os.getloadavg()[0]}
    res["plant"] = bench_plant("paper-nominal", seconds)
    res["codec"] = bench_codec()
    res["zenoh_ping_pong"] = bench_transport(seconds)
    res["lockstep_round_trip"] = bench_lockstep(seconds, True, "paper-nominal")
    res["jit"] = bench_jit()
    res["stack_hover_max"] = bench_stack(hover_s=30.0, n_commands=100)
    res["stack_flood_1x"] = bench_stack(hover_s=20.0, n_commands=20, mission_items=10, speedup="1",
                                        flood_frames=200_000)
    res["helix_main_job"] = bench_helix()
    res["evaluate_truth"] = bench_evaluate("truth")
    res["evaluate_ekf"] = bench_evaluate("ekf")
    res["autopilot_frame_path"] = bench_autopilot_loop()
    h, f = res["stack_hover_max"], res["stack_flood_1x"]
    res["summary"] = {
        "stack_hover_real_time_factor": h.get("hover_real_time_factor"),
        "helix_real_time_factor": res["helix_main_job"].get("real_time_factor"),
        "autopilot_loop_cpu_ms_p50_p99": [h["autopilot_loop_window"].get("step_cpu_ms_p50"),
                                          h["autopilot_loop_window"].get("step_cpu_ms_p99")],
        "autopilot_process_cpu_us_per_frame": h.get("autopilot_process_cpu_us_per_frame"),
        "sitl_process_cpu_us_per_frame": h.get("sitl_cpu_us_per_frame"),
        "sitl_frame_work_us": res["plant"].get("sitl_frame_work_us"),
        "sitl_frame_us_plant_only": res["plant"].get("frame_us"),
        "lockstep_round_trip_median_us": res["lockstep_round_trip"].get("median_us"),
        "zenoh_round_trip_median_us": res["zenoh_ping_pong"].get("median_us"),
        "frames_answered_of_published": [h.get("frames_answered"), h.get("frames_published")],
        "flood_1x_loop_ms_p99": f.get("autopilot_loop_window", {}).get("step_ms_p99"),
        "flood_1x_max_deviation_m": f.get("window_max_deviation_m"),
        "flood_1x_frames_answered_of_published": [f.get("frames_answered"), f.get("frames_published")],
        "evaluate_truth_factor": res["evaluate_truth"].get("real_time_factor"),
        "evaluate_ekf_factor": res["evaluate_ekf"].get("real_time_factor"),
        "autopilot_frame_path_cpu_us_per_frame": res["autopilot_frame_path"].get("cpu_us_per_frame"),
        "autopilot_frame_path_step_cpu_us_p50_p99": [res["autopilot_frame_path"].get("loop_step_cpu_us_p50"),
                                                     res["autopilot_frame_path"].get("loop_step_cpu_us_p99")],
        "jit_cold_s": res["jit"].get("cold_compile", {}).get("warm_up_s"),
        "jit_warm_s": res["jit"].get("warm_load", {}).get("warm_up_s"),
    }
    return res


def _write_json(result: dict, dest: str) -> None:
    """Write ``result`` as JSON to the file ``dest``, or to stdout for ``-``."""
    text = json.dumps(result, indent=2)
    if dest == "-":
        print(text)
    else:
        Path(dest).write_text(text + "\n")


def bench_fleet_and_links() -> dict:
    """The figures of fleets and secured links, each module in a child process: MAVLink signing
    per frame (``benchmarks.signing``), the zenoh router and TLS (``benchmarks.router``) and the
    stack's speed with 1, 2 and 4 vehicles (``benchmarks.fleet``)."""
    import tempfile

    res: dict = {"machine_load_1min": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        runs = {
            "signing": ([sys.executable, "-m", "benchmarks.signing"], None),
            "router": ([sys.executable, "-m", "benchmarks.router", "--json", f"{tmp}/router.json"], f"{tmp}/router.json"),
            "fleet": ([sys.executable, "-m", "benchmarks.fleet", "--counts", "1", "2", "4", "--json", f"{tmp}/fleet.json"],
                      f"{tmp}/fleet.json"),
        }
        for name, (argv, out_file) in runs.items():
            r = subprocess.run(argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=3600)
            if r.returncode != 0:
                res[name] = {"exit_code": r.returncode, "stderr_tail": r.stderr[-1500:]}
                continue
            res[name] = json.loads(Path(out_file).read_text() if out_file else r.stdout)
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=3.0, help="measurement time per figure (default 3 s)")
    p.add_argument("--scenario", default="paper-nominal")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the results as JSON ('-': stdout)")
    p.add_argument("--skip-transport", action="store_true", help="skip the zenoh-only ping-pong")
    p.add_argument("--stack", action="store_true",
                   help="benchmark the whole stack over MAVLink instead (see the module docstring)")
    p.add_argument("--hover", type=float, default=40.0, metavar="S", help="--stack: simulated hover seconds")
    p.add_argument("--alt", type=float, default=5.0, metavar="M", help="--stack: takeoff altitude")
    p.add_argument("--estimator", choices=["ekf", "truth"], default=None, help="--stack: autopilot state source")
    p.add_argument("--stack-scenario", default="ground-start", help="--stack: scenario (default ground-start)")
    p.add_argument("--all", action="store_true",
                   help="every speed figure in one run (plant, link, JIT, stack hover, 200k-frame flood at 1x, "
                        "helix main job, in-process loop, the autopilot frame path), printed as JSON (about 5 minutes)")
    p.add_argument("--fleet-and-links", action="store_true",
                   help="the fleet and secured-link figures (signing per frame, zenoh router and TLS round trips "
                        "and stack speed, 1/2/4 vehicles), printed as JSON (about 15 minutes)")
    args = p.parse_args(argv)
    if args.fleet_and_links:
        _write_json(bench_fleet_and_links(), args.json or "-")
        return 0
    if args.all:
        r = bench_all(args.seconds if args.seconds != 3.0 else 2.0)
        _write_json(r, args.json or "-")
        if args.json and args.json != "-":
            print(json.dumps(r["summary"], indent=2))
        return 0
    if args.stack:
        r = bench_stack(args.hover, args.alt, args.estimator, args.stack_scenario)
        print_stack(r)
        if args.json:
            _write_json(r, args.json)
        return 0

    res: dict = {"python": sys.version.split()[0], "cpus": os.cpu_count()}
    res["plant"] = bench_plant(args.scenario, args.seconds)
    res["codec"] = bench_codec()
    if not args.skip_transport:
        res["zenoh_ping_pong"] = bench_transport(args.seconds)
    res["lockstep"] = bench_lockstep(args.seconds, True, args.scenario)
    res["lockstep_no_truth"] = bench_lockstep(args.seconds, False, args.scenario)

    pt = res["plant"]
    print(f"plant physics ({pt['scenario']}, {pt['model']}, RK4 x{pt['steps_per_frame']} per frame):")
    print(f"  {pt['frames_per_s']:10.0f} frames/s   {pt['rk4_steps_per_s']:10.0f} plant steps/s   "
          f"{pt['rk4_only_steps_per_s']:10.0f} RK4-only steps/s   "
          f"{pt['frame_us']:6.1f} us/frame   x{pt['real_time_factor']:.0f} real time   truth() {pt['truth_us']:.1f} us")
    print(f"  sitl work per lockstep frame without zenoh (decode, step, encode frame + truth): "
          f"{pt['sitl_frame_work_us']:.0f} us CPU  (compiled kernel: {pt['kernel']}, load {pt['kernel_load_s']:.2f} s)")
    c = res["codec"]
    print(f"codec: sensor frame encode+decode {c['sensor_encode_decode_us']:.1f} us, "
          f"command {c['command_encode_decode_us']:.1f} us")
    print(f"{'link':34s} {'round trips/s':>14s} {'median us':>10s} {'p99 us':>10s} {'max us':>10s}")
    rows = []
    if "zenoh_ping_pong" in res:
        rows.append(("zenoh ping-pong (no plant)", res["zenoh_ping_pong"]))
    rows.append(("sitl --lockstep (truth on)", res["lockstep"]))
    rows.append(("sitl --lockstep (truth off)", res["lockstep_no_truth"]))
    for name, r in rows:
        print(f"{name:34s} {r['round_trips_per_s']:14.0f} {r['median_us']:10.0f} {r['p99_us']:10.0f} "
              f"{r['max_us']:10.0f}")
    for key in ("lockstep", "lockstep_no_truth"):
        print(f"  {key}: simulated x{res[key]['sim_real_time_factor']:.2f} real time")
    if args.json:
        _write_json(res, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
