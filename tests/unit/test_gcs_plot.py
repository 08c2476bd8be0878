"""gcs_tools plot: figures and summary from a synthetic CSV and a synthetic tlog with known error."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink import mavutil

from gcs_tools.api import Home
from gcs_tools.geodesy import enu_to_latlon
from gcs_tools.helix_path import Helix
from gcs_tools.plot import helix_window, main, make_report, telemetry_from_rows
from gcs_tools.record import CsvWriter, TlogWriter

m = mavutil.mavlink
HOME = Home(47.397742, 8.545594, 488.0)
PNG_SIG = b"\x89PNG\r\n\x1a\n"


def synthetic_flight(helix: Helix, offset_m, dt_s: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Take off at home, go to the helix start, fly the helix with a radial offset
    ``offset_m(t)`` (so the distance to the helix is |offset|), descend. Returns (t, enu, dist)."""
    h = helix.start_alt_m
    segs_t, segs_p, segs_d = [], [], []
    t_climb = np.arange(0.0, 4.0, dt_s)
    segs_p.append(np.stack([0 * t_climb, 0 * t_climb, h * t_climb / 4.0], axis=1))
    t_tr = np.arange(0.0, 2.0, dt_s)
    segs_p.append(np.stack([t_tr / 2.0, 0 * t_tr, h + 0 * t_tr], axis=1))
    th = np.arange(0.0, helix.duration_s + 1e-9, dt_s)
    off = offset_m(th)
    radial = np.stack([np.cos(th / 2), np.sin(th / 2), 0 * th], axis=1)
    segs_p.append(helix.position_enu_m(th) + off[:, None] * radial)
    segs_d.append(np.abs(off))
    end = segs_p[-1][-1]
    t_dn = np.arange(dt_s, 8.0, dt_s)
    segs_p.append(np.stack([end[0] + 0 * t_dn, end[1] + 0 * t_dn, end[2] * (1 - t_dn / 8.0)], axis=1))
    p = np.concatenate(segs_p)
    t = dt_s * np.arange(len(p))
    return t, p, np.concatenate(segs_d)


def _encoder():
    return m.MAVLink(None, srcSystem=1, srcComponent=1)


def _write_log(writer, helix, offset, truth: bool):
    mav = _encoder()
    t, p, d = synthetic_flight(helix, offset)
    t_wall0 = 1_790_000_000.0
    msgs = [mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_GENERIC, 0, 3, 4),
            mav.home_position_encode(int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7),
                                     int(HOME.alt_amsl_m * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)]
    times = [t_wall0, t_wall0]
    for k in range(len(t)):
        tb = int(round(1000 * (t[k] + 5.0)))
        e, n, u = p[k]
        # the estimate is off by 5 cm east, so the summary must come from the truth when present
        msgs.append(mav.local_position_ned_encode(tb, n, e + 0.05, -u, 0, 0, 0))
        msgs.append(mav.position_target_local_ned_encode(tb, 1, 0b110111111000, n, e, -u, 0, 0, 0, 0, 0, 0, 0, 0))
        times += [t_wall0 + t[k]] * 2
        if truth:
            lat, lon = enu_to_latlon(e, n, HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m)
            msgs.append(mav.sim_state_encode(1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, float(lat), float(lon),
                                             HOME.alt_amsl_m + u, 0, 0, 0, 0, 0,
                                             int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))))
            times.append(t_wall0 + t[k])
    for msg, tw in zip(msgs, times):
        msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        writer.write(msg, tw)
    writer.close()
    return t, p, d


def _check_pngs(summary):
    for key in ("fig3", "fig4", "tracking_error"):
        path = summary["files"][key]
        with open(path, "rb") as f:
            head = f.read(8)
        assert head == PNG_SIG, path
        size = os.path.getsize(path)
        assert 10_000 < size < 5_000_000, (path, size)
        w = int.from_bytes(open(path, "rb").read(24)[16:20], "big")
        assert 400 <= w <= 2000


