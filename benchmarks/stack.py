"""The whole stack as a ground station sees it (``python -m benchmarks --stack``), the MAVLink
flood, the helix main job, the numba compile cost and the in-process closed loop."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


from benchmarks.common import REPO_ROOT, free_port, stats_us  # noqa: E402
from sitl.process_group import signal_group, start_group, stop_group  # noqa: E402


def _loop_stats(text: str, marker: str = "autopilot stopped:") -> dict:
    """The autopilot's ``LoopStats`` figures from the last log line containing ``marker``."""
    from gcs_tools.demo import loop_stats

    return loop_stats(text, marker)


def _sitl_stats(text: str) -> dict:
    """Frames and accepted commands from the sitl's final log line."""
    import re

    out: dict = {}
    m = re.findall(r"stopped at frame (\d+) t=([0-9.]+) s; accepted=(\d+)", text)
    if m:
        frame, t, accepted = m[-1]
        out = {"frames": int(frame), "sim_s": float(t), "commands_accepted": int(accepted)}
    for key in ("duplicate", "stale", "future", "wrong_epoch", "malformed", "motor_cuts", "overruns"):
        mm = re.findall(rf"{key}=(\d+)", text)
        if mm:
            out[key] = int(mm[-1])
    return out


def _proc_cpu_s(pid: int) -> float | None:
    """user + system CPU seconds of a live process (Linux /proc)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def bench_stack(hover_s: float = 40.0, alt_m: float = 5.0, estimator: str | None = None,
                scenario: str = "ground-start", n_commands: int = 200, mission_items: int = 100,
                extra_set: list[str] | None = None, speedup: str = "max", flood_frames: int = 0) -> dict:
    """The whole stack in lockstep, driven over MAVLink (see the module docstring).

    ``speedup``: the plant's ``--speedup`` (``max``: unpaced lockstep). ``flood_frames`` > 0:
    during the hover a second TCP client pushes that many mixed random / bit-flipped / CRC-valid
    frames (the safety report's flood); the hover window then lasts until the flood is sent (at
    least ``hover_s``), and the autopilot's loop figures of that window are reported.
    """
    from gcs_tools import api

    zport, mport = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    common = ["--scenario", scenario]
    for item in extra_set or []:
        common += ["--set", item]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MAVLINK20="1", PYTHONUNBUFFERED="1")
    pace = ["--speedup", "max"] if speedup == "max" else ["--speedup", str(speedup)]
    sitl_cmd = [sys.executable, "-m", "sitl", *pace, *common, "--listen", ep, "--log-level", "INFO"]
    ap_cmd = [sys.executable, "-m", "autopilot", *common, "--connect", ep, "--mavlink", f"tcpin:127.0.0.1:{mport}",
              "--log-level", "INFO"]
    if estimator:
        ap_cmd += ["--estimator", estimator]
    logs = [tempfile.TemporaryFile(mode="w+"), tempfile.TemporaryFile(mode="w+")]
    procs = [start_group(sitl_cmd, cwd=REPO_ROOT, env=env, stdout=subprocess.DEVNULL, stderr=logs[0])]
    procs.append(start_group(ap_cmd, cwd=REPO_ROOT, env=env, stdout=subprocess.DEVNULL, stderr=logs[1]))
    res: dict = {"scenario": scenario, "estimator": estimator or "config default", "hover_s": hover_s,
                 "alt_m": alt_m, "speedup": speedup, "flood_frames": flood_frames}
    flood_done = threading.Event()
    v = None
    try:
        deadline = time.monotonic() + 60.0
        while True:  # the autopilot opens its MAVLink port after its imports: wait for it
            try:
                socket.create_connection(("127.0.0.1", mport), timeout=1.0).close()
                break
            except OSError:
                if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                    raise
                time.sleep(0.2)
        v = api.connect(f"tcp:127.0.0.1:{mport}", timeout_s=60.0)
        mav = api.mavlink

        def sim_s() -> float:
            m = v.last("ATTITUDE") or v.last("LOCAL_POSITION_NED")
            return -1.0 if m is None else m.time_boot_ms * 1e-3

        v.wait_for(lambda: sim_s() >= 0.0, 30.0, "state telemetry")
        deadline = time.monotonic() + 120.0
        v.set_mode("GUIDED")
        while True:  # the estimator aligns first: retry arming until the pre-arm checks pass
            try:
                v.arm()
                break
            except api.ArmingRefused:
                if time.monotonic() > deadline:
                    raise
                v.pump(0.2)
        w_arm, s_arm = time.perf_counter(), sim_s()
        v.takeoff(alt_m, wait_s=120.0, tol_m=0.3)
        w0, s0 = time.perf_counter(), sim_s()
        # COMMAND_LONG -> COMMAND_ACK round trips while hovering
        rtt: list[float] = []
        for _ in range(n_commands):
            t = time.perf_counter()
            v.command_long(mav.MAV_CMD_GET_MESSAGE_INTERVAL, [mav.MAVLINK_MSG_ID_HEARTBEAT], timeout_s=2.0)
            rtt.append(time.perf_counter() - t)
        # a mission upload of ``mission_items`` waypoints (GLOBAL_RELATIVE_ALT_INT around home)
        home = v.home()
        items = [api.MissionItem(command=mav.MAV_CMD_NAV_WAYPOINT, x=home.lat_deg + 1e-5 * (k % 10),
                                 y=home.lon_deg + 1e-5 * (k // 10), z=alt_m) for k in range(mission_items)]
        t = time.perf_counter()
        v.mission.upload(items)
        res["mission_upload_s"] = time.perf_counter() - t
        res["mission_items"] = mission_items
        # settle: the takeoff counts as done 0.3 m below the target, let the climb finish first
        v.wait_for(lambda: sim_s() - s0 >= 5.0, 120.0, "5 s of simulated settling after the takeoff")
        # hover the rest of the window (the measurement window of the loop figures starts here)
        os.kill(procs[1].pid, signal.SIGUSR1)
        sw0, ss0 = time.perf_counter(), sim_s()
        truth: list = []

        def on_msg(m) -> None:  # the plant's truth (SIM_STATE) during the window
            if m.get_type() == "SIM_STATE":
                truth.append(api.SimState.from_msg(m))

        v.add_listener(on_msg)
        if flood_frames:
            threading.Thread(target=_push_flood, args=(mport, flood_frames, flood_done), daemon=True).start()
        v.wait_for(lambda: sim_s() - ss0 >= hover_s and (flood_done.is_set() or not flood_frames), 900.0,
                   f"{hover_s:g} s of simulated hover")
        os.kill(procs[1].pid, signal.SIGUSR1)
        v.pump(0.3)
        v.remove_listener(on_msg)
        if truth:
            import math

            t0 = truth[0]
            k = 111_320.0
            dev = [math.sqrt(((t.lat_deg - t0.lat_deg) * k) ** 2
                             + ((t.lon_deg - t0.lon_deg) * k * math.cos(math.radians(t0.lat_deg))) ** 2
                             + (t.alt_amsl_m - t0.alt_amsl_m) ** 2) for t in truth]
            res["window_max_deviation_m"] = max(dev)
            res["window_truth_samples"] = len(truth)
        res["window_sim_s"] = sim_s() - ss0
        res["window_wall_s"] = time.perf_counter() - sw0
        w1, s1 = time.perf_counter(), sim_s()
        res["hover_real_time_factor"] = (s1 - s0) / (w1 - w0)
        res["flight_real_time_factor"] = (s1 - s_arm) / (w1 - w_arm)
        res["hover_sim_s"] = s1 - s0
        res["hover_wall_s"] = w1 - w0
        lp = v.local_position()
        res["hover_alt_m"] = None if lp is None else lp.enu_m[2]
        res["command_ack"] = stats_us(rtt)
    finally:
        if v is not None:
            v.close()
        res["sitl_cpu_s"] = _proc_cpu_s(procs[0].pid)
        res["autopilot_cpu_s"] = _proc_cpu_s(procs[1].pid)
        for p in reversed(procs):  # SIGTERM both first, then wait for each (10 s) before killing its group
            signal_group(p, signal.SIGTERM, whole_group=False)
        for p in reversed(procs):
            stop_group(p, signal_first=None, timeout_s=10.0, kill_wait_s=None)
        logs[1].seek(0)
        ap_log = logs[1].read()
        logs[0].seek(0)
        sitl_log = logs[0].read()
        for fh in logs:
            fh.close()
    res["autopilot_loop"] = _loop_stats(ap_log)
    res["autopilot_loop_window"] = _loop_stats(ap_log, "loop window:")
    res["sitl"] = sitl = _sitl_stats(sitl_log)
    if sitl.get("frames"):
        res["frames_answered"] = sitl["commands_accepted"]
        res["frames_published"] = sitl["frames"]
        if res.get("sitl_cpu_s"):
            res["sitl_cpu_us_per_frame"] = 1e6 * res["sitl_cpu_s"] / sitl["frames"]
        if res.get("autopilot_cpu_s"):
            res["autopilot_process_cpu_us_per_frame"] = 1e6 * res["autopilot_cpu_s"] / sitl["frames"]
    if not res["autopilot_loop"]:
        res["autopilot_log_tail"] = ap_log[-2000:]
    return res


def _push_flood(port: int, n: int, done: threading.Event) -> None:
    """The safety report's flood on a second TCP connection (replies read and dropped)."""
    from gcs_tools.flood import mixed_flood

    data = mixed_flood(n, seed=7)
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.setblocking(False)
        i = 0
        while i < len(data):
            try:
                i += s.send(data[i:i + 16384])
            except BlockingIOError:
                pass
            try:
                s.recv(65536)
            except (BlockingIOError, OSError):
                time.sleep(0.001)
        done.set()


