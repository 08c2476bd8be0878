"""gcs_tools.plan, the recorder's plan CSV and gcs-plot's prediction fan, on a made-up flight whose
plan points are known exactly (helpers.fake_vehicle)."""

from __future__ import annotations

import json
import math
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink import mavutil

from gcs_tools.helix_path import Helix
from gcs_tools.plan import (
    ned_to_enu,
    disturbance_ned,
    plan_from_msg,
    plans_from_tlog,
    rotor_rpm,
    thrust_gain,
)
from gcs_tools.plot import fan_instants, load_plans, main as plot_main, plans_from_csv
from gcs_tools.record import CsvWriter, PlanCsvWriter
from helpers.fake_vehicle import PLAN_HORIZON_S, PLAN_POINTS, helix_flight, write_tlog

m = mavutil.mavlink
PNG_SIG = b"\x89PNG\r\n\x1a\n"


def _plans(flight):
    return [(t, msg) for t, msg in flight if msg.get_type() == "TRAJECTORY_REPRESENTATION_WAYPOINTS"]


def test_plan_from_msg_reads_points_frames_and_time():
    helix = Helix(20.0, 1.0)
    t, msg = _plans(helix_flight(helix))[30]
    p = plan_from_msg(msg)
    assert p is not None and len(p) == PLAN_POINTS
    assert p.t_s == pytest.approx(t, abs=1e-6)
    th = t - 10.0  # the fake flight's vehicle time starts at 10 s
    want = helix.position_enu_m(th + PLAN_HORIZON_S * np.arange(1, PLAN_POINTS + 1) / PLAN_POINTS)
    np.testing.assert_allclose(p.enu_m, want, atol=1e-5)  # float32 on the wire
    np.testing.assert_allclose(p.pos_ned_m[:, 0], want[:, 1], atol=1e-5)  # x north = ENU y
    np.testing.assert_allclose(ned_to_enu(p.pos_ned_m), p.enu_m)


def test_plan_from_msg_rejects_other_types_and_empty_plans():
    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    nan5 = [math.nan] * 5
    empty = mav.trajectory_representation_waypoints_encode(1, 0, nan5, nan5, nan5, nan5, nan5, nan5, nan5, nan5,
                                                            nan5, nan5, nan5, [65535] * 5)
    assert plan_from_msg(empty) is None
    two = mav.trajectory_representation_waypoints_encode(1, 2, [1, 2, math.nan, math.nan, math.nan], [0] * 5,
                                                         [-1] * 5, [0] * 5, [0] * 5, [0] * 5, nan5, nan5, nan5,
                                                         [0] * 5, nan5, [65535] * 5)
    p = plan_from_msg(two)
    assert p is not None and len(p) == 2
    assert plan_from_msg(mav.heartbeat_encode(2, 0, 0, 0, 0)) is None


def test_estimates_and_rotor_speeds():
    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    t, d = disturbance_ned(mav.debug_vect_encode(b"DIST_ACC", 2_500_000, 0.1, -0.2, 0.3))
    assert t == pytest.approx(2.5) and d.tolist() == pytest.approx([0.1, -0.2, 0.3])
    assert disturbance_ned(mav.debug_vect_encode(b"OTHER", 1, 0, 0, 0)) is None
    assert thrust_gain(mav.named_value_float_encode(1500, b"THR_GAIN", 1.25)) == pytest.approx((1.5, 1.25))
    assert thrust_gain(mav.named_value_float_encode(1500, b"OTHER", 1.0)) is None
    assert rotor_rpm(mav.esc_telemetry_1_to_4_encode([0] * 4, [0] * 4, [0] * 4, [0] * 4, [1, 2, 3, 4], [0] * 4)) \
        == (0, [1.0, 2.0, 3.0, 4.0])
    assert rotor_rpm(mav.raw_rpm_encode(2, 5000.0)) == (2, [5000.0])
    first, rpm = rotor_rpm(mav.actuator_output_status_encode(1, 0b1111, [2 * math.pi * 100 / 60] * 4 + [0.0] * 28))
    assert first == 0 and rpm == pytest.approx([100.0] * 4)  # rad/s on the wire, rpm here
    assert rotor_rpm(mav.actuator_output_status_encode(1, 0, [0.0] * 32)) is None


def test_plan_csv_and_tlog_give_the_same_plans(tmp_path):
    helix = Helix(10.0, 1.0)
    flight = helix_flight(helix)
    write_tlog(tmp_path / "f.tlog", flight)
    w = PlanCsvWriter(tmp_path / "f-plan.csv", vehicle_sysid=1)
    for t, msg in flight:
        w.write(msg, 1_790_000_000.0 + t)
    w.close()
    from_tlog = plans_from_tlog(tmp_path / "f.tlog")
    from_csv = plans_from_csv(tmp_path / "f-plan.csv")
    assert w.count == len(from_tlog) == len(from_csv) == len(_plans(flight)) == 101
    for a, b in zip(from_tlog, from_csv):
        assert a.t_s == pytest.approx(b.t_s, abs=1e-6)
        np.testing.assert_allclose(a.pos_ned_m, b.pos_ned_m, atol=1e-6)
    assert load_plans(tmp_path / "f.tlog")[0].t_s == from_tlog[0].t_s


def test_fan_instants_are_spread_over_the_window():
    helix = Helix(20.0, 1.0)
    plans = [plan_from_msg(msg) for _, msg in _plans(helix_flight(helix))]
    picks = fan_instants(plans, 12.0, 24.0, 6)  # the middles of six 2 s parts
    ts = [p.t_s for p in picks]
    assert ts == pytest.approx([13.0, 15.0, 17.0, 19.0, 21.0, 23.0], abs=0.051)
    assert fan_instants(plans, 100.0, 200.0) == []


@pytest.mark.parametrize("kind", ["tlog", "csv"])
def test_gcs_plot_draws_the_prediction_fan(tmp_path, kind):
    helix = Helix(20.0, 1.0)
    flight = helix_flight(helix)
    if kind == "tlog":
        src = tmp_path / "helix.tlog"
        write_tlog(src, flight)
    else:
        src = tmp_path / "helix.csv"
        rows, plan_rows = CsvWriter(src), PlanCsvWriter(tmp_path / "helix-plan.csv")
        for t, msg in flight:
            msg.pack(m.MAVLink(None, srcSystem=1, srcComponent=1))
            rows.write(msg, t)
            plan_rows.write(msg, t)
        rows.close()
        plan_rows.close()
    (tmp_path / "helix.json").write_text(json.dumps({"helix": {"duration_s": 20.0, "start_alt_m": 1.0}}))
    assert plot_main([str(src), "--out", str(tmp_path / "figs")]) == 0
    s = json.loads((tmp_path / "figs" / "summary.json").read_text())
    fan = s["prediction_fan"]
    assert fan["points_per_plan"] == PLAN_POINTS
    assert fan["plans_in_window"] >= 190  # 10 Hz over the 20 s helix
    assert len(fan["instants_s"]) == 6
    path = s["files"]["prediction_fan"]
    with open(path, "rb") as f:
        assert f.read(8) == PNG_SIG
    assert os.path.getsize(path) > 20_000


def test_no_plans_no_fan(tmp_path):
    helix = Helix(20.0, 1.0)
    flight = [(t, msg) for t, msg in helix_flight(helix) if msg.get_type() != "TRAJECTORY_REPRESENTATION_WAYPOINTS"]
    write_tlog(tmp_path / "helix.tlog", flight)
    assert plot_main([str(tmp_path / "helix.tlog"), "--duration", "20"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert "prediction_fan" not in s and "prediction_fan" not in s["files"]
