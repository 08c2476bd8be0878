"""Third-party ground stations fly missions against the real stack (MAVSDK, MAVProxy).

Each test starts its own ``sim-vehicle`` (``ground-start``, lockstep paced ``--speedup 10``) on
free localhost ports (``helpers.stack.SimVehicle``: one ``tcpin`` MAVLink endpoint, which
takes several clients at once) and flies a square at 3 m (2 m sides in the default tier, 5 m
in the soak tier) with a real client:

* **MAVSDK** (the ``mavsdk`` 4.x wheel: the native C++ MAVSDK through ctypes, no gRPC and no
  ``mavsdk_server`` process; the 3.x ``System(mavsdk_server_address=..., port=...)`` API is gone).
  It connects with ``tcpout://127.0.0.1:<port>`` to the vehicle's ``tcpin`` endpoint, waits for
  the health checks (global position, home position, armable), uploads five waypoints with the
  Mission plugin (MISSION_ITEM_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT), arms, starts the mission
  (MAVSDK sends the PX4-style DO_SET_MODE AUTO/MISSION), waits for ``is_mission_finished``, then
  commands RTL and waits for the landing and the automatic disarm.
* **MAVProxy** (``mavproxy.py``, installed ``--no-deps``) as a subprocess driven through its
  stdin, exactly as a user types: ``wp load`` of a QGC WPL 110 file with a Mission Planner home row
  0 (``docs/missions.md``, home-row rule), ``mode guided``, ``arm throttle``, ``takeoff 3``,
  ``mode auto``; the file's last item is NAV_LAND, so the mission completes on touchdown and the
  vehicle disarms by itself. (``--non-interactive`` would make MAVProxy ignore stdin, so it runs
  in its normal interactive mode with a pipe for stdin.)

A separate pymavlink connection on the same endpoint (:class:`Watcher`, system id 250) records
the vehicle's own reports: HEARTBEAT (mode, armed), MISSION_CURRENT (``mission_state``
COMPLETE), MISSION_ITEM_REACHED, EXTENDED_SYS_STATE (landed state), STATUSTEXT and the simulated
``time_boot_ms``. Assertions: the mission completed, every item was reached, the truth track
(``truth.csv``) passed every corner, the vehicle ended landed and disarmed. Printed, not
asserted: simulated vs wall time of the flight (the achieved speed-up; the shared 2-core machine
often gives less than the requested 10x) and the plant's answered-frame count (``sitl.log``:
``stopped at frame N ... accepted=M``).

A test skips only if its client cannot be imported or started on this machine (missing package,
library that does not load); a client that runs and fails is a failure.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink import mavutil

from helpers.processes import ProcessManager
from helpers.stack import SimVehicle, Truth
from sitl.process_group import start_group, stop_group

pytestmark = [pytest.mark.integration]

SPEEDUP = "10"
#: Wall-clock limit of one flight (s). The square is ~50-60 s simulated; at the slowest rate seen
#: on the shared machine (~0.6x real time while other jobs run) that is ~100 s wall; 3x margin.
FLIGHT_WALL_LIMIT_S = 300.0
TEST_TIMEOUT_S = FLIGHT_WALL_LIMIT_S + 120.0
HEALTH_LIMIT_S = 60.0

#: config/home.toml
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 47.397742, 8.545594, 488.0
#: The square's side (m): 5 m in the soak tier; the default tier's smoke flies a 2 m square
#: (the same mission shape and checks, a third of the flight time).
SIDES_M = [pytest.param(2.0, id="2m"), pytest.param(5.0, id="5m", marks=pytest.mark.soak)]
ALT_M = 3.0


def square_ne(side_m: float) -> list[tuple[float, float]]:
    """The square's corners, (north, east) metres from home, in flying order (back to the start)."""
    return [(0.0, 0.0), (side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0)]
#: How close the truth track must come to every corner (m).
CORNER_TOL_M = 0.5

