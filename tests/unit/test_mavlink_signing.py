"""MAVLink 2 signing of the vehicle (``autopilot/mavlink/signing.py``): accept policy, replay and
stale rules, key store persistence and margin, SETUP_SIGNING rules, drop counters and reports,
the passphrase hash against MAVProxy's, interoperation with pymavlink's own signing, and the
endpoint glue on a real localhost socket."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.configuration import ConfigError, load_config
from autopilot.mavlink import signing as sg
from autopilot.mavlink.endpoint import MavlinkEndpoint
from gcs_tools import link as gcs_link
from helpers.processes import wait_until

KEY = hashlib.sha256(b"unit-test key").digest()
OTHER = hashlib.sha256(b"another key").digest()
NOW = 1_765_000_000.0  # a fixed Unix time (Dec 2025)


def _gcs(key: bytes | None, link_id: int = 0, ts: int | None = None, sysid: int = 255) -> mavlink.MAVLink:
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = sg.unix_to_timestamp(NOW) if ts is None else ts
    return m


def _arm_frame(packer: mavlink.MAVLink) -> bytes:
    return packer.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(packer)


def _parse(frame: bytes):
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    (m,) = p.parse_buffer(frame)
    return m


def _check(state: sg.SigningState, frame: bytes, allow: bool = False) -> sg.Verdict:
    m = _parse(frame)
    hdr = m.get_header()
    return state.check(m.get_msgbuf(), bool(hdr.incompat_flags & 1), m.get_msgId(), hdr.srcSystem,
                       hdr.srcComponent, allow)


def _state(**kw) -> sg.SigningState:
    return sg.SigningState(KEY, sg.unix_to_timestamp(NOW), unix_clock=lambda: NOW, **kw)


# ---- keys and units -----------------------------------------------------------------------------
def test_passphrase_hash_is_mavproxys() -> None:
    from MAVProxy.modules.mavproxy_signing import SigningModule

    for text in ("abc", "my secret passphrase", "x" * 200):
        mavproxy = SigningModule.passphrase_to_key(None, text)  # the method uses no state
        assert sg.passphrase_to_key(text) == mavproxy == gcs_link.passphrase_to_key(text)
        assert len(mavproxy) == 32
    with pytest.raises(ValueError, match="ASCII"):
        sg.passphrase_to_key("gr\u00fcn")
    with pytest.raises(ValueError):
        gcs_link.passphrase_to_key("")


def test_hex_keys_and_timestamps() -> None:
    assert sg.parse_hex_key(KEY.hex()) == KEY
    assert sg.parse_hex_key("0x" + KEY.hex().upper()) == KEY
    assert gcs_link.parse_hex_key(":".join(KEY.hex()[i:i + 2] for i in range(0, 64, 2))) == KEY
    for bad in ("", "abc", KEY.hex()[:-1], KEY.hex() + "00", "zz" * 32):
        with pytest.raises(ValueError):
            sg.parse_hex_key(bad)
    assert sg.unix_to_timestamp(sg.EPOCH_2015_UNIX_S) == 0
    assert sg.unix_to_timestamp(sg.EPOCH_2015_UNIX_S + 1.5) == 150_000
    assert sg.unix_to_timestamp(0) == 0
    assert sg.timestamp_to_unix(sg.unix_to_timestamp(NOW)) == pytest.approx(NOW, abs=1e-5)
    # pymavlink's mavutil rule and the gcs tools' are the same
    assert abs(gcs_link.signing_timestamp(NOW) - sg.unix_to_timestamp(NOW)) <= 1


# ---- accept policy --------------------------------------------------------------------------------
def test_signed_accepted_and_replay_dropped() -> None:
    st = _state()
    gcs = _gcs(KEY)
    f1, f2 = _arm_frame(gcs), _arm_frame(gcs)
    assert _check(st, f1) is sg.Verdict.SIGNED
    assert _check(st, f1) is sg.Verdict.REPLAY  # the same frame again
    assert _check(st, f2) is sg.Verdict.SIGNED
    assert _check(st, f1) is sg.Verdict.REPLAY  # older than the stream's last
    c = st.counters
    assert (c.accepted_signed, c.replay, c.dropped()) == (2, 2, 2)


def test_unsigned_bad_signature_and_allowed() -> None:
    st = _state()
    assert _check(st, _arm_frame(_gcs(None))) is sg.Verdict.UNSIGNED
    assert _check(st, _arm_frame(_gcs(OTHER))) is sg.Verdict.BAD_SIGNATURE
    radio = _gcs(None).radio_status_encode(200, 190, 50, 40, 30, 0, 0).pack(_gcs(None))
    assert _check(st, radio) is sg.Verdict.UNSIGNED_ALLOWED  # ArduPilot's and PX4's exception
    assert _check(st, _arm_frame(_gcs(None)), allow=True) is sg.Verdict.UNSIGNED_ALLOWED
    # a frame signed with the right key but altered in transit: bad signature
    f = bytearray(_arm_frame(_gcs(KEY, link_id=3)))
    f[12] ^= 0x01
    crc = mavlink.x25crc(f[1:-15])
    crc.accumulate(bytes([mavlink.MAVLink_command_long_message.crc_extra]))
    f[-15:-13] = crc.crc.to_bytes(2, "little")  # keep the CRC valid: only the signature catches it
    assert _check(st, bytes(f)) is sg.Verdict.BAD_SIGNATURE
    c = st.counters
    assert (c.unsigned, c.bad_signature, c.accepted_unsigned) == (1, 2, 2)
    # MAVLink 1 cannot be signed: unsigned
    v1 = mavlink.MAVLink(None, 255, 190)
    assert _check(st, v1.heartbeat_encode(6, 8, 0, 0, 0).pack(v1, force_mavlink1=True)) is sg.Verdict.UNSIGNED


def test_no_key_accepts_everything() -> None:
    st = sg.SigningState(None, unix_clock=lambda: NOW)
    assert not st.active
    assert _check(st, _arm_frame(_gcs(None))) is sg.Verdict.NO_KEY
    assert _check(st, _arm_frame(_gcs(OTHER))) is sg.Verdict.NO_KEY
    st.set_key(bytes(32))  # the all-zero key is no key
    assert not st.active


def test_stale_new_stream_and_floor() -> None:
    now_ts = sg.unix_to_timestamp(NOW)
    st = _state()
    # a new stream more than a minute behind our timestamp
    assert _check(st, _arm_frame(_gcs(KEY, link_id=1, ts=now_ts - 61 * sg.TS_PER_S))) is sg.Verdict.STALE
    # less than a minute behind: accepted (a ground station whose clock is a little behind)
    assert _check(st, _arm_frame(_gcs(KEY, link_id=2, ts=now_ts - 30 * sg.TS_PER_S))) is sg.Verdict.SIGNED
    # with a floor (the stored timestamp after a restart) frames before it are refused even
    # inside the minute
    st2 = _state(floor=now_ts - 10 * sg.TS_PER_S)
    assert _check(st2, _arm_frame(_gcs(KEY, link_id=1, ts=now_ts - 20 * sg.TS_PER_S))) is sg.Verdict.STALE
    assert _check(st2, _arm_frame(_gcs(KEY, link_id=1, ts=now_ts - 5 * sg.TS_PER_S))) is sg.Verdict.SIGNED
    assert st.counters.stale == 1 and st2.counters.stale == 1


def test_forged_future_frame_does_not_lock_out_the_stream() -> None:
    """pymavlink's check_signature records a stream's timestamp before it checks the signature;
    this policy records it only for a good signature."""
    st = _state()
    far = sg.unix_to_timestamp(NOW) + 3600 * sg.TS_PER_S
    assert _check(st, _arm_frame(_gcs(OTHER, ts=far))) is sg.Verdict.BAD_SIGNATURE
    assert _check(st, _arm_frame(_gcs(KEY))) is sg.Verdict.SIGNED


def test_our_timestamp_follows_accepted_and_the_wall_clock() -> None:
    now_ts = sg.unix_to_timestamp(NOW)
    st = _state()
    ahead = now_ts + 5 * sg.TS_PER_S
    assert _check(st, _arm_frame(_gcs(KEY, ts=ahead))) is sg.Verdict.SIGNED
    assert st.next_tx_timestamp() == ahead + 1
    assert st.next_tx_timestamp() == ahead + 2
    clock = [NOW]
    st2 = sg.SigningState(KEY, now_ts, unix_clock=lambda: clock[0])
    clock[0] += 100.0  # nothing sent for 100 s: the wall clock wins over last + 1
    assert st2.next_tx_timestamp() == sg.unix_to_timestamp(NOW + 100.0)


def test_new_key_forgets_streams() -> None:
    st = _state()
    gcs = _gcs(KEY)
    f = _arm_frame(gcs)
    assert _check(st, f) is sg.Verdict.SIGNED
    st.set_key(OTHER)
    assert _check(st, f) is sg.Verdict.BAD_SIGNATURE
    assert st.streams == {}


# ---- interoperation with pymavlink ----------------------------------------------------------------
def test_vehicle_signed_frames_pass_pymavlinks_own_check() -> None:
    """What the endpoint sends (prepare_packer + pack) is accepted by a pymavlink ground station
    with the key, and refused by one with another key."""
    vs = sg.VehicleSigning(None, KEY, unix_clock=time.time)
    packer = mavlink.MAVLink(None, 1, 1)
    frames = []
    for _ in range(3):
        vs.prepare_packer(packer, link_id=2)
        frames.append(packer.heartbeat_encode(2, 0, 0, 0, 3).pack(packer))
    good = mavlink.MAVLink(None, 255, 190)
    good.signing.secret_key = KEY
    good.signing.timestamp = gcs_link.signing_timestamp()
    msgs = [good.parse_char(f) for f in frames]
    assert all(m is not None and m.get_type() == "HEARTBEAT" and m._signed for m in msgs)
    assert good.signing.goodsig_count == 3
    bad = mavlink.MAVLink(None, 255, 190)
    bad.robust_parsing = True
    bad.signing.secret_key = OTHER
    bad.signing.timestamp = gcs_link.signing_timestamp()
    out = bad.parse_buffer(b"".join(frames))
    assert all(m.get_type() == "BAD_DATA" for m in out) and bad.signing.badsig_count == 3
    # sign_frame (tests, benchmarks) gives what pymavlink gives
    raw = bytearray(frames[0][:-13])
    link_id, ts = sg.signature_fields(frames[0])
    assert sg.sign_frame(KEY, bytes(raw), link_id, ts) == frames[0]


# ---- SETUP_SIGNING ----------------------------------------------------------------------------------
def test_setup_signing_rules() -> None:
    d = sg.setup_signing_decision(KEY, 123, armed=True, key_active=False, frame_signed=False)
    assert d.action == "refuse" and "armed" in d.text
    d = sg.setup_signing_decision(KEY, 123, armed=False, key_active=True, frame_signed=False)
    assert d.action == "refuse" and "not signed" in d.text
    d = sg.setup_signing_decision(KEY, 123, armed=False, key_active=True, frame_signed=True)
    assert d.action == "set" and d.key == KEY and d.timestamp == 123
    d = sg.setup_signing_decision(KEY, 123, armed=False, key_active=False, frame_signed=False)
    assert d.action == "set"  # first provisioning arrives unsigned
    d = sg.setup_signing_decision(bytes(32), 0, armed=False, key_active=True, frame_signed=True)
    assert d.action == "remove"
    for d in (sg.setup_signing_decision(KEY, 1, armed=a, key_active=k, frame_signed=s)
              for a in (0, 1) for k in (0, 1) for s in (0, 1)):
        assert KEY.hex() not in d.text


def test_vehicle_signing_handles_setup_and_persists(tmp_path) -> None:
    clock = [NOW]
    store = sg.KeyStore(sg.KeyStore.default_path(tmp_path, 0))
    vs = sg.VehicleSigning(store, unix_clock=lambda: clock[0])
    assert not vs.active and not store.path.exists()  # signing off writes nothing
    m = _parse(_gcs(None).setup_signing_encode(1, 1, list(KEY), sg.unix_to_timestamp(NOW)).pack(_gcs(None)))
    assert vs.handle_setup_signing(m, armed=True, frame_signed=False).action == "refuse"
    assert not vs.active and not store.path.exists()
    assert vs.handle_setup_signing(m, armed=False, frame_signed=False).action == "set"
    assert vs.active and vs.state.key == KEY
    assert vs.wait_saved()  # saved by a worker thread, not by the control loop
    saved = store.load()
    assert saved is not None and saved.key == KEY
    assert stat.S_IMODE(os.stat(store.path).st_mode) == 0o600
    assert KEY.hex() not in vs.describe()
    # now the key is active: an unsigned setup is refused, a signed one accepted
    m2 = _parse(_gcs(None).setup_signing_encode(1, 1, list(OTHER), 0).pack(_gcs(None)))
    assert vs.handle_setup_signing(m2, armed=False, frame_signed=False).action == "refuse"
    assert vs.state.key == KEY
    assert vs.handle_setup_signing(m2, armed=False, frame_signed=True).action == "set"
    assert vs.wait_saved()
    assert vs.state.key == OTHER and store.load().key == OTHER
    # the all-zero key removes signing, and the removal persists
    m3 = _parse(_gcs(None).setup_signing_encode(1, 1, [0] * 32, 0).pack(_gcs(None)))
    assert vs.handle_setup_signing(m3, armed=False, frame_signed=True).action == "remove"
    assert not vs.active
    assert vs.wait_saved()
    assert store.load().key is None
    assert not sg.VehicleSigning(store, unix_clock=lambda: clock[0]).active
    assert (vs.state.counters.setup_accepted, vs.state.counters.setup_refused) == (3, 2)


# ---- key store --------------------------------------------------------------------------------------
def test_key_store_round_trip_margin_and_floor(tmp_path) -> None:
    store = sg.KeyStore(tmp_path / "ks.json")
    assert store.load() is None
    stored_ts = sg.unix_to_timestamp(NOW) + 500 * sg.TS_PER_S  # ahead of the wall clock
    store.save(KEY, stored_ts)
    assert [p.name for p in tmp_path.iterdir()] == ["ks.json"]  # no temporary file left
    assert store.load() == sg.StoredKey(KEY, stored_ts)
    vs = sg.VehicleSigning(store, margin_s=30.0, unix_clock=lambda: NOW)
    assert vs.active and vs.source == "key store"
    assert vs.state.timestamp == stored_ts + 30 * sg.TS_PER_S  # stored + margin
    assert vs.state.floor == stored_ts
    # the wall clock ahead of the stored timestamp wins
    store.save(KEY, sg.unix_to_timestamp(NOW) - 3600 * sg.TS_PER_S)
    vs2 = sg.VehicleSigning(store, margin_s=30.0, unix_clock=lambda: NOW)
    assert vs2.state.timestamp == sg.unix_to_timestamp(NOW)
    assert sg.loaded_timestamp(1000, 1.0, 0.0) == 1000 + sg.TS_PER_S


def test_timestamp_saved_periodically_and_on_close(tmp_path) -> None:
    clock = [NOW]
    store = sg.KeyStore(tmp_path / "ks.json")
    vs = sg.VehicleSigning(store, KEY, save_period_s=10.0, unix_clock=lambda: clock[0])
    first = store.load().timestamp  # a configuration key is stored at once
    vs.service(0.0)
    clock[0] += 5.0
    vs.state.next_tx_timestamp()
    vs.service(5.0)
    assert vs.wait_saved()
    assert store.load().timestamp == first  # not yet
    clock[0] += 6.0
    vs.state.next_tx_timestamp()
    vs.service(11.0)
    assert vs.wait_saved()
    assert store.load().timestamp >= sg.unix_to_timestamp(NOW + 11.0)
    clock[0] += 1.0
    vs.close()
    assert store.load().timestamp >= sg.unix_to_timestamp(NOW + 12.0)


def test_config_key_replaces_stored_key_but_keeps_its_timestamp(tmp_path) -> None:
    store = sg.KeyStore(tmp_path / "ks.json")
    stored_ts = sg.unix_to_timestamp(NOW) + 100 * sg.TS_PER_S
    store.save(OTHER, stored_ts)
    vs = sg.VehicleSigning(store, KEY, unix_clock=lambda: NOW)
    assert vs.state.key == KEY and vs.source == "configuration"
    assert vs.state.floor == stored_ts
    assert store.load().key == KEY


@pytest.mark.parametrize("content", ["not json", '{"format": "x"}', json.dumps(
    {"format": sg.STORE_FORMAT, "version": 1, "secret_key": "abcd", "timestamp": 1})])
def test_corrupt_key_store_refuses_to_start(tmp_path, content) -> None:
    p = tmp_path / "ks.json"
    p.write_text(content)
    with pytest.raises(sg.KeyStoreError, match=str(p)):
        sg.VehicleSigning(sg.KeyStore(p))


# ---- reports and endpoint rules ---------------------------------------------------------------------
def test_drop_reporter_is_rate_limited() -> None:
    c = sg.SigningCounters()
    r = sg.DropReporter(period_s=10.0)
    assert r.poll(c, 0.0) is None
    c.unsigned += 3
    assert r.poll(c, 0.0) == "Signing: dropped 3 unsigned (total 3)"
    c.unsigned += 1
    assert r.poll(c, 1.0) is None  # same reason within the period
    c.replay += 1
    assert r.poll(c, 2.0) == "Signing: dropped 1 unsigned, 1 replayed (total 5)"  # a new reason: at once
    c.unsigned += 2
    assert r.poll(c, 5.0) is None
    assert r.poll(c, 12.5) == "Signing: dropped 2 unsigned (total 7)"
    assert r.poll(c, 30.0) is None


def test_allow_unsigned_rules() -> None:
    items = sg.parse_allow_unsigned("loopback")
    assert sg.endpoint_allows_unsigned(items, "tcpin:0.0.0.0:5760", ("127.0.0.1", 40000))
    assert not sg.endpoint_allows_unsigned(items, "tcpin:0.0.0.0:5760", ("192.168.1.5", 40000))
    assert sg.endpoint_allows_unsigned(items, "udpout:127.0.0.1:14550", None)
    items = sg.parse_allow_unsigned("tcpin:127.0.0.1:5760, udp:0.0.0.0:14550")
    assert sg.endpoint_allows_unsigned(items, "tcpin:127.0.0.1:5760", ("127.0.0.1", 1))
    assert not sg.endpoint_allows_unsigned(items, "udpout:127.0.0.1:14550", ("127.0.0.1", 14550))
    assert sg.endpoint_allows_unsigned(items, "udpin:0.0.0.0:14550", ("10.0.0.2", 1))
    assert sg.endpoint_allows_unsigned(("all",), "tcp:10.0.0.1:5760", ("10.0.0.1", 5760))
    assert not sg.endpoint_allows_unsigned((), "tcpin:127.0.0.1:5760", ("127.0.0.1", 1))
    for bad in ("loopbak", "tcpin:127.0.0.1", "ftp:1:2"):
        with pytest.raises(ValueError):
            sg.parse_allow_unsigned(bad)


def test_config_section_and_errors(tmp_path) -> None:
    cfg = load_config().mavlink.signing
    assert (cfg.key, cfg.passphrase, cfg.allow_unsigned) == ("", "", "")
    with pytest.raises(ConfigError, match=r"mavlink\.signing\.key.*64 hex"):
        load_config(overrides=["mavlink.signing.key=abc"])
    with pytest.raises(ConfigError, match=r"mavlink\.signing\.passphrase.*only one"):
        load_config(overrides=[f"mavlink.signing.key={KEY.hex()}x"[:-1], "mavlink.signing.passphrase=abc"])
    with pytest.raises(ConfigError, match=r"mavlink\.signing\.allow_unsigned"):
        load_config(overrides=["mavlink.signing.allow_unsigned=wifi"])
    with pytest.raises(ConfigError, match=r"timestamp_margin_s"):
        load_config(overrides=["mavlink.signing.timestamp_margin_s=5", "mavlink.signing.timestamp_save_period_s=10"])
    ok = load_config(overrides=["mavlink.signing.passphrase=abc", f"mavlink.signing.state_dir={tmp_path}"])
    vs = sg.VehicleSigning.from_config(ok.mavlink.signing, instance=2)
    assert vs.state.key == sg.passphrase_to_key("abc")
    assert vs.store is not None and vs.store.path == tmp_path / "mavlink-signing-2.json"
    kf = tmp_path / "key.txt"
    kf.write_text(KEY.hex() + "\n")
    assert sg.resolve_config_key("", "", str(kf)) == KEY
    kf.write_bytes(KEY)
    assert sg.resolve_config_key("", "", str(kf)) == KEY
    with pytest.raises(ValueError, match="key_file"):
        sg.resolve_config_key("", "", str(tmp_path / "missing"))


# ---- the endpoint on a real socket ------------------------------------------------------------------
def _recv_all(ep: MavlinkEndpoint, n: int, timeout_s: float = 3.0) -> list:
    out: list = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and len(out) < n:
        out += ep.poll(100)
        time.sleep(0.01)
    return out


@pytest.mark.timeout(30)
def test_endpoint_signs_checks_and_counts() -> None:
    vs = sg.VehicleSigning(None, KEY)
    ep = MavlinkEndpoint(["tcpin:127.0.0.1:0"], signing=vs).start()
    try:
        port = ep.bound_address("tcpin:127.0.0.1:0")[1]
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190)
        try:
            wait_until(ep.channels, 5, message="the TCP client's channel")
            # unsigned: dropped before anything sees it (no GCS heartbeat tracking either). The
            # event that both were received and judged is the drop counter; nothing waits to settle.
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            wait_until(lambda: ep.stats.rx_signing_dropped >= 2, 10, message="both unsigned frames dropped")
            assert ep.poll(100) == []
            assert ep.gcs_seen() is None
            assert vs.state.counters.unsigned == 2 and ep.stats.rx_signing_dropped == 2
            # signed: queued, flagged signed
            gcs_link.apply_signing(conn, KEY)
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            got = _recv_all(ep, 1)
            assert [r.msg.get_type() for r in got] == ["HEARTBEAT"] and got[0].signed
            assert ep.gcs_seen() is not None
            # what the vehicle sends is signed and passes pymavlink's check on the client
            ep.send(mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 3, 3))
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
            assert m is not None and m._signed and conn.mav.signing.goodsig_count >= 1
        finally:
            conn.close()
    finally:
        ep.close()


# ---- ground tools -----------------------------------------------------------------------------------
def test_gcs_signing_arguments() -> None:
    import argparse

    ap = argparse.ArgumentParser()
    gcs_link.add_signing_arguments(ap)
    assert gcs_link.signing_key(ap.parse_args([])) is None
    assert gcs_link.signing_key(ap.parse_args(["--signing-key", KEY.hex()])) == KEY
    assert gcs_link.signing_key(ap.parse_args(["--signing-passphrase", "abc"])) == sg.passphrase_to_key("abc")
    for bad in (["--signing-key", "123"], ["--signing-key", KEY.hex(), "--signing-passphrase", "x"],
                ["--signing-passphrase", ""]):
        with pytest.raises(SystemExit):
            ap.parse_args(bad)


def test_recorder_keeps_setup_signing_out_of_the_tlog(tmp_path) -> None:
    from gcs_tools.record import Recorder

    class FakeVehicle:
        target_system = 1

        def __init__(self) -> None:
            self.rx, self.tx = [], []

        def add_listener(self, fn, sent: bool = False) -> None:
            (self.tx if sent else self.rx).append(fn)

        def remove_listener(self, fn) -> None:
            pass

    v = FakeVehicle()
    rec = Recorder(v, tmp_path, "t")
    rec.start(request=False)
    gcs = _gcs(None)
    setup = mavlink.MAVLink_setup_signing_message(1, 1, list(KEY), 1)
    setup.pack(gcs)
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    hb.pack(gcs)
    for fn in v.tx + v.rx:
        fn(setup)
        fn(hb)
    rec.stop()
    data = (tmp_path / "t.tlog").read_bytes()
    assert rec.tlog.count == 2  # the two heartbeats
    assert KEY not in data


def test_flood_frames_signed_with_a_key_pass_the_check() -> None:
    from gcs_tools.flood import mixed_flood

    st = sg.SigningState(KEY)
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    msgs = [m for m in p.parse_buffer(mixed_flood(400, signing_key=KEY)) if m.get_type() != "BAD_DATA"]
    assert len(msgs) > 100
    import collections

    n = collections.Counter(_check(st, bytes(m.get_msgbuf())) for m in msgs)
    # the intact frames pass; a bit flipped in a signature (outside the CRC) or in the signed
    # flag is caught here; timestamps rise frame by frame: nothing is a replay
    assert n[sg.Verdict.SIGNED] > 100 and n[sg.Verdict.REPLAY] == n[sg.Verdict.STALE] == 0
    assert n[sg.Verdict.SIGNED] > 5 * (n[sg.Verdict.BAD_SIGNATURE] + n[sg.Verdict.UNSIGNED])
