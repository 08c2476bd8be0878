"""The main job: start the stack, fly the paper's helix as a MAVLink mission, stop, report.

``./scripts/run-demo.sh`` runs this after setting up the environment::

    python -m gcs_tools.demo                      # ground-start, lockstep as fast as possible
    python -m gcs_tools.demo --disturbed          # ground-disturbed: gusts, drag, +-40 % parameters
    python -m gcs_tools.demo --speedup 1          # lockstep at real time, to watch with another ground station

Steps: ``sim-vehicle`` (plant + autopilot processes) -> ``gcs-helix`` (upload, verify, arm, take
off, fly, land; records a tlog and CSV, plots Fig. 3/4-style PNGs) -> stop the stack -> print where
the tlog, CSV, figures and ``summary.json`` are, with RMS/max distance to the true helix, flight
time and real-time factor. Only process management lives here; the flying is done over MAVLink by
``gcs_tools.helix`` exactly as a user would do it by hand.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

from sitl.process_group import start_group, stop_group

REPO_ROOT = Path(__file__).resolve().parents[1]


def child_env() -> dict[str, str]:
    """The environment of the processes the main job starts by their commands (it imports none
    of them): single-threaded BLAS (threaded BLAS on tiny matrices slows MPC steps), MAVLink 2,
    unbuffered output."""
    defaults = {"OPENBLAS_NUM_THREADS": "1", "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}
    return {**defaults, **os.environ}


def _stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> int | None:
    """SIGINT the process group (sim-vehicle forwards it), then SIGKILL if it hangs (after ``timeout_s`` s)."""
    return stop_group(proc, signal_first=signal.SIGINT, timeout_s=timeout_s, whole_group=True, kill_wait_s=None)


def _sim_time_s(truth_csv: Path) -> float | None:
    """Last simulated time in the plant's truth log (s), or None if there is none."""
    if not truth_csv.exists():
        return None
    last = None
    with open(truth_csv, newline="") as fh:
        for row in csv.DictReader(fh):
            last = row
    return float(last["t_s"]) if last else None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run-demo", description="Fly the paper's helix through the full SITL stack.")
    p.add_argument("--scenario", default=None, help="scenario (default ground-start; --disturbed: ground-disturbed)")
    p.add_argument("--disturbed", action="store_true", help="fly ground-disturbed: wind, gust, drag, parameter error")
    p.add_argument("--speedup", default="max",
                   help="'max' (lockstep as fast as possible, default) or N: lockstep with simulated time at "
                        "most N times real time, e.g. 1 (passed to sim-vehicle --speedup)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="output directory (default output/helix-<scenario>-<time>)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="configuration override passed to the stack (repeatable)")
    p.add_argument("--timeout-s", type=float, default=900.0, help="wall-clock limit of the flight")
    p.add_argument("--helix-duration", type=float, default=None, metavar="S",
                   help="helix time span in s (gcs-helix --duration; default 60, the paper's; 15 flies it 4x as fast)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    scenario = args.scenario or ("ground-disturbed" if args.disturbed else "ground-start")
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = (args.out or REPO_ROOT / "output" / f"helix-{scenario}-{stamp}").resolve()
    stack_dir = out / "stack"
    stack_dir.mkdir(parents=True, exist_ok=True)
    env = child_env()
    sim_cmd = [sys.executable, "-m", "sitl.sim_vehicle", "--scenario", scenario, "--speedup", args.speedup,
               "--seed", str(args.seed), "--instance", str(args.instance), "--log", str(stack_dir)]
    for item in args.overrides:
        sim_cmd += ["--set", item]
    tcp_port = 5760 + 10 * args.instance
    helix_cmd = [sys.executable, "-m", "gcs_tools.helix", "--connect", f"tcp:127.0.0.1:{tcp_port}",
                 "--out", str(out), "--timeout-s", str(args.timeout_s), "--connect-timeout-s", "60"]
    if args.helix_duration is not None:
        helix_cmd += ["--duration", repr(float(args.helix_duration))]

    print(f"demo: starting the stack ({scenario}, speedup {args.speedup}, seed {args.seed})", flush=True)
    t_wall0 = time.monotonic()
    with open(stack_dir / "sim-vehicle.log", "w") as sim_log:
        sim = start_group(sim_cmd, env=env, stdout=sim_log, stderr=subprocess.STDOUT, stdin=None)
        try:
            t_fly0 = time.monotonic()
            helix = subprocess.run(helix_cmd, env=env, check=False)
            t_fly1 = time.monotonic()
        finally:
            sim_code = _stop(sim)
    wall_total_s = time.monotonic() - t_wall0

    summary_path = out / "summary.json"
    summary: dict = {}
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
    sim_s = _sim_time_s(stack_dir / "truth.csv")
    summary["scenario"] = scenario
    summary["seed"] = args.seed
    summary["wall_time_total_s"] = round(wall_total_s, 2)
    summary["wall_time_flight_s"] = round(t_fly1 - t_fly0, 2)
    if sim_s:
        summary["sim_time_s"] = round(sim_s, 3)
        summary["real_time_factor"] = round(sim_s / max(t_fly1 - t_wall0, 1e-9), 2)
    summary["gcs_helix_exit_code"] = helix.returncode
    summary["sim_vehicle_exit_code"] = sim_code
    summary_path.write_text(json.dumps(summary, indent=2) + "\n")

    print("", flush=True)
    print(f"demo: results in {out}")
    for name in ("helix.tlog", "helix.csv", "fig3_helix_3d.png", "fig4_xyz.png", "tracking_error.png",
                 "summary.json", "helix.waypoints", "helix.plan"):
        path = out / name
        if path.exists():
            print(f"  {name:22s} {path}")
    print(f"  {'stack logs':22s} {stack_dir}")
    for key in ("rms_distance_m", "max_distance_m", "flight_time_s", "real_time_factor", "wall_time_total_s"):
        if key in summary:
            print(f"  {key:22s} {summary[key]}")
    if helix.returncode != 0:
        print(f"demo: gcs-helix failed with exit code {helix.returncode}; see {stack_dir} for the stack logs",
              file=sys.stderr)
        return helix.returncode
    return 0


if __name__ == "__main__":
    sys.exit(main())
