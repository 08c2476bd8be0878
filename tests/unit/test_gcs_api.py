"""gcs_tools api: mission upload retries, rejection, command retransmission and arming refusal,
against a small scripted MAVLink peer over a real UDP socket on localhost.

The peer is a script, not a vehicle model: it drops chosen messages once, so the client's
timeouts and retransmissions are exercised exactly where the mission protocol says.

Timeouts are measured on an injected clock (:class:`PeerIdleClock`, through the client's
``clock`` seam, :attr:`gcs_tools.link.Link.clock`): its time passes only while the client waits
on a peer that has handled everything sent to it. So a loaded machine (a peer thread scheduled
late) can neither cause a spurious retransmission nor break a duration check, and the durations
are asserted exactly: "gave up after 3 timeouts of 0.2 s" is ``clock == 0.6``.
"""

from __future__ import annotations

import os
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil

from gcs_tools.api import (
    ArmingRefused,
    MissionItem,
    MissionRejected,
    MissionTransferTimeout,
    NoHeartbeat,
    connect,
)
from helpers.processes import free_udp_port

m = mavutil.mavlink


class Peer(threading.Thread):
    """Scripted vehicle: ``handler(peer, msg)`` answers each message from the GCS."""

    def __init__(self, port: int, handler) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
        self.handler = handler
        self.stop = threading.Event()
        self.seen: list = []
        self.handled = 0  # messages of self.seen whose handler has returned (answers sent)
        self.state: dict = {}

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_type() in ("BAD_DATA", "HEARTBEAT"):
                continue
            self.seen.append(msg)
            self.handler(self, msg)
            self.handled += 1

    def close(self) -> None:
        self.stop.set()
        self.join(2.0)
        self.conn.close()


class PeerIdleClock:
    """The client's clock in these tests: time passes only while the client waits on an idle peer.

    Installed on a :class:`gcs_tools.vehicle.Vehicle` talking to a :class:`Peer`: when a receive
    of the client returns nothing after ``timeout`` s and the peer has handled every non-HEARTBEAT
    message the client sent (so its answers, if any, were sent already), and a non-blocking
    receive finds nothing either, the clock advances by that ``timeout``. Otherwise (the peer is
    still working, however late the machine schedules it) it stands still. ``now`` starts at 0;
    :attr:`sent` lists ``(now, message type)`` of what the client sent.
    """

    def __init__(self) -> None:
        self.now = 0.0
        self.sent: list[tuple[float, str]] = []

    def __call__(self) -> float:
        return self.now

    def install(self, v, peer: Peer) -> None:
        v.add_listener(lambda msg: msg.get_type() == "HEARTBEAT" or self.sent.append((self.now, msg.get_type())),
                       sent=True)
        recv_match = v.conn.recv_match

        def recv_waiting_on_peer(*args, blocking: bool = False, timeout: float | None = None, **kw):
            msg = recv_match(*args, blocking=blocking, timeout=timeout, **kw)
            if msg is None and blocking and timeout and peer.handled == len(self.sent):
                msg = recv_match(*args, blocking=False, **kw)  # an answer sent as the peer went idle
                if msg is None:
                    self.now += timeout
            return msg

        v.conn.recv_match = recv_waiting_on_peer

    def times(self, mtype: str) -> list[float]:
        """Clock readings at which the client sent ``mtype``."""
        return [t for t, name in self.sent if name == mtype]


@pytest.fixture
def link():
    made = []

    def make(handler):
        port = free_udp_port()
        peer = Peer(port, handler)
        peer.start()
        clock = PeerIdleClock()
        v = connect(f"udpout:127.0.0.1:{port}", wait_heartbeat=False, clock=clock)
        v.target_system, v.target_component = 1, 1
        clock.install(v, peer)
        made.append((peer, v))
        return peer, v

    yield make
    for peer, v in made:
        v.close()
        peer.close()


ITEMS = [
    MissionItem(command=m.MAV_CMD_DO_CHANGE_SPEED, frame=m.MAV_FRAME_MISSION, param1=1, param2=0.51, param3=-1),
    MissionItem(command=m.MAV_CMD_NAV_WAYPOINT, x=47.3977420, y=8.5456072, z=1.0),
    MissionItem(command=m.MAV_CMD_NAV_LAND, x=47.3977420, y=8.5456072, z=0.0),
]


