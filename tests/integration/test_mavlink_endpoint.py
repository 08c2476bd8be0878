"""A real MAVLink endpoint on free localhost ports, driven by real pymavlink clients over UDP and
several simultaneous TCP clients. The vehicle behind it is the real commander, mission store,
parameter registry and server, on a kinematic vehicle that follows its reference (no plant, no
MPC), stepped in a background thread like the control loop. Bounded time; sockets closed."""

from __future__ import annotations

import math
import os
import random
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander import Commander, NavigationPlanner, LinkStatus
from autopilot.configuration import load_config
from autopilot.mavlink import endpoint as endpoint_mod
from autopilot.mavlink.endpoint import MavlinkEndpoint
from autopilot.mavlink.server import MAX_MESSAGES_PER_SERVICE, MavlinkServer, make_snapshot
from autopilot.mavlink.telemetry import TargetSnapshot
from autopilot.estimator_interface import NavState
from autopilot.geodesy import HomeGeodesy
from autopilot.ports import default_endpoints
from autopilot.navigation.mission import MissionStore
from autopilot.param_registry import ParameterRegistry
from helpers.mavlink_verbs import download_items, upload_items
from helpers.processes import free_udp_port

pytestmark = pytest.mark.timeout(120)


class KinematicVehicle:
    """Commander + MavlinkServer stepped every 10 ms of wall time, 20 ms of simulated time."""

    def __init__(self, urls: list[str]) -> None:
        cfg = load_config()
        self.registry = ParameterRegistry(cfg)
        self.frame = HomeGeodesy.from_config(cfg.home)
        nav_cfg = self.registry.section("navigation")
        self.store = MissionStore(self.frame, nav_cfg)
        self.commander = Commander(self.registry.section("failsafe"), NavigationPlanner(nav_cfg), self.store)
        self.endpoint = MavlinkEndpoint(urls, system_id=1, component_id=1)
        self.server = MavlinkServer(self.endpoint, self.commander, self.store, self.registry, self.frame)
        self.t_us = 0
        self.pos = np.zeros(3)
        self.max_step_s = 0.0   # wall clock, for information only (a loaded machine stretches it)
        self.steps = 0
        self.max_polled = 0     # most messages one service call (one loop step) took from the endpoint
        poll = self.endpoint.poll

        def counted_poll(max_messages: int = 500):
            got = poll(max_messages)
            self.max_polled = max(self.max_polled, len(got))
            return got

        self.endpoint.poll = counted_poll
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "KinematicVehicle":
        self.server.start()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.server.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.perf_counter()
            self.t_us += 20_000
            t = self.t_us * 1e-6
            c = self.commander
            if c.motors_enabled:
                ref = c.reference.preview(t, 0.0, 1)[0]
                new = np.array([ref[0], ref[1], max(ref[2], 0.0)])
            else:
                new = self.pos.copy()
            vel = (new - self.pos) / 0.02
            self.pos = new
            nav = NavState(self.t_us, new.copy(), vel, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
            gcs = self.endpoint.gcs_seen()
            c.step(self.t_us, nav, LinkStatus(0.0, None if gcs is None else time.monotonic() - gcs))
            target = TargetSnapshot(pos_m=c.reference.preview(t, 0.0, 1)[0], euler_rad=np.zeros(3), thrust_n=6.4)
            self.server.service(make_snapshot(c, self.t_us, target=target, comm_errors=self.endpoint.stats.bad_frames))
            self.max_step_s = max(self.max_step_s, time.perf_counter() - t0)
            self.steps += 1
            time.sleep(0.01)


def _tcp_url() -> str:
    return "tcpin:127.0.0.1:0"


@pytest.fixture()
def vehicle():
    udp_port = free_udp_port()
    with KinematicVehicle([f"udpout:127.0.0.1:{udp_port}", _tcp_url()]) as v:
        v.udp_port = udp_port
        v.tcp_port = v.endpoint.bound_address(_tcp_url())[1]
        yield v


def _connect_tcp(v, source_system=255):
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{v.tcp_port}", source_system=source_system, source_component=190)
    assert m.wait_heartbeat(timeout=5) is not None
    return m


def _ack(m, command, timeout=3.0):
    return m.recv_match(type="COMMAND_ACK", blocking=True, timeout=timeout,
                        condition=f"COMMAND_ACK.command=={command}")


def test_default_endpoints_shift_per_instance() -> None:
    assert default_endpoints(0) == ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540", "tcpin:127.0.0.1:5760"]
    assert default_endpoints(2) == ["udpout:127.0.0.1:14570", "udpout:127.0.0.1:14542", "tcpin:127.0.0.1:5780"]


def test_udp_heartbeat_mode_names_and_telemetry(vehicle) -> None:
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{vehicle.udp_port}", source_system=255)
    try:
        hb = gcs.wait_heartbeat(timeout=5)
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
        assert mavutil.mode_string_v10(hb) == "LOITER"
        gcs.set_mode("GUIDED")  # pymavlink: DO_SET_MODE with the ArduCopter number
        assert _ack(gcs, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_ACCEPTED
        deadline = time.time() + 5
        while time.time() < deadline:
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
            if hb is not None and mavutil.mode_string_v10(hb) == "GUIDED":
                break
        assert mavutil.mode_string_v10(hb) == "GUIDED"
        for mtype in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE",
                      "POSITION_TARGET_LOCAL_NED", "ATTITUDE_TARGET", "MISSION_CURRENT"):
            assert gcs.recv_match(type=mtype, blocking=True, timeout=3) is not None, mtype
        sys_status = gcs.recv_match(type="SYS_STATUS", blocking=True, timeout=3)
        gps = mavlink.MAV_SYS_STATUS_SENSOR_GPS
        assert sys_status.onboard_control_sensors_health & gps and sys_status.onboard_control_sensors_present & gps
        assert sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        # SET_MESSAGE_INTERVAL on this link: ATTITUDE at 50 Hz
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000, 0, 0, 0, 0, 0)
        assert _ack(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == mavlink.MAV_RESULT_ACCEPTED
        # AUTOPILOT_VERSION with MISSION_INT (MAVSDK discovery)
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                  0, 0, 0, 0, 0, 0)
        av = gcs.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=3)
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    finally:
        gcs.close()


