"""Fleet layout (``sitl.fleet``), ``sim-vehicle --count`` parsing and command lines, and the fleet
ground station's pure parts (``gcs_tools.fleet``, the helix phase, ``gcs-helix --instance``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autopilot.geodesy import GeoPoint, HomeGeodesy
from gcs_tools.api import Home
from gcs_tools.fleet import common_offsets_m, connect_strings, phases_deg
from gcs_tools.fleet import parser as fleet_parser
from gcs_tools.helix import instance_connect
from gcs_tools.helix_mission import build_mission
from gcs_tools.helix import parser as helix_parser
from gcs_tools.helix_path import Helix, distance_to_helix
from autopilot.configuration import ConfigError
from sitl.fleet import (
    FleetFileVehicle,
    OffsetLine,
    homes_at_offsets,
    parse_fleet_file,
    fleet_homes,
    fleet_table,
    parse_offset_line,
    plan_fleet,
    shift_endpoint,
)
from sitl.sim_vehicle import build_commands, build_parser, main, plan_from_args

BASE = GeoPoint(47.397742, 8.545594, 488.0)


def _enu(base: GeoPoint, p: GeoPoint) -> np.ndarray:
    return HomeGeodesy(base.lat_deg, base.lon_deg, base.alt_amsl_m).global_to_enu(p.lat_deg, p.lon_deg, p.alt_amsl_m)


# ---- homes ----------------------------------------------------------------------------------


def test_one_vehicle_is_the_base_home():
    assert fleet_homes(BASE, 1, OffsetLine(90.0, 5.0)) == [BASE]


@pytest.mark.parametrize("bearing, step_en", [(90.0, (1.0, 0.0)), (0.0, (0.0, 1.0)), (180.0, (0.0, -1.0)),
                                              (270.0, (-1.0, 0.0)), (45.0, (math.sqrt(0.5), math.sqrt(0.5)))])
def test_homes_lie_on_the_offset_line_at_exact_distances(bearing, step_en):
    homes = fleet_homes(BASE, 4, OffsetLine(bearing, 7.5))
    assert homes[0] == BASE
    for k, h in enumerate(homes):
        e, n, u = _enu(BASE, h)
        assert e == pytest.approx(7.5 * k * step_en[0], abs=1e-6)
        assert n == pytest.approx(7.5 * k * step_en[1], abs=1e-6)
        assert u == pytest.approx(0.0, abs=1e-9) and h.alt_amsl_m == BASE.alt_amsl_m


def test_zero_distance_stacks_every_vehicle_on_the_base_home():
    homes = fleet_homes(BASE, 3, OffsetLine(123.0, 0.0))
    for h in homes:
        assert np.allclose(_enu(BASE, h), 0.0, atol=1e-9)


def test_homes_far_away_keep_exact_distances():
    """1 km steps: the map is the autopilot's own exact one, not a flat-earth approximation."""
    homes = fleet_homes(BASE, 3, OffsetLine(30.0, 1000.0))
    e, n, _ = _enu(BASE, homes[2])
    assert math.hypot(e, n) == pytest.approx(2000.0, abs=1e-6)
    assert math.degrees(math.atan2(e, n)) == pytest.approx(30.0, abs=1e-9)


def test_homes_bad_input():
    with pytest.raises(ValueError):
        fleet_homes(BASE, 0, OffsetLine(0.0, 5.0))
    with pytest.raises(ValueError):
        fleet_homes(GeoPoint(89.95, 0.0, 0.0), 2, OffsetLine(0.0, 5.0))


@pytest.mark.parametrize("text, expected", [("90,5", (90.0, 5.0)), (" 0 , 0 ", (0.0, 0.0)), ("-90,2.5", (270.0, 2.5)),
                                            ("450,1", (90.0, 1.0))])
def test_parse_offset_line(text, expected):
    line = parse_offset_line(text)
    assert (line.bearing_deg, line.distance_m) == expected


@pytest.mark.parametrize("text", ["90", "90,5,1", "east,5", "90,-1", "nan,5", "90,inf", ""])
def test_parse_offset_line_rejects(text):
    with pytest.raises(ValueError):
        parse_offset_line(text)


