"""A small fake vehicle for the ground-station tests: the MAVLink a vehicle sends while it flies
the helix, the MPC's plan included, made up exactly (no plant, no controller).

- :func:`helix_flight` : the messages of a flight along a :class:`~gcs_tools.helix_path.Helix`,
  each with its vehicle time (s), for .tlog files and for :class:`FakeVehicle`;
- :class:`FakeVehicle` : a TCP MAVLink endpoint on a free loopback port (``tcp:127.0.0.1:PORT``)
  that streams such a flight in a loop (vehicle time runs ``speedup`` x the wall clock) and answers
  the protocols a ground station uses: HEARTBEAT, COMMAND_LONG (arm, take off, mission start,
  land, INJECT_FAILURE after ``SYS_FAILURE_EN`` = 1), PARAM_SET / PARAM_REQUEST_READ /
  PARAM_REQUEST_LIST, MISSION_REQUEST_LIST (an empty mission). Encoding and parsing are
  pymavlink's. It stops with :meth:`FakeVehicle.close` (the test's fixture calls it).

The plan has :data:`PLAN_POINTS` points, point i the helix position (i + 1) * horizon / N ahead
of the vehicle, which flies the helix exactly: a test knows where every point must be.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs_tools.helix_path import Helix  # noqa: E402

m = mavutil.mavlink
PLAN_POINTS = 5
PLAN_HORIZON_S = 0.4
HOME = (47.397742, 8.545594, 488.0)  # lat deg, lon deg, alt m AMSL
MODE_AUTO, MODE_GUIDED, MODE_LAND = 3, 4, 9


def rotor_message(mav: Any, t_s: float, rpm: list[float]) -> Any:
    """The rotor speeds as the project's vehicle sends them: ACTUATOR_OUTPUT_STATUS, rotors 1..4
    in rad/s (``docs/mavlink.md``)."""
    rad_s = [r * 2.0 * math.pi / 60.0 for r in rpm]
    return mav.actuator_output_status_encode(int(t_s * 1e6), 0b1111, rad_s + [0.0] * 28)


def helix_flight(helix: Helix, dt_s: float = 0.1, sysid: int = 1, mode: int = MODE_AUTO,
                 armed: bool = True) -> list[tuple[float, Any]]:
    """(vehicle time s, message) of a flight exactly on ``helix`` from helix time 0 to its end,
    every ``dt_s``: LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, ATTITUDE, the plan, DIST_ACC,
    THR_GAIN, rotor speeds; HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE and HOME_POSITION every
    second, a STATUSTEXT after the first HEARTBEAT. Vehicle time starts at 10 s (time since boot)."""
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out: list[tuple[float, Any]] = []
    t_boot0 = 10.0
    base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    sensors = m.MAV_SYS_STATUS_SENSOR_3D_GYRO | m.MAV_SYS_STATUS_SENSOR_GPS | m.MAV_SYS_STATUS_PREARM_CHECK
    for k, th in enumerate(np.arange(0.0, helix.duration_s + 1e-9, dt_s)):
        t = t_boot0 + float(th)
        tb = int(round(t * 1000))
        e, n, u = helix.position_enu_m(np.array([th]))[0]
        ahead = helix.position_enu_m(th + PLAN_HORIZON_S * np.arange(1, PLAN_POINTS + 1) / PLAN_POINTS)
        if k % round(1.0 / dt_s) == 0:
            out.append((t, mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, base, mode,
                                                m.MAV_STATE_ACTIVE)))
            out.append((t, mav.sys_status_encode(sensors, sensors, sensors, 100, 0, -1, -1, 0, 0, 0, 0, 0, 0)))
            out.append((t, mav.extended_sys_state_encode(0, m.MAV_LANDED_STATE_IN_AIR)))
            out.append((t, mav.home_position_encode(int(HOME[0] * 1e7), int(HOME[1] * 1e7), int(HOME[2] * 1000),
                                                    0, 0, 0, [1, 0, 0, 0], 0, 0, 0)))
            if k == 0:
                out.append((t, mav.statustext_encode(m.MAV_SEVERITY_INFO, b"Mission started")))
        out.append((t, mav.local_position_ned_encode(tb, n, e, -u, 0.0, 0.0, 0.0)))
        out.append((t, mav.position_target_local_ned_encode(tb, m.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                            n, e, -u, 0, 0, 0, 0, 0, 0, 0, 0)))
        out.append((t, mav.attitude_encode(tb, 0.01, -0.02, float(th) / 2.0, 0.0, 0.0, 0.5)))
        nan5 = [math.nan] * PLAN_POINTS
        out.append((t, mav.trajectory_representation_waypoints_encode(
            int(t * 1e6), PLAN_POINTS, [float(a[1]) for a in ahead], [float(a[0]) for a in ahead],
            [float(-a[2]) for a in ahead], [0.0] * 5, [0.0] * 5, [0.0] * 5, nan5, nan5, nan5,
            [0.0] * 5, nan5, [65535] * 5)))
        out.append((t, mav.debug_vect_encode(b"DIST_ACC", int(t * 1e6), 0.1, -0.2, 0.05)))
        out.append((t, mav.named_value_float_encode(tb, b"THR_GAIN", 1.02)))
        out.append((t, rotor_message(mav, t, [6000.0 + 10 * j for j in range(4)])))
    for _, msg in out:  # packed: the header (system, component) is what a receiver reads
        msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
    return out


def write_tlog(path: Any, flight: list[tuple[float, Any]], t_wall0_s: float = 1_790_000_000.0) -> None:
    """A .tlog of ``flight`` (each message at wall time ``t_wall0_s`` + its vehicle time)."""
    from gcs_tools.record import TlogWriter

    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    w = TlogWriter(path)
    try:
        for t, msg in flight:
            mav.srcSystem = msg.get_srcSystem() or 1
            msg.pack(mav)
            mav.seq = (mav.seq + 1) % 256
            w.write(msg, t_wall0_s + t)
    finally:
        w.close()


@dataclass
class _Client:
    sock: socket.socket
    mav: Any
    lock: threading.Lock = field(default_factory=threading.Lock)


class FakeVehicle:
    """A MAVLink vehicle on ``tcp:127.0.0.1:<port>`` streaming :func:`helix_flight` (see the
    module docstring). ``params`` holds the parameters it answers (name -> value);
    ``commands`` every COMMAND_LONG it received (command id, params)."""

    def __init__(self, helix: Helix | None = None, sysid: int = 1, speedup: float = 1.0) -> None:
        self.helix = helix or Helix(20.0, 1.0)
        self.sysid = sysid
        self.speedup = speedup
        self.flight = helix_flight(self.helix, sysid=sysid)
        self.params: dict[str, float] = {"SIM_WIND_SPD": 0.0, "SIM_WIND_DIR": 0.0, "SIM_GUST_SPD": 0.0,
                                         "SYS_FAILURE_EN": 0.0}
        self.commands: list[tuple[int, list[float]]] = []
        self.armed = True
        self.mode = MODE_AUTO
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._srv.bind(("127.0.0.1", 0))
        self._srv.listen(4)
        self._srv.settimeout(0.1)
        self.port = int(self._srv.getsockname()[1])
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._accept, name="fake-accept", daemon=True),
                         threading.Thread(target=self._stream, name="fake-stream", daemon=True)]
        for t in self._threads:
            t.start()

    @property
    def connect_string(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    # -- plumbing ----------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the threads and close every socket (bounded: each thread wakes every 0.1 s)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        with self._lock:
            for c in self._clients:
                c.sock.close()
            self._clients.clear()
        self._srv.close()

    def __enter__(self) -> "FakeVehicle":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                sock, _ = self._srv.accept()
            except (socket.timeout, OSError):
                continue
            sock.settimeout(0.1)
            c = _Client(sock, m.MAVLink(None, srcSystem=self.sysid, srcComponent=1))
            c.mav.robust_parsing = True
            with self._lock:
                self._clients.append(c)
            threading.Thread(target=self._read, args=(c,), name="fake-read", daemon=True).start()

    def _send(self, c: _Client, msg: Any) -> None:
        with c.lock:
            try:
                c.sock.sendall(msg.pack(c.mav))
            except OSError:
                pass
            c.mav.seq = (c.mav.seq + 1) % 256

    def _broadcast(self, msg: Any) -> None:
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            self._send(c, msg)

    def _stream(self) -> None:
        t_wall0 = time.monotonic()
        t_first, t_last = self.flight[0][0], self.flight[-1][0]
        i, lap = 0, 0
        while not self._stop.is_set():
            t, msg = self.flight[i]
            due = t_wall0 + (lap * (t_last - t_first + 0.1) + t - t_first) / self.speedup
            wait = due - time.monotonic()
            if wait > 0:
                self._stop.wait(min(wait, 0.1))
                continue
            if msg.get_type() == "HEARTBEAT":
                base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                msg = m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, base, self.mode,
                                                  m.MAV_STATE_ACTIVE, 3)
            self._broadcast(msg)
            i += 1
            if i == len(self.flight):
                i, lap = 0, lap + 1

    # -- protocols ---------------------------------------------------------------------------
    def _read(self, c: _Client) -> None:
        while not self._stop.is_set():
            try:
                data = c.sock.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            if not data:
                return
            for msg in c.mav.parse_buffer(data) or []:
                self._handle(c, msg)

    def _param_value(self, name: str) -> Any:
        names = sorted(self.params)
        return m.MAVLink_param_value_message(name.encode(), float(self.params[name]), m.MAV_PARAM_TYPE_REAL32,
                                             len(names), names.index(name))

    def _handle(self, c: _Client, msg: Any) -> None:
        t = msg.get_type()
        if t == "PARAM_SET":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in self.params:
                self.params[name] = float(msg.param_value)
                self._broadcast(self._param_value(name))
        elif t == "PARAM_REQUEST_READ":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in self.params:
                self._send(c, self._param_value(name))
        elif t == "PARAM_REQUEST_LIST":
            for name in sorted(self.params):
                self._send(c, self._param_value(name))
        elif t == "MISSION_REQUEST_LIST":
            self._send(c, m.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0, 0, 0))
        elif t == "COMMAND_LONG":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
            self.commands.append((int(msg.command), p))
            result = m.MAV_RESULT_ACCEPTED
            if msg.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = p[0] == 1.0
            elif msg.command == m.MAV_CMD_DO_SET_MODE:
                self.mode = int(p[1])
            elif msg.command == m.MAV_CMD_MISSION_START:
                self.mode = MODE_AUTO
            elif msg.command == m.MAV_CMD_NAV_LAND:
                self.mode = MODE_LAND
            elif msg.command == m.MAV_CMD_NAV_TAKEOFF:
                self.mode = MODE_GUIDED
            elif msg.command == m.MAV_CMD_INJECT_FAILURE:
                result = m.MAV_RESULT_ACCEPTED if self.params["SYS_FAILURE_EN"] == 1.0 else m.MAV_RESULT_DENIED
            self._send(c, m.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                        msg.get_srcComponent()))
