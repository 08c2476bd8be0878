"""The SIM settings table (``autopilot/plant_link/sim_settings.py``) against ``docs/failures.md``.

The page's SIM_ table is parsed as text: every parameter it lists is in the table with the
page's unit and range (one documented exception: ``SIM_INERTIA_SCALE`` is 17 characters, longer
than a MAVLink param_id, and is named ``SIM_INERTIA_SCL``), the starting values of every shipped
scenario are valid settings, and :func:`validate` refuses what the plant must not apply.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from autopilot import plant_link as pl
from autopilot.configuration import available_scenarios, load_config
from autopilot.plant_link import sim_settings as S

DOC = Path(__file__).resolve().parents[2] / "docs" / "failures.md"
RENAMED = {"SIM_INERTIA_SCALE": "SIM_INERTIA_SCL"}  # > 16 characters on the page


def _doc_rows() -> dict[str, tuple[str, float, float, bool]]:
    """name -> (unit, lo, hi, integer) of the page's SIM_ table (``X/Y/Z`` rows expanded)."""
    out = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\|\s*`(SIM_[A-Z_/]+)`\s*\|\s*([^|]+?)\s*\|\s*([^|]+?)\s*\|", line)
        if not m:
            continue
        name, unit, rng = m.groups()
        if rng == "0/1":
            lo, hi, integer = 0.0, 1.0, True
        else:
            a, b = rng.split("..")
            lo, hi, integer = float(a), float(b), False
        if name.endswith("_X/Y/Z"):
            names = [name[:-len("X/Y/Z")] + axis for axis in "XYZ"]
        else:
            names = [name]
        for n in names:
            out[RENAMED.get(n, n)] = (unit, lo, hi, integer)
    return out


def test_every_parameter_of_the_page_is_in_the_table_with_its_unit_and_range():
    doc = _doc_rows()
    assert len(doc) == 22
    assert set(doc) == set(S.SIM_NAMES)
    assert list(S.SIM_NAMES) == list(doc), "the table follows the page's order"
    for name, (unit, lo, hi, integer) in doc.items():
        s = S.SIM_BY_NAME[name]
        assert (s.unit, s.lo, s.hi) == (unit, lo, hi), name
        if integer:  # "0/1" on the page: a flag
            assert s.integer, name
    # The page's masks and enums are integers too.
    assert all(S.SIM_BY_NAME[n].integer for n in ("SIM_ENGINE_FAIL", "SIM_IMU_FAIL"))
    assert not any(S.SIM_BY_NAME[n].integer for n in ("SIM_WIND_SPD", "SIM_ENGINE_MUL", "SIM_GYR_BIAS_X"))


def test_the_one_renamed_parameter_is_too_long_on_the_page():
    assert all(len(name) > S.SIM_NAME_MAX for name in RENAMED)
    assert all(len(new) <= S.SIM_NAME_MAX for new in RENAMED.values())


def test_names_fit_a_mavlink_param_id_and_the_sim_message():
    assert S.SIM_NAME_MAX == pl.SIM_NAME_BYTES == 16
    for s in S.SIM_SETTINGS:
        assert s.name.isascii() and len(s.name) <= 16 and s.name.startswith("SIM_"), s.name
        assert s.lo <= s.default <= s.hi and s.doc
    assert len(set(S.SIM_NAMES)) == len(S.SIM_NAMES)
    with pytest.raises(ValueError, match="1..16 ASCII"):
        S.SimSetting("SIM_THIS_IS_TOO_LONG", "-", 0, 1, False, "x", 0)


@pytest.mark.parametrize("scenario", available_scenarios())
def test_scenario_values_of_every_shipped_scenario_are_valid_settings(scenario):
    cfg = load_config(scenario)
    values = S.scenario_values(cfg)
    assert list(values) == list(S.SIM_NAMES)
    for name, v in values.items():
        assert S.validate(name, v) is None, (name, v)
    mean = cfg.scenario.wind.mean_m_s
    assert values["SIM_WIND_SPD"] == pytest.approx(math.hypot(mean[0], mean[1]))
    assert values["SIM_WIND_TURB"] == max(cfg.scenario.wind.turbulence.sigma_m_s)
    assert values["SIM_DRAG_LIN"] == pytest.approx(sum(cfg.scenario.wind.drag.linear_n_s_m) / 3)
    # The failures start cleared, the gust settings at their defaults.
    fixed = {"SIM_GUST_SPD": 0.0, "SIM_GUST_DIR": 0.0, "SIM_GUST_LEN": 2.0, "SIM_ENGINE_MUL": 1.0,
             "SIM_ENGINE_FAIL": 0.0, "SIM_MASS_SCALE": 1.0, "SIM_INERTIA_SCL": 1.0, "SIM_GPS_DISABLE": 0.0,
             "SIM_MAG_DISABLE": 0.0, "SIM_BARO_DISABLE": 0.0, "SIM_IMU_FAIL": 0.0, "SIM_IMU_NOISE": 1.0,
             **{f"SIM_{s}_BIAS_{a}": 0.0 for s in ("GYR", "ACC") for a in "XYZ"}}
    assert {k: values[k] for k in fixed} == fixed


