"""Telemetry and inbound limits of the MAVLink server (the 50 Hz cap, the per-link send budget,
the per-call bounds, the bounded receive queues). Behaviour only: the clocks are injected, no
assertion depends on how fast this machine is."""

from __future__ import annotations

import collections
import math
import os
import socket
import time
from types import SimpleNamespace

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander import Commander, LinkStatus, NavigationPlanner
from autopilot.configuration import load_config
from autopilot.mavlink import endpoint as endpoint_mod
from autopilot.mavlink.endpoint import MavlinkEndpoint
from autopilot.mavlink.links import Received
from autopilot.mavlink.server import MAX_MESSAGES_PER_SERVICE, MavlinkServer, make_snapshot
from autopilot.mavlink.stream_scheduler import (
    DATA_STREAM_GROUPS,
    DEFAULT_RATES_HZ,
    MAX_RATE_HZ,
    MIN_INTERVAL_US,
    STREAM_FRAME_BYTES,
    STREAM_MSGS_PER_CALL,
    STREAMABLE,
    SendBudget,
    StreamScheduler,
)
from autopilot.nav_state import NavState
from autopilot.geodesy import LocalFrame
from autopilot.navigation.mission import MissionStore
from autopilot.parameters import ParameterRegistry
from helpers.processes import wait_until

GCS = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
NAME_OF = {v: k for k, v in STREAMABLE.items()}


class FakeEndpoint:
    """What the server needs of an endpoint; records what is sent, per link, in order."""

    system_id = 1
    component_id = 1
    _thread = object()  # "started"

    def __init__(self, links=(0,)) -> None:
        self.links = list(links)
        self.sent: list[tuple[int, object]] = []
        self.rx: collections.deque[Received] = collections.deque()
        self.accept_types = None

    def channels(self):
        return [SimpleNamespace(link_id=link) for link in self.links]

    def send(self, msg, link_id=None) -> None:
        for link in (self.links if link_id is None else [link_id]):
            self.sent.append((link, msg))

    def poll(self, max_messages=500):
        out = []
        while self.rx and len(out) < max_messages:
            out.append(self.rx.popleft())
        return out

    def gcs_seen(self):
        return None

    def close(self) -> None:
        pass

    def inject(self, msg, link_id=0) -> None:
        """``msg`` as it arrives from a GCS (packed and parsed, so it has its header)."""
        parsed = mavlink.MAVLink(None).parse_char(msg.pack(GCS))
        self.rx.append(Received(link_id, parsed, 0.0))

    def types(self, link_id=None):
        return [m.get_type() for link, m in self.sent if link_id is None or link == link_id]


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def make_server(links=(0,)):
    cfg = load_config()
    registry = ParameterRegistry(cfg)
    frame = LocalFrame.from_config(cfg.home)
    nav_cfg = registry.section("navigation")
    store = MissionStore(frame, nav_cfg)
    commander = Commander(registry.section("failsafe"), NavigationPlanner(nav_cfg), store)
    ep = FakeEndpoint(links)
    clock = Clock()
    server = MavlinkServer(ep, commander, store, registry, frame, wall_clock=clock, unix_clock=lambda: 1.7e9)
    return server, ep, clock


