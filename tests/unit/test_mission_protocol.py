"""Mission protocol server driven with real pymavlink messages (packed and parsed) and
injected time: every MISSION_ACK code, retries and timeouts, and the store unchanged on error."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.mission_protocol import DEFAULT_MAX_RETRIES, DEFAULT_TIMEOUT_S, MissionProtocol
from autopilot.navigation.config import NavigationConfig
from autopilot.geodesy import HomeGeodesy
from autopilot.navigation.mission import MissionStore

HOME = (47.397742, 8.545594, 488.0)
LAT7, LON7 = int(HOME[0] * 1e7), int(HOME[1] * 1e7)
GCS = (255, 190)
OTHER = (254, 1)


class Harness:
    def __init__(self, capacity: int = 50, flying: bool = False) -> None:
        self.frame = HomeGeodesy(*HOME)
        self.store = MissionStore(self.frame, NavigationConfig(mission_capacity=capacity))
        self.sent: list[tuple[object, int | None]] = []
        self.texts: list[str] = []
        self.changed = 0
        self.flying = flying
        self.proto = MissionProtocol(
            self.store, lambda m, link: self.sent.append((self._loop(m), link)), 1, 1,
            flying_mission=lambda: self.flying, on_changed=self._changed,
            statustext=lambda sev, text: self.texts.append(text),
        )
        self.gcs = {GCS: mavlink.MAVLink(None, *GCS), OTHER: mavlink.MAVLink(None, *OTHER)}
        self._rx = mavlink.MAVLink(None)
        self._vehicle = mavlink.MAVLink(None, 1, 1)
        self.now = 100.0

    def _changed(self) -> None:
        self.changed += 1

    def _loop(self, msg):
        """What the GCS receives: the vehicle's message packed and parsed."""
        return mavlink.MAVLink(None).parse_char(msg.pack(self._vehicle))

    def send(self, make, who=GCS, link: int = 0):
        """``make(mav)`` builds a message with the partner's MAVLink object."""
        mav = self.gcs[who]
        msg = self._rx.parse_char(make(mav).pack(mav))
        assert msg is not None
        self.sent.clear()
        assert self.proto.handle(msg, link, self.now)
        return list(self.sent)

    def tick(self, dt: float):
        self.now += dt
        self.sent.clear()
        self.proto.tick(self.now)
        return list(self.sent)


def wp(mav, seq, lat=LAT7 + 1000, lon=LON7 + 1000, alt=5.0, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
       cmd=mavlink.MAV_CMD_NAV_WAYPOINT, p=(0.0, 0.0, 0.0, math.nan), mission_type=0, current=0):
    return mav.mission_item_int_encode(1, 1, seq, frame, cmd, current, 1, *p, lat, lon, alt, mission_type)


def only(out, mtype):
    msgs = [m for m, _ in out if m.get_type() == mtype]
    assert len(msgs) == 1, [m.get_type() for m, _ in out]
    return msgs[0]


def upload(h: Harness, items, who=GCS, link=0):
    out = h.send(lambda m: m.mission_count_encode(1, 1, len(items), 0), who, link)
    for make in items:
        req = only(out, "MISSION_REQUEST_INT")
        out = h.send(lambda m, req=req, make=make: make(m, req.seq), who, link)
    return out


def good_mission(n: int = 3):
    return [lambda m, s: wp(m, s, lat=LAT7 + 100 * s, alt=3.0 + s) for _ in range(n)]


def download(h: Harness, who=GCS, link=0):
    out = h.send(lambda m: m.mission_request_list_encode(1, 1, 0), who, link)
    count = only(out, "MISSION_COUNT").count
    items = []
    for seq in range(count):
        items.append(only(h.send(lambda m, seq=seq: m.mission_request_int_encode(1, 1, seq, 0), who, link),
                          "MISSION_ITEM_INT"))
    h.send(lambda m: m.mission_ack_encode(1, 1, 0, 0), who, link)
    return items


