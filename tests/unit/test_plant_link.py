"""Plant-link codec: exact round trips and every rejection (no zenoh needed)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from autopilot import plant_link as pl
from autopilot.samples import (
    BaroSample,
    HeadingSample,
    ImuSample,
    PositionSample,
    RotorCommand,
    SensorFrame,
    TruthState,
)


def _frame(with_slow: bool = True) -> SensorFrame:
    imu = ImuSample(12000, np.array([0.01, -0.02, 0.03]), np.array([0.1, -0.2, 9.81]))
    if not with_slow:
        return SensorFrame(3, 12000, imu)
    return SensorFrame(
        3, 12000, imu,
        position=PositionSample(8000, np.array([1.5, -2.25, 3.125])),
        heading=HeadingSample(10000, -0.75),
        baro=BaroSample(11000, 3.1),
    )


def _truth() -> TruthState:
    r = np.arange(1.0, 30.0) / 7.0
    return TruthState(
        t_us=44000, pos_m=r[0:3], vel_m_s=r[3:6], quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        euler_rad=r[6:9], body_rates_rad_s=r[9:12], euler_rates_rad_s=r[12:15], omega_rad_s=r[15:19] * 100,
        wind_m_s=r[19:22], aero_force_n=r[22:25], on_ground=True,
    )


def test_sizes_are_fixed_and_documented():
    assert pl.HEADER.size == 16
    assert pl.SIZES == {pl.MSG_SENSORS: 160, pl.MSG_COMMAND: 72, pl.MSG_TRUTH: 272, pl.MSG_CLOCK: 112,
                        pl.MSG_SIM: 40}


def test_header_layout_is_little_endian_with_magic_first():
    data = pl.encode_rotor_command(RotorCommand(5, 20000, np.zeros(4)), instance=3, epoch=0xA1B2C3D4, plant_epoch=7)
    assert data[:4] == b"QPLK"
    assert data[4] == pl.VERSION and data[5] == pl.MSG_COMMAND
    assert struct.unpack_from("<HHHI", data, 6) == (3, 72, 0, 0xA1B2C3D4)
    assert struct.unpack_from("<IIQq", data, 16) == (7, 0, 5, 20000)


def test_sensor_frame_round_trip_exact():
    f = _frame()
    msg = pl.decode_sensor_frame(pl.encode_sensor_frame(f, instance=2, epoch=99), instance=2)
    assert (msg.epoch, msg.instance) == (99, 2)
    g = msg.frame
    assert (g.frame, g.t_us, g.imu.t_us) == (3, 12000, 12000)
    np.testing.assert_array_equal(g.imu.gyro_rad_s, f.imu.gyro_rad_s)
    np.testing.assert_array_equal(g.imu.accel_m_s2, f.imu.accel_m_s2)
    assert g.position.t_us == 8000
    np.testing.assert_array_equal(g.position.pos_m, f.position.pos_m)
    assert (g.heading.t_us, g.heading.psi_rad) == (10000, -0.75)
    assert (g.baro.t_us, g.baro.alt_m) == (11000, 3.1)


def test_sensor_frame_absent_slow_sensors_stay_absent():
    g = pl.decode_sensor_frame(pl.encode_sensor_frame(_frame(False), instance=0, epoch=1)).frame
    assert g.position is None and g.heading is None and g.baro is None


def test_command_round_trip_with_flags():
    cmd = RotorCommand(123456789012, 493827156048000, np.array([226.5, 0.0, 1003.9, 1e-9]))
    data = pl.encode_rotor_command(cmd, instance=1, epoch=0xFFFFFFFF, plant_epoch=0x12345678, flags=pl.FLAG_HELLO)
    msg = pl.decode_rotor_command(data, instance=1)
    assert (msg.epoch, msg.plant_epoch, msg.flags) == (0xFFFFFFFF, 0x12345678, pl.FLAG_HELLO)
    assert (msg.command.frame, msg.command.t_us) == (cmd.frame, cmd.t_us)
    np.testing.assert_array_equal(msg.command.omega_rad_s, cmd.omega_rad_s)


def test_truth_round_trip_exact():
    t = _truth()
    msg = pl.decode_truth(pl.encode_truth(t, frame=11, instance=0, epoch=5))
    assert (msg.frame, msg.truth.t_us, msg.truth.on_ground) == (11, 44000, True)
    for name in ("pos_m", "vel_m_s", "quat_wxyz", "euler_rad", "body_rates_rad_s", "euler_rates_rad_s",
                 "omega_rad_s", "wind_m_s", "aero_force_n"):
        np.testing.assert_array_equal(getattr(msg.truth, name), getattr(t, name), err_msg=name)


def test_clock_round_trip():
    s = pl.ClockStatus(frame=9, t_us=36000, frame_period_us=4000, mode=pl.Mode.PACED, state=pl.PlantState.RUNNING,
                       speedup=2.5, peer_epoch=77, commands_accepted=9, commands_ignored=2, malformed=1,
                       resends=3, motor_cuts=4, restarts=5, plant_rejected_commands=6)
    msg = pl.decode_clock(pl.encode_clock(s, instance=4, epoch=8))
    assert msg.status == s and (msg.epoch, msg.instance) == (8, 4)


def test_generic_decode_dispatches_on_type():
    data = pl.encode_truth(_truth(), frame=1, instance=0, epoch=5)
    assert isinstance(pl.decode(data), pl.TruthMessage)


# ---- rejections ----------------------------------------------------------------------------

def _cmd_bytes() -> bytes:
    return pl.encode_rotor_command(RotorCommand(1, 4000, np.full(4, 226.0)), instance=0, epoch=1, plant_epoch=2)


def test_rejects_wrong_magic():
    data = b"XPLK" + _cmd_bytes()[4:]
    with pytest.raises(pl.BadMagic, match="magic"):
        pl.decode_rotor_command(data)


def test_rejects_wrong_version():
    data = bytearray(_cmd_bytes())
    data[4] = pl.VERSION + 1
    with pytest.raises(pl.UnsupportedVersion, match="version 2"):
        pl.decode_rotor_command(bytes(data))


@pytest.mark.parametrize("cut", [1, 8, 15])
def test_rejects_truncated(cut):
    with pytest.raises(pl.WrongSize):
        pl.decode_rotor_command(_cmd_bytes()[:-cut])


def test_rejects_trailing_bytes_and_short_header():
    with pytest.raises(pl.WrongSize):
        pl.decode_rotor_command(_cmd_bytes() + b"\0")
    with pytest.raises(pl.WrongSize, match="header"):
        pl.decode_rotor_command(b"QPLK\x01")


def test_rejects_size_field_mismatch():
    data = bytearray(_cmd_bytes())
    struct.pack_into("<H", data, 8, 71)
    with pytest.raises(pl.WrongSize, match="header size 71"):
        pl.decode_rotor_command(bytes(data))


def test_rejects_wrong_and_unknown_type():
    sensors = pl.encode_sensor_frame(_frame(), instance=0, epoch=1)
    with pytest.raises(pl.WrongMessageType, match="expected 2"):
        pl.decode_rotor_command(sensors)
    data = bytearray(_cmd_bytes())
    data[5] = 42
    with pytest.raises(pl.WrongMessageType, match="unknown"):
        pl.decode(bytes(data))


def test_rejects_wrong_instance():
    with pytest.raises(pl.WrongInstance):
        pl.decode_rotor_command(_cmd_bytes(), instance=1)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_rejects_non_finite_on_decode(bad):
    data = bytearray(_cmd_bytes())
    struct.pack_into("<d", data, 16 + 24 + 16, bad)  # omega_3
    with pytest.raises(pl.NonFiniteValue):
        pl.decode_rotor_command(bytes(data))


def test_rejects_non_finite_sensor_truth_clock_fields():
    s = bytearray(pl.encode_sensor_frame(_frame(), instance=0, epoch=1))
    struct.pack_into("<d", s, 152, math.nan)  # baro.alt_m
    with pytest.raises(pl.NonFiniteValue):
        pl.decode_sensor_frame(bytes(s))
    t = bytearray(pl.encode_truth(_truth(), frame=1, instance=0, epoch=1))
    struct.pack_into("<d", t, 40, math.inf)  # pos x
    with pytest.raises(pl.NonFiniteValue):
        pl.decode_truth(bytes(t))
    c = bytearray(pl.encode_clock(pl.ClockStatus(0, 0, 4000, pl.Mode.LOCKSTEP, pl.PlantState.STARTING),
                                  instance=0, epoch=1))
    struct.pack_into("<d", c, 40, math.nan)  # speedup
    with pytest.raises(pl.NonFiniteValue):
        pl.decode_clock(bytes(c))


def test_non_finite_absent_field_still_rejected():
    """A NaN in an absent slot is still a malformed message (the whole message is checked)."""
    s = bytearray(pl.encode_sensor_frame(_frame(False), instance=0, epoch=1))
    struct.pack_into("<d", s, 104, math.nan)
    with pytest.raises(pl.NonFiniteValue):
        pl.decode_sensor_frame(bytes(s))


def test_encoder_refuses_non_finite_and_bad_shapes():
    with pytest.raises(pl.NonFiniteValue):
        pl.encode_rotor_command(RotorCommand(0, 0, np.array([1.0, math.nan, 1.0, 1.0])), instance=0, epoch=1,
                                plant_epoch=1)
    with pytest.raises(ValueError):
        pl.encode_rotor_command(RotorCommand(0, 0, np.zeros(3)), instance=0, epoch=1, plant_epoch=1)
    with pytest.raises(ValueError, match="flags"):
        pl.encode_rotor_command(RotorCommand(0, 0, np.zeros(4)), instance=0, epoch=1, plant_epoch=1, flags=0x80)


def test_malformed_errors_share_a_base_class():
    for exc in (pl.BadMagic, pl.UnsupportedVersion, pl.WrongSize, pl.WrongMessageType, pl.WrongInstance,
                pl.NonFiniteValue):
        assert issubclass(exc, pl.MalformedMessage) and issubclass(exc, ValueError)


def test_keys_and_endpoints():
    k = pl.link_keys("quad", 2)
    assert (k.sensors, k.command, k.truth, k.clock) == ("quad/2/sensors", "quad/2/command", "quad/2/truth",
                                                        "quad/2/clock")
    assert k.alive == "quad/2/alive"  # the plant's liveliness token
    assert pl.plant_endpoint("127.0.0.1", 7447, 2) == "tcp/127.0.0.1:7449"


def test_zenoh_configs_are_loopback_peers_without_multicast():
    d = pl._zenoh_config_dict(["tcp/127.0.0.1:7447"], [], None)
    assert d["mode"] == "peer" and d["scouting"]["multicast"]["enabled"] is False
    a = pl._zenoh_config_dict([], ["tcp/127.0.0.1:7447"], 2.0)
    assert a["listen"]["endpoints"] == [] and a["connect"]["timeout_ms"] == 2000
    pl.plant_zenoh_config(["tcp/127.0.0.1:7447"])  # accepted by zenoh's parser
    pl.autopilot_zenoh_config(["tcp/127.0.0.1:7447"], connect_timeout_s=1.0)


def test_epochs_are_nonzero_u32():
    es = {pl.new_epoch() for _ in range(50)}
    assert all(0 < e < 2**32 for e in es) and len(es) > 45


# ---- truth log ------------------------------------------------------------------------------

def test_truth_log_columns_rows_and_extra_columns(tmp_path):
    from sitl.truth_log import TRUTH_COLUMNS, TruthLogWriter, read_truth_log

    path = tmp_path / "sub" / "truth.csv"
    t = _truth()
    with TruthLogWriter(path, extra_columns=["x_ref_m", "note_ok"]) as w:
        w.write(t, extra=[1.25, True])
        w.write(t, extra={"x_ref_m": -0.5})
    header, rows = read_truth_log(path)
    assert header == list(TRUTH_COLUMNS) + ["x_ref_m", "note_ok"]
    assert header[:4] == ["t_s", "x_m", "y_m", "z_m"] and header[13] == "omega1_rad_s"
    assert rows[0][0] == 0.044 and rows[0][1:4] == list(t.pos_m)
    assert rows[0][13:17] == list(t.omega_rad_s) and rows[0][17:20] == list(t.wind_m_s)
    assert rows[0][-2:] == [1.25, 1.0] and rows[1][-2] == -0.5 and math.isnan(rows[1][-1])
    with pytest.raises(ValueError):
        TruthLogWriter(tmp_path / "x.csv", extra_columns=["z_m"])


def test_truth_log_flushes_every_simulated_second(tmp_path):
    from dataclasses import replace

    from sitl.truth_log import TruthLogWriter

    path = tmp_path / "t.csv"
    w = TruthLogWriter(path)
    base = _truth()
    for k in range(251):  # 0 .. 1.0 s at 4 ms
        w.write(replace(base, t_us=k * 4000))
    lines = path.read_text().splitlines()  # read while still open: flushed content only
    assert len(lines) == 1 + 251
    w.close()