_M_PER_DEG_LAT = 111_320.0


def ne_to_latlon(north_m: float, east_m: float) -> tuple[float, float]:
    """Small-offset conversion around home (plenty for 5 m: error well below a centimetre)."""
    return (HOME_LAT_DEG + north_m / _M_PER_DEG_LAT,
            HOME_LON_DEG + east_m / (_M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT_DEG))))


# ---------------------------------------------------------------------------------------------
# The watcher: the vehicle's own reports over a second connection
# ---------------------------------------------------------------------------------------------


class Watcher:
    """A pymavlink connection read in a background thread; thread-safe snapshot of the state."""

    def __init__(self, connect_string: str, source_system: int = 250) -> None:
        self.conn = mavutil.mavlink_connection(connect_string, source_system=source_system,
                                               source_component=mavutil.mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.armed = False
        self.custom_mode: int | None = None
        self.heartbeats = 0
        self.mission_state = 0
        self.mission_seq = -1
        self.mission_total = 0
        self.reached: list[int] = []
        self.landed_state: int | None = None
        self.rel_alt_m: float | None = None
        self.time_boot_ms = 0
        self.statustexts: list[str] = []
        self.complete_sim_ms: int | None = None
        self.thread = threading.Thread(target=self._run, name="watcher", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self.stop_event.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                try:
                    self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                                 mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                except OSError:
                    pass
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                time.sleep(0.1)
                continue
            if m is None or m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
                continue
            self._handle(m)

    def _handle(self, m) -> None:
        t = m.get_type()
        with self.lock:
            tb = getattr(m, "time_boot_ms", None)
            if isinstance(tb, int) and tb > self.time_boot_ms:
                self.time_boot_ms = tb
            if t == "HEARTBEAT":
                self.heartbeats += 1
                self.armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.custom_mode = m.custom_mode
            elif t == "MISSION_CURRENT":
                self.mission_seq, self.mission_total = m.seq, m.total
                self.mission_state = getattr(m, "mission_state", 0)
                if self.mission_state == mavutil.mavlink.MISSION_STATE_COMPLETE and self.complete_sim_ms is None:
                    self.complete_sim_ms = self.time_boot_ms
            elif t == "MISSION_ITEM_REACHED":
                self.reached.append(m.seq)
            elif t == "EXTENDED_SYS_STATE":
                self.landed_state = m.landed_state
            elif t == "GLOBAL_POSITION_INT":
                self.rel_alt_m = m.relative_alt / 1000.0
            elif t == "STATUSTEXT":
                self.statustexts.append(m.text)
                if m.text.startswith("Mission complete") and self.complete_sim_ms is None:
                    self.complete_sim_ms = self.time_boot_ms

    def get(self, name: str):
        with self.lock:
            value = getattr(self, name)
            return list(value) if isinstance(value, list) else value

    def wait(self, predicate, timeout_s: float, what: str, extra=lambda: "") -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if predicate(self):
                    return
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}; "
                             f"{self.summary()}\n{extra()}")

    def summary(self) -> str:
        with self.lock:
            return (f"armed={self.armed} mode={self.custom_mode} mission seq={self.mission_seq}/"
                    f"{self.mission_total} state={self.mission_state} reached={self.reached} "
                    f"landed_state={self.landed_state} alt={self.rel_alt_m} sim_ms={self.time_boot_ms} "
                    f"texts={self.statustexts[-12:]}")

    def close(self) -> None:
        self.stop_event.set()
        self.thread.join(timeout=2.0)
        self.conn.close()


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------


_STOPPED_RX = re.compile(r"stopped at frame (\d+) t=([\d.]+) s; accepted=(\d+)")


def plant_frames(stack: SimVehicle) -> dict:
    """The plant's last words (``sitl.log``): frames run, simulated time, commands accepted."""
    log = stack.log_dir / "sitl.log"
    text = log.read_text(errors="replace") if log.exists() else ""
    m = None
    for m in _STOPPED_RX.finditer(text):
        pass
    if m is None:
        return {}
    return {"frames": int(m.group(1)), "plant_sim_s": float(m.group(2)), "accepted": int(m.group(3))}


