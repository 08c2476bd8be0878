"""Cost per vehicle: the lockstep stack's speed with 1, 2, 4 vehicles (``python -m benchmarks.fleet``).

For each count N (``--counts 1 2 4``) one fleet is started exactly as a user starts it,
``python -m sitl.sim_vehicle --count N --speedup max`` (``--speedup``: another pace; free localhost ports: ``--mavlink
tcpin:127.0.0.1:P`` shifted +10 per vehicle, ``--set link.base_port=Z``). Every vehicle is
connected over its own TCP link and, all at once (one thread per vehicle), put in GUIDED, armed,
taken off to ``--alt-m`` and left to settle 5 s of simulated time. Then all of them hover through
one common wall-clock window (``--window-s``); per vehicle:

* ``real_time_factor``: simulated seconds it advanced in the window / window wall seconds
  (its ATTITUDE ``time_boot_ms``, which is the plant's simulated time);
* ``cpu_cores``: CPU seconds its sitl and autopilot processes used in the window / wall seconds;
* the autopilot's loop-step figures over the window (SIGUSR1 at both ends, the ``loop window:``
  log line, as ``benchmarks.stack`` reads it) and the plant's final counters.

Fleet figures: ``aggregate_real_time_factor`` = the sum over vehicles (vehicle-seconds simulated
per wall second), ``min``/``max`` per vehicle, ``cpu_cores`` of the fleet's processes together,
``machine_busy_cores`` (the whole machine's busy CPU in the window, /proc/stat) and
``other_busy_cores`` (the difference: this benchmark's own ground-station threads and any other
work on the machine), and the 1-minute load average before the fleet started and at the end of
the window. Lockstep keeps every vehicle correct whatever the load; only
its speed changes.

``--json FILE`` writes every figure. The function :func:`bench_fleet` is what ``python -m
benchmarks`` can call.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from benchmarks.common import REPO_ROOT, free_port  # noqa: E402
from benchmarks.stack import _loop_stats, _proc_cpu_s, _sitl_stats  # noqa: E402
from sitl.process_group import kill_pids, start_group, stop_group  # noqa: E402

#: Simulated settling time after the takeoff before the window opens (s): the takeoff counts as
#: done 0.3 m below the target; let the climb finish.
SETTLE_SIM_S = 5.0


def _port_in_use(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
        return False


def _free_run(count: int, step: int) -> int:
    """A port P with P, P + step, ..., P + (count-1) step free a moment ago."""
    for _ in range(100):
        p = free_port()
        ports = [p + step * k for k in range(1, count)]
        if all(q <= 65535 and not _port_in_use(q) for q in ports):
            return p
    raise RuntimeError("no free port run")


def _machine_busy_s() -> float | None:
    """CPU seconds the whole machine has been busy since boot (all CPUs; Linux /proc/stat)."""
    try:
        with open("/proc/stat") as fh:
            f = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = f[3] + (f[4] if len(f) > 4 else 0)  # idle + iowait
    return (sum(f[:8]) - idle) / os.sysconf("SC_CLK_TCK")


class _Pilot(threading.Thread):
    """Takes one connected vehicle off, then keeps pumping its link (latest simulated time)."""

    def __init__(self, index: int, vehicle, alt_m: float, stop: threading.Event) -> None:
        super().__init__(daemon=True, name=f"vehicle-{index}")
        self.index, self.vehicle, self.alt_m = index, vehicle, alt_m
        self.ready = threading.Event()  # hovering, settled (or failed: see error)
        self.stop_event = stop
        self.sim_s = -1.0
        self.error: str | None = None
        self.hover_alt_m: float | None = None

    def run(self) -> None:
        v = self.vehicle
        try:
            def sim_s() -> float:
                m = v.last("ATTITUDE") or v.last("LOCAL_POSITION_NED")
                return -1.0 if m is None else m.time_boot_ms * 1e-3

            v.wait_for(lambda: sim_s() >= 0.0, 60.0, "state telemetry")
            v.set_mode("GUIDED")
            v.arm_when_ready(timeout_s=300.0)
            v.takeoff(self.alt_m, wait_s=300.0, tol_m=0.3)
            s0 = sim_s()
            v.wait_for(lambda: sim_s() - s0 >= SETTLE_SIM_S, 300.0, "settling after the takeoff")
        except Exception as e:  # reported in the result
            self.error = f"{type(e).__name__}: {e}"
            self.ready.set()
            return
        try:
            # keep reading while the others get ready: a link left unread would hold a backlog of
            # old telemetry, and the window's first simulated time would be stale
            self.sim_s = sim_s()
            self.ready.set()
            while not self.stop_event.is_set():
                v.recv(0.05)
                self.sim_s = sim_s()
            lp = v.local_position()
            self.hover_alt_m = None if lp is None else lp.enu_m[2]
        except Exception as e:
            self.error = f"{type(e).__name__}: {e}"


def bench_fleet(count: int, window_s: float = 30.0, alt_m: float = 5.0, scenario: str = "ground-start",
                base_instance: int = 0, speedup: str = "max", keep_logs: Path | None = None) -> dict:
    """One fleet of ``count`` vehicles hovering together (see the module docstring).

    ``keep_logs``: keep the fleet's logs in ``keep_logs/fleet-<count>/`` (default: a temporary
    directory, removed). ``speedup``: sim-vehicle's ``--speedup`` (``max``: unpaced lockstep, the cost figure; a number
    N: whether every vehicle holds N x real time).
    """
    mport = _free_run(count, 10)
    zport = _free_run(count, 1)
    tmp = tempfile.TemporaryDirectory(prefix="bench-fleet-")
    log_dir = Path(tmp.name) if keep_logs is None else keep_logs / f"fleet-{count}"
    log_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MAVLINK20="1", PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "sitl.sim_vehicle", "--count", str(count), "--instance", str(base_instance),
           "--speedup", str(speedup), "--scenario", scenario, "--mavlink", f"tcpin:127.0.0.1:{mport}",
           "--set", f"link.base_port={zport - base_instance}", "--log", str(log_dir)]
    res: dict = {"count": count, "speedup": str(speedup), "window_s": window_s, "alt_m": alt_m, "scenario": scenario,
                 "load_avg_1min_before": os.getloadavg()[0], "cpu_count": os.cpu_count()}
    out_path = log_dir / "sim-vehicle.out"
    with open(out_path, "w") as out:
        sim = start_group(cmd, cwd=REPO_ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)
    pilots: list[_Pilot] = []
    links: list = []
    stop = threading.Event()
    pids: dict[int, tuple[int, int]] = {}
    try:
        rx = re.compile(r"vehicle (\d+) sysid \d+ sitl pid (\d+), autopilot pid (\d+)" if count > 1
                        else r"sitl pid (\d+), autopilot pid (\d+)")
        deadline = time.monotonic() + 120.0
        while len(pids) < count:
            text = out_path.read_text()
            for m in rx.finditer(text):
                if count > 1:
                    pids[int(m.group(1)) - base_instance] = (int(m.group(2)), int(m.group(3)))
                else:
                    pids[0] = (int(m.group(1)), int(m.group(2)))
            if sim.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"sim-vehicle did not start its fleet:\n{text[-2000:]}")
            time.sleep(0.2)
        from gcs_tools import api

        t_start = time.perf_counter()
        # connected one after the other in this thread: gcs_tools' connect() silences pymavlink by
        # swapping sys.stdout, which is not safe from several threads at once
        for k in range(count):
            links.append(api.connect(f"tcp:127.0.0.1:{mport + 10 * k}", timeout_s=120.0))
        pilots = [_Pilot(k, links[k], alt_m, stop) for k in range(count)]
        for p in pilots:
            p.start()
        for p in pilots:
            p.ready.wait(timeout=max(1.0, 900.0 - (time.perf_counter() - t_start)))
        errors = [f"vehicle {p.index}: {p.error or 'not ready in time'}" for p in pilots
                  if p.error or not p.ready.is_set()]
        if errors:
            raise RuntimeError("; ".join(errors))
        res["takeoff_wall_s"] = time.perf_counter() - t_start
        time.sleep(2.0)  # every link read up to now
        for _, ap in pids.values():
            os.kill(ap, signal.SIGUSR1)  # open the autopilots' loop windows
        w0 = time.perf_counter()
        sim0 = [p.sim_s for p in pilots]
        cpu0 = {k: [_proc_cpu_s(pid) for pid in pair] for k, pair in pids.items()}
        busy0 = _machine_busy_s()
        time.sleep(window_s)
        busy1 = _machine_busy_s()
        w1 = time.perf_counter()
        sim1 = [p.sim_s for p in pilots]
        cpu1 = {k: [_proc_cpu_s(pid) for pid in pair] for k, pair in pids.items()}
        for _, ap in pids.values():
            os.kill(ap, signal.SIGUSR1)
        res["load_avg_1min_window_end"] = os.getloadavg()[0]
        wall = w1 - w0
        if busy0 is not None and busy1 is not None:
            res["machine_busy_cores"] = (busy1 - busy0) / wall
        vehicles = []
        for k, p in enumerate(pilots):
            cpu = [None if a is None or b is None else b - a for a, b in zip(cpu0[k], cpu1[k])]
            vehicles.append({"index": k, "instance": base_instance + k, "sim_s": sim1[k] - sim0[k],
                             "real_time_factor": (sim1[k] - sim0[k]) / wall,
                             "sitl_cpu_cores": None if cpu[0] is None else cpu[0] / wall,
                             "autopilot_cpu_cores": None if cpu[1] is None else cpu[1] / wall})
        res["window_wall_s"] = wall
        res["vehicles"] = vehicles
        time.sleep(0.5)
    finally:
        stop.set()
        for p in pilots:
            p.join(timeout=10.0)
        for v in links:
            v.close()
        stop_group(sim, signal_first=signal.SIGINT, timeout_s=30.0, whole_group=True, kill_wait_s=None)
        # only the children sim-vehicle left (normally gone by now)
        kill_pids([pid for pair in pids.values() for pid in pair], wait_s=0.0)
    for k, p in enumerate(pilots):
        if p.error and "vehicles" in res:
            res["vehicles"][k]["error"] = p.error
        if "vehicles" in res:
            res["vehicles"][k]["hover_alt_m"] = p.hover_alt_m
            sub = log_dir / (f"vehicle-{base_instance + k}" if count > 1 else "")
            ap_log = (sub / "autopilot.log").read_text(errors="replace") if (sub / "autopilot.log").exists() else ""
            sitl_log = (sub / "sitl.log").read_text(errors="replace") if (sub / "sitl.log").exists() else ""
            res["vehicles"][k]["autopilot_loop_window"] = _loop_stats(ap_log, "loop window:")
            res["vehicles"][k]["sitl"] = _sitl_stats(sitl_log)
    tmp.cleanup()
    if "vehicles" in res:
        rtf = [v["real_time_factor"] for v in res["vehicles"]]
        res["aggregate_real_time_factor"] = sum(rtf)
        res["min_real_time_factor"] = min(rtf)
        res["max_real_time_factor"] = max(rtf)
        cores = [c for v in res["vehicles"] for c in (v["sitl_cpu_cores"], v["autopilot_cpu_cores"]) if c is not None]
        res["cpu_cores"] = sum(cores)
        if "machine_busy_cores" in res:  # everything else: the benchmark itself and other work on the machine
            res["other_busy_cores"] = res["machine_busy_cores"] - res["cpu_cores"]
    return res


def print_fleet(r: dict) -> None:
    if "vehicles" not in r:
        print(f"  {r['count']} vehicles: failed: {r.get('error')}")
        return
    per = ", ".join(f"x{v['real_time_factor']:.2f}" for v in r["vehicles"])
    print(f"  {r['count']} vehicle{'s' if r['count'] > 1 else ' '}: aggregate x{r['aggregate_real_time_factor']:.2f} "
          f"vehicle-s per wall s; per vehicle {per} (min x{r['min_real_time_factor']:.2f}); "
          f"fleet {r['cpu_cores']:.2f} CPU cores, everything else {r.get('other_busy_cores', float('nan')):.2f}; "
          f"load avg {r['load_avg_1min_before']:.2f} before, "
          f"{r['load_avg_1min_window_end']:.2f} at the end ({r['window_wall_s']:.1f} s window)")
    for v in r["vehicles"]:
        lw = v.get("autopilot_loop_window") or {}
        step = f", loop step p50 {lw['step_ms_p50']:.2f} ms p99 {lw['step_ms_p99']:.2f} ms" if lw else ""
        print(f"      instance {v['instance']}: x{v['real_time_factor']:.2f} ({v['sim_s']:.1f} s simulated), "
              f"sitl {v['sitl_cpu_cores']:.2f} + autopilot {v['autopilot_cpu_cores']:.2f} cores{step}"
              + (f"  ERROR {v['error']}" if v.get("error") else ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.fleet", description=__doc__.split("\n")[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[1, 2, 4], help="fleet sizes (default 1 2 4)")
    ap.add_argument("--window-s", type=float, default=30.0, help="common hover window, wall seconds (default 30)")
    ap.add_argument("--alt-m", type=float, default=5.0, help="hover height, m (default 5)")
    ap.add_argument("--scenario", default="ground-start")
    ap.add_argument("--speedup", default="max",
                    help="sim-vehicle --speedup (default max; e.g. 1 to see whether every vehicle holds real time)")
    ap.add_argument("--json", type=Path, default=None, help="write every figure to this file")
    ap.add_argument("--keep-logs", type=Path, default=None, metavar="DIR",
                    help="keep every fleet's logs in DIR/fleet-<N>/ (sim-vehicle --log layout)")
    a = ap.parse_args(argv)
    if any(n < 1 for n in a.counts):
        ap.error("--counts must be >= 1")
    print(f"fleet: lockstep --speedup {a.speedup}, hover at {a.alt_m:g} m, {os.cpu_count()} CPUs", flush=True)
    results = []
    for n in a.counts:
        try:
            r = bench_fleet(n, a.window_s, a.alt_m, a.scenario, speedup=a.speedup, keep_logs=a.keep_logs)
        except Exception as e:
            r = {"count": n, "error": f"{type(e).__name__}: {e}"}
        results.append(r)
        print_fleet(r)
        sys.stdout.flush()
    if a.json:
        a.json.write_text(json.dumps({"fleet": results}, indent=2) + "\n")
    return 0 if all("vehicles" in r for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