def lossy_vehicle(peer: Peer, msg) -> None:
    """Drops the first MISSION_COUNT, the first copy of item 1 and of the final item 2;
    requests item 1 with the legacy MISSION_REQUEST."""
    st = peer.state
    mav = peer.conn.mav
    t = msg.get_type()
    if t == "MISSION_COUNT":
        st["counts"] = st.get("counts", 0) + 1
        if st["counts"] == 1:
            return
        st["n"], st["got"] = msg.count, []
        mav.mission_request_int_send(255, 190, 0, 0)
    elif t == "MISSION_ITEM_INT":
        key = f"copies{msg.seq}"
        st[key] = st.get(key, 0) + 1
        if msg.seq in (1, 2) and st[key] == 1:
            return  # "lost"
        if msg.seq != len(st["got"]):
            return  # out of sequence: drop (the protocol re-requests)
        st["got"].append(msg)
        if len(st["got"]) == st["n"]:
            mav.mission_ack_send(255, 190, m.MAV_MISSION_ACCEPTED, 0)
        elif len(st["got"]) == 1:
            mav.mission_request_send(255, 190, 1, 0)  # legacy request
        else:
            mav.mission_request_int_send(255, 190, len(st["got"]), 0)


def test_upload_retries_count_and_items(link):
    peer, v = link(lossy_vehicle)
    v.mission.upload(ITEMS, timeout_s=0.3, retries=5)
    st = peer.state
    assert st["counts"] == 2  # MISSION_COUNT resent once after the timeout
    assert st["copies1"] == 2 and st["copies2"] == 2  # lost items resent, final one re-acknowledged
    # Each loss cost exactly one timeout and the resend went out when it expired; nothing else waited.
    assert v.clock.times("MISSION_COUNT") == [0.0, pytest.approx(0.3)]
    assert v.clock.times("MISSION_ITEM_INT")[-1] == pytest.approx(0.9)
    assert v.clock() == pytest.approx(0.9)
    got = [MissionItem.from_mavlink(x) for x in st["got"]]
    assert [g.command for g in got] == [i.command for i in ITEMS]
    assert got[1].int_xy() == (473977420, 85456072) and got[1].frame == m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert all(x.get_type() == "MISSION_ITEM_INT" for x in st["got"])  # also for the legacy request


def rejecting_vehicle(peer: Peer, msg) -> None:
    mav = peer.conn.mav
    if msg.get_type() == "MISSION_COUNT":
        mav.mission_request_int_send(255, 190, 0, 0)
    elif msg.get_type() == "MISSION_ITEM_INT":
        if msg.seq == 1:
            mav.statustext_send(m.MAV_SEVERITY_ERROR, b"Mission: waypoint too far from home")
            mav.mission_ack_send(255, 190, m.MAV_MISSION_INVALID_PARAM5_X, 0)
        else:
            mav.mission_request_int_send(255, 190, msg.seq + 1, 0)


def test_upload_rejection_names_item_and_result(link):
    _, v = link(rejecting_vehicle)
    with pytest.raises(MissionRejected) as ei:
        v.mission.upload(ITEMS, timeout_s=0.3)
    e = ei.value
    assert e.item_seq == 1 and e.result_code == m.MAV_MISSION_INVALID_PARAM5_X
    assert e.result_name == "MAV_MISSION_INVALID_PARAM5_X"
    assert "too far from home" in e.reason
    assert "item 1 (MAV_CMD_NAV_WAYPOINT" in str(e)


def test_upload_gives_up_after_retries(link):
    peer, v = link(lambda p, msg: None)
    with pytest.raises(MissionTransferTimeout, match="MISSION_COUNT"):
        v.mission.upload(ITEMS, timeout_s=0.2, retries=2)
    # retries + 1 tries of timeout_s each, a resend as each one expired, the error at the third
    assert v.clock.times("MISSION_COUNT") == [0.0, pytest.approx(0.2), pytest.approx(0.4)]
    assert v.clock() == pytest.approx(0.6)
    assert sum(1 for x in peer.seen if x.get_type() == "MISSION_COUNT") == 3


def test_command_retransmits_with_rising_confirmation(link):
    def handler(peer, msg):
        if msg.get_type() == "COMMAND_LONG" and msg.confirmation >= 1:
            peer.conn.mav.command_ack_send(msg.command, m.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)

    peer, v = link(handler)
    ack = v.command_long(m.MAV_CMD_SET_MESSAGE_INTERVAL, [32, 20000], timeout_s=0.25, retries=3)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    confs = [x.confirmation for x in peer.seen if x.get_type() == "COMMAND_LONG"]
    assert confs == [0, 1]
    assert v.clock.times("COMMAND_LONG") == [0.0, pytest.approx(0.25)]  # retransmitted at the timeout


def test_arming_refused_names_the_check(link):
    def handler(peer, msg):
        if msg.get_type() == "COMMAND_LONG" and msg.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            peer.conn.mav.statustext_send(m.MAV_SEVERITY_CRITICAL, b"PreArm: Position estimate not ready")
            long = b"Arm: throttle failsafe configured but the radio receiver is missing entirely"
            peer.conn.mav.statustext_send(m.MAV_SEVERITY_CRITICAL, long[:50], 7, 0)
            peer.conn.mav.statustext_send(m.MAV_SEVERITY_CRITICAL, long[50:], 7, 1)
            peer.conn.mav.command_ack_send(msg.command, m.MAV_RESULT_DENIED, 0, 0, 255, 190)

    _, v = link(handler)
    with pytest.raises(ArmingRefused) as ei:
        v.arm()
    assert "PreArm: Position estimate not ready" in str(ei.value)
    assert "radio receiver is missing entirely" in str(ei.value)  # chunks joined
    assert len(v.statustexts) == 2
    assert ei.value.result == m.MAV_RESULT_DENIED