def check_corners(stack: SimVehicle, side_m: float) -> list[float]:
    """Closest approach (m) of the truth track to every corner of the square at ALT_M."""
    truth = Truth.read(stack.truth_csv)
    out = []
    for north, east in square_ne(side_m):
        d = np.linalg.norm(truth.pos_m - np.array([east, north, ALT_M]), axis=1)  # ENU
        out.append(float(d.min()))
    return out


def report(name: str, stack: SimVehicle, watcher_info: dict, wall_s: float, sim_s: float,
           stack_wall_s: float, side_m: float) -> dict:
    frames = plant_frames(stack)
    corners = check_corners(stack, side_m)
    fig = {"client": name, "mission_complete": watcher_info["complete"], "flight_sim_s": sim_s,
           "flight_wall_s": wall_s, "achieved_factor": sim_s / wall_s if wall_s > 0 else float("nan"),
           "stack_wall_s": stack_wall_s, **frames,
           "stack_factor": frames.get("plant_sim_s", float("nan")) / stack_wall_s,
           "corner_miss_m": [round(c, 3) for c in corners]}
    print(f"\n[gcs] {name}: mission complete={fig['mission_complete']}; flight {sim_s:.1f} s simulated in "
          f"{wall_s:.1f} s wall (x{fig['achieved_factor']:.2f} of x{SPEEDUP} requested); whole stack "
          f"{frames.get('plant_sim_s', float('nan')):.1f} s simulated in {stack_wall_s:.1f} s wall "
          f"(x{fig['stack_factor']:.2f}); plant frames {frames.get('frames')} answered (accepted "
          f"commands {frames.get('accepted')}); corner misses {fig['corner_miss_m']} m")
    return fig


# ---------------------------------------------------------------------------------------------
# MAVSDK
# ---------------------------------------------------------------------------------------------


def _import_mavsdk():
    """The MAVSDK 4.x sync API, or a skip saying why it cannot be used here."""
    try:
        import mavsdk
        from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
        from mavsdk.plugins.telemetry import Telemetry
    except ImportError as exc:  # package missing, or its libcmavsdk.so does not load
        pytest.skip(f"MAVSDK (PyPI 'mavsdk' 4.x, in the test extra) cannot be imported here: {exc}")
    except OSError as exc:
        pytest.skip(f"MAVSDK's native library does not load on this machine: {exc}")
    major = int(str(getattr(mavsdk, "__version__", "0")).split(".")[0] or 0)
    if major < 4:
        pytest.skip(f"mavsdk {mavsdk.__version__} is the old gRPC MAVSDK-Python; this test needs 4.x")
    return Mavsdk, Configuration, ComponentType, ConnectionResult, Action, Mission, MissionItem, MissionPlan, Telemetry