def test_several_tcp_clients_params_list_get_set(vehicle) -> None:
    clients = [_connect_tcp(vehicle, 250 + i) for i in range(3)]
    try:
        n_params = len(vehicle.registry)
        for m in clients:
            m.mav.param_request_list_send(1, 1)
        for m in clients:
            seen: set[int] = set()
            deadline = time.time() + 10
            while len(seen) < n_params and time.time() < deadline:
                pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
                if pv is None:
                    break
                assert pv.param_count == n_params and pv.param_type == mavlink.MAV_PARAM_TYPE_REAL32
                seen.add(pv.param_index)
            assert len(seen) == n_params
        a, b = clients[0], clients[1]
        a.mav.param_request_read_send(1, 1, b"FS_FENCE_ALT", -1)
        pv = a.recv_match(type="PARAM_VALUE", blocking=True, timeout=3, condition='PARAM_VALUE.param_id=="FS_FENCE_ALT"')
        assert pv.param_value == pytest.approx(vehicle.registry.get("FS_FENCE_ALT"))
        a.mav.param_set_send(1, 1, b"FS_FENCE_ALT", 77.5, mavlink.MAV_PARAM_TYPE_REAL32)
        echo = a.recv_match(type="PARAM_VALUE", blocking=True, timeout=3, condition='PARAM_VALUE.param_id=="FS_FENCE_ALT"')
        assert echo.param_value == pytest.approx(77.5)
        other = b.recv_match(type="PARAM_VALUE", blocking=True, timeout=3, condition='PARAM_VALUE.param_id=="FS_FENCE_ALT"')
        assert other.param_value == pytest.approx(77.5)  # broadcast to every GCS
        # out of range: refused, echoes the unchanged value with a STATUSTEXT
        a.mav.param_set_send(1, 1, b"FS_FENCE_ALT", 1e9, mavlink.MAV_PARAM_TYPE_REAL32)
        echo = a.recv_match(type="PARAM_VALUE", blocking=True, timeout=3, condition='PARAM_VALUE.param_id=="FS_FENCE_ALT"')
        assert echo.param_value == pytest.approx(77.5)
        # a 16-character id round-trips
        long_id = next(s.param_id for s in vehicle.registry.specs if len(s.param_id) == 16)
        a.mav.param_request_read_send(1, 1, long_id.encode(), -1)
        pv = a.recv_match(type="PARAM_VALUE", blocking=True, timeout=3, condition=f'PARAM_VALUE.param_id=="{long_id}"')
        assert pv is not None
    finally:
        for m in clients:
            m.close()
    assert vehicle.endpoint.stats.tcp_accepted >= 3


FRAMES = [
    (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 1), (mavlink.MAV_FRAME_GLOBAL_INT, 1),
    (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 1), (mavlink.MAV_FRAME_GLOBAL, 1),
    (mavlink.MAV_FRAME_LOCAL_NED, 0), (mavlink.MAV_FRAME_LOCAL_ENU, 0),
]


def _items_for(frame: int, is_global: int, home) -> list[tuple]:
    out = []
    for seq in range(3):
        if is_global:
            x, y = int(home.lat_deg * 1e7) + 100 * seq, int(home.lon_deg * 1e7) - 50 * seq
            z = 3.0 + seq + (home.alt_m if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT) else 0.0)
        else:
            x, y = 10_000 * seq, -5_000 * seq
            z = -(3.0 + seq) if frame == mavlink.MAV_FRAME_LOCAL_NED else 3.0 + seq
        out.append((seq, frame, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0, x, y, z))
    return out


