"""SIM_ parameters and MAV_CMD_INJECT_FAILURE on the real stack (docs/failures.md): a real
``sim-vehicle`` (``sitl`` + ``autopilot`` over zenoh, lockstep paced at x1, on free ports), a raw
pymavlink ground station on its TCP endpoint.

1. Every SIM_ parameter set over MAVLink (PARAM_SET, echoed PARAM_VALUE) reaches the plant: its
   truth log names each in the ``sim_event`` column with the value set; an injected GPS failure
   (SYS_FAILURE_EN set over MAVLink first) and its OK show up there as ``SIM_GPS_DISABLE=1`` /
   ``=0``, the SIM_ parameter shows the injected value.
2. An injected MAVLink-signal failure in flight makes the vehicle deaf for SYS_FAILURE_SIG s of
   wall time while its telemetry keeps coming: the GCS-loss failsafe (FS_GCS_ACT 2, LAND) runs
   for real, and when the signal is back the vehicle hears the ground station again.

Bounded waits; every process is stopped and checked afterwards (SimVehicle.stop).
"""

from __future__ import annotations

import csv
import os
import re

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.configuration import load_config
from autopilot.param_registry import to_real32
from autopilot.plant_link.sim_settings import SIM_SETTINGS, scenario_values
from helpers import mavlink_verbs
from helpers.stack import SimVehicle

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

SCENARIO = "ground-start"


def _test_value(s, start: float) -> float:
    """A value inside the setting's range that differs from ``start``, exact in REAL32."""
    if s.integer:
        return s.hi if start != s.hi else s.lo
    v = s.lo + 0.25 * (s.hi - s.lo)
    v = round(v * 4.0) / 4.0  # quarter units: REAL32 exact
    return v if v != start else s.lo + 0.5 * (s.hi - s.lo)


def _param_set(m, w: mavlink_verbs.Watch, name: str, value: float) -> float:
    """PARAM_SET; the PARAM_VALUE echo's value."""
    m.mav.param_set_send(1, 1, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32)
    return w.wait("PARAM_VALUE", lambda p: p.param_id == name, 10).param_value


def _command(w: mavlink_verbs.Watch, cmd: int, *params: float, timeout: float = 10.0):
    """COMMAND_LONG read through the Watch (the STATUSTEXT sent with the ACK is kept); its ACK."""
    p = list(params) + [0.0] * (7 - len(params))
    w.m.mav.command_long_send(1, 1, cmd, 0, *p)
    return w.wait("COMMAND_ACK", lambda a: a.command == cmd, timeout)


def _sim_events(truth_csv) -> list[tuple[float, str, float]]:
    """(t_s, name, value) of every setting in the truth log's sim_event column, in order."""
    out = []
    with open(truth_csv, newline="") as fh:
        for row in csv.DictReader(fh):
            for item in filter(None, (row.get("sim_event") or "").split(";")):
                name, _, value = item.partition("=")
                out.append((float(row["t_s"]), name, float(value)))
    return out