@pytest.mark.timeout(TEST_TIMEOUT_S)
@pytest.mark.parametrize("side_m", SIDES_M)
def test_mavsdk_mission_square(tmp_path, side_m):
    (Mavsdk, Configuration, ComponentType, ConnectionResult, Action, Mission, MissionItem, MissionPlan,
     Telemetry) = _import_mavsdk()
    with ProcessManager(tmp_path / "proc-logs") as manager:
        t_stack = time.monotonic()
        stack = SimVehicle(manager, tmp_path / "stack", "ground-start", speedup=SPEEDUP, name="sim-vehicle-mavsdk")
        watcher = None
        sdk = None
        try:
            watcher = Watcher(stack.connect_string)
            sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            result = sdk.add_any_connection(f"tcpout://127.0.0.1:{stack.mavlink_port}")
            assert result == ConnectionResult.SUCCESS, f"MAVSDK add_any_connection: {result!r}"
            system = sdk.first_autopilot(30.0)
            assert system is not None, f"MAVSDK found no autopilot\n{stack.logs()}"
            telemetry, action, mission = Telemetry(system), Action(system), Mission(system)

            deadline = time.monotonic() + HEALTH_LIMIT_S
            health = telemetry.health()
            while not (health.is_global_position_ok and health.is_home_position_ok and health.is_armable):
                assert time.monotonic() < deadline, f"MAVSDK health checks not passed: {health}\n{stack.logs()}"
                time.sleep(0.2)
                health = telemetry.health()
            home = telemetry.home()
            assert abs(home.latitude_deg - HOME_LAT_DEG) < 1e-6 and abs(home.longitude_deg - HOME_LON_DEG) < 1e-6, home

            items = []
            for north, east in square_ne(side_m):
                lat, lon = ne_to_latlon(north, east)
                items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=ALT_M,
                                         speed_m_s=1.0, is_fly_through=True, acceptance_radius_m=0.3,
                                         yaw_deg=float("nan"), vehicle_action=MissionItem.VehicleAction.NONE))
            mission.set_return_to_launch_after_mission(False)
            mission.upload_mission(MissionPlan(items))  # raises MissionError on failure
            downloaded = mission.download_mission()
            assert len(downloaded.mission_items) == len(items), downloaded
            for up, down in zip(items, downloaded.mission_items):
                assert abs(up.latitude_deg - down.latitude_deg) < 1e-6, (up, down)
                assert abs(up.longitude_deg - down.longitude_deg) < 1e-6, (up, down)
                assert abs(up.relative_altitude_m - down.relative_altitude_m) < 1e-3, (up, down)

            action.arm()  # raises ActionError on a refusal
            t0, sim0 = time.monotonic(), watcher.get("time_boot_ms")
            mission.start_mission()
            watcher.wait(lambda w: w.custom_mode == 3, 30.0, "AUTO after MAVSDK start_mission", stack.logs)

            deadline = time.monotonic() + FLIGHT_WALL_LIMIT_S
            while not mission.is_mission_finished():
                assert time.monotonic() < deadline, (f"MAVSDK: mission not finished within {FLIGHT_WALL_LIMIT_S} s "
                                                     f"({mission.mission_progress()}); {watcher.summary()}\n{stack.logs()}")
                time.sleep(0.2)
            wall_s = time.monotonic() - t0
            watcher.wait(lambda w: w.complete_sim_ms is not None, 10.0, "the vehicle's mission-complete report")
            sim_s = (watcher.get("complete_sim_ms") - sim0) / 1000.0
            progress = mission.mission_progress()
            assert progress.current == progress.total == len(items), progress  # MAVSDK counts its items
            # MAVSDK uploads a DO_CHANGE_SPEED after each waypoint that has a speed: count the
            # vehicle's items, and expect a MISSION_ITEM_REACHED for every one, in order
            total = watcher.get("mission_total")
            assert total >= len(items), watcher.summary()
            assert watcher.get("reached") == list(range(total)), watcher.summary()

            action.return_to_launch()
            watcher.wait(lambda w: not w.armed and w.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND,
                         FLIGHT_WALL_LIMIT_S, "RTL, landing and disarm", stack.logs)
            # MAVSDK takes armed from HEARTBEAT and in_air from EXTENDED_SYS_STATE (1 Hz of wall
            # time): wait for both, each may come a moment after the other on a busy machine
            deadline = time.monotonic() + 10.0
            while (telemetry.armed() or telemetry.in_air()) and time.monotonic() < deadline:
                time.sleep(0.1)
            assert not telemetry.armed(), "MAVSDK still sees the vehicle armed"
            assert not telemetry.in_air(), "MAVSDK still sees the vehicle in the air"
            info = {"complete": watcher.get("complete_sim_ms") is not None}
        finally:
            if sdk is not None:
                sdk.destroy()
            if watcher is not None:
                watcher.close()
            stack.stop(check=False)
        fig = report("MAVSDK", stack, info, wall_s, sim_s, time.monotonic() - t_stack, side_m)
        assert fig["mission_complete"]
        assert max(fig["corner_miss_m"]) < CORNER_TOL_M, fig
        assert fig.get("frames", 0) > 0, f"no 'stopped at frame' line in sitl.log\n{stack.logs()}"