def step(server, t_us, wall):
    c = server.commander
    nav = NavState(t_us, np.zeros(3), np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    c.step(t_us, nav, LinkStatus(0.0, None))
    server.service(lambda: make_snapshot(c, t_us), sim_s=t_us * 1e-6, wall_s=wall)


def command(cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    return GCS.command_long_encode(1, 1, cmd, 0, *p)


# ---- the 50 Hz cap -----------------------------------------------------------------------


def test_cap_is_50_hz_and_interval_20000_us() -> None:
    assert MAX_RATE_HZ == 50.0 and MIN_INTERVAL_US == 20000


def test_scheduler_caps_every_path() -> None:
    s = StreamScheduler()
    assert s.set_rate(0, "ATTITUDE", 20000.0) == MAX_RATE_HZ
    assert s.set_rate(0, "ATTITUDE", math.inf) == MAX_RATE_HZ
    assert s.set_rate(0, "ATTITUDE", math.nan) == 0.0
    assert s.set_rate(0, "ATTITUDE", 25.0) == 25.0
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert s.set_interval_us(0, att, 1.0)
    assert s.rates(0)["ATTITUDE"] == MAX_RATE_HZ and s.interval_us(0, att) == MIN_INTERVAL_US
    assert s.set_interval_us(0, att, 50_000) and s.interval_us(0, att) == 50_000
    s.request_data_stream(1, mavlink.MAV_DATA_STREAM_ALL, 20000, True)
    names = {n for g in DATA_STREAM_GROUPS.values() for n in g}
    assert names and all(s.rates(1)[n] == MAX_RATE_HZ for n in names)
    assert all(s.interval_us(1, mid) == MIN_INTERVAL_US for mid, n in STREAMABLE.items() if n in names)


def test_set_message_interval_below_cap_is_accepted_and_answered_with_the_capped_interval() -> None:
    server, ep, clock = make_server()
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    ep.inject(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 1000))  # 1 kHz asked
    step(server, 4000, clock.t)
    types = ep.types()
    i = types.index("COMMAND_ACK")
    ack = ep.sent[i][1]
    assert ack.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert types[i + 1] == "MESSAGE_INTERVAL"  # right after the ACK
    mi = ep.sent[i + 1][1]
    assert mi.message_id == att and mi.interval_us == MIN_INTERVAL_US
    # GET_MESSAGE_INTERVAL reports the capped interval
    ep.sent.clear()
    ep.inject(command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, att))
    step(server, 8000, clock.t)
    answers = [m for _, m in ep.sent if m.get_type() == "MESSAGE_INTERVAL"]
    assert len(answers) == 1 and answers[0].interval_us == MIN_INTERVAL_US


def test_set_message_interval_within_cap_sends_no_extra_answer() -> None:
    server, ep, clock = make_server()
    ep.inject(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, MIN_INTERVAL_US))
    step(server, 4000, clock.t)
    assert "COMMAND_ACK" in ep.types() and "MESSAGE_INTERVAL" not in ep.types()


@pytest.mark.parametrize("path", ["interval", "data_stream"])
def test_streams_never_exceed_50_hz(path) -> None:
    server, ep, clock = make_server()
    if path == "interval":
        for mid in STREAMABLE:
            ep.inject(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1))
    else:
        ep.inject(GCS.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_ALL, 20000, 1))
    # 2 s at a 1 kHz service rate, simulated time = wall time
    for k in range(1, 2001):
        clock.t = 100.0 + k * 1e-3
        step(server, k * 1000, clock.t)
    counts = collections.Counter(ep.types())
    for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
        assert 2 * MAX_RATE_HZ - 2 <= counts[name] <= 2 * MAX_RATE_HZ + 1, (name, counts[name])
    for name in STREAM_FRAME_BYTES:  # (SIM_STATE etc. need data this snapshot lacks)
        assert counts[name] <= 2 * MAX_RATE_HZ + 1, (name, counts[name])
    assert server.telemetry_dropped(0) == 0  # all of it fits the budget at real time


# ---- the send budget ---------------------------------------------------------------------


def test_budget_drops_streams_in_fast_lockstep_but_never_a_reply() -> None:
    server, ep, clock = make_server(links=(0, 1))
    server.budget = SendBudget(bytes_per_s=4000, burst_s=0.25)
    ep.inject(GCS.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_ALL, 50, 1), link_id=0)
    n_cmds = 0
    wall0 = clock.t
    # 10 s of wall time, simulated time 20x faster (a 4 ms frame every 0.2 ms of wall)
    for k in range(1, 50_001):
        clock.t = wall0 + k * 0.0002
        if k % 500 == 0:  # a command every 0.1 s of wall on link 0, answered with an ACK
            ep.inject(command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0)
            n_cmds += 1
        step(server, k * 4000, clock.t)
    wall_s = clock.t - wall0
    acks = [m for link, m in ep.sent if m.get_type() == "COMMAND_ACK" and link == 0]
    assert len(acks) == n_cmds and all(a.result == mavlink.MAV_RESULT_ACCEPTED for a in acks)
    assert ep.types(0).count("AUTOPILOT_VERSION") == n_cmds
    for link in (0, 1):
        assert server.telemetry_dropped(link) > 0
        stream_bytes = sum(STREAM_FRAME_BYTES[m.get_type()] for lk, m in ep.sent
                           if lk == link and m.get_type() in STREAM_FRAME_BYTES and m.get_type() != "HEARTBEAT")
        assert stream_bytes <= 4000 * wall_s + server.budget.capacity
        # HEARTBEAT is exempt: 1 Hz of wall time still
        assert abs(ep.types(link).count("HEARTBEAT") - wall_s) <= 1.5
    assert server.counters.telemetry_dropped == server.telemetry_dropped(0) + server.telemetry_dropped(1)
    # the drops are shared out: every default stream of link 1 still got through sometimes
    counts1 = collections.Counter(ep.types(1))
    snap = make_snapshot(server.commander, 0)
    buildable = [n for n, r in DEFAULT_RATES_HZ.items()
                 if r >= 1.0 and (n == "MISSION_CURRENT" or server.builder.build(n, snap) is not None)]
    assert len(buildable) >= 8
    for name in buildable:
        assert counts1[name] > 0, name


