"""The SIM message (type 5): golden bytes, round trips, what is malformed, and the plant server's
handling of it without zenoh (``sitl.server.PlantServer`` with recording publishers, as in
``test_plant_link_plant_fault.py``): a bad message or setting is counted and never applied, a
good one takes effect at the next frame and is written to the truth log's ``sim_event``.
"""

from __future__ import annotations

import logging
import math
import struct

import numpy as np
import pytest

from autopilot import plant_link as pl
from autopilot.configuration import load_config
from autopilot.plant_link import codec
from autopilot.samples import RotorCommand
from sitl.plant import Plant
from sitl.server import PlantServer
from sitl.truth_log import TRUTH_COLUMNS, TruthLogWriter, read_truth_log

# Built with an independent struct call (header + name + value), see test_golden_bytes_are_the_table.
SIM_GPS_OFF = bytes.fromhex("51504c4b0205020028000000d4c3b2a153494d5f4750535f44495341424c4500000000000000f03f")
SIM_16_CHARS = bytes.fromhex("51504c4b02050000280000000100000053494d5f4241524f5f44495341424c45000000000000d0bf")


def test_layout_key_and_size():
    lay = pl.SIM_LAYOUT
    assert (lay.msg_type, lay.size, lay.name) == (pl.MSG_SIM, 40, "sim") and pl.MSG_SIM == 5
    assert [(f.name, f.type, f.count, lay.offsets[f.name]) for f in lay.fields] == \
        [("name", "char", 16, 16), ("value", "f64", 1, 32)]
    assert lay.struct.format == "<4sBBHHHI16sd"
    assert pl.link_keys("quad", 3).sim == "quad/3/sim"
    assert pl.MESSAGE_NAMES[pl.MSG_SIM] == "sim" and pl.SIZES[pl.MSG_SIM] == 40
    assert pl.VERSION == 2  # a new message type on a new key: no version change


def test_golden_bytes_are_the_table():
    assert SIM_GPS_OFF == struct.pack("<4sBBHHHI16sd", b"QPLK", 2, 5, 2, 40, 0, 0xA1B2C3D4, b"SIM_GPS_DISABLE", 1.0)
    assert pl.encode_sim("SIM_GPS_DISABLE", 1, instance=2, epoch=0xA1B2C3D4) == SIM_GPS_OFF
    assert pl.encode_sim_setting(pl.SimValue("SIM_GPS_DISABLE", 1.0), instance=2, epoch=0xA1B2C3D4) == SIM_GPS_OFF
    msg = pl.decode_sim(SIM_GPS_OFF, instance=2)
    assert msg == pl.SimMessage(0xA1B2C3D4, 2, pl.SimValue("SIM_GPS_DISABLE", 1.0))
    assert pl.decode(SIM_GPS_OFF) == msg
    # 16 characters fill the field: no NUL terminator. The codec is structural: a value the
    # plant would refuse (-0.25 for a flag) still decodes; the plant's check refuses it.
    m16 = pl.decode_sim(SIM_16_CHARS)
    assert m16.setting == pl.SimValue("SIM_BARO_DISABLE", -0.25) and m16.epoch == 1
    assert pl.validate(m16.setting.name, m16.setting.value) is not None


@pytest.mark.parametrize("name", pl.SIM_NAMES)
def test_every_setting_round_trips_at_its_range_edges(name):
    s = pl.SIM_BY_NAME[name]
    for v in (s.lo, s.hi, s.default):
        data = pl.encode_sim(name, v, instance=0, epoch=7)
        got = pl.decode_sim(data, instance=0).setting
        assert got == pl.SimValue(name, v) and isinstance(got.name, str)


@pytest.mark.parametrize("raw,why", [
    (b"SIM WIND\0\0\0\0\0\0\0\0", "space"),
    (b"SIM_WIND\0X\0\0\0\0\0\0", "bytes after the padding"),
    (b"\0" * 16, "empty"),
    (b"SIM_W\xc3\xa9ND\0\0\0\0\0\0\0", "not ASCII"),
    (b"SIM_WIND\n\0\0\0\0\0\0\0", "control character"),
])
def test_a_name_that_is_not_nul_padded_visible_ascii_is_malformed(raw, why):
    data = bytearray(SIM_GPS_OFF)
    data[16:32] = raw
    with pytest.raises(pl.BadText, match="name"):
        pl.decode_sim(bytes(data))
    with pytest.raises(pl.MalformedMessage):
        pl.decode(bytes(data))