# ---- plan: ids, ports, keys, seeds, logs -----------------------------------------------------


def test_plan_numbers_every_vehicle_from_the_base_instance():
    vs = plan_fleet(3, 2, 10, BASE, OffsetLine(90.0, 5.0), "127.0.0.1", 7447, "quad")
    assert [v.instance for v in vs] == [2, 3, 4]
    assert [v.system_id for v in vs] == [3, 4, 5]
    assert [v.seed for v in vs] == [10, 11, 12]
    assert [v.zenoh_endpoint for v in vs] == ["tcp/127.0.0.1:7449", "tcp/127.0.0.1:7450", "tcp/127.0.0.1:7451"]
    assert [v.key_base for v in vs] == ["quad/2", "quad/3", "quad/4"]
    assert [v.log_subdir for v in vs] == ["vehicle-2", "vehicle-3", "vehicle-4"]
    assert vs[1].mavlink == ("udpout:127.0.0.1:14580", "udpout:127.0.0.1:14543", "tcpin:127.0.0.1:5790")
    assert vs[0].home_overrides() == []
    over = dict(item.split("=") for item in vs[2].home_overrides())
    assert set(over) == {"home.lat_deg", "home.lon_deg", "home.alt_m"}
    assert float(over["home.lat_deg"]) == vs[2].home.lat_deg  # repr: exact round trip
    assert vs[2].offset_enu_m == pytest.approx((10.0, 0.0))


def test_plan_of_one_vehicle_logs_in_the_log_directory_itself():
    (v,) = plan_fleet(1, 4, 0, BASE, OffsetLine(90.0, 5.0), "127.0.0.1", 7447, "quad")
    assert v.log_subdir == "" and v.system_id == 5 and v.home == BASE


def test_plan_shifts_given_mavlink_endpoints_by_ten_per_vehicle():
    vs = plan_fleet(2, 0, 0, BASE, OffsetLine(90.0, 5.0), "127.0.0.1", 7447, "quad",
                    ["tcpin:127.0.0.1:40000", "udpout:10.0.0.5:15000"])
    assert vs[0].mavlink == ("tcpin:127.0.0.1:40000", "udpout:10.0.0.5:15000")
    assert vs[1].mavlink == ("tcpin:127.0.0.1:40010", "udpout:10.0.0.5:15010")


@pytest.mark.parametrize("kwargs", [dict(count=0), dict(base_instance=-1), dict(base_instance=999, count=3),
                                    dict(base_port=65535), dict(mavlink=["tcpin:127.0.0.1:65530"]),
                                    dict(mavlink=["bogus"]), dict(base_instance=5100, count=1)])
def test_plan_rejects_impossible_fleets(kwargs):
    args = dict(count=2, base_instance=0, base_seed=0, base_home=BASE, line=OffsetLine(90.0, 5.0),
                listen_host="127.0.0.1", base_port=7447, key_prefix="quad", mavlink=None)
    args.update(kwargs)
    with pytest.raises(ValueError):
        plan_fleet(**args)


def test_shift_endpoint():
    assert shift_endpoint("udpin:0.0.0.0:14550", 3) == "udpin:0.0.0.0:14580"
    with pytest.raises(ValueError):
        shift_endpoint("tcpin:127.0.0.1:65530", 1)


def test_table_names_every_vehicle():
    vs = plan_fleet(2, 0, 0, BASE, OffsetLine(90.0, 5.0), "127.0.0.1", 7447, "quad")
    lines = fleet_table(vs)
    assert len(lines) == 4  # header, two vehicles, the connection hint
    assert "quad/1/*" in lines[2] and "tcp/127.0.0.1:7448" in lines[2] and "tcpin:127.0.0.1:5770" in lines[2]
    assert "5.0,0.0" in lines[2]


# ---- sim-vehicle CLI ------------------------------------------------------------------------


