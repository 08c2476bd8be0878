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
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from autopilot import plant_link as pl  # noqa: E402
from autopilot.samples import RotorCommand  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats_us(lat_s: list[float]) -> dict:
    a = np.asarray(lat_s) * 1e6
    return {"n": int(a.size), "median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()), "mean_us": float(a.mean())}


# ------------------------------------------------------------------------------------------------

def bench_plant(scenario: str, seconds: float) -> dict:
    from autopilot.configuration import load_config
    from sitl.plant import Plant

    cfg = load_config(scenario)
    plant = Plant(cfg, seed=0)
    omega = np.full(4, plant.vehicle.omega_hover_rad_s)
    for _ in range(50):
        plant.advance(omega)
    n = 0
    t0 = time.perf_counter()
    while True:
        for _ in range(100):
            plant.advance(omega)
        n += 100
        el = time.perf_counter() - t0
        if el >= seconds:
            break
    frames_s = n / el
    truth_t0 = time.perf_counter()
    for _ in range(1000):
        plant.truth()
    truth_us = (time.perf_counter() - truth_t0) / 1000 * 1e6
    # Everything sitl does per lockstep frame except zenoh, with sitl.server's own codec: decode
    # the command, step, encode the sensor frame and the truth (CPU time of this thread).
    from sitl.server import decode_command_fast, encode_sensor_frame_fast, encode_truth_fast

    cmd = pl.encode_rotor_command(RotorCommand(0, 0, omega), instance=0, epoch=1, plant_epoch=1)
    w0 = time.thread_time()
    m = 2000
    for _ in range(m):
        c = decode_command_fast(cmd, 0)
        f = plant.advance(c.command.omega_rad_s)
        encode_sensor_frame_fast(f, 0, 1)
        encode_truth_fast(plant.truth_values(), plant.t_us, plant.on_ground, f.frame, 0, 1)
    work_us = (time.thread_time() - w0) / m * 1e6
    return {"scenario": scenario, "model": cfg.scenario.plant.model, "frames_per_s": frames_s,
            "kernel": plant.use_kernel, "kernel_load_s": plant.kernel_load_s,
            "rk4_only_steps_per_s": bench_rk4(plant, seconds),
            "rk4_steps_per_s": frames_s * plant.steps_per_frame, "steps_per_frame": plant.steps_per_frame,
            "frame_us": 1e6 / frames_s, "truth_us": truth_us, "sitl_frame_work_us": work_us,
            "real_time_factor": frames_s * plant.frame_period_us / 1e6}


def bench_rk4(plant, seconds: float) -> float:
    """RK4 steps per second of the pure-Python rigid-body/paper dynamics alone (no wind, sensors,
    framing; the plant's compiled kernel is not used here).

    The command alternates every frame (as from a controller), so the rotor lag is always active.
    """
    dyn = plant.dynamics
    dyn.ground_enabled = False
    dyn.on_ground = False
    hover = plant.vehicle.omega_hover_rad_s
    cmds = [plant.model.clip_command([hover * 1.0001] * 4), plant.model.clip_command([hover * 0.9999] * 4)]
    spf = plant.steps_per_frame
    f_ext = (0.1, 0.0, -0.05)
    n = 0
    t0 = time.perf_counter()
    while True:
        for k in range(1000):
            dyn.step(cmds[(k // spf) & 1], f_ext)
        n += 1000
        el = time.perf_counter() - t0
        if el >= seconds:
            return n / el


def bench_codec(n: int = 20000) -> dict:
    from autopilot.samples import ImuSample, PositionSample, SensorFrame

    f = SensorFrame(1, 4000, ImuSample(4000, np.zeros(3), np.array([0, 0, 9.81])),
                    PositionSample(4000, np.zeros(3)))
    cmd = RotorCommand(1, 4000, np.full(4, 226.0))
    t0 = time.perf_counter()
    for _ in range(n):
        pl.decode_sensor_frame(pl.encode_sensor_frame(f, instance=0, epoch=1))
    t1 = time.perf_counter()
    for _ in range(n):
        pl.decode_rotor_command(pl.encode_rotor_command(cmd, instance=0, epoch=1, plant_epoch=1))
    t2 = time.perf_counter()
    return {"sensor_encode_decode_us": (t1 - t0) / n * 1e6, "command_encode_decode_us": (t2 - t1) / n * 1e6}


# ------------------------------------------------------------------------------------------------

def _open_client(endpoint: str):
    import zenoh

    return zenoh.open(pl.autopilot_zenoh_config([endpoint], connect_timeout_s=20.0))


def run_echo(listen: str) -> None:
    """Child role: echo every sample of bench/ping to bench/pong until stdin closes."""
    import zenoh

    s = zenoh.open(pl.plant_zenoh_config([listen]))
    pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    s.declare_subscriber("bench/ping", lambda sample: pub.put(sample.payload.to_bytes()))
    print("ready", flush=True)
    sys.stdin.read()
    s.close()


def bench_transport(seconds: float) -> dict:
    import zenoh

    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    child = subprocess.Popen([sys.executable, "-m", "benchmarks.speed", "--role", "echo", "--listen", ep],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=str(REPO_ROOT), text=True)
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("echo child failed to start")
        s = _open_client(ep)
        pub = s.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        lat: list[float] = []
        got = threading.Event()
        state = {"t": 0.0}

        def on_pong(_sample):
            lat.append(time.perf_counter() - state["t"])
            got.set()

        s.declare_subscriber("bench/pong", on_pong)
        payload = b"\0" * pl.SIZES[pl.MSG_COMMAND]
        # wait for the route
        for _ in range(200):
            got.clear()
            state["t"] = time.perf_counter()
            pub.put(payload)
            if got.wait(0.05):
                break
        lat.clear()
        t0 = time.perf_counter()
        n = 0
        while time.perf_counter() - t0 < seconds:
            got.clear()
            state["t"] = time.perf_counter()
            pub.put(payload)
            if not got.wait(1.0):
                break
            n += 1
        el = time.perf_counter() - t0
        s.close()
        out = {"round_trips_per_s": n / el, **_stats_us(lat[:n])}
        return out
    finally:
        try:
            child.stdin.close()
            child.wait(timeout=5)
        except Exception:
            child.kill()


class _Answerer:
    """Minimal lockstep autopilot: answers each new sensor frame from the zenoh callback."""

    def __init__(self, pub, omega: float) -> None:
        self.pub = pub
        self.omega = np.full(4, omega)
        self.epoch = pl.new_epoch()
        self.last_frame = -1
        self.t_sent = None
        self.lat: list[float] = []
        self.answering = True
        self.first = threading.Event()
        self.resends = 0

    def _answer(self, msg) -> None:
        cmd = RotorCommand(msg.frame.frame, msg.frame.t_us, self.omega)
        data = pl.encode_rotor_command(cmd, instance=0, epoch=self.epoch, plant_epoch=msg.epoch)
        self.t_sent = time.perf_counter()
        self.pub.put(data)

    def on_sensors(self, sample) -> None:
        t = time.perf_counter()
        msg = pl.decode_sensor_frame(sample.payload.to_bytes())
        f = msg.frame.frame
        if f <= self.last_frame:
            self.resends += 1
            if self.answering and f == self.last_frame:
                self._answer(msg)
            return
        if self.t_sent is not None and self.last_frame >= 0:
            self.lat.append(t - self.t_sent)
        self.last_frame = f
        self.first.set()
        if self.answering:
            self._answer(msg)


def bench_lockstep(seconds: float, publish_truth: bool, scenario: str) -> dict:
    import zenoh

    from autopilot.configuration import load_config

    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    argv = [sys.executable, "-m", "sitl", "--lockstep", "--scenario", scenario, "--listen", ep,
            "--set", f"link.publish_truth={'true' if publish_truth else 'false'}", "--log-level", "WARNING"]
    errlog = tempfile.TemporaryFile(mode="w+")
    child = subprocess.Popen(argv, cwd=str(REPO_ROOT), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=errlog, text=True)
    try:
        try:
            s = _open_client(ep)
        except Exception:
            child.terminate()
            rc = child.wait(5)
            errlog.seek(0)
            raise RuntimeError(f"cannot reach sitl at {ep}: exit {rc}\n{errlog.read()}") from None
        pub = s.declare_publisher(pl.link_keys().command, congestion_control=zenoh.CongestionControl.BLOCK,
                                  express=True)
        ans = _Answerer(pub, load_config(scenario).vehicle.omega_hover_rad_s)
        s.declare_subscriber(pl.link_keys().sensors, ans.on_sensors)
        if not ans.first.wait(20.0):
            raise RuntimeError("no sensor frame from sitl")
        time.sleep(0.3)  # warm-up
        f0, n0 = ans.last_frame, len(ans.lat)
        t0 = time.perf_counter()
        time.sleep(seconds)
        f1, n1 = ans.last_frame, len(ans.lat)
        el = time.perf_counter() - t0
        ans.answering = False
        lat = ans.lat[n0:n1]
        s.close()
        return {"publish_truth": publish_truth, "round_trips_per_s": (f1 - f0) / el,
                "sim_real_time_factor": (f1 - f0) / load_config(scenario).sensors.imu.rate_hz / el, **_stats_us(lat)}
    finally:
        child.terminate()
        try:
            child.wait(timeout=5)
        except subprocess.TimeoutExpired:
            child.kill()
        errlog.close()


# ------------------------------------------------------------------------------------------------

def _loop_stats(text: str, marker: str = "autopilot stopped:") -> dict:
    """The autopilot's ``LoopStats`` figures from the last log line containing ``marker``."""
    import re

    lines = [ln for ln in text.splitlines() if marker in ln]
    if not lines:
        return {}
    line = lines[-1]
    out: dict = {}
    for key, pat in (("frames", r"frames (\d+)"), ("resends", r"resends (\d+)"),
                     ("plant_restarts", r"plant restarts (\d+)"), ("skipped", r"skipped (\d+)")):
        m = re.search(pat, line)
        if m:
            out[key] = int(m.group(1))
    m = re.search(r"loop step ms p50 ([0-9.]+) p99 ([0-9.]+) max ([0-9.]+)", line)
    if m:
        out.update(step_ms_p50=float(m.group(1)), step_ms_p99=float(m.group(2)), step_ms_max=float(m.group(3)))
    c = re.search(r"cpu ms p50 ([0-9.]+) p99 ([0-9.]+)", line)
    if c:
        out["step_cpu_ms_p50"], out["step_cpu_ms_p99"] = float(c.group(1)), float(c.group(2))
    return out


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

    zport, mport = _free_port(), _free_port()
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
    procs = [subprocess.Popen(sitl_cmd, cwd=str(REPO_ROOT), env=env, stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=logs[0], start_new_session=True)]
    procs.append(subprocess.Popen(ap_cmd, cwd=str(REPO_ROOT), env=env, stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=logs[1], start_new_session=True))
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
        res["command_ack"] = _stats_us(rtt)
    finally:
        if v is not None:
            v.close()
        res["sitl_cpu_s"] = _proc_cpu_s(procs[0].pid)
        res["autopilot_cpu_s"] = _proc_cpu_s(procs[1].pid)
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, 9)
                p.wait()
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


def bench_helix(speedup: str = "max", instance: int = 9) -> dict:
    """The main job (``gcs_tools.demo``: sim-vehicle + gcs-helix, the paper's helix as a mission)."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "gcs_tools.demo", "--speedup", speedup, "--instance", str(instance),
                            "--out", tmp], cwd=str(REPO_ROOT), env=dict(os.environ, OPENBLAS_NUM_THREADS="1",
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
                        "helix main job, in-process loop), printed as JSON (about 5 minutes)")
    p.add_argument("--role", choices=["bench", "echo"], default="bench", help=argparse.SUPPRESS)
    p.add_argument("--listen", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.role == "echo":
        run_echo(args.listen)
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