def test_other_malformed_sim_messages():
    data = bytearray(SIM_GPS_OFF)
    struct.pack_into("<d", data, 32, math.nan)
    with pytest.raises(pl.NonFiniteValue, match="value"):
        pl.decode_sim(bytes(data))
    with pytest.raises(pl.WrongSize):
        pl.decode_sim(SIM_GPS_OFF + b"\0")
    with pytest.raises(pl.WrongInstance):
        pl.decode_sim(SIM_GPS_OFF, instance=0)
    cmd = pl.encode_rotor_command(RotorCommand(0, 0, np.zeros(4)), instance=0, epoch=1, plant_epoch=1)
    with pytest.raises(pl.WrongMessageType, match="expected 5"):
        pl.decode_sim(cmd)
    old = bytearray(SIM_GPS_OFF)
    old[4] = 1
    with pytest.raises(pl.UnsupportedVersion):
        pl.decode_sim(bytes(old))


def test_the_encoders_refuse_what_a_receiver_would_reject():
    with pytest.raises(pl.BadText, match="1..16 visible ASCII"):
        pl.encode_sim_setting(pl.SimValue("SIM_INERTIA_SCALE", 1.0), instance=0, epoch=1)  # 17 characters
    for bad in ("", "SIM WIND", "SIM_WÏND", b"SIM_WIND_SPD"):
        with pytest.raises(pl.BadText):
            pl.encode_sim_setting(pl.SimValue(bad, 1.0), instance=0, epoch=1)
    with pytest.raises(pl.NonFiniteValue):
        pl.encode_sim_setting(pl.SimValue("SIM_WIND_SPD", math.inf), instance=0, epoch=1)
    # encode_sim also checks the setting table.
    with pytest.raises(ValueError, match="unknown SIM setting 'SIM_NOPE'"):
        pl.encode_sim("SIM_NOPE", 1.0, instance=0, epoch=1)
    with pytest.raises(ValueError, match="outside"):
        pl.encode_sim("SIM_WIND_SPD", 31.0, instance=0, epoch=1)
    with pytest.raises(ValueError, match="whole number"):
        pl.encode_sim("SIM_IMU_FAIL", 2.5, instance=0, epoch=1)


def test_generated_sim_codec_is_straight_line():
    for fn in (codec.GENERATED["encode_sim_setting"], codec.GENERATED["decode_sim"]):
        assert " for " not in fn.__source__ and fn.__source__.count("_pack(") + fn.__source__.count("_unpack(") == 1


def test_client_send_sim_checks_before_it_needs_a_session():
    client = pl.PlantLinkClient(instance=0, connect=["tcp/127.0.0.1:1"])  # never opened
    with pytest.raises(ValueError, match="unknown SIM setting"):
        client.send_sim("SIM_NOPE", 1.0)
    with pytest.raises(RuntimeError, match="not open"):
        client.send_sim("SIM_WIND_SPD", 3.0)


# ---- the plant server, without zenoh ------------------------------------------------------------

class _Publisher:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.sent.append(bytes(data))


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = type("P", (), {"to_bytes": lambda _self: data})()


def _server(plant, truth_log=None, lockstep: bool = True) -> tuple[PlantServer, dict[str, _Publisher]]:
    server = PlantServer(load_config("paper-nominal"), plant, lockstep=lockstep, speedup=None if lockstep else 1.0,
                         truth_log=truth_log)
    pubs = {name: _Publisher() for name in ("sensors", "truth", "clock")}
    server._pubs = pubs
    server._put_sensors = pubs["sensors"].put
    server._put_truth = pubs["truth"].put
    server._on_reset()
    server._publish_frame(plant.initial_frame())
    server._direct = lockstep
    return server, pubs


def _answer(server: PlantServer, pubs, omega: float) -> pl.SensorMessage:
    msg = pl.decode_sensor_frame(pubs["sensors"].sent[-1])
    cmd = RotorCommand(msg.frame.frame, msg.frame.t_us, np.full(4, omega))
    server._on_command_sample(_Sample(pl.encode_rotor_command(cmd, instance=0, epoch=0x1234, plant_epoch=msg.epoch)))
    return pl.decode_sensor_frame(pubs["sensors"].sent[-1])