def test_cli_count_defaults_to_one_and_keeps_the_single_vehicle_commands():
    a = build_parser().parse_args(["--instance", "2", "--seed", "3", "--log", "/tmp/x"])
    assert a.count is None and a.fleet is None  # one vehicle
    (v,) = plan_from_args(a)
    assert v.instance == 2 and v.seed == 3
    # the single-vehicle command lines (no vehicle given) are what they were: --instance and --seed
    # as given, logs in --log itself, no home override
    sitl, ap = build_commands(a)
    assert sitl[sitl.index("--instance") + 1] == "2" and sitl[sitl.index("--seed") + 1] == "3"
    assert sitl[sitl.index("--truth-log") + 1] == "/tmp/x/truth.csv"
    assert ap[ap.index("--log") + 1] == "/tmp/x"
    assert not any(s.startswith("home.") for s in sitl + ap)


def test_cli_fleet_commands_per_vehicle():
    a = build_parser().parse_args(["--count", "3", "--instance", "1", "--seed", "7", "--log", "/tmp/f",
                                   "--mavlink", "tcpin:127.0.0.1:41000", "--auto-offset-line", "0,10",
                                   "--set", "home.alt_m=500"])
    vs = plan_from_args(a)
    assert [v.instance for v in vs] == [1, 2, 3]
    assert vs[0].home.alt_amsl_m == 500.0 and vs[2].home.alt_amsl_m == 500.0
    sitl, ap = build_commands(a, vs[2])
    assert sitl[sitl.index("--instance") + 1] == "3" and ap[ap.index("--instance") + 1] == "3"
    assert sitl[sitl.index("--seed") + 1] == "9"
    assert sitl[sitl.index("--truth-log") + 1] == "/tmp/f/vehicle-3/truth.csv"
    assert ap[ap.index("--log") + 1] == "/tmp/f/vehicle-3"
    assert ap[ap.index("--mavlink") + 1] == "tcpin:127.0.0.1:41020"
    sets = [ap[i + 1] for i, s in enumerate(ap) if s == "--set"]
    assert sets[0] == "home.alt_m=500"  # the user's override first, the fleet's home after it (wins)
    lat = float(next(s for s in sets if s.startswith("home.lat_deg=")).split("=")[1])
    assert lat > vs[0].home.lat_deg  # bearing 0: north
    e, n, _ = _enu(vs[0].home, vs[2].home)
    assert (e, n) == pytest.approx((0.0, 20.0), abs=1e-6)
    # vehicle 0 of a fleet has no home override and the base seed
    sitl0, _ = build_commands(a, vs[0])
    assert sitl0[sitl0.index("--seed") + 1] == "7" and not any(s.startswith("home.lat_deg") for s in sitl0)


@pytest.mark.parametrize("argv", [["--count", "0"], ["--count", "two"], ["--auto-offset-line", "90"],
                                  ["--auto-offset-line", "90,-5"]])