# ---------------------------------------------------------------------------------------------
# MAVProxy
# ---------------------------------------------------------------------------------------------


def write_wpl(path: Path, side_m: float) -> int:
    """A Mission Planner style QGC WPL 110 file: home row 0 (frame 0, absolute altitude, current
    1), the square at ALT_M relative (frame 3), NAV_LAND at home. Returns the row count."""
    rows = [(0, 1, 0, 16, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M)]
    for north, east in square_ne(side_m)[1:]:
        lat, lon = ne_to_latlon(north, east)
        rows.append((len(rows), 0, 3, 16, lat, lon, ALT_M))
    rows.append((len(rows), 0, 3, 21, HOME_LAT_DEG, HOME_LON_DEG, 0.0))
    lines = ["QGC WPL 110"]
    for seq, cur, frame, cmd, lat, lon, alt in rows:
        lines.append("\t".join([str(seq), str(cur), str(frame), str(cmd), "0", "0", "0", "0",
                                f"{lat:.8f}", f"{lon:.8f}", f"{alt:.6f}", "1"]))
    path.write_text("\n".join(lines) + "\n")
    return len(rows)


def _mavproxy_command() -> list[str]:
    """How to start MAVProxy, or a skip saying why it cannot run here."""
    try:
        import MAVProxy  # noqa: F401
        import serial  # noqa: F401  (pyserial: MAVProxy imports it at start)
    except ImportError as exc:
        pytest.skip(f"MAVProxy (PyPI 'MAVProxy', installed --no-deps by scripts/setup.sh) or pyserial "
                    f"cannot be imported here: {exc}")
    script = Path(sys.executable).parent / "mavproxy.py"
    if script.exists():
        return [sys.executable, str(script)]
    found = shutil.which("mavproxy.py")
    if found:
        return [sys.executable, found]
    return [sys.executable, "-m", "MAVProxy.mavproxy"]


