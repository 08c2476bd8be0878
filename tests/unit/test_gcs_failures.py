"""The ``gcs-failures`` script parser: names mapped to the pymavlink dialect's FAILURE_UNIT /
FAILURE_TYPE values, bad files refused with the file and key named (exit code 2)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools import failures
from gcs_tools.failures import ScriptError, parse_script

ROOT = Path(__file__).resolve().parents[2]


def _write(tmp_path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("name, value", [
    ("gps", mavlink.FAILURE_UNIT_SENSOR_GPS), ("GPS", mavlink.FAILURE_UNIT_SENSOR_GPS),
    ("gyro", mavlink.FAILURE_UNIT_SENSOR_GYRO), ("accel", mavlink.FAILURE_UNIT_SENSOR_ACCEL),
    ("mag", mavlink.FAILURE_UNIT_SENSOR_MAG), ("baro", mavlink.FAILURE_UNIT_SENSOR_BARO),
    ("motor", mavlink.FAILURE_UNIT_SYSTEM_MOTOR), ("mavlink_signal", mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL),
    ("FAILURE_UNIT_SENSOR_GPS", mavlink.FAILURE_UNIT_SENSOR_GPS),
])
def test_unit_names_map_to_the_dialect(tmp_path, name, value) -> None:
    s = parse_script(_write(tmp_path, f'[[step]]\nt_s = 1\ninject = {{unit = "{name}", type = "off"}}\n'))
    assert s.steps[0].unit == value and s.steps[0].type == mavlink.FAILURE_TYPE_OFF


@pytest.mark.parametrize("name, value", [
    ("ok", mavlink.FAILURE_TYPE_OK), ("off", mavlink.FAILURE_TYPE_OFF), ("stuck", mavlink.FAILURE_TYPE_STUCK),
    ("garbage", mavlink.FAILURE_TYPE_GARBAGE), ("wrong", mavlink.FAILURE_TYPE_WRONG),
    ("slow", mavlink.FAILURE_TYPE_SLOW), ("delayed", mavlink.FAILURE_TYPE_DELAYED),
    ("intermittent", mavlink.FAILURE_TYPE_INTERMITTENT), ("FAILURE_TYPE_GARBAGE", mavlink.FAILURE_TYPE_GARBAGE),
])
def test_type_names_map_to_the_dialect(tmp_path, name, value) -> None:
    s = parse_script(_write(tmp_path, f'[[step]]\nt_s = 1\ninject = {{unit = "gyro", type = "{name}"}}\n'))
    assert s.steps[0].type == value


def test_every_dialect_unit_and_type_has_a_short_name() -> None:
    for v, e in mavlink.enums["FAILURE_UNIT"].items():
        if not e.name.endswith("ENUM_END"):
            assert failures.UNITS[e.name.lower()] == v
    assert failures.TYPES["off"] == mavlink.FAILURE_TYPE_OFF and len(set(failures.TYPES.values())) == 8


def test_a_full_script(tmp_path) -> None:
    s = parse_script(_write(tmp_path, """
[script]
enable = true
takeoff_alt_m = 2
mode = "guided"
hover_s = 1.5
duration_s = 20

[[step]]
t_s = 5
param = {name = "SIM_WIND_SPD", value = 8.0}

[[step]]
t_s = 3
inject = {unit = "motor", type = "off", instance = 1}
"""))
    assert (s.enable, s.takeoff_alt_m, s.mode, s.hover_s, s.duration_s) == (True, 2.0, "GUIDED", 1.5, 20.0)
    assert [st.t_s for st in s.steps] == [3.0, 5.0]  # sorted by time
    assert s.steps[0].kind == "inject" and s.steps[0].instance == 1
    assert s.steps[1].kind == "param" and (s.steps[1].name, s.steps[1].value) == ("SIM_WIND_SPD", 8.0)
    assert s.end_s == 20.0


def test_defaults(tmp_path) -> None:
    s = parse_script(_write(tmp_path, '[[step]]\nt_s = 4\nparam = {name = "SIM_GUST_SPD", value = 5}\n'))
    assert s.enable is None and s.takeoff_alt_m is None and s.hover_s == 0.0 and s.end_s == 14.0


@pytest.mark.parametrize("example", sorted((ROOT / "config" / "failures").glob("*.toml")), ids=lambda p: p.name)
def test_the_examples_parse(example) -> None:
    assert parse_script(example).steps


@pytest.mark.parametrize("text, key", [
    ('[[step]]\nt_s = 1\ninject = {unit = "gpz", type = "off"}\n', "step[0].inject.unit"),
    ('[[step]]\nt_s = 1\ninject = {unit = "gps", type = "broken"}\n', "step[0].inject.type"),
    ('[[step]]\nt_s = 1\ninject = {type = "off"}\n', "step[0].inject.unit"),
    ('[[step]]\nt_s = 1\ninject = {unit = "gps"}\n', "step[0].inject.type"),
    ('[[step]]\ninject = {unit = "gps", type = "off"}\n', "step[0].t_s"),
    ('[[step]]\nt_s = 1\n', "step[0]"),
    ('[[step]]\nt_s = 1\nparam = {name = "SIM_WIND_SPD"}\n', "step[0].param.value"),
    ('[[step]]\nt_s = 1\nparam = {value = 3}\n', "step[0].param.name"),
    ('[[step]]\nt_s = 1\nparam = {name = "SIM_WIND_SPD", value = "x"}\n', "step[0].param.value"),
    ('[[step]]\nt_s = -1\nparam = {name = "SIM_WIND_SPD", value = 1}\n', "step[0].t_s"),
    ('[[step]]\nt_s = 1\ninject = {unit = "gps", type = "off", instance = -1}\n', "step[0].inject.instance"),
    ('[script]\nenable = 1\n', "script.enable"),
    ('[script]\ntakeoff = 2\n', "script.takeoff"),
    ('[scrpit]\n', "scrpit"),
])
def test_bad_scripts_name_the_file_and_key(tmp_path, capsys, text, key) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(ScriptError) as e:
        parse_script(p)
    assert str(p) in str(e.value) and key in str(e.value), str(e.value)
    assert failures.main([str(p), "--connect", "tcp:127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and key in err


def test_not_toml_and_missing_file(tmp_path, capsys) -> None:
    p = _write(tmp_path, "this is = = not toml\n[")
    assert failures.main([str(p)]) == 2
    assert f"{p}: not a TOML file" in capsys.readouterr().err
    missing = tmp_path / "nope.toml"
    assert failures.main([str(missing)]) == 2
    assert f"{missing}: cannot read" in capsys.readouterr().err
