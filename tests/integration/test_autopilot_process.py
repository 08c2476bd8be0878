"""Real ``sitl`` (lockstep) and ``autopilot`` processes over zenoh on free localhost ports, driven
by a real pymavlink client over TCP. Bounded time; every process is stopped afterwards."""

from __future__ import annotations

import os
import random
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from helpers.mavlink_verbs import command, gcs_heartbeat, start_autopilot, upload_items, wait_msg

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

#: State source of the flight tests: the EKF, as users fly. Set "truth" to separate MAVLink and
#: commander problems from estimation ones (the EKF currently turns unhealthy at touchdown; the
#: commander then finishes the landing instead of switching to LAND).
FLIGHT_ESTIMATOR = "ekf"


def _start(processes, *extra: str, scenario: str = "ground-start", sitl_mode: tuple[str, ...] = ("--lockstep",)):
    sitl, zenoh_ep = processes.start_sitl(*sitl_mode, "--scenario", scenario)
    ap, m, port = start_autopilot(processes, zenoh_ep, *extra, scenario=scenario)
    return sitl, ap, m, port, zenoh_ep


def _alt(msg) -> float:
    return -msg.z


def test_arming_refused_until_the_ekf_converges(processes) -> None:
    # Paced at real time (--speedup 1: lockstep, simulated time at most wall-clock speed): the
    # alignment (4 s of simulated time) must outlast a few 1 Hz (wall-clock) heartbeats however
    # fast a disarmed unpaced lockstep loop would run.
    sitl, ap, m, _, _ = _start(processes, "--estimator", "ekf", "--set", "estimator.align_duration_s=4.0",
                               sitl_mode=("--speedup", "1"))
    texts: list[str] = []
    wait_msg(m, "HEARTBEAT", lambda hb: hb.system_status == mavlink.MAV_STATE_CALIBRATING, 20, texts)
    ack = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    wait_msg(m, "STATUSTEXT", lambda st: "estimator not converged" in st.text, 5, texts)
    wait_msg(m, "SYS_STATUS", lambda s: s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 30)
    hb = wait_msg(m, "HEARTBEAT", lambda hb: hb.system_status == mavlink.MAV_STATE_STANDBY, 10, texts)
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mavlink.MAV_RESULT_ACCEPTED


def test_takeoff_guided_goto_gcs_failsafe_rtl_land_disarm(processes) -> None:
    sitl, ap, m, _, _ = _start(processes, "--estimator", FLIGHT_ESTIMATOR)
    texts: list[str] = []
    wait_msg(m, "SYS_STATUS", lambda s: s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 30)
    # GCS failsafe on (off by default) through the parameter protocol
    for pid, value in ((b"FS_GCS_ACT", 1.0), (b"FS_GCS_TIMEOUT", 2.0)):
        m.mav.param_set_send(1, 1, pid, value, mavlink.MAV_PARAM_TYPE_REAL32)
        pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=5,
                          condition=f'PARAM_VALUE.param_id=="{pid.decode()}"')
        assert pv.param_value == pytest.approx(value)
    gcs_heartbeat(m)
    m.set_mode("GUIDED")
    assert command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert command(m, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5).result == mavlink.MAV_RESULT_ACCEPTED
    wait_msg(m, "LOCAL_POSITION_NED", lambda p: _alt(p) > 1.35, 40, texts, heartbeat=True)
    wait_msg(m, "EXTENDED_SYS_STATE", lambda s: s.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, 20, texts,
              heartbeat=True)
    # GUIDED go-to: 1 m north
    m.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                             1.0, 0.0, -1.5, 0, 0, 0, 0, 0, 0, 0, 0)
    wait_msg(m, "LOCAL_POSITION_NED", lambda p: abs(p.x - 1.0) < 0.15 and abs(p.y) < 0.15, 30, texts, heartbeat=True)
    # stop the GCS heartbeats: RTL, then land at home and disarm
    hb = wait_msg(m, "HEARTBEAT", lambda h: mavutil.mode_string_v10(h) == "RTL", 20, texts)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert any("GCS lost" in t for t in texts)
    wait_msg(m, "HEARTBEAT", lambda h: not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 60, texts)
    pos = wait_msg(m, "LOCAL_POSITION_NED", lambda p: True, 5)
    assert abs(pos.x) < 0.3 and abs(pos.y) < 0.3 and _alt(pos) < 0.2, texts
    assert ap.poll() is None and sitl.poll() is None


def test_auto_mission_under_flood_then_plant_killed(processes) -> None:
    # FS_PLANT_LSTEP at its default (20 s): a killed plant is not waited for as a lockstep pause,
    # its liveliness token goes with it (docs/plant-link.md "Plant liveliness")
    sitl, ap, m, port, zenoh_ep = _start(processes, "--estimator", FLIGHT_ESTIMATOR)
    lat0, lon0 = 473977420, 85455940
    wp = lambda seq, dlat, dlon, alt: (seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT,  # noqa: E731
                                       0, 1, 0.0, 0.0, 0.0, float("nan"), lat0 + dlat, lon0 + dlon, alt)
    items = [wp(0, 0, 0, 1.5), wp(1, 90, 0, 1.5), wp(2, 90, 130, 2.0)]  # ~1 m north, then ~1 m east
    assert upload_items(m, items) == mavlink.MAV_MISSION_ACCEPTED
    wait_msg(m, "SYS_STATUS", lambda s: s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 30)
    # MAVSDK style: arm, then PX4 AUTO/MISSION (4/4) via DO_SET_MODE
    assert command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert command(m, mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == mavlink.MAV_RESULT_ACCEPTED
    flood = socket.create_connection(("127.0.0.1", port))
    rng = random.Random(1)
    reached: list[int] = []
    texts: list[str] = []
    deadline = time.time() + 90
    last_current = None
    while time.time() < deadline and 2 not in reached:
        flood.sendall(bytes(rng.getrandbits(8) for _ in range(200)))
        msg = m.recv_match(type=["MISSION_ITEM_REACHED", "MISSION_CURRENT", "STATUSTEXT"], blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ITEM_REACHED":
            reached.append(msg.seq)
        elif msg.get_type() == "MISSION_CURRENT":
            last_current = msg
        else:
            texts.append(msg.text)
    flood.close()
    assert reached == [0, 1, 2], (reached, texts)
    mc = wait_msg(m, "MISSION_CURRENT", lambda c: c.mission_state == mavlink.MISSION_STATE_COMPLETE, 10, texts)
    assert mc.total == 3 and mc.seq == 2
    assert last_current is not None
    # kill the plant mid-flight: its liveliness token goes, the autopilot reports the loss at once
    # (no lockstep pause) and cuts the motors (disarms)
    sitl.kill()
    wait_msg(m, "STATUSTEXT", lambda st: "Plant link lost: plant gone" in st.text, 5, texts)
    assert not any("lockstep paused" in t for t in texts), texts
    hb = wait_msg(m, "HEARTBEAT", lambda h: True, 5)
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    sys_status = wait_msg(m, "SYS_STATUS", lambda s: True, 5)
    assert not sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    assert ap.poll() is None  # the autopilot keeps running, heartbeats continue
    # the plant comes back (new session): the autopilot re-initialises and reports healthy sensors
    port_num = int(zenoh_ep.rsplit(":", 1)[1])
    processes.start_sitl("--lockstep", "--scenario", "ground-start", port=port_num, name="sitl2")
    wait_msg(m, "STATUSTEXT", lambda st: "Plant restarted" in st.text or "restored" in st.text, 30, texts)
    wait_msg(m, "SYS_STATUS", lambda s: s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, 15,
              texts)
