"""gcs_tools record: .tlog format readable by pymavlink, CSV rows, tlog -> rows."""

from __future__ import annotations

import csv
import os

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil

from gcs_tools.api import Home
from gcs_tools.geodesy import enu_to_latlon
from gcs_tools.record import CSV_COLUMNS, CsvWriter, RowBuilder, TlogWriter, rows_from_tlog

m = mavutil.mavlink
HOME = Home(47.397742, 8.545594, 488.0)


def _encoder(sysid: int = 1, compid: int = 1):
    return m.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _packed(mav, msg):
    msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return msg


def _sim_state(mav, e, n, u):
    lat, lon = enu_to_latlon(e, n, HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m)
    return mav.sim_state_encode(1, 0, 0, 0, 0.1, -0.2, 0.3, 0, 0, -9.8, 0.01, 0.02, 0.03,
                                float(lat), float(lon), HOME.alt_amsl_m + u, 0, 0, 0.5, -0.25, 0.1,
                                int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)))


def test_tlog_parses_with_mavutil(tmp_path):
    mav = _encoder()
    path = tmp_path / "t.tlog"
    w = TlogWriter(path)
    t0 = 1_790_000_000.0
    msgs = [
        mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 4),
        mav.attitude_encode(1000, 0.1, -0.2, 1.5, 0.01, 0.02, 0.03),
        mav.local_position_ned_encode(1020, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3),
        mav.statustext_encode(m.MAV_SEVERITY_INFO, b"hello tlog"),
        _sim_state(mav, 1.0, 0.0, 1.0),
    ]
    for i, msg in enumerate(msgs):
        w.write(_packed(mav, msg), t0 + 0.02 * i)
    w.close()
    assert path.stat().st_size == sum(8 + len(x.get_msgbuf()) for x in msgs)
    log = mavutil.mavlink_connection(str(path))
    got = []
    while (x := log.recv_match()) is not None:
        got.append(x)
    assert [x.get_type() for x in got] == [x.get_type() for x in msgs]
    assert got[2].x == pytest.approx(1.0) and got[2].z == pytest.approx(-3.0)
    assert got[3].text == "hello tlog"
    assert got[4].lat_int == msgs[4].lat_int
    for i, x in enumerate(got):
        assert x._timestamp == pytest.approx(t0 + 0.02 * i, abs=1e-5)
        assert x.get_srcSystem() == 1


def test_row_builder_frames_and_units():
    mav = _encoder()
    b = RowBuilder(vehicle_sysid=1)
    lp = b.row(_packed(mav, mav.local_position_ned_encode(2500, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3)), 10.0)
    assert lp["msg"] == "LOCAL_POSITION_NED" and lp["t_boot_s"] == "2.500"
    assert (float(lp["e_m"]), float(lp["n_m"]), float(lp["u_m"])) == (2.0, 1.0, 3.0)  # NED -> ENU
    assert float(lp["vz_ned_m_s"]) == pytest.approx(-0.3)
    # SIM_STATE before home: NED/ENU empty, lat/lon present; time inherits the last time_boot_ms
    s0 = b.row(_packed(mav, _sim_state(mav, 0.5, -0.25, 2.0)), 10.1)
    assert s0.get("e_m", "") == "" and s0["lat_deg"] != "" and s0["t_boot_s"] == "2.500"
    b.row(_packed(mav, mav.home_position_encode(int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7),
                                                 int(HOME.alt_amsl_m * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)), 10.2)
    s1 = b.row(_packed(mav, _sim_state(mav, 0.5, -0.25, 2.0)), 10.3)
    # lat_int quantisation is 1e-7 deg (~1.1 cm north, ~0.75 cm east here)
    assert float(s1["e_m"]) == pytest.approx(0.5, abs=0.006)
    assert float(s1["n_m"]) == pytest.approx(-0.25, abs=0.006)
    assert float(s1["u_m"]) == pytest.approx(2.0, abs=1e-3)
    assert float(s1["z_ned_m"]) == pytest.approx(-2.0, abs=1e-3)
    assert float(s1["vx_ned_m_s"]) == pytest.approx(0.5) and float(s1["yaw_rad"]) == pytest.approx(0.3)
    # POSITION_TARGET_LOCAL_NED with velocity ignored: velocity columns empty
    pt = b.row(_packed(mav, mav.position_target_local_ned_encode(
        2600, m.MAV_FRAME_LOCAL_NED, 8 | 16 | 32, 0.0, 1.0, -1.0, 9, 9, 9, 0, 0, 0, 0.7, 0)), 10.4)
    assert pt.get("vx_ned_m_s", "") == "" and float(pt["e_m"]) == 1.0 and float(pt["u_m"]) == 1.0
    assert pt["type_mask"] == 56 and pt["coordinate_frame"] == m.MAV_FRAME_LOCAL_NED
    # other systems and other types are skipped
    other = _encoder(7)
    assert b.row(_packed(other, other.local_position_ned_encode(1, 0, 0, 0, 0, 0, 0)), 11.0) is None
    assert b.row(_packed(mav, mav.statustext_encode(6, b"x")), 11.0) is None


def test_csv_matches_tlog_rows(tmp_path):
    mav = _encoder()
    tl = TlogWriter(tmp_path / "f.tlog")
    cw = CsvWriter(tmp_path / "f.csv")
    msgs = [mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, 0, 5, 3),
            mav.home_position_encode(int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7), 488000, 0, 0, 0,
                                     [1, 0, 0, 0], 0, 0, 0)]
    for k in range(20):
        msgs.append(mav.local_position_ned_encode(100 * k, 0.01 * k, 0.0, -1.0, 0, 0, 0))
        msgs.append(mav.attitude_encode(100 * k, 0.0, 0.0, 0.1 * k, 0, 0, 0))
        msgs.append(_sim_state(mav, 0.0, 0.01 * k, 1.0))
    for i, msg in enumerate(msgs):
        _packed(mav, msg)
        t = 1_790_000_000.0 + 0.01 * i
        tl.write(msg, t)
        cw.write(msg, t)
    tl.close()
    cw.close()
    with open(tmp_path / "f.csv", newline="") as f:
        rd = csv.DictReader(f)
        assert tuple(rd.fieldnames) == CSV_COLUMNS
        csv_rows = list(rd)
    tlog_rows = list(rows_from_tlog(tmp_path / "f.tlog"))
    assert len(csv_rows) == len(tlog_rows) == 60
    for a, b in zip(csv_rows, tlog_rows):
        for k in CSV_COLUMNS:
            if k == "t_recv_s":
                assert float(a[k]) == pytest.approx(float(b[k]), abs=1e-5)
            else:
                assert str(a[k]) == str(b.get(k, "")), k
