"""Inbound-flood benchmark of ``MavlinkServer.service`` (not a test; run it by hand).

    OPENBLAS_NUM_THREADS=1 MAVLINK20=1 .venv/bin/python -m benchmarks.mavlink_flood [--frames 200000]

A real server (commander, mission store, parameter registry, ``tcpin`` endpoint on a free port)
is serviced every 4 ms (the 250 Hz control frame) while a separate process pushes ``--frames``
frames over one TCP connection as fast as the socket takes them: random bytes, bit-flipped
frames, and CRC-valid frames (COMMAND_LONG to another system, GCS HEARTBEATs, PARAM_REQUEST_READ
and MAV_CMD_GET_MESSAGE_INTERVAL addressed to us, which the vehicle must answer). Reported: the
thread CPU time of each ``service`` call (p50/p99/max, ms) over the flood, its wall time, the
endpoint counters and how long the flood took to pass. Thread CPU time is the figure to compare
(two shared cores: wall time includes waiting for the GIL and for other processes).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

FRAME_S = 0.004


def make_flood(n: int, seed: int = 1) -> bytes:
    rng = random.Random(seed)
    gcs = mavlink.MAVLink(None, 7, 190)
    out = bytearray()
    for i in range(n):
        k = i % 6
        if k == 0:  # random bytes (may contain 0xFD/0xFE start markers)
            out += bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 40)))
        elif k == 1:  # bit-flipped valid frame
            f = bytearray(gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs))
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
            out += f
        elif k == 2:  # CRC-valid, another system's ARM
            out += gcs.command_long_encode(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs)
        elif k == 3:  # CRC-valid GCS heartbeat
            out += gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(gcs)
        elif k == 4:  # CRC-valid, to us, answered with PARAM_VALUE
            out += gcs.param_request_read_encode(1, 1, b"", rng.randrange(40)).pack(gcs)
        else:  # CRC-valid, to us, answered with COMMAND_ACK + MESSAGE_INTERVAL
            out += gcs.command_long_encode(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                           mavlink.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0).pack(gcs)
    return bytes(out)


def _flooder(port: int, n: int, ready: "mp.Event", total: "mp.Value", stop: "mp.Event") -> None:
    data = make_flood(n)
    total.value = len(data)
    s = socket.create_connection(("127.0.0.1", port))
    ready.set()
    for i in range(0, len(data), 65536):
        s.sendall(data[i:i + 65536])
    # keep the connection (closing with replies unread would reset it) and read the replies
    s.settimeout(0.1)
    while not stop.is_set():
        try:
            if not s.recv(65536):
                break
        except socket.timeout:
            pass
    s.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=200_000)
    p.add_argument("--max-s", type=float, default=120.0)
    args = p.parse_args()

    from autopilot.commander import Commander, LinkStatus, NavigationPlanner
    from autopilot.configuration import load_config
    from autopilot.mavlink.endpoint import MavlinkEndpoint
    from autopilot.mavlink.server import MavlinkServer, make_snapshot
    from autopilot.estimator_interface import NavState
    from autopilot.geodesy import HomeGeodesy
    from autopilot.navigation.mission import MissionStore
    from autopilot.param_registry import ParameterRegistry

    cfg = load_config()
    registry = ParameterRegistry(cfg)
    geodesy = HomeGeodesy.from_config(cfg.home)
    nav_cfg = registry.section("navigation")
    store = MissionStore(geodesy, nav_cfg)
    commander = Commander(registry.section("failsafe"), NavigationPlanner(nav_cfg), store)
    url = "tcpin:127.0.0.1:0"
    endpoint = MavlinkEndpoint([url], system_id=1, component_id=1)
    server = MavlinkServer(endpoint, commander, store, registry, geodesy).start()
    port = endpoint.bound_address(url)[1]

    ready = mp.Event()
    total = mp.Value("q", 0)
    stop = mp.Event()
    proc = mp.Process(target=_flooder, args=(port, args.frames, ready, total, stop), daemon=True)
    proc.start()
    ready.wait(30)
    cpu_ms: list[float] = []
    wall_ms: list[float] = []
    t_us = 0
    t_start = time.monotonic()
    next_tick = t_start
    quiet_since = None
    while time.monotonic() - t_start < args.max_s:
        t_us += 4000
        nav = NavState(t_us, np.zeros(3), np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
        commander.step(t_us, nav, LinkStatus(0.0, None))
        w0, c0 = time.perf_counter(), time.thread_time()
        server.service(lambda: make_snapshot(commander, t_us), sim_s=t_us * 1e-6)
        cpu_ms.append(1e3 * (time.thread_time() - c0))
        wall_ms.append(1e3 * (time.perf_counter() - w0))
        # done: the flooder has finished and nothing is left to handle
        pending = endpoint.pending() if hasattr(endpoint, "pending") else len(endpoint._rx)
        if endpoint.stats.rx_bytes >= total.value and not pending:
            quiet_since = quiet_since or time.monotonic()
            if time.monotonic() - quiet_since > 0.2:
                break
        next_tick += FRAME_S
        delay = next_tick - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_tick = time.monotonic()
    elapsed = time.monotonic() - t_start
    stop.set()
    proc.join(5)
    st = endpoint.stats
    server.close()
    c, w = np.array(cpu_ms), np.array(wall_ms)
    result = {
        "frames": args.frames, "flood_bytes": total.value, "service_calls": len(c),
        "elapsed_s": round(elapsed, 2),
        "service_cpu_ms": {"p50": round(float(np.percentile(c, 50)), 3), "p99": round(float(np.percentile(c, 99)), 3),
                           "max": round(float(c.max()), 3)},
        "service_wall_ms": {"p50": round(float(np.percentile(w, 50)), 3), "p99": round(float(np.percentile(w, 99)), 3),
                            "max": round(float(w.max()), 3)},
        "late_frames_pct": round(100.0 * float(np.mean(w > FRAME_S * 1e3)), 2),
        "endpoint": {k: v for k, v in vars(st).items() if v},
        "server": {k: v for k, v in vars(server.counters).items() if v},
    }
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
