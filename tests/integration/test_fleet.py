"""Fleets (issue 14): ``sim-vehicle --count 2`` runs two vehicles that never hear each other.

Every test starts its own two-vehicle fleet with ``python -m sitl.sim_vehicle --count 2
--speedup max`` on free localhost ports: ``--mavlink tcpin:127.0.0.1:P`` (vehicle k gets P + 10 k)
and ``--set link.base_port=Z`` (instance I's plant listens on Z + I), logs in ``--log DIR``
(``DIR/vehicle-<I>/``). Checked:

* identities and endpoints: each link's HEARTBEAT comes from system 1 + I, the printed table
  names every vehicle's MAVLink endpoint, plant endpoint and keys; homes 5 m apart (default
  ``--auto-offset-line 90,5``);
* no cross-talk: a command or PARAM_SET addressed to the other system on a vehicle's own link
  is ignored by that vehicle (no ACK, nothing changes); a parameter set on one vehicle is not
  seen on the other; vehicle 0 takes off to 2 m while vehicle 1's plant truth log and telemetry
  show it on the ground, disarmed, rotors still;
* supervision: SIGINT stops every child (exit 0, pids gone, ports free); a child killed stops
  the whole fleet and sim-vehicle exits 1;
* the fleet ground station (``python -m gcs_tools.fleet``) flies a short phase-shifted helix on
  both at once; each plant's truth follows its own helix (not the other's), and the fleet
  figures and summary exist.
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest

from gcs_tools.api import Vehicle, connect, mavlink
from gcs_tools.geodesy import latlon_to_enu
from gcs_tools.helix_path import Helix, distance_to_helix
from gcs_tools.plot import helix_window, Track
from helpers.processes import ProcessManager, free_tcp_port, port_open, wait_until
from helpers.stack import (CHILDREN_GONE_LIMIT_S, STACK_START_LIMIT_S, STACK_STOP_LIMIT_S, Truth, _tcp_port_in_use,
                           busy_ports_after_stop, stop_sim_vehicle)
from sitl.process_group import wait_pids_gone

pytestmark = [pytest.mark.integration]

FORCE_ARM = 21196.0


def _free_port_pair(step: int) -> int:
    """A TCP port P with P and P + step free a moment ago."""
    for _ in range(50):
        p = free_tcp_port()
        if p + step <= 65535 and not _tcp_port_in_use(p + step):
            return p
    raise RuntimeError("no free port pair")


class Fleet:
    """``sim-vehicle --count N`` on free ports; stoppable, checked on the way out."""

    def __init__(self, manager: ProcessManager, log_dir: Path, count: int = 2, name: str = "fleet") -> None:
        self.count = count
        self.log_dir = Path(log_dir)
        self.mavlink_port = _free_port_pair(10 * (count - 1) or 1)
        self.zenoh_port = _free_port_pair(count - 1 or 1)
        while abs(self.zenoh_port - self.mavlink_port) <= 10 * count:  # pragma: no cover - unlikely
            self.zenoh_port = _free_port_pair(count - 1 or 1)
        args = ["-m", "sitl.sim_vehicle", "--count", str(count), "--speedup", "max",
                "--mavlink", f"tcpin:127.0.0.1:{self.mavlink_port}",
                "--set", f"link.base_port={self.zenoh_port}", "--log", str(self.log_dir)]
        self.proc = manager.start(name, args, env={"MAVLINK20": "1", "OPENBLAS_NUM_THREADS": "1"})
        self.pids: dict[int, tuple[int, int]] = {}
        self.stopped = False
        try:
            for i in range(count):
                m = self.proc.wait_for_log(rf"vehicle {i} sysid {i + 1} sitl pid (\d+), autopilot pid (\d+)",
                                           timeout=STACK_START_LIMIT_S, stream="stdout")
                self.pids[i] = (int(m.group(1)), int(m.group(2)))
            for i in range(count):
                wait_until(lambda: port_open(self.port(i)) or not self.proc.running(), STACK_START_LIMIT_S,
                           interval=0.1, message=f"vehicle {i}'s MAVLink TCP port")
            assert self.proc.running(), f"sim-vehicle exited early\n{self.logs()}"
        except BaseException:
            self.stop(check=False)
            raise

    def port(self, instance: int) -> int:
        return self.mavlink_port + 10 * instance

    def connect_string(self, instance: int) -> str:
        return f"tcp:127.0.0.1:{self.port(instance)}"

    def truth_csv(self, instance: int) -> Path:
        return self.log_dir / f"vehicle-{instance}" / "truth.csv"

    def all_pids(self) -> list[int]:
        return [p for pair in self.pids.values() for p in pair]

    def logs(self) -> str:
        parts = [self.proc.output()]
        for i in range(self.count):
            for name in ("sitl.log", "autopilot.log"):
                p = self.log_dir / f"vehicle-{i}" / name
                if p.exists():
                    tail = "\n".join(p.read_text(errors="replace").splitlines()[-30:])
                    parts.append(f"--- vehicle-{i}/{name} (tail) ---\n{tail}")
        return "\n".join(parts)

    def wait_children_gone(self, timeout_s: float = CHILDREN_GONE_LIMIT_S) -> list[int]:
        """Wait at most ``timeout_s`` s for every vehicle's children to be gone; return those still alive."""
        return wait_pids_gone(self.all_pids(), timeout_s)

    def stop(self, check: bool = True) -> int | None:
        if self.stopped:
            return self.proc.poll()
        self.stopped = True
        code, leftovers = stop_sim_vehicle(self.proc.proc, self.all_pids())
        if check:
            assert not leftovers, f"sim-vehicle left children {leftovers} running\n{self.logs()}"
            assert code == 0, f"sim-vehicle exited with {code}\n{self.logs()}"
            ports = [self.port(i) for i in range(self.count)] + [self.zenoh_port + i for i in range(self.count)]
            busy = busy_ports_after_stop(ports)
            assert not busy, f"ports {busy} still bound after the fleet stopped"
        return code