def test_server_counts_bad_sim_messages_and_never_applies_them(caplog, tmp_path):
    plant = Plant(load_config("paper-nominal"), seed=0)
    server, pubs = _server(plant)
    caplog.set_level(logging.INFO, logger="sitl")
    bad_name = pl.encode_sim_setting(pl.SimValue("SIM_NOPE", 1.0), instance=0, epoch=0x1234)
    out_of_range = pl.encode_sim_setting(pl.SimValue("SIM_WIND_SPD", 99.0), instance=0, epoch=0x1234)
    fraction = pl.encode_sim_setting(pl.SimValue("SIM_GPS_DISABLE", 0.5), instance=0, epoch=0x1234)
    garbled = bytearray(pl.encode_sim("SIM_GPS_DISABLE", 1, instance=0, epoch=0x1234))
    garbled[20] = 0x20  # a space in the name
    other_instance = pl.encode_sim("SIM_GPS_DISABLE", 1, instance=1, epoch=0x1234)
    for payload in (bad_name, out_of_range, fraction, bytes(garbled), other_instance, b"junk"):
        server._on_sim_sample(_Sample(payload))
    c = server.counters
    assert (c.malformed, c.sim_rejected, c.sim_settings) == (6, 3, 0)
    assert c.malformed_reasons["SimRejected"] == 3 and c.malformed_reasons["BadText"] == 1
    assert server.clock_status().malformed == 6
    assert any("rejected SIM setting SIM_NOPE=1.0" in r.getMessage() and "unknown SIM setting" in r.getMessage()
               for r in caplog.records)
    assert any("dropped malformed sim message" in r.getMessage() for r in caplog.records)
    # Nothing applied; the plant goes on, with position fixes.
    hover = plant.vehicle.omega_hover_rad_s
    frames = [_answer(server, pubs, hover) for _ in range(10)]
    assert [m.frame.frame for m in frames] == list(range(1, 11))
    assert sum(m.frame.position is not None for m in frames) == 2
    assert plant.sim_event == "" and server.fault is None
    assert plant.sim_values["SIM_WIND_SPD"] == 0.0


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "free-running"])
def test_server_applies_a_good_setting_at_the_next_frame_and_logs_it(tmp_path, lockstep):
    plant = Plant(load_config("paper-nominal"), seed=0)
    log_path = tmp_path / "truth.csv"
    server, pubs = _server(plant, truth_log=TruthLogWriter(log_path), lockstep=lockstep)
    hover = plant.vehicle.omega_hover_rad_s
    if lockstep:
        for _ in range(3):
            _answer(server, pubs, hover)
        server._on_sim_sample(_Sample(pl.encode_sim("SIM_GPS_DISABLE", 1, instance=0, epoch=0x1234)))
        server._on_sim_sample(_Sample(pl.encode_sim("SIM_WIND_SPD", 4.0, instance=0, epoch=0x1234)))
        assert plant.truth().wind_m_s.tolist() == [0.0, 0.0, 0.0]   # not yet: at the next frame
        frames = [_answer(server, pubs, hover) for _ in range(12)]
    else:
        # Free-running: the zenoh thread only queues it; the main loop hands it to the plant.
        server._on_sim_sample(_Sample(pl.encode_sim("SIM_GPS_DISABLE", 1, instance=0, epoch=0x1234)))
        server._on_sim_sample(_Sample(pl.encode_sim("SIM_WIND_SPD", 4.0, instance=0, epoch=0x1234)))
        assert plant.sim_values["SIM_GPS_DISABLE"] == 0.0 and server.counters.sim_settings == 0
        for _ in range(3):
            server._publish_frame(plant.advance(np.full(4, hover)))
        while not server._commands.empty():
            server._handle_sim(server._commands.get_nowait())
        frames = []
        for _ in range(12):
            f = plant.advance(np.full(4, hover))
            server._publish_frame(f)
            frames.append(pl.decode_sensor_frame(pubs["sensors"].sent[-1]))
    assert server.counters.sim_settings == 2 and server.counters.malformed == 0
    assert all(m.frame.position is None for m in frames) and frames[0].frame.frame == 4
    server.truth_log.close()
    header, rows = read_truth_log(log_path)
    assert header == list(TRUTH_COLUMNS) and header[-1] == "sim_event"
    events = {int(round(r[0] / 0.004)): r[-1] for r in rows if r[-1]}
    assert events == {4: "SIM_GPS_DISABLE=1;SIM_WIND_SPD=4"}
    row4 = dict(zip(header, rows[4]))
    assert (row4["wind_x_m_s"], row4["wind_y_m_s"]) == pytest.approx((0.0, -4.0), abs=1e-12)  # from the north
    assert dict(zip(header, rows[3]))["wind_y_m_s"] == 0.0


def test_server_sim_kept_across_a_reset_request():
    plant = Plant(load_config("paper-nominal"), seed=0)
    server, pubs = _server(plant)
    hover = plant.vehicle.omega_hover_rad_s
    server._on_sim_sample(_Sample(pl.encode_sim("SIM_MAG_DISABLE", 1, instance=0, epoch=0x1234)))
    for _ in range(6):
        m = _answer(server, pubs, hover)
    assert m.frame.heading is None
    reset = RotorCommand(0, 0, np.zeros(4))
    server._on_command_sample(_Sample(pl.encode_rotor_command(reset, instance=0, epoch=0x1234, plant_epoch=m.epoch,
                                                              flags=pl.FLAG_RESET)))
    f0 = pl.decode_sensor_frame(pubs["sensors"].sent[-1])
    assert f0.frame.frame == 0 and f0.epoch != m.epoch
    assert f0.frame.heading is None and f0.frame.position is not None
    assert plant.sim_event == "SIM_MAG_DISABLE=1"
