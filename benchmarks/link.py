"""Link speed: zenoh ping-pong between two processes (the floor under any lockstep rate) and
lockstep round trips against a real ``sitl`` child (part of ``python -m benchmarks``).

``python -m benchmarks.link --listen ENDPOINT`` is the echo peer of the ping-pong."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from autopilot import plant_link as pl  # noqa: E402
from autopilot.samples import RotorCommand  # noqa: E402
from benchmarks.common import REPO_ROOT, free_port, stats_us  # noqa: E402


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

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    child = subprocess.Popen([sys.executable, "-m", "benchmarks.link", "--listen", ep],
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
        out = {"round_trips_per_s": n / el, **stats_us(lat[:n])}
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

    port = free_port()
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
                "sim_real_time_factor": (f1 - f0) / load_config(scenario).sensors.imu.rate_hz / el, **stats_us(lat)}
    finally:
        child.terminate()
        try:
            child.wait(timeout=5)
        except subprocess.TimeoutExpired:
            child.kill()
        errlog.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.link", description="the zenoh echo peer of the ping-pong")
    p.add_argument("--listen", required=True, help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447")
    run_echo(p.parse_args(argv).listen)
    return 0


if __name__ == "__main__":
    sys.exit(main())
