"""The main job: start the stack, fly the paper's helix as a MAVLink mission, stop, report.

``./scripts/run-demo.sh`` runs this after setting up the environment::

    python -m gcs_tools.demo                      # ground-start, lockstep as fast as possible
    python -m gcs_tools.demo --disturbed          # ground-disturbed: gusts, drag, +-40 % parameters
    python -m gcs_tools.demo --speedup 1          # lockstep at real time, to watch with another ground station

Steps: ``sim-vehicle`` (plant + autopilot processes) -> ``gcs-web`` (the live view, its URL
printed: opening it is optional, nothing waits for a browser) -> ``gcs-helix`` (upload, verify,
arm, take off, fly, land; records a tlog and CSV, plots Fig. 3/4-style PNGs and the prediction
fan) -> stop the stack -> print where the tlog, CSV, figures and ``summary.json`` are, with
RMS/max distance to the true helix, flight time, real-time factor and the autopilot's loop
figures. gcs-web runs the whole flight (a ground station like any other); headless Chromium
(when the machine has it: ``scripts/setup.sh`` installs it) opens the live view only halfway
through the mission, takes ``web-view-helix.png`` and closes (:class:`ScreenshotAtHalfway`: a
browser rendering the page the whole flight took the machine's cores from the lockstep stack).
Only process management lives here; the flying is done over MAVLink by ``gcs_tools.helix``
exactly as a user would do it by hand, and the live view is a ground station like any other.
``--no-web`` runs without gcs-web (to compare the loop figures).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from datetime import datetime
from pathlib import Path
from typing import Any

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


#: JavaScript (on the page's ``window.gcs``) true halfway through the mission with a plan drawn:
#: when the main job's screenshot is taken.
SCREENSHOT_WHEN = ("(() => { const s = window.gcs.status('v0'); const p = window.gcs.plan('v0');"
                   " return !!(s && s.mode === 'AUTO' && s.mission_total > 0 && s.mission_seq >= s.mission_total / 2"
                   " && p && p.points.length > 0); })()")
#: Wall-clock bound (s) for gcs-web to print its URL.
WEB_START_LIMIT_S = 30.0


#: How often the main job asks gcs-web whether the screenshot is due (s, wall clock).
SCREENSHOT_POLL_S = 1.0


def screenshot_due(status: dict) -> bool:
    """gcs-web's ``/api/status`` of the first vehicle says: AUTO, past half of the mission, a plan
    received (the condition of :data:`SCREENSHOT_WHEN`, checked on the server's side)."""
    v = next(iter(status.values()), None) if status else None
    if not v:
        return False
    seq, total = v.get("mission_seq"), v.get("mission_total")
    return bool(v.get("mode") == "AUTO" and total and seq is not None and seq >= total / 2 and v.get("plans"))


class ScreenshotAtHalfway(threading.Thread):
    """Takes ``web-view-helix.png`` halfway through the mission: polls gcs-web's cheap
    ``/api/status`` and only then starts headless Chromium on the page (the page loads the
    whole history from the snapshot), waits for :data:`SCREENSHOT_WHEN`, writes the PNG and
    closes. A browser kept open the whole flight rendered the page in software on the machine's
    cores and slowed the lockstep flight from x2.8 to x0.25 real time on 2 cores."""

    def __init__(self, url: str, out: Path, env: dict, log: Any, timeout_s: float) -> None:
        super().__init__(name="screenshot", daemon=True)
        self.url, self.out, self.env, self.log, self.timeout_s = url, out, env, log, timeout_s
        self._cancel = threading.Event()
        self.proc: subprocess.Popen | None = None

    def run(self) -> None:
        deadline = time.monotonic() + self.timeout_s
        while not self._cancel.is_set() and time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(self.url.rstrip("/") + "/api/status", timeout=5.0) as r:
                    status = json.loads(r.read())
            except (OSError, ValueError):
                status = {}
            if screenshot_due(status):
                break
            self._cancel.wait(SCREENSHOT_POLL_S)
        else:
            return
        if self._cancel.is_set():
            return
        self.proc = start_group([sys.executable, "-m", "gcs_tools.web.browser", self.url, str(self.out),
                                 "--wait-js", SCREENSHOT_WHEN, "--timeout-s", "60"],
                                env=self.env, stdout=self.log, stderr=subprocess.STDOUT, stdin=None)
        self.proc.wait()

    def stop(self) -> None:
        """Stop waiting; end a browser still running (bounded)."""
        self._cancel.set()
        if self.proc is not None and self.proc.poll() is None:
            stop_group(self.proc, signal_first=signal.SIGTERM, timeout_s=10.0, whole_group=False, kill_wait_s=None)
        self.join(timeout=15.0)


def loop_stats(text: str, marker: str = "autopilot stopped:") -> dict:
    """The autopilot's loop figures from the last log line of ``text`` containing ``marker``
    (``LoopStats.summary``: frames, resends, plant restarts, skipped frames, loop step wall ms
    p50/p99/max, CPU ms p50/p99); empty when there is none. The benchmarks read it too."""
    lines = [ln for ln in text.splitlines() if marker in ln]
    if not lines:
        return {}
    line, out = lines[-1], {}
    for key, pat in (("frames", r"frames (\d+)"), ("resends", r"resends (\d+)"),
                     ("plant_restarts", r"plant restarts (\d+)"), ("skipped", r"skipped (\d+)")):
        m = re.search(pat, line)
        if m:
            out[key] = int(m.group(1))
    m = re.search(r"loop step ms p50 ([0-9.]+) p99 ([0-9.]+) max ([0-9.]+)", line)
    if m:
        out.update(step_ms_p50=float(m.group(1)), step_ms_p99=float(m.group(2)), step_ms_max=float(m.group(3)))
    m = re.search(r"cpu ms p50 ([0-9.]+) p99 ([0-9.]+)", line)
    if m:
        out.update(step_cpu_ms_p50=float(m.group(1)), step_cpu_ms_p99=float(m.group(2)))
    return out


def loop_figures(autopilot_log: Path) -> dict:
    """:func:`loop_stats` of the autopilot's log file (empty when it does not exist)."""
    return loop_stats(autopilot_log.read_text(errors="replace")) if autopilot_log.exists() else {}


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def _wait_for_url(log: Path, proc: subprocess.Popen, timeout_s: float) -> str | None:
    """The URL gcs-web printed in ``log`` (None if it exited or did not within ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        m = re.search(r"live view at (http://\S+)", log.read_text(errors="replace") if log.exists() else "")
        if m:
            return m.group(1)
        time.sleep(0.1)
    return None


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
    p.add_argument("--web-port", type=int, default=8080,
                   help="port of the live view (gcs-web; default 8080, any free port when that one is taken)")
    p.add_argument("--no-web", action="store_true", help="fly without the live view (and without its screenshot)")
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
    web = shot = None
    web_url = None
    logs: list = []  # the log files of gcs-web and the screenshot, closed at the end
    shot_path = out / "web-view-helix.png"
    with open(stack_dir / "sim-vehicle.log", "w") as sim_log:
        sim = start_group(sim_cmd, env=env, stdout=sim_log, stderr=subprocess.STDOUT, stdin=None)
        try:
            if not args.no_web:
                web_port = args.web_port if _port_free(args.web_port) else 0
                web_log = stack_dir / "gcs-web.log"
                logs.append(open(web_log, "w"))
                web = start_group([sys.executable, "-m", "gcs_tools.web", "--connect", f"tcp:127.0.0.1:{tcp_port}",
                                   "--port", str(web_port), "--connect-timeout-s", "60"],
                                  env=env, stdout=logs[-1], stderr=subprocess.STDOUT, stdin=None)
                web_url = _wait_for_url(web_log, web, WEB_START_LIMIT_S)
                if web_url:
                    print(f"demo: live view at {web_url} (open it in a browser to watch; optional)", flush=True)
                    logs.append(open(stack_dir / "screenshot.log", "w"))
                    shot = ScreenshotAtHalfway(web_url, shot_path, env, logs[-1], args.timeout_s)
                    shot.start()
                else:
                    print(f"demo: warning: gcs-web did not start (see {web_log}); flying without the live view",
                          file=sys.stderr, flush=True)
            t_fly0 = time.monotonic()
            helix = subprocess.run(helix_cmd, env=env, check=False)
            t_fly1 = time.monotonic()
        finally:
            if shot is not None:  # a screenshot still being taken (or never due): stop it
                shot.stop()
            if web is not None:
                stop_group(web, signal_first=signal.SIGINT, timeout_s=10.0, whole_group=True, kill_wait_s=None)
            sim_code = _stop(sim)
            for fh in logs:
                fh.close()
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
    summary["live_view"] = {"url": web_url, "screenshot": str(shot_path) if shot_path.exists() else None} \
        if not args.no_web else None
    summary["autopilot_loop"] = loop_figures(stack_dir / "autopilot.log")
    summary_path.write_text(json.dumps(summary, indent=2) + "\n")

    print("", flush=True)
    print(f"demo: results in {out}")
    for name in ("helix.tlog", "helix.csv", "helix-plan.csv", "fig3_helix_3d.png", "fig4_xyz.png",
                 "fig_prediction_fan.png", "tracking_error.png", "web-view-helix.png", "summary.json",
                 "helix.waypoints", "helix.plan"):
        path = out / name
        if path.exists():
            print(f"  {name:22s} {path}")
    print(f"  {'stack logs':22s} {stack_dir}")
    for key in ("rms_distance_m", "max_distance_m", "flight_time_s", "real_time_factor", "wall_time_total_s"):
        if key in summary:
            print(f"  {key:22s} {summary[key]}")
    loop = summary["autopilot_loop"]
    if loop:
        print(f"  {'autopilot loop':22s} step ms p50 {loop.get('step_ms_p50')} p99 {loop.get('step_ms_p99')} "
              f"max {loop.get('step_ms_max')}, skipped {loop.get('skipped')} of {loop.get('frames')} frames")
    if web_url and not shot_path.exists():
        print(f"  {'live view screenshot':22s} none: {(stack_dir / 'screenshot.log').read_text(errors='replace').strip()}")
    if helix.returncode != 0:
        print(f"demo: gcs-helix failed with exit code {helix.returncode}; see {stack_dir} for the stack logs",
              file=sys.stderr)
        return helix.returncode
    return 0


if __name__ == "__main__":
    sys.exit(main())
