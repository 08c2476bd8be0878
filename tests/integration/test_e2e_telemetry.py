"""End-to-end telemetry rates (issue 6): every telemetry message of docs/mavlink.md at its configured rate.

A real ``sim-vehicle`` (``ground-start``, on the ground, disarmed) paced at ``--speedup 1``
(lockstep at most at real time; a busy machine may make it slower), on free ports; a raw pymavlink
client on its TCP endpoint.

Clocks (``autopilot/mavlink/telemetry.py`` docstring): HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE,
SYSTEM_TIME and MISSION_CURRENT are scheduled on the vehicle's wall clock, the state streams on
simulated time. Each is measured on the clock it is scheduled on, *as the vehicle stamps it*,
never on when this test happened to read it (a loaded machine delays the reader, not the
vehicle's stamps):

* state streams by the simulated time they carry (``time_boot_ms`` or ``time_usec``); SIM_STATE,
  which has no timestamp field, by the simulated stamps of the messages around it in the stream
  (TCP keeps the vehicle's send order; ATTITUDE at 50 Hz brackets it to 20 ms);
* SYSTEM_TIME by its own ``time_unix_usec`` (the vehicle's wall clock at send); the other
  wall-clock messages by the SYSTEM_TIME stamps around them in the stream (SYSTEM_TIME at 10 Hz
  brackets them to 100 ms: < 1 % of a window's rate).

Windows are simulated time too (``MEASURE_S`` of it, however much wall time that takes), and
start at the event that makes the new rates current (the MESSAGE_INTERVAL reply to the last
change; no settle time).

Rate of a stream = (messages - 1) / (last stamp - first stamp), which has no +-1-message
quantisation; the check is within 10 % of the configured rate. Configured rates: the defaults of
``DEFAULT_RATES_HZ`` (HEARTBEAT and MISSION_CURRENT 1 Hz, HOME_POSITION 0.5 Hz, ...) and, for
five streams, rates set with MAV_CMD_SET_MESSAGE_INTERVAL (one of them wall-clock driven,
SYSTEM_TIME); each set rate is also read back with MAV_CMD_GET_MESSAGE_INTERVAL. A second window
of ``SECOND_MEASURE_S`` checks interval 0 (back to the default rate) and -1 (stream off).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.stream_scheduler import DEFAULT_RATES_HZ, WALL_CLOCK_MESSAGES
from helpers.processes import ProcessManager

from helpers.stack import SimVehicle  # noqa: E402  (one stack helper for the e2e set)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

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
    "SYSTEM_TIME": 10.0,  # a wall-clock stream; also the vehicle wall clock the others are timed by
}
#: Second, short window: interval 0 (back to the default) and -1 (off); value None = off.
RESET_TO_DEFAULT = ("ATTITUDE", "ESTIMATOR_STATUS")
TURNED_OFF = ("GPS_RAW_INT",)

MEASURE_S = 10.0         # simulated seconds
SECOND_MEASURE_S = 4.0   # simulated seconds
#: Wall-clock bound of a window: only so that a stalled stack fails instead of hanging (at x1 a
#: window takes its length in wall time, more on a busy machine).
WINDOW_WALL_LIMIT_S = 90.0
RATE_TOL = 0.10

#: Field carrying simulated time, and its scale to seconds.
SIM_STAMP = {
    "ATTITUDE": ("time_boot_ms", 1e-3), "ATTITUDE_QUATERNION": ("time_boot_ms", 1e-3),
    "LOCAL_POSITION_NED": ("time_boot_ms", 1e-3), "GLOBAL_POSITION_INT": ("time_boot_ms", 1e-3),
    "POSITION_TARGET_LOCAL_NED": ("time_boot_ms", 1e-3), "ATTITUDE_TARGET": ("time_boot_ms", 1e-3),
    "GPS_RAW_INT": ("time_usec", 1e-6), "ESTIMATOR_STATUS": ("time_usec", 1e-6),
    "HOME_POSITION": ("time_usec", 1e-6), "SYSTEM_TIME": ("time_boot_ms", 1e-3),
}


@dataclass(frozen=True)
class Received:
    """One vehicle message, in stream order: its simulated stamp (s) if it carries one, and
    SYSTEM_TIME's wall stamp (s, ``time_unix_usec``)."""

    name: str
    sim: float | None
    unix: float | None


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
                first = _collect(m, MEASURE_S)      # from the last MESSAGE_INTERVAL reply on
                for name in RESET_TO_DEFAULT:
                    _set_interval(m, name, 0)
                for name in TURNED_OFF:
                    _set_interval(m, name, None)
                second = _collect(m, SECOND_MEASURE_S)
            finally:
                m.close()
        finally:
            stack.stop(check=False)
        stack.stop()

    expected = dict(DEFAULT_RATES_HZ)
    expected.update(REQUESTED_HZ)
    samples = _stamps(first)
    report, failures = [], []
    for name in DESIGN_TELEMETRY:
        _check_rate(name, expected[name], samples.get(name, []), report, failures)
    report.append("after interval 0 / -1:")
    later = _stamps(second)
    for name in RESET_TO_DEFAULT:
        _check_rate(name, DEFAULT_RATES_HZ[name], later.get(name, []), report, failures)
    for name in TURNED_OFF:
        # A negative check with its positive event first: the MESSAGE_INTERVAL reply said -1, and
        # the vehicle's send order (TCP) puts everything it sent before the change ahead of it.
        got = [r for r in second if r.name == name]
        line = f"{name:26s} off (interval -1): {len(got)} messages in {SECOND_MEASURE_S:g} s (sim)"
        report.append(line)
        if got:
            failures.append(line)
    # paced x1: simulated time never runs ahead of the wall clock (SYSTEM_TIME carries both). Only
    # that side: a busy machine makes the stack slower than real time, never faster.
    st = [r for r in first if r.name == "SYSTEM_TIME"]
    assert len(st) >= 3
    sim_span = st[-1].sim - st[0].sim
    wall_span = st[-1].unix - st[0].unix
    report.append(f"paced x1 check: {sim_span:.3f} s simulated in {wall_span:.3f} s wall")
    print("\n[e2e] telemetry rates\n  " + "\n  ".join(report))
    assert sim_span <= wall_span * 1.05, (sim_span, wall_span)
    assert not failures, "\n".join(failures)