def test_report_from_csv_known_error(tmp_path):
    helix = Helix(30.0, 1.0)
    offset = lambda th: 0.02 * np.sin(th)  # noqa: E731 - distance |0.02 sin t|
    _, _, d = _write_log(CsvWriter(tmp_path / "flight.csv"), helix, offset, truth=False)
    s = make_report(tmp_path / "flight.csv", tmp_path / "out", helix)
    assert s["source"] == "LOCAL_POSITION_NED"
    # the estimate carries a 5 cm east bias in this synthetic log; the window must still be the helix
    assert s["helix_window_s"] == pytest.approx(30.0, abs=0.3)
    _check_pngs(s)
    data = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert data["rms_distance_m"] == s["rms_distance_m"]
    # above 0.1 m: climb 0.4..4 s, transit 2 s, helix 30 s, descent from 4 m for 7.8 of 8 s
    assert s["flight_time_s"] == pytest.approx(3.6 + 2.0 + 30.0 + 7.8, abs=0.15)


def test_summary_exact_on_truth_csv(tmp_path):
    """With SIM_STATE truth, RMS and max equal the known |offset| (lat_int quantisation aside)."""
    helix = Helix(30.0, 1.0)
    offset = lambda th: 0.04 + 0.02 * np.cos(3 * th)  # noqa: E731 - 2..6 cm outward
    _, _, d = _write_log(CsvWriter(tmp_path / "helix.csv"), helix, offset, truth=True)
    s = make_report(tmp_path / "helix.csv", tmp_path, helix)
    assert s["source"] == "SIM_STATE"
    rms_true = float(np.sqrt(np.mean(d**2)))
    assert s["rms_distance_m"] == pytest.approx(rms_true, abs=0.004)  # 1e-7 deg lat ~ 1.1 cm steps
    assert s["max_distance_m"] == pytest.approx(0.06, abs=0.006)
    assert s["estimate_rms_distance_m"] > s["rms_distance_m"]  # the biased estimate is worse
    assert s["helix_window_s"] == pytest.approx(30.0, abs=0.3)
    assert s["flight_time_s"] == pytest.approx(43.4, abs=0.15)
    _check_pngs(s)


def test_report_from_tlog_and_cli(tmp_path, capsys):
    helix = Helix(20.0, 1.5)
    offset = lambda th: np.full_like(th, 0.03)  # noqa: E731
    _write_log(TlogWriter(tmp_path / "helix.tlog"), helix, offset, truth=True)
    (tmp_path / "helix.json").write_text(json.dumps({"helix": {"duration_s": 20.0, "start_alt_m": 1.5}}))
    rc = main([str(tmp_path / "helix.tlog"), "--out", str(tmp_path / "figs")])
    assert rc == 0
    s = json.loads((tmp_path / "figs" / "summary.json").read_text())
    assert s["helix"] == {"duration_s": 20.0, "start_alt_m": 1.5}  # read from helix.json
    assert s["source"] == "SIM_STATE"
    assert s["rms_distance_m"] == pytest.approx(0.03, abs=0.004)
    assert s["max_distance_m"] == pytest.approx(0.03, abs=0.008)
    _check_pngs(s)
    assert "rms" in capsys.readouterr().out


def test_window_excludes_takeoff_and_landing():
    helix = Helix(60.0, 1.0)
    t, p, _ = synthetic_flight(helix, lambda th: 0 * th)
    from gcs_tools.plot import Track

    tr = Track("x", t, p)
    i0, i1 = helix_window(tr, helix)
    assert t[i0] == pytest.approx(6.0, abs=0.06)
    assert t[i1] - t[i0] == pytest.approx(60.0, abs=0.06)
    tel = telemetry_from_rows([])
    assert tel.flown is None


def test_window_marked_invalid_when_helix_not_flown(tmp_path):
    helix = Helix(30.0, 1.0)
    w = CsvWriter(tmp_path / "ground.csv")
    mav = _encoder()
    for k in range(50):  # sitting on the ground at home
        msg = mav.local_position_ned_encode(100 * k, 0.0, 0.0, 0.0, 0, 0, 0)
        msg.pack(mav)
        w.write(msg, 1_790_000_000.0 + 0.1 * k)
    w.close()
    s = make_report(tmp_path / "ground.csv", tmp_path, helix)
    assert s["helix_window_valid"] is False
    good = tmp_path / "good"
    good.mkdir()
    _write_log(CsvWriter(good / "f.csv"), helix, lambda th: 0 * th, truth=False)
    assert make_report(good / "f.csv", good, helix)["helix_window_valid"] is True