def test_replies_are_never_refused_even_with_the_budget_spent() -> None:
    server, ep, clock = make_server()
    server.budget = SendBudget(bytes_per_s=1, burst_s=1)  # nothing left for streams
    for k in range(1, 201):
        clock.t += 0.004
        if k % 10 == 0:
            ep.inject(GCS.param_request_read_encode(1, 1, b"FS_FENCE_ALT", -1))
            ep.inject(command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE))
        step(server, k * 4000, clock.t)
    types = ep.types()
    assert types.count("PARAM_VALUE") == 20 and types.count("COMMAND_ACK") == 20
    assert types.count("MESSAGE_INTERVAL") == 20
    assert "ATTITUDE" not in types and server.telemetry_dropped(0) > 0


def test_send_budget_bucket() -> None:
    b = SendBudget(bytes_per_s=1000, burst_s=0.5)
    assert b.allows(0, 500, 0.0) and not b.allows(0, 501, 0.0)
    b.charge(0, 2000, 0.0)  # a reply burst: debt, at most one bucket depth
    assert not b.allows(0, 1, 0.4)
    assert b.allows(0, 99, 0.6) and not b.allows(0, 101, 0.6)  # -500 + 600 = 100
    assert b.allows(1, 500, 0.0)  # links are independent


# ---- per-call bounds ---------------------------------------------------------------------


def test_stream_messages_per_link_and_call_are_bounded_and_deferred() -> None:
    s = StreamScheduler()
    first = s.due([0, 1], 0.0, 0.0, max_per_link=STREAM_MSGS_PER_CALL)
    per_link = collections.Counter(link for links in first.values() for link in links)
    assert per_link == {0: STREAM_MSGS_PER_CALL, 1: STREAM_MSGS_PER_CALL}
    assert "HEARTBEAT" in first
    # the rest go out on the following calls, each bounded, none twice
    active = [n for n, r in DEFAULT_RATES_HZ.items() if r > 0]
    calls = [first]
    for k in range(1, math.ceil(len(active) / STREAM_MSGS_PER_CALL)):
        calls.append(s.due([0, 1], 0.001 * k, 0.001 * k, max_per_link=STREAM_MSGS_PER_CALL))
    for c in calls:
        counts = collections.Counter(link for links in c.values() for link in links)
        assert max(counts.values()) <= STREAM_MSGS_PER_CALL
    sent = [n for c in calls for n in c]
    assert set(sent) == set(active) and len(sent) == len(set(sent))


def test_received_messages_per_call_are_bounded() -> None:
    server, ep, clock = make_server()
    assert MAX_MESSAGES_PER_SERVICE == 20
    for _ in range(100):
        ep.inject(GCS.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    step(server, 4000, clock.t)
    assert server.counters.handled == MAX_MESSAGES_PER_SERVICE and len(ep.rx) == 100 - MAX_MESSAGES_PER_SERVICE
    for k in range(2, 6):
        step(server, k * 4000, clock.t)
    assert server.counters.handled == 100 and not ep.rx


# ---- the endpoint's receive side -----------------------------------------------------------


def _frames(n, make):
    return b"".join(bytes(make(i).pack(GCS)) for i in range(n))


def test_receive_queue_is_bounded_per_link_and_drops_the_oldest() -> None:
    ep = MavlinkEndpoint(["udpout:127.0.0.1:9"], system_id=1, component_id=1)
    a = ep._add_channel("a", "tcpin", None)
    b = ep._add_channel("b", "tcpin", None)
    n = endpoint_mod.RX_QUEUE_PER_LINK + 44
    ep._deliver(a, _frames(n, lambda i: command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, i)), 0.0)
    ep._deliver(b, _frames(3, lambda i: command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 1000 + i)), 0.0)
    assert ep.stats.rx_dropped == 44 and ep.pending() == endpoint_mod.RX_QUEUE_PER_LINK + 3
    got = ep.poll(6)
    # round-robin: the flooded link does not starve the other one
    assert [r.link_id for r in got].count(b.link_id) == 3
    oldest_a = min(r.msg.param1 for r in got if r.link_id == a.link_id)
    assert oldest_a == 44  # the first 44 were dropped
    ep.close()