def test_every_sim_parameter_and_an_injected_gps_failure_reach_the_plant(processes, tmp_path) -> None:
    start = scenario_values(load_config(SCENARIO))
    stack = SimVehicle(processes, tmp_path / "logs", scenario=SCENARIO, speedup="1")
    try:
        m = mavlink_verbs.connect_tcp(stack.mavlink_port)
        w = mavlink_verbs.Watch(m, heartbeat=True)
        # failure injection: denied until SYS_FAILURE_EN is set over MAVLink
        inject = mavlink.MAV_CMD_INJECT_FAILURE
        gps, off, ok = mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_OK
        assert _command(w, inject, gps, off, 0).result == mavlink.MAV_RESULT_DENIED
        assert "Failure injection disabled (SYS_FAILURE_EN)" in w.texts
        assert _param_set(m, w, "SYS_FAILURE_EN", 1) == 1.0
        assert _command(w, inject, gps, off, 0).result == mavlink.MAV_RESULT_ACCEPTED
        assert "Failure injected: GPS off" in w.texts
        m.mav.param_request_read_send(1, 1, b"SIM_GPS_DISABLE", -1)
        assert w.wait("PARAM_VALUE", lambda p: p.param_id == "SIM_GPS_DISABLE", 10).param_value == 1.0
        t_gps = w.wait("SYSTEM_TIME", lambda s: True, 10).time_boot_ms
        w.wait("SYSTEM_TIME", lambda s: s.time_boot_ms - t_gps > 1000, 15)  # a second without fixes
        assert _command(w, inject, gps, ok, 0).result == mavlink.MAV_RESULT_ACCEPTED
        assert any(t.startswith("Failure cleared: GPS") for t in w.texts), w.texts
        # every SIM_ parameter, one after the other
        expected: dict[str, float] = {}
        for s in SIM_SETTINGS:
            value = _test_value(s, start[s.name])
            echoed = _param_set(m, w, s.name, value)
            assert echoed == pytest.approx(to_real32(value)), s.name
            expected[s.name] = to_real32(value)
        t_set = w.wait("SYSTEM_TIME", lambda s: True, 10).time_boot_ms
        w.wait("SYSTEM_TIME", lambda s: s.time_boot_ms - t_set > 1000, 15)  # a second of frames
        assert stack.proc.running(), stack.logs()
    finally:
        stack.stop()
    events = _sim_events(stack.truth_csv)
    assert [(n, v) for _, n, v in events if n == "SIM_GPS_DISABLE"][:2] == [("SIM_GPS_DISABLE", 1.0),
                                                                          ("SIM_GPS_DISABLE", 0.0)], events
    last = {n: v for _, n, v in events}
    missing = [n for n in expected if n not in last]
    assert not missing, f"never reached the plant: {missing}; events {events}"
    for name, value in expected.items():
        assert last[name] == pytest.approx(value, rel=1e-6, abs=1e-9), name
    # in the order they were set, each once after the GPS clear
    after = [n for _, n, _ in events][2:]
    assert after == [s.name for s in SIM_SETTINGS], after


def test_mavlink_signal_loss_runs_the_gcs_failsafe_and_the_signal_comes_back(processes, tmp_path) -> None:
    overrides = ("failure.enabled=true", "failure.signal_loss_s=8", "failsafe.gcs_action=2",
                 "failsafe.gcs_timeout_s=2")
    stack = SimVehicle(processes, tmp_path / "logs", scenario=SCENARIO, speedup="1", overrides=overrides)
    try:
        m = mavlink_verbs.connect_tcp(stack.mavlink_port)
        w = mavlink_verbs.Watch(m, heartbeat=True)
        w.wait("SYS_STATUS", lambda s: s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 60)
        m.set_mode("GUIDED")
        assert _command(w, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
        assert _command(w, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0).result == mavlink.MAV_RESULT_ACCEPTED
        w.wait("LOCAL_POSITION_NED", lambda p: -p.z > 1.8, 60)
        ack = _command(w, mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL,
                       mavlink.FAILURE_TYPE_OFF, 0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        # deaf: the GCS heartbeats (Watch keeps sending them) are dropped, the failsafe lands
        hb = w.wait("HEARTBEAT", lambda h: h.type != mavlink.MAV_TYPE_GCS and h.custom_mode == 9, 20)  # LAND
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # a mode change cannot get through while deaf: no ACK for it up to the moment the vehicle
        # hears again (the event that ends the deaf window, rather than a window of our own that
        # a stalled machine could make vacuous)
        acks = []
        w.note = lambda msg: acks.append(msg) if (msg.get_type() == "COMMAND_ACK"
                                                  and msg.command == mavlink.MAV_CMD_DO_SET_MODE) else None
        w.m.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)
        # telemetry kept coming all along; after SYS_FAILURE_SIG the vehicle hears again
        back = w.wait("STATUSTEXT", lambda t: t.text.startswith("Failure cleared: MAVLink signal back"), 20)
        del w.note
        assert acks == [], f"a mode change got through while deaf: {acks}"
        lasted = re.fullmatch(r"Failure cleared: MAVLink signal back after (\d+) s", back.text)
        assert lasted and int(lasted.group(1)) >= 8, back.text  # SYS_FAILURE_SIG of wall time
        ack = _command(w, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        texts = list(w.texts)
        assert stack.proc.running(), stack.logs()
    finally:
        stack.stop()
    assert any(t.startswith("Failure injected: MAVLink signal off for 8 s") for t in texts), texts
    assert any(t.startswith("Failsafe: GCS lost") and "LAND" in t for t in texts), texts