def test_no_heartbeat_is_a_clear_error():
    port = free_udp_port()
    t0 = time.monotonic()
    with pytest.raises(NoHeartbeat, match="no vehicle HEARTBEAT"):
        connect(f"udpin:127.0.0.1:{port}", timeout_s=0.5)
    # The event is the error; of its timing only what load cannot break: it did wait the timeout.
    assert time.monotonic() - t0 >= 0.5


def param_vehicle(peer: Peer, msg) -> None:
    """Two REAL32 parameters; MAX_TILT_DEG is clamped to 60 as a vehicle might."""
    st = peer.state.setdefault("params", {"MAX_TILT_DEG": 45.0, "MPC_Q_POS": 10.0})
    names = sorted(st)

    def send(name):
        peer.conn.mav.param_value_send(name.encode(), st[name], m.MAV_PARAM_TYPE_REAL32, len(names),
                                       names.index(name))

    t = msg.get_type()
    if t == "PARAM_REQUEST_LIST":
        for n in names:
            if not (n == "MPC_Q_POS" and not peer.state.get("dropped")):
                send(n)
        peer.state["dropped"] = True  # the first list loses MPC_Q_POS: fetched by index later
    elif t == "PARAM_REQUEST_READ":
        n = msg.param_id if msg.param_index < 0 else names[msg.param_index]
        if n in st:
            send(n)
    elif t == "PARAM_SET" and msg.param_id in st:
        st[msg.param_id] = min(msg.param_value, 60.0) if msg.param_id == "MAX_TILT_DEG" else msg.param_value
        send(msg.param_id)


def test_params_list_get_set_echo(link, tmp_path):
    from gcs_tools.params import load_params, parse_param_file, save_params
    from gcs_tools.api import ParamError

    _, v = link(param_vehicle)
    assert v.params.list(timeout_s=3.0, quiet_s=0.3) == {
        "MAX_TILT_DEG": (45.0, m.MAV_PARAM_TYPE_REAL32), "MPC_Q_POS": (10.0, m.MAV_PARAM_TYPE_REAL32)}
    assert v.params.get("MPC_Q_POS") == (10.0, m.MAV_PARAM_TYPE_REAL32)
    assert v.params.set("MPC_Q_POS", 12.5) == 12.5
    with pytest.raises(ParamError, match="reports 60"):
        v.params.set("MAX_TILT_DEG", 80.0)
    with pytest.raises(ParamError, match="NOPE"):
        v.params.get("NOPE", timeout_s=0.1, retries=1)
    f = tmp_path / "p.parm"
    assert save_params(v, f) == 2
    assert parse_param_file(f) == [("MAX_TILT_DEG", 60.0), ("MPC_Q_POS", 12.5)]
    f2 = tmp_path / "q.parm"
    f2.write_text("# comment\nMPC_Q_POS, 7.25\nMAX_TILT_DEG 60\nBOGUS 1\n")
    n_set, n_same, errors = load_params(v, f2)
    assert (n_set, n_same) == (1, 1) and errors == ["BOGUS: unknown parameter"]
    assert v.params.get("MPC_Q_POS")[0] == 7.25


def test_wait_heartbeat_ignores_gcs_and_remembers_target():
    port = free_udp_port()

    def handler(peer, msg):
        if peer.state.get("sent"):
            return
        peer.state["sent"] = True
        mav = peer.conn.mav
        mav.srcSystem, mav.srcComponent = 9, 190  # another ground station
        mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        mav.srcSystem, mav.srcComponent = 3, 154  # a gimbal
        mav.heartbeat_send(m.MAV_TYPE_GIMBAL, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        mav.srcSystem, mav.srcComponent = 3, 1  # the vehicle
        mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC,
                           m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_SAFETY_ARMED, 4, 4)

    class AnyPeer(Peer):
        def run(self) -> None:  # also react to the GCS heartbeat
            while not self.stop.is_set():
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
                if msg is not None and msg.get_type() != "BAD_DATA":
                    self.handler(self, msg)

    peer = AnyPeer(port, handler)
    peer.start()
    try:
        v = connect(f"udpout:127.0.0.1:{port}", timeout_s=3.0)
        assert (v.target_system, v.target_component) == (3, 1)
        assert v.autopilot == m.MAV_AUTOPILOT_GENERIC and v.mav_type == m.MAV_TYPE_QUADROTOR
        assert v.armed and v.mode == "GUIDED"  # ArduCopter numbering of custom_mode 4
        v.close()
    finally:
        peer.close()