def test_frames_not_for_us_or_not_handled_are_rejected_before_the_queue() -> None:
    ep = MavlinkEndpoint(["udpout:127.0.0.1:9"], system_id=1, component_id=1)
    server, *_ = make_server()
    ep.accept_types = server.endpoint.accept_types  # what the server installs
    assert {"COMMAND_LONG", "HEARTBEAT", "PARAM_SET", "MISSION_ITEM_INT", "REQUEST_DATA_STREAM"} <= ep.accept_types
    ch = ep._add_channel("a", "tcpin", None)
    data = (_frames(5, lambda i: GCS.command_long_encode(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))  # another system
            + _frames(5, lambda i: GCS.attitude_encode(i, 0, 0, 0, 0, 0, 0))  # a type we never handle
            + _frames(2, lambda i: command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 30)))
    ep._deliver(ch, data, 0.0)
    assert ep.stats.other_target == 5 and ep.stats.unhandled_types == 5 and ep.pending() == 2
    ep.close()


def test_inbound_bytes_per_socket_are_budgeted() -> None:
    """With a frozen clock the bucket never refills: the endpoint reads one burst and then leaves
    the socket to TCP back-pressure."""
    url = "tcpin:127.0.0.1:0"
    ep = MavlinkEndpoint([url], system_id=1, component_id=1, clock=lambda: 5.0).start()
    try:
        s = socket.create_connection(ep.bound_address(url))
        s.setblocking(False)
        blob = _frames(4000, lambda i: GCS.heartbeat_encode(6, 8, 0, 0, 0, 3))  # ~84 kB
        sent = 0
        deadline = time.monotonic() + 10
        while sent < len(blob) and time.monotonic() < deadline:
            try:
                sent += s.send(blob[sent:sent + 65536])
            except BlockingIOError:
                time.sleep(0.01)
            if ep.stats.rx_paused:
                break
        wait_until(lambda: ep.stats.rx_paused, 10, message="the socket paused for its budget")
        # The window in which a refill (there is none) would show: the I/O loop going round a few
        # more times with the rest of the blob waiting (each round counts the pause), not a sleep.
        paused = ep.stats.rx_paused
        wait_until(lambda: ep.stats.rx_paused >= paused + 5, 10, message="five more rounds of the I/O loop")
        assert ep.stats.rx_bytes <= endpoint_mod.RX_BURST_BYTES + endpoint_mod.RX_CHUNK
        s.close()
    finally:
        ep.close()


def test_status_messages_keep_one_hertz_when_fast_streams_spend_the_budget() -> None:
    """SYS_STATUS (MAVSDK's health), EXTENDED_SYS_STATE, SYSTEM_TIME and MISSION_CURRENT reach every
    link at least once a second of wall time even when sim-time streams at 20x keep the budget
    spent (they were dropped at every due time before), and never more than requested."""
    server, ep, clock = make_server(links=(0, 1))
    server.budget = SendBudget(bytes_per_s=4000, burst_s=0.25)
    for link in (0, 1):
        ep.inject(GCS.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_ALL, 50, 1), link_id=link)
    wall0 = clock.t
    for k in range(1, 50_001):  # 10 s of wall, simulated time 20x faster
        clock.t = wall0 + k * 0.0002
        step(server, k * 4000, clock.t)
    for link in (0, 1):
        assert server.telemetry_dropped(link) > 0  # the budget really was spent
        types = ep.types(link)
        for name in ("SYS_STATUS", "EXTENDED_SYS_STATE", "SYSTEM_TIME", "MISSION_CURRENT"):
            assert types.count(name) >= 9, (link, name, types.count(name))
