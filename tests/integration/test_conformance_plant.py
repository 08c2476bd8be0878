"""The real ``autopilot`` process flies ``tests/conformance/plant.py``, a plant written from
``docs/plant-link.md`` alone (its own struct codec, rigid body, rotor layout and lockstep; nothing
from ``sitl`` or ``autopilot.plant_link``). If the page leaves out or misstates something a
simulator author needs (rotor layout, mixer signs, frames, sensor timing, lockstep rules), this
flight fails.

A pymavlink client over TCP: wait for the pre-arm checks, GUIDED, arm, take off to 2 m, hold 6 s
of simulated time, LAND, disarm. Checked on the conformance plant's own state log (not on the
autopilot's estimate): during the last 4 s of the hold within 0.3 m of the hover point (0, 0, 2)
and level (tilt < 5 deg); after the landing resting on the ground near home with the rotors
stopped. Both processes must report no malformed message. Bounded time; every process is
stopped afterwards.
"""

from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from helpers.processes import REPO_ROOT, free_tcp_port, port_open, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(420)]

PLANT = Path(__file__).resolve().parents[1] / "conformance" / "plant.py"
TAKEOFF_M = 2.0
HOLD_S = 6.0            # simulated seconds at 2 m before LAND
CHECK_S = 4.0           # the last CHECK_S of the hold are checked
HOVER_TOL_M = 0.3
TILT_TOL_RAD = math.radians(5.0)


def _command(m, cmd, *params, timeout=5.0):
    p = list(params) + [0.0] * (7 - len(params))
    m.mav.command_long_send(1, 1, cmd, 0, *p)
    return m.recv_match(type="COMMAND_ACK", blocking=True, timeout=timeout, condition=f"COMMAND_ACK.command=={cmd}")


class Watch:
    """Reads every message; keeps STATUSTEXTs; sends GCS heartbeats now and then."""

    def __init__(self, m) -> None:
        self.m = m
        self.texts: list[str] = []
        self._hb = 0.0

    def wait(self, mtype: str, pred, timeout: float):
        deadline = time.time() + timeout
        while time.time() < deadline:
            if time.time() - self._hb > 0.5:
                self.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self._hb = time.time()
            msg = self.m.recv_match(blocking=True, timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            if msg.get_type() == mtype and pred(msg):
                return msg
        raise AssertionError(f"no {mtype} matching within {timeout} s; texts {self.texts}")


def _state_rows(path: Path) -> list[dict[str, float]]:
    rows = []
    with open(path) as fh:
        for r in csv.DictReader(fh):
            try:
                rows.append({k: float(v) for k, v in r.items()})
            except (TypeError, ValueError):  # a line still being written
                break
    return rows


def _tilt(r: dict[str, float]) -> float:
    return math.acos(max(-1.0, min(1.0, math.cos(r["phi"]) * math.cos(r["theta"]))))


def test_autopilot_flies_the_conformance_plant(processes, tmp_path) -> None:
    state_log = tmp_path / "conformance-state.csv"
    zenoh_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    plant = processes.start("conformance-plant", [str(PLANT), "--listen", zenoh_ep, "--state-log", str(state_log),
                                                  "--seed", "7"])
    plant.wait_for_log("listening on", timeout=30)
    port = free_tcp_port()
    ap = processes.start("autopilot", ["-m", "autopilot", "--scenario", "ground-start", "--connect", zenoh_ep,
                                       "--estimator", "ekf", "--mavlink", f"tcpin:127.0.0.1:{port}"],
                         cwd=REPO_ROOT)
    wait_until(lambda: port_open(port) or ap.poll() is not None, 30, message="autopilot MAVLink port")
    assert ap.poll() is None, ap.output()
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190)
    assert m.wait_heartbeat(timeout=10) is not None
    w = Watch(m)

    # on the ground: the estimator aligns from the plant's IMU, position and heading
    w.wait("SYS_STATUS", lambda s: s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 90)
    m.set_mode("GUIDED")
    assert _command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED, w.texts
    ack = _command(m, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, w.texts
    w.wait("EXTENDED_SYS_STATE", lambda s: s.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 90)
    t0_ms = w.wait("LOCAL_POSITION_NED", lambda p: -p.z > TAKEOFF_M - 0.15, 90).time_boot_ms
    t_end_ms = w.wait("LOCAL_POSITION_NED", lambda p: p.time_boot_ms - t0_ms > HOLD_S * 1000, 120).time_boot_ms

    # the plant's own state over the last CHECK_S of the hold
    t_hi = t_end_ms / 1000.0
    t_lo = t_hi - CHECK_S
    wait_until(lambda: (r := _state_rows(state_log)) and r[-1]["t_s"] >= t_hi, 20,
               message="conformance plant state log up to the end of the hold")
    rows = [r for r in _state_rows(state_log) if t_lo <= r["t_s"] <= t_hi]
    assert len(rows) > 0.9 * CHECK_S * 250, f"{len(rows)} state rows in the hold window"
    dist = max(math.dist((r["x"], r["y"], r["z"]), (0.0, 0.0, TAKEOFF_M)) for r in rows)
    tilt = max(_tilt(r) for r in rows)
    assert dist < HOVER_TOL_M, f"hover: {dist:.3f} m from (0, 0, {TAKEOFF_M}) on the conformance plant"
    assert tilt < TILT_TOL_RAD, f"hover: tilt {math.degrees(tilt):.1f} deg on the conformance plant"

    # land and disarm
    m.set_mode("LAND")
    w.wait("HEARTBEAT", lambda h: h.type != mavlink.MAV_TYPE_GCS
           and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 150)
    t_dis_ms = w.wait("LOCAL_POSITION_NED", lambda p: True, 10).time_boot_ms
    w.wait("LOCAL_POSITION_NED", lambda p: p.time_boot_ms - t_dis_ms > 1000, 30)
    assert ap.poll() is None and plant.poll() is None, ap.output() + plant.output()
    assert ap.stop(timeout=15) == 0, ap.output()
    assert plant.stop(timeout=15) == 0, plant.output()

    final = _state_rows(state_log)[-1]
    assert final["on_ground"] == 1.0 and final["z"] == 0.0, final
    assert math.hypot(final["x"], final["y"]) < HOVER_TOL_M, final
    assert max(final[f"om{i}"] for i in range(1, 5)) < 1.0, "rotors still spinning after the disarm"
    assert "Landed" in w.texts and any("Disarmed" in t for t in w.texts), w.texts

    # the link stayed clean: nothing malformed either way, nothing of the plant's ignored as stale
    assert "malformed" not in ap.stderr(), ap.stderr()[-4000:]
    summary = plant.stderr().strip().splitlines()[-1]
    assert "malformed=0" in summary and "stopped at frame" in summary, plant.stderr()[-4000:]
    print(f"hover on the conformance plant: max {dist:.3f} m from the hover point, max tilt "
          f"{math.degrees(tilt):.2f} deg; {summary}")