def print_stack(r: dict) -> None:
    print(f"stack (sitl --lockstep + autopilot, scenario {r['scenario']}, estimator {r['estimator']}):")
    print(f"  hover {r['hover_sim_s']:.1f} s simulated in {r['hover_wall_s']:.2f} s wall: "
          f"x{r['hover_real_time_factor']:.2f} real time (whole flight from arming x{r['flight_real_time_factor']:.2f})")
    lp = r.get("autopilot_loop") or {}
    if lp:
        print(f"  autopilot loop step: p50 {lp['step_ms_p50']:.3f} ms  p99 {lp['step_ms_p99']:.3f} ms  "
              f"max {lp['step_ms_max']:.3f} ms  ({lp['frames']} frames, {lp['resends']} resends)")
        if "step_cpu_ms_p50" in lp:
            print(f"  autopilot loop step, main-thread CPU time: p50 {lp['step_cpu_ms_p50']:.3f} ms  "
                  f"p99 {lp['step_cpu_ms_p99']:.3f} ms")
    c = r["command_ack"]
    print(f"  COMMAND_LONG -> COMMAND_ACK: median {c['median_us'] / 1e3:.2f} ms  p99 {c['p99_us'] / 1e3:.2f} ms  "
          f"(n {c['n']})")
    print(f"  mission upload, {r['mission_items']} items: {r['mission_upload_s']:.3f} s")