class MavProxy:
    """``mavproxy.py`` with a stdin pipe; output to a file; killed (process group) on close."""

    def __init__(self, argv: list[str], work_dir: Path) -> None:
        work_dir.mkdir(parents=True, exist_ok=True)
        self.out_path = work_dir / "mavproxy.out"
        self._out = open(self.out_path, "wb")
        env = dict(os.environ, HOME=str(work_dir), MAVLINK20="1", PYTHONUNBUFFERED="1",
                   OPENBLAS_NUM_THREADS="1")
        env.pop("DISPLAY", None)
        self.proc = start_group(argv, stdin=subprocess.PIPE, stdout=self._out, stderr=subprocess.STDOUT,
                                cwd=work_dir, env=env)

    def send(self, line: str) -> None:
        assert self.proc.poll() is None, f"MAVProxy exited with {self.proc.returncode}\n{self.output()}"
        self.proc.stdin.write((line + "\n").encode())
        self.proc.stdin.flush()

    def output(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return self.out_path.read_text(errors="replace")

    def wait_output(self, pattern: str, timeout_s: float, since: int = 0) -> re.Match:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            m = rx.search(self.output(), since)
            if m:
                return m
            assert self.proc.poll() is None, f"MAVProxy exited with {self.proc.returncode}\n{self.output()}"
            assert time.monotonic() < deadline, f"MAVProxy: no {pattern!r} within {timeout_s:.0f} s\n{self.output()}"
            time.sleep(0.1)

    def close(self) -> int | None:
        """``exit`` on stdin, then SIGKILL to the group if it is still running after 10 s."""
        self.killed = False
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.stdin.close()
            except (OSError, AssertionError, ValueError):
                pass
            stop_group(self.proc, signal_first=None, timeout_s=10.0, on_kill=lambda: setattr(self, "killed", True))
        self._out.close()
        return self.proc.returncode


@pytest.mark.timeout(TEST_TIMEOUT_S)
@pytest.mark.parametrize("side_m", SIDES_M)
def test_mavproxy_wp_load_mission(tmp_path, side_m):
    cmd = _mavproxy_command()
    wpl = tmp_path / "square.waypoints"
    n_rows = write_wpl(wpl, side_m)
    with ProcessManager(tmp_path / "proc-logs") as manager:
        t_stack = time.monotonic()
        stack = SimVehicle(manager, tmp_path / "stack", "ground-start", speedup=SPEEDUP, name="sim-vehicle-mavproxy")
        watcher = None
        mp = None
        try:
            watcher = Watcher(stack.connect_string)
            mp = MavProxy(cmd + [f"--master={stack.connect_string}", f"--state-basedir={tmp_path / 'mavproxy-state'}"],
                          tmp_path / "mavproxy")
            mp.wait_output(r"online system 1", 60.0)
            watcher.wait(lambda w: w.heartbeats > 0, 30.0, "the vehicle's heartbeat", stack.logs)

            mark = len(mp.output())
            mp.send(f"wp load {wpl}")
            mp.wait_output(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 60.0, mark)
            watcher.wait(lambda w: w.mission_total == n_rows, 30.0, f"MISSION_CURRENT.total {n_rows}")

            mp.send("mode guided")
            watcher.wait(lambda w: w.custom_mode == 4, 30.0, "GUIDED", mp.output)
            mp.send("arm throttle")
            watcher.wait(lambda w: w.armed, 30.0, "armed", mp.output)
            mp.send("takeoff 3")
            watcher.wait(lambda w: w.rel_alt_m is not None and w.rel_alt_m > ALT_M - 0.3, FLIGHT_WALL_LIMIT_S,
                         "the climb to 3 m", mp.output)
            t0, sim0 = time.monotonic(), watcher.get("time_boot_ms")
            mp.send("mode auto")
            watcher.wait(lambda w: w.custom_mode == 3, 30.0, "AUTO", mp.output)
            watcher.wait(lambda w: w.complete_sim_ms is not None, FLIGHT_WALL_LIMIT_S, "the mission to complete",
                         lambda: mp.output()[-3000:] + "\n" + stack.logs())
            wall_s = time.monotonic() - t0
            sim_s = (watcher.get("complete_sim_ms") - sim0) / 1000.0
            watcher.wait(lambda w: not w.armed and w.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND,
                         60.0, "the automatic disarm after NAV_LAND", stack.logs)
            # the home row 0 is not flown: the plan starts at seq 1 and reports every later row
            assert watcher.get("reached") == list(range(1, n_rows)), watcher.summary()
            out = mp.output()
            assert "Mission started at item 1" in out, out[-3000:]
            info = {"complete": True}
        finally:
            code = mp.close() if mp is not None else None
            if watcher is not None:
                watcher.close()
            stack.stop(check=False)
        # mavproxy.py ends with sys.exit(1) even after a clean ``exit``; what matters is that it
        # left on its own (not killed) and unloaded its modules
        assert not mp.killed and code in (0, 1), f"MAVProxy exited with {code}\n{mp.output()[-3000:]}"
        assert "Unloading module wp" in mp.output(), mp.output()[-3000:]
        fig = report("MAVProxy", stack, info, wall_s, sim_s, time.monotonic() - t_stack, side_m)
        assert fig["mission_complete"]
        # the last row (NAV_LAND at home) and corner 0 are the same place
        assert max(fig["corner_miss_m"]) < CORNER_TOL_M, fig
        assert fig.get("frames", 0) > 0, f"no 'stopped at frame' line in sitl.log\n{stack.logs()}"
