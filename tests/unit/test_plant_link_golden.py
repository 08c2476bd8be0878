"""Golden bytes: one fixed message of every type, byte for byte.

The hex strings were produced by the hand-written codec the table-driven one replaced
(``autopilot/plant_link.py`` before the split into ``autopilot/plant_link/``), so they pin the
wire format across the rewrite and any later change: a differing byte is a protocol change and
needs a version increment (docs/plant-link.md "Version policy"). Each golden message is also
decoded back to the values it was made from.
"""

from __future__ import annotations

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

SENSORS_ALL_PRESENT = bytes.fromhex(
    "51504c4b02010200a0000000d4c3b2a10300000000000000e02e0000000000000700000000000000e02e000000000000"
    "7b14ae47e17a843f7b14ae47e17a94bfb81e85eb51b89e3f9a9999999999b93f9a9999999999c9bf1f85eb51b89e2340"
    "401f000000000000000000000000f83f00000000000002c000000000000009401027000000000000000000000000e8bf"
    "f82a000000000000cdcccccccccc0840"
)
SENSORS_IMU_ONLY = bytes.fromhex(
    "51504c4b02010000a0000000010000000400000000000000803e0000000000000000000000000000803e000000000000"
    "000000000000000000000000000000000000000000000000000000000000000000000000000000001f85eb51b89e2340"
    "000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000"
    "00000000000000000000000000000000"
)
COMMAND_HELLO = bytes.fromhex(
    "51504c4b0202010048000000ffffffff7856341201000000141a99be1c0000008078371822c101000000000000506c40"
    "000000000000000033333333335f8f4095d626e80b2e113e"
)
TRUTH_ON_GROUND = bytes.fromhex(
    "51504c4b0203000010010000050000000b00000000000000e0ab0000000000000100000000000000922449922449c23f"
    "922449922449d23fdbb66ddbb66ddb3f922449922449e23fb76ddbb66ddbe63fdbb66ddbb66deb3f000000000000f03f"
    "000000000000000000000000000000000000000000000000000000000000f03f922449922449f23f254992244992f43f"
    "b76ddbb66ddbf63f499224499224f93fdbb66ddbb66dfb3f6edbb66ddbb6fd3f00000000000000404992244992240140"
    "2449922449926c40b66ddbb66d5b6e4025499224491270406edbb66ddbf67040b76ddbb66ddb06400000000000000840"
    "49922449922409409224499224490a40dbb66ddbb66d0b402549922449920c40"
)
CLOCK_RUNNING = bytes.fromhex(
    "51504c4b0204040070000000080000000900000000000000a08c000000000000a00f0000010100000000000000000440"
    "4d0000000000104009000000000000000200000000000000010000000000000003000000000000000400000000000000"
    "05000000000000000600000000000000"
)


def _sensor_frame() -> SensorFrame:
    return SensorFrame(3, 12000, ImuSample(12000, np.array([0.01, -0.02, 0.03]), np.array([0.1, -0.2, 9.81])),
                       position=PositionSample(8000, np.array([1.5, -2.25, 3.125])),
                       heading=HeadingSample(10000, -0.75), baro=BaroSample(11000, 3.1))


def _truth() -> TruthState:
    r = np.arange(1.0, 30.0) / 7.0
    return TruthState(t_us=44000, pos_m=r[0:3], vel_m_s=r[3:6], quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
                      euler_rad=r[6:9], body_rates_rad_s=r[9:12], euler_rates_rad_s=r[12:15],
                      omega_rad_s=r[15:19] * 100, wind_m_s=r[19:22], aero_force_n=r[22:25], on_ground=True)


def _clock() -> pl.ClockStatus:
    return pl.ClockStatus(frame=9, t_us=36000, frame_period_us=4000, mode=pl.Mode.FREE_RUNNING,
                          state=pl.PlantState.RUNNING, speedup=2.5, peer_epoch=77, commands_accepted=9,
                          commands_ignored=2, malformed=1, resends=3, motor_cuts=4, restarts=5,
                          plant_rejected_commands=6, achieved_speedup=2.25)


def test_sensors_golden_bytes():
    assert pl.encode_sensor_frame(_sensor_frame(), instance=2, epoch=0xA1B2C3D4) == SENSORS_ALL_PRESENT
    imu_only = SensorFrame(4, 16000, ImuSample(16000, np.zeros(3), np.array([0.0, 0.0, 9.81])))
    assert pl.encode_sensor_frame(imu_only, instance=0, epoch=1) == SENSORS_IMU_ONLY
    assert len(SENSORS_ALL_PRESENT) == 160 and SENSORS_ALL_PRESENT[32] == 0b111 and SENSORS_IMU_ONLY[32] == 0


