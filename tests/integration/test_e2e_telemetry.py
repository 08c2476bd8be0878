"""End-to-end telemetry rates (issue 6): every telemetry message of docs/mavlink.md at its configured rate.

A real ``sim-vehicle`` (``ground-start``, on the ground, disarmed) paced at ``--speedup 1``
(lockstep at real time: the stack runs faster than that, so simulated and wall-clock time agree),
on free ports; a raw pymavlink client on its TCP endpoint.

Clocks (``autopilot/mavlink/telemetry.py`` docstring): HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE,
SYSTEM_TIME and MISSION_CURRENT are scheduled on the wall clock and are measured on the wall clock
(SYSTEM_TIME by its own ``time_unix_usec``, the others by arrival time); the state streams are
scheduled on simulated time and are measured on the simulated time they carry (``time_boot_ms``
or ``time_usec``, both simulated). SIM_STATE has no timestamp field and is measured by arrival
time (wall = simulated here, checked by the test).

Rate of a stream = (messages - 1) / (last stamp - first stamp) over a ~10 s window, which has no
+-1-message quantisation; the check is within 10 % of the configured rate. Configured rates: the
defaults of ``DEFAULT_RATES_HZ`` (HEARTBEAT and MISSION_CURRENT 1 Hz, HOME_POSITION 0.5 Hz, ...)
and, for five streams, rates set with MAV_CMD_SET_MESSAGE_INTERVAL (one of them wall-clock driven,
SYSTEM_TIME); each set rate is also read back with MAV_CMD_GET_MESSAGE_INTERVAL. A second ~4 s
window checks interval 0 (back to the default rate) and -1 (stream off).
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.telemetry import DEFAULT_RATES_HZ, WALL_CLOCK_MESSAGES
from helpers.processes import ProcessManager

from helpers.stack import SimVehicle  # noqa: E402  (one stack helper for the e2e set)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

#: The telemetry list of docs/mavlink.md (STATUSTEXT is event-driven, not a stream) plus
#: HEARTBEAT and MISSION_CURRENT at 1 Hz.
DESIGN_TELEMETRY = (
    "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_RAW_INT",
    "HOME_POSITION", "SYS_STATUS", "EXTENDED_SYS_STATE", "ESTIMATOR_STATUS", "POSITION_TARGET_LOCAL_NED",
    "ATTITUDE_TARGET", "SIM_STATE", "SYSTEM_TIME", "HEARTBEAT", "MISSION_CURRENT",
)

#: Rates set with MAV_CMD_SET_MESSAGE_INTERVAL for the main window (Hz).
REQUESTED_HZ = {
    "ATTITUDE": 50.0,
    "LOCAL_POSITION_NED": 25.0,
    "GPS_RAW_INT": 5.0,
    "ESTIMATOR_STATUS": 2.0,
    "SYSTEM_TIME": 4.0,  # a wall-clock stream
}
#: Second, short window: interval 0 (back to the default) and -1 (off); value None = off.
RESET_TO_DEFAULT = ("ATTITUDE", "ESTIMATOR_STATUS")
TURNED_OFF = ("GPS_RAW_INT",)

MEASURE_S = 10.0
SECOND_MEASURE_S = 4.0
SETTLE_S = 1.0
RATE_TOL = 0.10

#: Field carrying simulated time, and its scale to seconds.
SIM_STAMP = {
    "ATTITUDE": ("time_boot_ms", 1e-3), "ATTITUDE_QUATERNION": ("time_boot_ms", 1e-3),
    "LOCAL_POSITION_NED": ("time_boot_ms", 1e-3), "GLOBAL_POSITION_INT": ("time_boot_ms", 1e-3),
    "POSITION_TARGET_LOCAL_NED": ("time_boot_ms", 1e-3), "ATTITUDE_TARGET": ("time_boot_ms", 1e-3),
    "GPS_RAW_INT": ("time_usec", 1e-6), "ESTIMATOR_STATUS": ("time_usec", 1e-6),
    "HOME_POSITION": ("time_usec", 1e-6),
}


def _set_interval(m, name: str, hz: float | None) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL: ``hz`` > 0 a rate, 0 the default (interval 0), None off (-1)."""
    msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    interval = -1.0 if hz is None else (0.0 if hz == 0 else 1e6 / hz)
    m.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval, 0, 0, 0, 0, 0)
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=5,
                       condition=f"COMMAND_ACK.command=={mavlink.MAV_CMD_SET_MESSAGE_INTERVAL}")
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, (name, ack)
    # the vehicle reports the interval it now uses
    m.mav.command_long_send(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, msg_id, 0, 0, 0, 0, 0, 0)
    mi = m.recv_match(type="MESSAGE_INTERVAL", blocking=True, timeout=5, condition=f"MESSAGE_INTERVAL.message_id=={msg_id}")
    assert mi is not None, f"no MESSAGE_INTERVAL for {name}"
    rate = DEFAULT_RATES_HZ[name] if hz == 0 else hz
    expect = -1 if rate is None or rate <= 0 else int(round(1e6 / rate))
    assert mi.interval_us == expect, (name, mi.interval_us, expect)


