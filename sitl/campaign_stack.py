"""``sitl-campaign --through-stack K``: K draws of a campaign flown through the whole stack.

Each of the first K draws (first arm) is flown as a user flies the main job: a ``sim-vehicle``
(the ``sitl`` plant and the ``autopilot`` as two processes over zenoh, lockstep as fast as the CPU
allows) on the ground-start scenario with the draw's plant parameters, weather and sensor seed,
and ``gcs-helix`` uploading the paper's helix as a mission over MAVLink, flying it and measuring
the distance to the helix. The K vehicles fly side by side, each its own instance (system id
1 + i, zenoh keys of instance i) on its own free ports. Started by their commands (no import of
the stack or the ground tools). The start state of a draw is not used (the stack takes off from
the ground).

Results go to ``through_stack.csv`` and the ``through_stack`` section of ``summary.json``, next to
the in-process figures of the same draw.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from autopilot.configuration import load_config
from sitl.campaign_config import Campaign, make_draw, run_overrides
from sitl.process_group import kill_group, start_group, stop_group

#: Wall-clock bound of one stack flight (s): the helix mission is ~100 s simulated; K stacks
#: share the CPU.
FLIGHT_TIMEOUT_S = 900.0
STACK_SCENARIO = "ground-start"


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stack_overrides(overrides: list[str]) -> list[str]:
    """A run's overrides for the stack: everything but the start state (it takes off from the ground)."""
    return [s for s in overrides if not s.startswith("scenario.initial.")]


def _stop(proc: subprocess.Popen, timeout_s: float = 20.0) -> int | None:
    """SIGINT sim-vehicle (it forwards the stop to its children), SIGKILL its group after ``timeout_s`` s."""
    return stop_group(proc, signal_first=signal.SIGINT, timeout_s=timeout_s, whole_group=False)


def fly_through_stack(campaign: Campaign, rows: list[dict], k: int, out: Path) -> list[dict]:
    """Fly the first ``k`` draws (first arm) through the stack side by side; return the rows."""
    arm = campaign.arms[0]
    base = load_config(campaign.config.scenario, list(campaign.base_overrides), campaign.config_dir)
    in_process = {(r["draw"], r["arm"]): r for r in rows}
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}
    flights: list[dict[str, Any]] = []
    root = out / "through_stack"
    for i in range(min(k, campaign.config.draws)):
        d = make_draw(campaign, i, base)
        mav_port, zenoh_port = _free_tcp_port(), _free_tcp_port()
        fdir = root / f"draw-{i}"
        (fdir / "stack").mkdir(parents=True, exist_ok=True)
        sets = stack_overrides(run_overrides(campaign, d, arm))
        sim_cmd = [sys.executable, "-m", "sitl.sim_vehicle", "--scenario", STACK_SCENARIO, "--speedup", "max",
                   "--seed", str(d.plant_seed), "--instance", str(i), "--mavlink", f"tcpin:127.0.0.1:{mav_port}",
                   "--set", f"link.base_port={zenoh_port - i}", "--log", str(fdir / "stack")]
        for s in sets:
            sim_cmd += ["--set", s]
        log = open(fdir / "stack" / "sim-vehicle.log", "w")
        sim = start_group(sim_cmd, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=None)
        helix_cmd = [sys.executable, "-m", "gcs_tools.helix", "--connect", f"tcp:127.0.0.1:{mav_port}",
                     "--out", str(fdir), "--connect-timeout-s", "120", "--timeout-s", str(FLIGHT_TIMEOUT_S)]
        flights.append({"draw": i, "arm": arm.name, "sim": sim, "log": log, "helix_cmd": helix_cmd, "dir": fdir,
                        "sim_cmd": sim_cmd})
    t0 = time.monotonic()
    for f in flights:  # the ground stations, all at once
        f["helix_log"] = open(f["dir"] / "gcs-helix.log", "w")
        f["helix"] = start_group(f["helix_cmd"], env=env, stdout=f["helix_log"], stderr=subprocess.STDOUT,
                                 stdin=None)
    results = []
    try:
        for f in flights:
            try:
                code = f["helix"].wait(max(1.0, FLIGHT_TIMEOUT_S + 60 - (time.monotonic() - t0)))
            except subprocess.TimeoutExpired:
                kill_group(f["helix"])
                code = None
            row: dict[str, Any] = {"draw": f["draw"], "arm": f["arm"], "gcs_helix_exit_code": code,
                                   "wall_s": round(time.monotonic() - t0, 1)}
            summary_path = f["dir"] / "summary.json"
            if code == 0 and summary_path.exists():
                s = json.loads(summary_path.read_text())
                row.update(rms_m=s.get("rms_distance_m"), max_m=s.get("max_distance_m"), outcome="ok")
            else:
                row.update(outcome="failed", reason=f"gcs-helix exit code {code} (see {f['dir']})")
            ip = in_process.get((f["draw"], f["arm"]))
            if ip is not None:
                row.update(in_process_rms_m=ip.get("rms_error_m"), in_process_max_m=ip.get("max_error_m"))
            row["sim_vehicle_command"] = " ".join(f["sim_cmd"])
            results.append(row)
    finally:
        for f in flights:
            if f.get("helix") is not None:
                kill_group(f["helix"])
            code = _stop(f["sim"])
            for r in results:
                if r["draw"] == f["draw"]:
                    r["sim_vehicle_exit_code"] = code
            f["log"].close()
            if f.get("helix_log"):
                f["helix_log"].close()
    cols = ["draw", "arm", "outcome", "reason", "rms_m", "max_m", "in_process_rms_m", "in_process_max_m",
            "wall_s", "gcs_helix_exit_code", "sim_vehicle_exit_code", "sim_vehicle_command"]
    with open(out / "through_stack.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in results:
            w.writerow(r)
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    summary["through_stack"] = [{k: v for k, v in r.items() if k != "sim_vehicle_command"} for r in results]
    summary_path.write_text(json.dumps(summary, indent=2, default=float))
    for r in results:
        rms = r.get("rms_m")
        ip = r.get("in_process_rms_m")
        print(f"through the stack, draw {r['draw']} ({r['arm']}): {r['outcome']}"
              + (f", RMS {100 * rms:.2f} cm" if rms is not None else "")
              + (f" (in-process {100 * ip:.2f} cm)" if ip is not None else ""), flush=True)
    return results