def test_sensors_golden_bytes_decode():
    m = pl.decode_sensor_frame(SENSORS_ALL_PRESENT, instance=2)
    f, want = m.frame, _sensor_frame()
    assert (m.epoch, m.instance, f.frame, f.t_us, f.imu.t_us) == (0xA1B2C3D4, 2, 3, 12000, 12000)
    np.testing.assert_array_equal(f.imu.gyro_rad_s, want.imu.gyro_rad_s)
    np.testing.assert_array_equal(f.imu.accel_m_s2, want.imu.accel_m_s2)
    assert f.position.t_us == 8000 and f.position.pos_m.tolist() == [1.5, -2.25, 3.125]
    assert (f.heading.t_us, f.heading.psi_rad, f.baro.t_us, f.baro.alt_m) == (10000, -0.75, 11000, 3.1)
    g = pl.decode_sensor_frame(SENSORS_IMU_ONLY).frame
    assert g.position is None and g.heading is None and g.baro is None
    assert g.imu.accel_m_s2.tolist() == [0.0, 0.0, 9.81]


def test_command_golden_bytes_both_ways():
    cmd = RotorCommand(123456789012, 493827156048000, np.array([226.5, 0.0, 1003.9, 1e-9]))
    assert pl.encode_rotor_command(cmd, instance=1, epoch=0xFFFFFFFF, plant_epoch=0x12345678,
                                   flags=pl.FLAG_HELLO) == COMMAND_HELLO
    m = pl.decode_rotor_command(COMMAND_HELLO, instance=1)
    assert (m.epoch, m.instance, m.plant_epoch, m.flags) == (0xFFFFFFFF, 1, 0x12345678, pl.FLAG_HELLO)
    assert (m.command.frame, m.command.t_us) == (123456789012, 493827156048000)
    assert m.command.omega_rad_s.tolist() == [226.5, 0.0, 1003.9, 1e-9]


def test_truth_golden_bytes_both_ways():
    t = _truth()
    assert pl.encode_truth(t, frame=11, instance=0, epoch=5) == TRUTH_ON_GROUND
    flat = np.concatenate([getattr(t, f.name) for f in pl.TRUTH_LAYOUT.floats]).tolist()
    assert pl.encode_truth_values(flat, frame=11, t_us=44000, on_ground=True, instance=0, epoch=5) == TRUTH_ON_GROUND
    m = pl.decode_truth(TRUTH_ON_GROUND, instance=0)
    assert (m.epoch, m.frame, m.truth.t_us, m.truth.on_ground) == (5, 11, 44000, True)
    for f in pl.TRUTH_LAYOUT.floats:
        np.testing.assert_array_equal(getattr(m.truth, f.name), getattr(t, f.name), err_msg=f.name)


def test_clock_golden_bytes_both_ways():
    assert pl.encode_clock(_clock(), instance=4, epoch=8) == CLOCK_RUNNING
    m = pl.decode_clock(CLOCK_RUNNING, instance=4)
    assert m.status == _clock() and (m.epoch, m.instance) == (8, 4)
    assert m.status.mode is pl.Mode.FREE_RUNNING and m.status.state is pl.PlantState.RUNNING


def _reencode(m) -> bytes:
    """Encode a decoded message again, by its type."""
    if isinstance(m, pl.SensorMessage):
        return pl.encode_sensor_frame(m.frame, instance=m.instance, epoch=m.epoch)
    if isinstance(m, pl.CommandMessage):
        return pl.encode_rotor_command(m.command, instance=m.instance, epoch=m.epoch, plant_epoch=m.plant_epoch,
                                       flags=m.flags)
    if isinstance(m, pl.TruthMessage):
        return pl.encode_truth(m.truth, frame=m.frame, instance=m.instance, epoch=m.epoch)
    return pl.encode_clock(m.status, instance=m.instance, epoch=m.epoch)


@pytest.mark.parametrize("data", [SENSORS_ALL_PRESENT, SENSORS_IMU_ONLY, COMMAND_HELLO, TRUTH_ON_GROUND,
                                  CLOCK_RUNNING], ids=["sensors", "sensors-imu-only", "command", "truth", "clock"])
@pytest.mark.parametrize("wrap", [bytes, bytearray, memoryview])
def test_golden_messages_decode_generically_and_reencode_identically(data, wrap):
    assert data[:4] == b"QPLK" and data[4] == pl.VERSION == 2
    h = pl.peek_header(data)
    assert h.size == len(data) == pl.SIZES[h.msg_type]
    m = pl.decode(wrap(data))
    assert isinstance(m, pl.LAYOUTS[h.msg_type].cls)
    assert _reencode(m) == data