def bench_jit() -> dict:
    """Cost of the plant's compiled kernel: a cold compile (empty cache) and a warm load, each in
    a fresh process (seconds of wall time for ``Plant`` construction's ``kernels.warm_up``)."""
    code = ("import time, json; t=time.perf_counter(); from sitl import kernels; s=kernels.warm_up(); "
            "print(json.dumps({'available': kernels.AVAILABLE, 'warm_up_s': s, "
            "'import_and_warm_up_s': time.perf_counter()-t}))")
    out: dict = {}
    with tempfile.TemporaryDirectory() as cache:
        for key, env_extra in (("cold_compile", {"NUMBA_CACHE_DIR": cache}), ("warm_load", {"NUMBA_CACHE_DIR": cache})):
            env = dict(os.environ, OPENBLAS_NUM_THREADS="1", **env_extra)
            r = subprocess.run([sys.executable, "-c", code], cwd=str(REPO_ROOT), env=env, capture_output=True,
                               text=True, timeout=300)
            try:
                out[key] = json.loads(r.stdout.strip().splitlines()[-1])
            except (IndexError, ValueError):
                out[key] = {"error": r.stderr[-500:]}
    return out


def bench_evaluate(estimator: str, duration_s: float = 20.0, scenario: str = "paper-disturbed") -> dict:
    """``sitl.evaluate`` (in-process closed loop) in a fresh process: real-time factor and figures."""
    r = subprocess.run([sys.executable, "-m", "sitl.evaluate", "--scenario", scenario, "--estimator", estimator,
                        "--duration", str(duration_s), "--json", "--timing-clock", "cpu"], cwd=str(REPO_ROOT),
                       env=dict(os.environ, OPENBLAS_NUM_THREADS="1"), capture_output=True, text=True, timeout=900)
    try:
        res = json.loads(r.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return {"error": r.stderr[-1000:]}
    keep = ("real_time_factor", "rms_error_m", "max_error_m", "solver_fallbacks", "constraint_violations",
            "inner_step_us_p50", "inner_step_us_p99", "outer_step_us_p50", "outer_step_us_p99", "wall_time_s")
    return {"scenario": scenario, "estimator": estimator, "duration_s": duration_s, **{k: res.get(k) for k in keep}}


def bench_helix(speedup: str = "max", instance: int = 9, web: bool = False) -> dict:
    """The main job (``gcs_tools.demo``: sim-vehicle + gcs-helix, the paper's helix as a mission),
    without the live view unless ``web`` (``--no-web``: the figures stay comparable with the runs
    before gcs-web; ``docs/web.md`` has the loop figures with the page open)."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "gcs_tools.demo", "--speedup", speedup, "--instance", str(instance),
                            "--out", tmp, *(() if web else ("--no-web",))],
                           cwd=str(REPO_ROOT), env=dict(os.environ, OPENBLAS_NUM_THREADS="1",
                                                                          MAVLINK20="1"),
                           capture_output=True, text=True, timeout=1800)
        wall = time.perf_counter() - t0
        summary = {}
        path = Path(tmp) / "summary.json"
        if path.exists():
            summary = json.loads(path.read_text())
        autopilot_log = Path(tmp) / "stack" / "autopilot.log"
        loop = _loop_stats(autopilot_log.read_text()) if autopilot_log.exists() else {}
        sitl_log = Path(tmp) / "stack" / "sitl.log"
        sitl = _sitl_stats(sitl_log.read_text()) if sitl_log.exists() else {}
    keep = ("rms_distance_m", "max_distance_m", "real_time_factor", "sim_time_s", "wall_time_flight_s",
            "wall_time_total_s")
    out = {"exit_code": r.returncode, "wall_s": wall, **{k: summary.get(k) for k in keep},
           "autopilot_loop": loop, "sitl": sitl}
    if r.returncode != 0:
        out["stderr_tail"] = r.stderr[-1500:]
    return out