def test_telemetry_rates_paced(tmp_path):
    with ProcessManager(tmp_path / "proc-logs") as manager:
        stack = SimVehicle(manager, tmp_path / "stack", "ground-start", speedup="1")
        try:
            m = mavutil.mavlink_connection(stack.connect_string, source_system=255, source_component=190,
                                           autoreconnect=False)
            try:
                assert m.wait_heartbeat(timeout=20) is not None, stack.logs()
                for name, hz in REQUESTED_HZ.items():
                    _set_interval(m, name, hz)
                samples = _collect(m, SETTLE_S, MEASURE_S)
                for name in RESET_TO_DEFAULT:
                    _set_interval(m, name, 0)
                for name in TURNED_OFF:
                    _set_interval(m, name, None)
                second = _collect(m, 0.5, SECOND_MEASURE_S)
            finally:
                m.close()
        finally:
            stack.stop(check=False)
        stack.stop()

    expected = dict(DEFAULT_RATES_HZ)
    expected.update(REQUESTED_HZ)
    report, failures = [], []
    for name in DESIGN_TELEMETRY:
        _check_rate(name, expected[name], samples.get(name, []), report, failures)
    report.append("after interval 0 / -1:")
    for name in RESET_TO_DEFAULT:
        _check_rate(name, DEFAULT_RATES_HZ[name], second.get(name, []), report, failures)
    for name in TURNED_OFF:
        got = second.get(name, [])
        line = f"{name:26s} off (interval -1): {len(got)} messages in {SECOND_MEASURE_S:g} s"
        report.append(line)
        if got:
            failures.append(line)
    # paced x1: simulated and wall clock agree (SYSTEM_TIME carries both)
    st = samples.get("SYSTEM_TIME", [])
    assert len(st) >= 3
    sim_span = st[-1][1] - st[0][1]
    wall_span = st[-1][2] - st[0][2]
    report.append(f"paced x1 check: {sim_span:.3f} s simulated in {wall_span:.3f} s wall")
    print("\n[e2e] telemetry rates\n  " + "\n  ".join(report))
    assert sim_span == pytest.approx(wall_span, rel=0.05), (sim_span, wall_span)
    assert not failures, "\n".join(failures)


def _check_rate(name: str, want: float, got: list, report: list, failures: list) -> None:
    clock = "wall" if name in WALL_CLOCK_MESSAGES or name == "SIM_STATE" else "sim"
    if len(got) < 3:
        failures.append(f"{name}: only {len(got)} messages (want {want:g} Hz)")
        return
    stamps = [s[1] if clock == "sim" else s[0] for s in got]
    if name == "SYSTEM_TIME":
        stamps = [s[2] for s in got]  # its own time_unix_usec (wall clock at the vehicle)
    span = stamps[-1] - stamps[0]
    rate = (len(stamps) - 1) / span if span > 0 else float("inf")
    line = f"{name:26s} {rate:7.3f} Hz (want {want:g} Hz, {clock} clock, {len(got)} msgs)"
    report.append(line)
    if abs(rate - want) > RATE_TOL * want:
        failures.append(line)


def _collect(m, settle_s: float, measure_s: float) -> dict[str, list[tuple[float, float | None, float | None]]]:
    """(arrival wall s, simulated stamp s or None, SYSTEM_TIME wall stamp s) per message type,
    from ``settle_s`` after now for ``measure_s`` seconds; GCS heartbeats at 1 Hz meanwhile."""
    t_start = time.monotonic() + settle_s
    t_end = t_start + measure_s
    next_hb = 0.0
    out: dict[str, list] = {}
    while (now := time.monotonic()) < t_end:
        if now >= next_hb:
            m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is None or msg.get_srcSystem() != 1:
            continue
        t_arr = time.monotonic()
        if t_arr < t_start:
            continue
        name = msg.get_type()
        sim = None
        if name in SIM_STAMP:
            field, scale = SIM_STAMP[name]
            sim = getattr(msg, field) * scale
        elif name == "SYSTEM_TIME":
            sim = msg.time_boot_ms * 1e-3
        wall_stamp = msg.time_unix_usec * 1e-6 if name == "SYSTEM_TIME" else None
        out.setdefault(name, []).append((t_arr, sim, wall_stamp))
    return out