def test_mission_round_trip_in_every_frame_over_tcp(vehicle) -> None:
    m = _connect_tcp(vehicle)
    home = load_config().home
    try:
        for frame, is_global in FRAMES:
            items = _items_for(frame, is_global, home)
            assert upload_items(m, items) == mavlink.MAV_MISSION_ACCEPTED, frame
            got = download_items(m)
            assert [(g.seq, g.frame, g.command, g.x, g.y) for g in got] == [(i[0], i[1], i[2], i[9], i[10]) for i in items]
            assert [g.z for g in got] == pytest.approx([i[11] for i in items])
        # an error leaves the stored mission as it was
        bad = _items_for(*FRAMES[0], home)
        bad[1] = bad[1][:1] + (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,) + bad[1][2:]
        assert upload_items(m, bad) == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        assert [g.frame for g in download_items(m)] == [FRAMES[-1][0]] * 3
    finally:
        m.close()


def test_commands_acked_once_under_retransmission(vehicle) -> None:
    m = _connect_tcp(vehicle)
    try:
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert _ack(m, 400).result == mavlink.MAV_RESULT_ACCEPTED
        # takeoff sent three times with rising confirmation: executed once, ACKed each time
        for conf in range(3):
            m.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, conf, 0, 0, 0, 0, 0, 0, 4.0)
        acks = [_ack(m, 22) for _ in range(3)]
        assert [a.result for a in acks] == [mavlink.MAV_RESULT_ACCEPTED] * 3
        assert all(a.target_system == 255 for a in acks)
        assert vehicle.server.commands.stats.deduplicated == 2
        # a genuinely new takeoff (confirmation 0) is executed: denied, already flying
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 4.0)
        assert _ack(m, 22).result == mavlink.MAV_RESULT_DENIED
        # unknown commands are answered too
        m.mav.command_long_send(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0)
        assert _ack(m, 31337).result == mavlink.MAV_RESULT_UNSUPPORTED
        # GUIDED go-to by SET_POSITION_TARGET_LOCAL_NED (NED: 2 m north, 5 m up)
        deadline = time.time() + 15
        while time.time() < deadline and vehicle.pos[2] < 3.9:
            time.sleep(0.1)
        m.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b100111111000,
                                                 2.0, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0)
        deadline = time.time() + 20
        while time.time() < deadline and np.linalg.norm(vehicle.pos - [0.0, 2.0, 5.0]) > 0.05:
            time.sleep(0.1)
        assert np.linalg.norm(vehicle.pos - [0.0, 2.0, 5.0]) < 0.05
    finally:
        m.close()