def test_upload_then_download_equal_and_acked_to_the_partner() -> None:
    h = Harness()
    out = upload(h, good_mission(3))
    ack = only(out, "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.target_system == GCS[0] and ack.target_component == GCS[1]
    assert h.store.count == 3 and h.changed == 1
    items = download(h)
    assert [(i.seq, i.x, i.y, i.z) for i in items] == [(s, LAT7 + 100 * s, LON7 + 1000, 3.0 + s) for s in range(3)]


@pytest.mark.parametrize(
    "make, code",
    [
        (lambda m, s: wp(m, s, frame=mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
        (lambda m, s: wp(m, s, cmd=mavlink.MAV_CMD_DO_SET_SERVO), mavlink.MAV_MISSION_UNSUPPORTED),
        (lambda m, s: wp(m, s, p=(-1.0, 0, 0, 0)), mavlink.MAV_MISSION_INVALID_PARAM1),
        (lambda m, s: wp(m, s, p=(0, -1.0, 0, 0)), mavlink.MAV_MISSION_INVALID_PARAM2),
        (lambda m, s: wp(m, s, p=(0, 0, math.nan, 0)), mavlink.MAV_MISSION_INVALID_PARAM3),
        (lambda m, s: wp(m, s, p=(0, 0, 0, math.inf)), mavlink.MAV_MISSION_INVALID_PARAM4),
        (lambda m, s: wp(m, s, lat=int(95e7)), mavlink.MAV_MISSION_INVALID_PARAM5_X),
        (lambda m, s: wp(m, s, lon=int(200e7)), mavlink.MAV_MISSION_INVALID_PARAM6_Y),
        (lambda m, s: wp(m, s, alt=math.nan), mavlink.MAV_MISSION_INVALID_PARAM7),
        (lambda m, s: wp(m, s, current=3), mavlink.MAV_MISSION_INVALID),
    ],
)
def test_item_error_matrix_keeps_the_stored_mission(make, code) -> None:
    h = Harness()
    upload(h, good_mission(2))
    before = h.store.items
    out = upload(h, [good_mission(1)[0], make])
    ack = only(out, "MISSION_ACK")
    assert ack.type == code
    assert h.store.items == before and h.changed == 1
    assert not h.proto.busy()
    assert h.texts  # the reason is reported


def test_no_space_and_invalid_sequence_and_count_zero_clears() -> None:
    h = Harness(capacity=5)
    upload(h, good_mission(2))
    before = h.store.items
    ack = only(h.send(lambda m: m.mission_count_encode(1, 1, 6, 0)), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_NO_SPACE and h.store.items == before
    # an item beyond the announced count
    out = h.send(lambda m: m.mission_count_encode(1, 1, 2, 0))
    assert only(out, "MISSION_REQUEST_INT").seq == 0
    ack = only(h.send(lambda m: wp(m, 7)), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE and h.store.items == before
    ack = only(h.send(lambda m: m.mission_count_encode(1, 1, 0, 0)), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and h.store.count == 0


def test_out_of_sequence_items_are_dropped_and_re_requested() -> None:
    h = Harness()
    h.send(lambda m: m.mission_count_encode(1, 1, 3, 0))
    assert only(h.send(lambda m: wp(m, 1)), "MISSION_REQUEST_INT").seq == 0  # ahead
    assert only(h.send(lambda m: wp(m, 0)), "MISSION_REQUEST_INT").seq == 1
    assert only(h.send(lambda m: wp(m, 0)), "MISSION_REQUEST_INT").seq == 1  # duplicate
    assert only(h.send(lambda m: wp(m, 1)), "MISSION_REQUEST_INT").seq == 2
    assert only(h.send(lambda m: wp(m, 2)), "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert h.store.count == 3


def test_timeout_retries_then_operation_cancelled() -> None:
    h = Harness()
    upload(h, good_mission(1))
    before = h.store.items
    h.send(lambda m: m.mission_count_encode(1, 1, 2, 0))
    h.send(lambda m: wp(m, 0))
    assert h.tick(DEFAULT_TIMEOUT_S * 0.5) == []
    for _ in range(DEFAULT_MAX_RETRIES):
        assert only(h.tick(DEFAULT_TIMEOUT_S * 0.51), "MISSION_REQUEST_INT").seq == 1
        assert h.tick(DEFAULT_TIMEOUT_S * 0.5) == []
    ack = only(h.tick(DEFAULT_TIMEOUT_S), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert h.store.items == before and not h.proto.busy()


def test_an_item_resets_the_retry_budget() -> None:
    h = Harness()
    h.send(lambda m: m.mission_count_encode(1, 1, 3, 0))
    for _ in range(DEFAULT_MAX_RETRIES):
        h.tick(DEFAULT_TIMEOUT_S)
    h.send(lambda m: wp(m, 0))
    for _ in range(DEFAULT_MAX_RETRIES):
        assert only(h.tick(DEFAULT_TIMEOUT_S), "MISSION_REQUEST_INT").seq == 1
    h.send(lambda m: wp(m, 1))
    assert only(h.send(lambda m: wp(m, 2)), "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED


def test_gcs_cancel_leaves_the_store_and_gets_no_reply() -> None:
    h = Harness()
    upload(h, good_mission(2))
    before = h.store.items
    h.send(lambda m: m.mission_count_encode(1, 1, 3, 0))
    h.send(lambda m: wp(m, 0))
    out = h.send(lambda m: m.mission_ack_encode(1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0))
    assert out == [] and not h.proto.busy() and h.store.items == before


def test_second_partner_is_denied_and_does_not_disturb_the_upload() -> None:
    h = Harness()
    h.send(lambda m: m.mission_count_encode(1, 1, 2, 0))
    for make in (lambda m: m.mission_count_encode(1, 1, 1, 0), lambda m: m.mission_request_list_encode(1, 1, 0),
                 lambda m: m.mission_clear_all_encode(1, 1, 0), lambda m: wp(m, 0)):
        ack = only(h.send(make, who=OTHER, link=1), "MISSION_ACK")
        assert ack.type == mavlink.MAV_MISSION_DENIED and ack.target_system == OTHER[0]
    # the same GCS on another link is another partner too
    assert only(h.send(lambda m: wp(m, 0), link=2), "MISSION_ACK").type == mavlink.MAV_MISSION_DENIED
    assert only(h.send(lambda m: wp(m, 0)), "MISSION_REQUEST_INT").seq == 1
    assert only(h.send(lambda m: wp(m, 1)), "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED


def test_repeated_final_item_is_re_acknowledged() -> None:
    h = Harness()
    upload(h, good_mission(2))
    ack = only(h.send(lambda m: wp(m, 1)), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and h.changed == 1  # not stored twice
    h.now += 60.0
    assert h.send(lambda m: wp(m, 1)) == []  # long after: an unexpected item, ignored


def test_legacy_float_item_upload_and_legacy_request_answered_with_int() -> None:
    h = Harness()
    lat, lon = HOME[0] + 1e-4, HOME[1] + 1e-4
    out = h.send(lambda m: m.mission_count_encode(1, 1, 1, 0))
    assert only(out, "MISSION_REQUEST_INT").seq == 0
    out = h.send(lambda m: m.mission_item_encode(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                 mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat, lon, 4.0, 0))
    assert only(out, "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    h.send(lambda m: m.mission_request_list_encode(1, 1, 0))
    item = only(h.send(lambda m: m.mission_request_encode(1, 1, 0, 0)), "MISSION_ITEM_INT")
    assert abs(item.x - lat * 1e7) <= 10 and abs(item.y - lon * 1e7) <= 10 and item.z == pytest.approx(4.0)


@pytest.mark.parametrize("mtype", [mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally_unsupported(mtype) -> None:
    h = Harness()
    for make in (lambda m: m.mission_count_encode(1, 1, 2, mtype), lambda m: m.mission_request_list_encode(1, 1, mtype),
                 lambda m: m.mission_clear_all_encode(1, 1, mtype), lambda m: m.mission_request_int_encode(1, 1, 0, mtype)):
        ack = only(h.send(make), "MISSION_ACK")
        assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED and ack.mission_type == mtype


def test_item_of_another_type_inside_a_mission_upload_is_invalid() -> None:
    h = Harness()
    h.send(lambda m: m.mission_count_encode(1, 1, 1, 0))
    ack = only(h.send(lambda m: wp(m, 0, mission_type=mavlink.MAV_MISSION_TYPE_FENCE)), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_INVALID and h.store.count == 0


def test_clear_all_and_denied_while_flying_mission() -> None:
    h = Harness()
    upload(h, good_mission(2))
    h.flying = True
    assert only(h.send(lambda m: m.mission_clear_all_encode(1, 1, 0)), "MISSION_ACK").type == mavlink.MAV_MISSION_DENIED
    assert h.store.count == 2
    h.flying = False
    ack = only(h.send(lambda m: m.mission_clear_all_encode(1, 1, mavlink.MAV_MISSION_TYPE_ALL)), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and h.store.count == 0


def test_upload_while_flying_a_mission_is_accepted() -> None:
    h = Harness()
    upload(h, good_mission(2))
    h.flying = True
    assert only(upload(h, good_mission(4)), "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert h.store.count == 4 and h.changed == 2


def test_set_current_broadcasts_mission_current_without_ack() -> None:
    h = Harness()
    upload(h, good_mission(3))
    out = h.send(lambda m: m.mission_set_current_encode(1, 1, 2))
    mc = only(out, "MISSION_CURRENT")
    assert mc.seq == 2 and mc.total == 3 and out[0][1] is None  # broadcast
    assert not [m for m, _ in out if m.get_type() == "MISSION_ACK"]
    out = h.send(lambda m: m.mission_set_current_encode(1, 1, 9))
    assert out == [] and h.store.current_seq == 2 and "invalid" in h.texts[-1]


def test_download_is_a_snapshot_and_bad_seq_is_invalid_sequence() -> None:
    h = Harness()
    upload(h, good_mission(2))
    h.send(lambda m: m.mission_request_list_encode(1, 1, 0), who=OTHER, link=1)
    upload(h, good_mission(3))  # another GCS replaces the mission meanwhile
    item = only(h.send(lambda m: m.mission_request_int_encode(1, 1, 1, 0), who=OTHER, link=1), "MISSION_ITEM_INT")
    assert item.z == pytest.approx(4.0)
    ack = only(h.send(lambda m: m.mission_request_int_encode(1, 1, 2, 0), who=OTHER, link=1), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_home_row_is_stored_and_downloaded_but_not_flown() -> None:
    h = Harness()
    home_row = lambda m, s: wp(m, s, lat=LAT7, lon=LON7, alt=HOME[2], frame=mavlink.MAV_FRAME_GLOBAL_INT)  # noqa: E731
    out = upload(h, [home_row] + good_mission(2))
    assert only(out, "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert h.store.count == 3 and h.store.plan.home_row_dropped
    assert [s.seq for s in h.store.plan.steps] == [1, 2]
    assert len(download(h)) == 3


@pytest.mark.parametrize("frame, x, y, z", [
    (mavlink.MAV_FRAME_GLOBAL_INT, LAT7 + 500, LON7 - 500, HOME[2] + 7.0),
    (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, LAT7 + 500, LON7 - 500, 7.0),
    (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, LAT7 + 500, LON7 - 500, 7.0),
    (mavlink.MAV_FRAME_GLOBAL, LAT7 + 500, LON7 - 500, HOME[2] + 7.0),
    (mavlink.MAV_FRAME_LOCAL_NED, 12_345, -20_000, -7.0),
    (mavlink.MAV_FRAME_LOCAL_ENU, -12_345, 20_000, 7.0),
])
def test_round_trip_in_every_frame(frame, x, y, z) -> None:
    h = Harness()
    out = upload(h, [lambda m, s: wp(m, s, lat=x, lon=y, alt=z, frame=frame)])
    assert only(out, "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    (item,) = download(h)
    assert (item.frame, item.x, item.y, item.z) == (frame, x, y, pytest.approx(z))