def test_cli_rejects_bad_fleet_options(argv, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(argv)
    assert e.value.code == 2
    assert f"argument {argv[0]}:" in capsys.readouterr().err.splitlines()[-1]


def test_cli_impossible_fleet_exits_2_before_starting_anything(capsys):
    assert main(["--count", "5", "--instance", "998"]) == 2
    assert "maximum instance" in capsys.readouterr().err
    assert main(["--count", "2", "--set", "home.lat_deg=95"]) == 2
    assert "home.lat_deg" in capsys.readouterr().err


# ---- fleet ground station, helix phase, gcs-helix --instance --------------------------------


def test_phases_spread_evenly():
    assert phases_deg(1) == [0.0]
    assert phases_deg(4) == [0.0, 90.0, 180.0, 270.0]
    assert phases_deg(3, offset_deg=30.0) == pytest.approx([30.0, 150.0, 270.0])
    assert phases_deg(2, step_deg=45.0) == [0.0, 45.0]
    with pytest.raises(ValueError):
        phases_deg(0)


def test_fleet_connect_strings():
    assert connect_strings(2, 3) == ["tcp:127.0.0.1:5790", "tcp:127.0.0.1:5800"]
    assert connect_strings(2, 0, ["udpin:0.0.0.0:14550", "tcp:h:1"]) == ["udpin:0.0.0.0:14550", "tcp:h:1"]
    with pytest.raises(ValueError):
        connect_strings(3, 0, ["tcp:a:1"])
    with pytest.raises(ValueError):
        connect_strings(2, 0, ["tcp:a:1", "tcp:a:1"])
    with pytest.raises(ValueError):
        connect_strings(2, 6000)


def test_fleet_parser():
    a = fleet_parser().parse_args(["--count", "4", "--out", "/tmp/o", "--base-instance", "2", "--points", "11"])
    assert (a.count, a.base_instance, a.points, a.phase_step_deg, a.connect) == (4, 2, 11, None, None)
    with pytest.raises(SystemExit):
        fleet_parser().parse_args(["--out", "/tmp/o"])  # --count is required


def test_common_offsets_of_homes():
    homes = [Home(h.lat_deg, h.lon_deg, h.alt_amsl_m) for h in fleet_homes(BASE, 3, OffsetLine(90.0, 5.0))]
    offs = common_offsets_m(homes)
    assert offs[0] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert offs[2] == pytest.approx((10.0, 0.0, 0.0), abs=1e-6)


def test_helix_phase_rotates_the_helix_about_home():
    h0, h90 = Helix(20.0, 1.0), Helix(20.0, 1.0, 90.0)
    assert h90.start_enu_m == pytest.approx([0.0, 1.0, 1.0], abs=1e-12)
    t = np.linspace(0.0, 20.0, 41)
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert h90.position_enu_m(t) == pytest.approx(h0.position_enu_m(t) @ rot.T, abs=1e-12)
    assert np.linalg.norm(h90.velocity_enu_m_s(t), axis=1) == pytest.approx(np.full(41, math.hypot(0.5, 0.1)))
    # distances are to the rotated curve: its own points are on it, the unrotated start is not
    d, tn = distance_to_helix(h90.position_enu_m(t), h90)
    assert np.max(d) < 1e-6 and tn == pytest.approx(t, abs=1e-4)
    assert distance_to_helix(h0.start_enu_m, h90)[0] > 0.5
    with pytest.raises(ValueError):
        Helix(10.0, 1.0, math.nan)


def test_helix_mission_with_a_phase_starts_at_the_rotated_point():
    home = Home(BASE.lat_deg, BASE.lon_deg, BASE.alt_amsl_m)
    m = build_mission(Helix(10.0, 1.0, 180.0), home, frame="local-enu", points=11)
    first = m.items[m.first_helix_seq]
    assert (first.x, first.y, first.z) == pytest.approx((-1.0, 0.0, 1.0), abs=1e-9)
    assert m.metadata(False)["helix"]["phase_deg"] == 180.0


def test_gcs_helix_instance_gives_the_instance_port():
    assert instance_connect(0) == "tcp:127.0.0.1:5760"
    assert instance_connect(3) == "tcp:127.0.0.1:5790"
    a = helix_parser().parse_args(["--instance", "2", "--phase-deg", "120"])
    assert (a.instance, a.phase_deg, a.connect) == (2, 120.0, None)


def test_fleet_summary_reports_a_failed_vehicle_without_figures(tmp_path):
    """One vehicle failed (no home, no recording): the summary names its exit status and error,
    the others' figures still count, and the fleet figures skip it."""
    from gcs_tools.fleet import FleetMember, fleet_summary, make_fleet_figures

    ok = FleetMember(0, 0, "tcp:127.0.0.1:5760", Helix(10.0, 1.0, 0.0), tmp_path / "vehicle-0", exit_code=0)
    ok.result = {"home": Home(BASE.lat_deg, BASE.lon_deg, BASE.alt_amsl_m),
                 "summary": {"rms_distance_m": 0.01, "max_distance_m": 0.02, "helix_window_valid": True,
                             "flight_time_s": 20.0, "source": "SIM_STATE"},
                 "facts": {"flight_wall_s": 12.0}}
    bad = FleetMember(1, 1, "tcp:127.0.0.1:5770", Helix(10.0, 1.0, 180.0), tmp_path / "vehicle-1", exit_code=3,
                      error="arming refused: estimator not converged")
    s = fleet_summary([ok, bad])
    assert s["count"] == 2 and s["completed"] == 1
    assert s["worst_rms_distance_m"] == 0.01 and s["worst_max_distance_m"] == 0.02
    v0, v1 = s["vehicles"]
    assert v0["exit_code"] == 0 and v0["phase_deg"] == 0.0 and v0["rms_distance_m"] == 0.01
    assert v1["exit_code"] == 3 and "arming refused" in v1["error"] and v1["rms_distance_m"] is None
    assert v1["phase_deg"] == 180.0 and v1["offset_enu_m"] is None  # no home: no common-frame offset
    assert make_fleet_figures([ok, bad], s, tmp_path) == {}  # nothing recorded: no figure, no crash


# ---- fleet files ----------------------------------------------------------------------------

REPO = Path(__file__).resolve().parents[2]


def test_the_shipped_fleet_file_loads():
    a = build_parser().parse_args(["--fleet", str(REPO / "config/fleets/square.toml"), "--log", "/tmp/sq"])
    vs = plan_from_args(a)
    assert [v.offset_enu_m for v in vs] == [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
    for v in vs:
        assert _enu(vs[0].home, v.home)[:2] == pytest.approx(v.offset_enu_m, abs=1e-6)
    assert vs[0].home_overrides() == [] and vs[0].overrides == ()
    sitl, ap = build_commands(a, vs[2])
    sets = [ap[i + 1] for i, x in enumerate(ap) if x == "--set"]
    assert sets[-1] == "scenario.wind.mean_m_s=[2.0, 0.0, 0.0]" and sets[0].startswith("home.lat_deg=")
    assert [sitl[i + 1] for i, x in enumerate(sitl) if x == "--set"] == sets  # both processes, same values


def test_fleet_file_parsing():
    vs = parse_fleet_file({"vehicle": [{}, {"east_m": 3, "north_m": -2.5, "set": ["a.b=1"]}]}, "f.toml")
    assert vs == [FleetFileVehicle(), FleetFileVehicle(3.0, -2.5, ("a.b=1",))]


@pytest.mark.parametrize("data, key", [
    ({}, "[[vehicle]]"), ({"vehicle": []}, "[[vehicle]]"), ({"vehicles": [{}]}, "'vehicles'"),
    ({"vehicle": [{"east": 1}]}, "vehicle[0]: unknown key 'east'"),
    ({"vehicle": [{}, {"north_m": "10"}]}, "vehicle[1].north_m"),
    ({"vehicle": [{"east_m": float("nan")}]}, "vehicle[0].east_m"),
    ({"vehicle": [{"east_m": True}]}, "vehicle[0].east_m"),
    ({"vehicle": [{"set": "a.b=1"}]}, "vehicle[0].set"), ({"vehicle": [{"set": ["nonsense"]}]}, "vehicle[0].set"),
])
def test_fleet_file_errors_name_the_file_and_key(data, key):
    with pytest.raises(ConfigError) as e:
        parse_fleet_file(data, "config/fleets/x.toml")
    assert str(e.value).startswith("config/fleets/x.toml") and key in str(e.value)


def test_fleet_file_cli_errors(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[vehicle]]\n[[vehicle]]\nset = ["scenario.wind.mean_m_s=5"]\n')
    assert main(["--fleet", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: vehicle[1].set" in err and "scenario.wind.mean_m_s" in err
    bad.write_text("[[vehicle]\n")
    assert main(["--fleet", str(bad)]) == 2
    assert "invalid TOML" in capsys.readouterr().err
    assert main(["--fleet", str(REPO / "config/fleets/square.toml"), "--count", "3"]) == 2
    assert "lists 4 vehicles but --count is 3" in capsys.readouterr().err


def test_one_vehicle_fleet_file_still_moves_its_home(tmp_path):
    f = tmp_path / "one.toml"
    f.write_text("[[vehicle]]\neast_m = 4.0\n")
    a = build_parser().parse_args(["--fleet", str(f)])
    (v,) = plan_from_args(a)
    assert v.offset_enu_m == (4.0, 0.0) and len(v.home_overrides()) == 3 and v.log_subdir == ""


def test_homes_at_offsets():
    hs = homes_at_offsets(BASE, [(0.0, 0.0), (-3.0, 4.0)])
    assert hs[0] == BASE
    assert _enu(BASE, hs[1]) == pytest.approx([-3.0, 4.0, 0.0], abs=1e-6)