def test_flood_of_garbage_is_counted_and_survived(vehicle) -> None:
    good = _connect_tcp(vehicle)
    rng = random.Random(5)
    junk_mav = mavlink.MAVLink(None, 7, 7)
    try:
        flooders = [socket.create_connection(("127.0.0.1", vehicle.tcp_port)) for _ in range(2)]
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        vehicle_udp = vehicle.endpoint.bound_address(f"udpout:127.0.0.1:{vehicle.udp_port}")
        st = vehicle.endpoint.stats

        def garbage() -> tuple[bytes, bytes]:
            """(TCP chunk, UDP datagram): random bytes, corrupt, truncated, foreign and unknown frames."""
            blob = rng.randbytes(rng.randint(1, 300))
            frame = bytearray(junk_mav.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(junk_mav))
            corrupt = bytearray(frame)
            corrupt[rng.randrange(len(corrupt))] ^= 0xFF
            truncated = bytes(frame[: rng.randint(1, len(frame) - 1)])
            other = junk_mav.command_long_encode(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(junk_mav)  # another system
            unknown = bytes(frame[:7]) + bytes([0xAB, 0xCD, 0x00]) + bytes(frame[10:])  # unknown msgid, bad crc
            return blob + bytes(corrupt) + truncated + bytes(other) + unknown, blob + bytes(corrupt)

        t_a = time.monotonic()
        rx_a, steps_a = st.rx_bytes, vehicle.steps
        # First a burst of 3 receive budgets per flooder at once (over budget however slowly this
        # loop runs on a loaded machine), then 2 s of steady garbage.
        opening = b""
        while len(opening) < 3 * endpoint_mod.RX_BURST_BYTES:
            opening += garbage()[0]
        for s in flooders:
            s.sendall(opening)
        t_end = time.time() + 2.0
        sent = 0
        while time.time() < t_end:
            chunk, datagram = garbage()
            for s in flooders:
                s.sendall(chunk)
            udp.sendto(datagram, ("127.0.0.1", vehicle_udp[1]))
            sent += 1
            time.sleep(0.002)
        # the good client is still served
        good.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                   0, 0, 0, 0, 0, 0)
        assert good.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5) is not None
        assert good.recv_match(type="HEARTBEAT", blocking=True, timeout=3) is not None
        rx_b, steps_b = st.rx_bytes, vehicle.steps
        t_b = time.monotonic()
        for s in flooders:
            s.close()
        udp.close()
    finally:
        good.close()
    assert st.bad_frames > sent and st.other_target > 0 and st.unknown_messages > 0
    assert not vehicle.commander.armed  # the other system's ARM never reached the commander
    # The loop is not stalled by the flood because of what the endpoint promises, asserted on its
    # counters (not on a wall-clock step time, which a busy CI machine stretches whatever the code):
    # the receive budget engaged, and the I/O thread read (so parsed, holding the GIL) no more than
    # the total budget allows over the window (one-sided: a slower machine only reads less), and
    # no loop step handled more than MAX_MESSAGES_PER_SERVICE messages.
    assert st.rx_paused > 0, "the flood never exceeded the receive budget"
    total_burst = max(endpoint_mod.RX_BURST_BYTES, endpoint_mod.RX_BYTES_PER_S_TOTAL // 4)
    allowed = total_burst + endpoint_mod.RX_BYTES_PER_S_TOTAL * (t_b - t_a) + 4 * endpoint_mod.RX_CHUNK
    assert rx_b - rx_a <= allowed, (rx_b - rx_a, allowed)
    assert 0 < vehicle.max_polled <= MAX_MESSAGES_PER_SERVICE
    assert steps_b > steps_a, "the loop kept stepping through the flood"
    print(f"flood: {sent} rounds, {rx_b - rx_a} B read in {t_b - t_a:.2f} s (budget {allowed:.0f} B), "
          f"{st.rx_paused} pauses, {steps_b - steps_a} loop steps, longest step {vehicle.max_step_s * 1e3:.1f} ms (wall)")


def test_well_formed_messages_with_hostile_values_never_break_a_handler(vehicle) -> None:
    m = _connect_tcp(vehicle)
    rng = random.Random(11)
    nasty = [math.nan, math.inf, -math.inf, 0.0, -1.0, 1e38, -1e38, 21196.0, 1.0, 4.0, 65535.0]
    commands = [400, 22, 21, 20, 17, 300, 176, 193, 178, 224, 192, 511, 510, 512, 520, 410, 179, 241, 31337]
    try:
        for _ in range(400):
            f = [rng.choice(nasty) for _ in range(7)]
            kind = rng.randrange(8)
            if kind == 0:
                m.mav.command_long_send(1, 1, rng.choice(commands), rng.randrange(256), *f)
            elif kind == 1:
                m.mav.command_int_send(1, 1, rng.randrange(12), rng.choice(commands), 0, 0, *f[:4],
                                       rng.randrange(-2**31, 2**31), rng.randrange(-2**31, 2**31), f[6])
            elif kind == 2:
                m.mav.param_set_send(1, 1, rng.choice([b"FS_FENCE_ALT", b"EKF_KIND", b"X" * 16, b""]), f[0],
                                     mavlink.MAV_PARAM_TYPE_REAL32)
            elif kind == 3:
                m.mav.mission_count_send(1, 1, rng.randrange(65536), rng.choice([0, 1, 2, 255, 7]))
            elif kind == 4:
                m.mav.mission_item_int_send(1, 1, rng.randrange(5), rng.randrange(20), rng.choice([16, 21, 22, 178, 5]),
                                            rng.randrange(3), rng.randrange(3), *f[:4], rng.randrange(-2**31, 2**31),
                                            rng.randrange(-2**31, 2**31), f[6], rng.choice([0, 1]))
            elif kind == 5:
                m.mav.set_position_target_local_ned_send(0, 1, 1, rng.randrange(12), rng.randrange(65536), *f[:3],
                                                         *f[3:6], 0, 0, 0, f[6], 0)
            elif kind == 6:
                m.mav.set_position_target_global_int_send(0, 1, 1, rng.randrange(12), rng.randrange(65536),
                                                          rng.randrange(-2**31, 2**31), rng.randrange(-2**31, 2**31),
                                                          f[0], 0, 0, 0, 0, 0, 0, f[1], 0)
            else:
                m.mav.set_mode_send(1, rng.randrange(256), rng.randrange(2**32))
                m.mav.request_data_stream_send(1, 1, rng.randrange(256), rng.randrange(65536), rng.randrange(2))
            if _ % 50 == 0:
                time.sleep(0.05)
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                0, 0, 0, 0, 0, 0)
        assert m.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=10) is not None
    finally:
        m.close()
    assert vehicle.server.counters.handler_errors == 0
    assert vehicle.server.commands.stats.errors == 0