def _stamps(records: list[Received]) -> dict[str, list[tuple[float, str]]]:
    """(stamp s, clock) per message type, each on the clock it is scheduled on (see the module
    docstring): sim-stamped streams by their stamp, SYSTEM_TIME by its wall stamp, the other
    wall-clock messages by the midpoint of the SYSTEM_TIME stamps before and after them,
    SIM_STATE by the midpoint of the simulated stamps before and after it. Messages without
    both neighbours (at a window's edges) are left out."""
    n = len(records)

    def around(value) -> tuple[list, list]:
        prev, nxt = [None] * n, [None] * n
        last = None
        for i, r in enumerate(records):
            last = value(r) if value(r) is not None else last
            prev[i] = last
        last = None
        for i in range(n - 1, -1, -1):
            last = value(records[i]) if value(records[i]) is not None else last
            nxt[i] = last
        return prev, nxt

    sim_prev, sim_next = around(lambda r: r.sim)
    unix_prev, unix_next = around(lambda r: r.unix)
    out: dict[str, list[tuple[float, str]]] = {}
    for i, r in enumerate(records):
        if r.name == "SYSTEM_TIME":
            stamp, clock = r.unix, "wall"
        elif r.name in WALL_CLOCK_MESSAGES:
            if unix_prev[i] is None or unix_next[i] is None:
                continue
            stamp, clock = 0.5 * (unix_prev[i] + unix_next[i]), "wall"
        elif r.name in SIM_STAMP:
            stamp, clock = r.sim, "sim"
        elif r.name == "SIM_STATE":
            if sim_prev[i] is None or sim_next[i] is None:
                continue
            stamp, clock = 0.5 * (sim_prev[i] + sim_next[i]), "sim"
        else:
            continue  # replies, STATUSTEXT
        out.setdefault(r.name, []).append((stamp, clock))
    return out


def _check_rate(name: str, want: float, got: list[tuple[float, str]], report: list, failures: list) -> None:
    if len(got) < 3:
        failures.append(f"{name}: only {len(got)} messages (want {want:g} Hz)")
        return
    clock = got[0][1]
    span = got[-1][0] - got[0][0]
    rate = (len(got) - 1) / span if span > 0 else float("inf")
    line = f"{name:26s} {rate:7.3f} Hz (want {want:g} Hz, {clock} clock, {len(got)} msgs)"
    report.append(line)
    if abs(rate - want) > RATE_TOL * want:
        failures.append(line)


def _collect(m, measure_s: float) -> list[Received]:
    """Every message of the vehicle, in order, from now until its simulated time has advanced
    ``measure_s`` s (the first simulated stamp seen is the start); GCS heartbeats at 1 Hz meanwhile.
    Bounded by ``WINDOW_WALL_LIMIT_S`` of wall time."""
    out: list[Received] = []
    t_wall_end = time.monotonic() + WINDOW_WALL_LIMIT_S
    next_hb = 0.0
    sim_start = sim_now = None
    while sim_start is None or sim_now - sim_start < measure_s:
        now = time.monotonic()
        assert now < t_wall_end, (f"simulated time advanced only {0 if sim_start is None else sim_now - sim_start:.1f} s "
                                  f"of {measure_s:g} s in {WINDOW_WALL_LIMIT_S:g} s of wall time")
        if now >= next_hb:
            m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is None or msg.get_srcSystem() != 1:
            continue
        name = msg.get_type()
        sim = None
        if name in SIM_STAMP:
            field, scale = SIM_STAMP[name]
            sim = getattr(msg, field) * scale
            sim_start = sim if sim_start is None else sim_start
            sim_now = sim if sim_now is None else max(sim_now, sim)
        unix = msg.time_unix_usec * 1e-6 if name == "SYSTEM_TIME" else None
        out.append(Received(name, sim, unix))
    return out