@pytest.fixture
def fleet(processes, tmp_path):
    f = Fleet(processes, tmp_path / "stack")
    try:
        yield f
    finally:
        f.stop(check=False)


class Watcher:
    """Pumps one vehicle's link in a thread, remembering every armed flag and relative altitude."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.armed: list[bool] = []
        self.heartbeat_sysids: set[int] = set()
        self.rel_alt_m: list[float] = []
        self.acks: list = []
        self._stop = threading.Event()
        vehicle.add_listener(self._on_msg)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_msg(self, m) -> None:
        t = m.get_type()
        if t == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS:
            self.heartbeat_sysids.add(m.get_srcSystem())
            self.armed.append(bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
        elif t == "GLOBAL_POSITION_INT":
            self.rel_alt_m.append(m.relative_alt * 1e-3)
        elif t == "COMMAND_ACK":
            self.acks.append(m)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.vehicle.recv(0.1)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.vehicle.remove_listener(self._on_msg)


def _acks_within(v: Vehicle, seconds: float, command: int) -> list:
    acks: list = []

    def on(m) -> None:
        if m.get_type() == "COMMAND_ACK" and m.command == command:
            acks.append(m)

    v.add_listener(on)
    try:
        v.pump(seconds)
    finally:
        v.remove_listener(on)
    return acks


@pytest.mark.timeout(300)
def test_two_vehicles_no_cross_talk(fleet: Fleet):
    out = fleet.proc.stdout()
    # the table: every vehicle's MAVLink endpoint, plant endpoint and keys
    for i in range(2):
        assert re.search(rf"^sim-vehicle:\s+{i}\s+{i + 1}\s.*tcp/127\.0\.0\.1:{fleet.zenoh_port + i}\s+quad/{i}/\*"
                         rf"\s+tcpin:127\.0\.0\.1:{fleet.port(i)}\b", out, re.M), out
    v0 = connect(fleet.connect_string(0), timeout_s=60.0)
    v1 = connect(fleet.connect_string(1), timeout_s=60.0)
    try:
        assert (v0.target_system, v1.target_system) == (1, 2)
        # homes 5 m apart along the default offset line (east)
        h0, h1 = v0.home(timeout_s=10.0), v1.home(timeout_s=10.0)
        e, n = latlon_to_enu(h1.lat_deg, h1.lon_deg, h0.lat_deg, h0.lon_deg, h0.alt_amsl_m)
        assert abs(float(e) - 5.0) < 0.02 and abs(float(n)) < 0.02, (e, n)
        assert h1.alt_amsl_m == pytest.approx(h0.alt_amsl_m, abs=0.01)

        # a command addressed to the other system on a vehicle's own link is ignored by that vehicle
        for own, other_id in ((v0, 2), (v1, 1)):
            own.conn.mav.command_long_send(other_id, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           1.0, FORCE_ARM, 0, 0, 0, 0, 0)
            acks = _acks_within(own, 2.0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
            assert not acks, f"system {own.target_system} answered a command for system {other_id}: {acks}"
            assert not own.armed
        # parameters: set on one, not seen on the other; a PARAM_SET for the other system is ignored
        name = "FS_FENCE_ALT"
        base0, _ = v0.params.get(name)
        base1, _ = v1.params.get(name)
        assert base0 == base1
        assert v0.params.set(name, base0 + 7.0) == pytest.approx(base0 + 7.0)
        assert v1.params.get(name)[0] == pytest.approx(base1)
        v0.conn.mav.param_set_send(2, 1, name.encode(), base1 + 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
        v0.pump(1.0)
        assert v1.params.get(name)[0] == pytest.approx(base1), "a PARAM_SET for system 2 on system 1's link reached 2"
        assert v0.params.get(name)[0] == pytest.approx(base0 + 7.0), "system 1 took a PARAM_SET addressed to 2"

        # vehicle 0 takes off to 2 m; vehicle 1 never moves
        watch = Watcher(v1)
        try:
            v0.set_mode("GUIDED")
            v0.arm_when_ready(timeout_s=120.0)
            v0.takeoff(2.0, wait_s=120.0, tol_m=0.1)
            v0.pump(2.0)  # hover a moment while vehicle 1 is watched
        finally:
            watch.stop()
        assert watch.heartbeat_sysids == {2}, watch.heartbeat_sysids
        assert watch.armed and not any(watch.armed), "vehicle 1 armed while vehicle 0 flew"
        assert watch.rel_alt_m and max(watch.rel_alt_m) < 0.1, max(watch.rel_alt_m or [0])
        assert v1.local_position() is not None and abs(v1.local_position().enu_m[2]) < 0.1
    finally:
        v0.close()
        v1.close()
    assert fleet.stop() == 0
    t0, t1 = Truth.read(fleet.truth_csv(0)), Truth.read(fleet.truth_csv(1))
    assert t0.pos_m[:, 2].max() > 1.8, "vehicle 0 did not climb to 2 m in its own truth log"
    assert t1.t_s[-1] > 10.0, "vehicle 1's plant did not run"
    assert np.abs(t1.pos_m).max() < 0.05, "vehicle 1 moved in its truth log"
    assert not np.any(t1.omega_rad_s > 0.0), "vehicle 1's rotors turned"


@pytest.mark.timeout(180)
def test_a_dead_child_stops_the_whole_fleet(fleet: Fleet):
    victim = fleet.pids[1][1]  # vehicle 1's autopilot
    os.kill(victim, signal.SIGKILL)
    code = fleet.proc.wait(STACK_STOP_LIMIT_S + 10.0)
    fleet.stopped = True
    assert code == 1, fleet.logs()
    assert "vehicle 1 autopilot exited with code -9" in fleet.proc.stderr()
    assert not fleet.wait_children_gone(), f"children left after a child died\n{fleet.logs()}"


@pytest.mark.timeout(420)
def test_fleet_ground_station_flies_phase_shifted_helices(fleet: Fleet, processes, tmp_path):
    out = tmp_path / "fleet-out"
    duration = 10.0
    gcs = processes.start("gcs-fleet", ["-m", "gcs_tools.fleet", "--count", "2",
                                        "--connect", fleet.connect_string(0), "--connect", fleet.connect_string(1),
                                        "--duration", str(duration), "--points", "11", "--out", str(out),
                                        "--timeout-s", "300"],
                          env={"MAVLINK20": "1", "OPENBLAS_NUM_THREADS": "1"})
    code = gcs.wait(360.0)
    assert code == 0, gcs.output() + fleet.logs()
    assert fleet.stop() == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["count"] == 2 and summary["completed"] == 2
    for name in ("fleet_3d", "fleet_xyz"):
        assert Path(summary["files"][name]).is_file()
    phases = [v["phase_deg"] for v in summary["vehicles"]]
    assert phases == [0.0, 180.0]
    assert [v["system_id"] for v in summary["vehicles"]] == [1, 2]
    assert summary["vehicles"][1]["offset_enu_m"] == pytest.approx([5.0, 0.0, 0.0], abs=0.02)
    for k, v in enumerate(summary["vehicles"]):
        assert v["exit_code"] == 0 and v["helix_window_valid"], v
        assert v["rms_distance_m"] < 0.05, v
        vdir = out / f"vehicle-{k}"
        for f in ("helix.tlog", "helix.csv", "helix.waypoints", "fig3_helix_3d.png", "summary.json"):
            assert (vdir / f).is_file(), f
    # each plant's own truth (its local frame around its own home) follows its own helix, not the other's
    for k in range(2):
        truth = Truth.read(fleet.truth_csv(k))
        own = Helix(duration, 1.0, 180.0 * k)
        other = Helix(duration, 1.0, 180.0 * (1 - k))
        track = Track("truth", truth.t_s, truth.pos_m)
        i0, i1 = helix_window(track, own)
        assert np.linalg.norm(truth.pos_m[i0] - own.start_enu_m) < 0.1
        assert np.linalg.norm(truth.pos_m[i1] - own.end_enu_m) < 0.1
        d_own, _ = distance_to_helix(truth.pos_m[i0:i1 + 1], own)
        assert np.max(d_own) < 0.1, f"vehicle {k} left its helix by {np.max(d_own):.3f} m"
        # the other vehicle's start point (2 m away across home) was never visited
        assert np.min(np.linalg.norm(truth.pos_m - other.start_enu_m, axis=1)) > 0.5