def test_paper_wind_blows_from_the_west_and_ground_start_is_calm():
    wind = S.scenario_values(load_config("paper-wind"))
    # mean (2, 0, 0) ENU: the air moves east, so it comes from the west (270 deg).
    assert (wind["SIM_WIND_SPD"], wind["SIM_WIND_DIR"], wind["SIM_WIND_TURB"], wind["SIM_DRAG_LIN"]) == \
        (2.0, 270.0, 0.5, 0.25)
    calm = S.scenario_values(load_config("ground-start"))
    assert (calm["SIM_WIND_SPD"], calm["SIM_WIND_DIR"], calm["SIM_WIND_TURB"], calm["SIM_DRAG_LIN"]) == \
        (0.0, 0.0, 0.0, 0.0)


def test_scenario_values_beyond_a_range_are_clipped_into_it():
    cfg = load_config("paper-nominal", ["scenario.wind.turbulence.sigma_m_s=[20,1,1]",
                                        "scenario.wind.drag.linear_n_s_m=[30,30,30]",
                                        "scenario.wind.mean_m_s=[0,-40,0]"])
    v = S.scenario_values(cfg)
    assert (v["SIM_WIND_TURB"], v["SIM_DRAG_LIN"], v["SIM_WIND_SPD"]) == (10.0, 10.0, 30.0)
    assert v["SIM_WIND_DIR"] == 0.0  # air moving south comes from the north


@pytest.mark.parametrize("from_deg,east,north", [(0, 0, -1), (90, -1, 0), (180, 0, 1), (270, 1, 0), (360, 0, -1)])
def test_from_direction_clockwise_from_north_to_enu(from_deg, east, north):
    e, n = S.wind_vector_enu(3.0, from_deg)
    assert (e, n) == pytest.approx((3.0 * east, 3.0 * north), abs=1e-12)


def test_direction_from_inverts_wind_vector_enu():
    for d in range(0, 360, 15):
        e, n = S.wind_vector_enu(2.5, float(d))
        assert S.direction_from_deg(e, n) == pytest.approx(float(d), abs=1e-9)
        assert 0.0 <= S.direction_from_deg(e, n) < 360.0
    assert S.direction_from_deg(0.0, 0.0) == 0.0


def test_validate_accepts_the_range_edges_and_refuses_the_rest():
    assert S.validate("SIM_WIND_SPD", 0) is None and S.validate("SIM_WIND_SPD", 30.0) is None
    assert S.validate("SIM_GYR_BIAS_X", -1.0) is None and S.validate("SIM_IMU_FAIL", 3) is None
    assert "unknown SIM setting 'SIM_NOPE'" == S.validate("SIM_NOPE", 1.0)
    assert "outside [0, 30] m/s" in S.validate("SIM_WIND_SPD", 30.5)
    assert "outside [0.1, 60] s" in S.validate("SIM_GUST_LEN", 0.05)
    assert "outside [-5, 5]" in S.validate("SIM_ACC_BIAS_Z", -5.01)
    assert "not a whole number" in S.validate("SIM_IMU_FAIL", 1.5)
    assert "not a whole number" in S.validate("SIM_GPS_DISABLE", 0.5)
    assert "outside" in S.validate("SIM_ENGINE_FAIL", 16)
    for bad in (math.nan, math.inf, -math.inf):
        assert "not finite" in S.validate("SIM_MASS_SCALE", bad)
    assert "not a number" in S.validate("SIM_MASS_SCALE", "heavy")
    assert "not a number" in S.validate("SIM_MASS_SCALE", None)


def test_the_package_exports_the_table():
    assert pl.SIM_SETTINGS is S.SIM_SETTINGS and pl.scenario_values is S.scenario_values
    assert pl.validate is S.validate
