"""Configuration loader: every bad input gives an error naming the file, the key and the range."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest

from autopilot.configuration import DEFAULT_CONFIG_DIR, ConfigError, available_scenarios, load_config

REQUIRED_SCENARIOS = {
    "paper-nominal",
    "paper-uncertain",
    "paper-wind",
    "paper-disturbed",
    "ground-start",
    "ground-disturbed",
}


@pytest.fixture()
def config_copy(tmp_path: Path) -> Path:
    dst = tmp_path / "config"
    shutil.copytree(DEFAULT_CONFIG_DIR, dst)
    return dst


def test_every_scenario_loads_and_table1_is_nominal() -> None:
    assert REQUIRED_SCENARIOS <= set(available_scenarios())
    for name in available_scenarios():
        cfg = load_config(name)
        assert cfg.scenario.name == name
        v = cfg.vehicle
        assert (v.mass_kg, v.arm_length_m, v.thrust_coeff_n_s2, v.drag_coeff_nm_s2) == (0.65, 0.23, 3.1e-5, 7.5e-7)
        assert (v.ixx_kg_m2, v.iyy_kg_m2, v.izz_kg_m2, v.rotor_inertia_kg_m2) == (7.5e-3, 7.5e-3, 1.3e-2, 6.0e-5)
    assert load_config("paper-nominal").vehicle.omega_max_rad_s == pytest.approx(1004.0, abs=0.1)


def test_scenarios_match_the_issue() -> None:
    nominal = load_config("paper-nominal").scenario
    assert nominal.plant.ground_enabled is False
    assert nominal.initial.position_m == (0.0, 0.0, 0.0)
    assert nominal.initial.euler_rad == (0.0, 0.0, 0.5)
    assert nominal.uncertainty.mode == "none"
    unc = load_config("paper-uncertain").scenario.uncertainty
    assert unc.mode == "scale"
    s = unc.scale
    assert (s.mass, s.thrust_coeff, s.drag_coeff, s.ixx, s.iyy, s.izz, s.rotor_inertia) == (1.4, 0.6, 0.6, 1.4, 1.4, 1.4, 1.4)
    wind = load_config("paper-wind").scenario.wind
    assert wind.mean_m_s == (2.0, 0.0, 0.0)
    assert wind.gusts[0].start_s == 20.0 and wind.gusts[0].duration_s == 2.0 and wind.gusts[0].peak_m_s == 3.0
    assert wind.drag.linear_n_s_m == (0.25, 0.25, 0.25)
    dist = load_config("paper-disturbed").scenario
    assert dist.wind == wind and dist.uncertainty == unc
    gd = load_config("ground-disturbed").scenario
    assert gd.plant.ground_enabled and gd.wind == wind and gd.uncertainty == unc
    assert load_config("ground-start").scenario.plant.ground_enabled


def test_override_changes_value_and_keeps_type() -> None:
    cfg = load_config("paper-nominal", ["controller.disturbance_compensation=false", "scenario.wind.mean_m_s=[1, 2, 3]"])
    assert cfg.controller.disturbance_compensation is False
    assert cfg.scenario.wind.mean_m_s == (1.0, 2.0, 3.0)
    assert isinstance(cfg.scenario.wind.mean_m_s[0], float)


def test_config_is_frozen() -> None:
    cfg = load_config("paper-nominal")
    with pytest.raises(AttributeError):
        cfg.vehicle.mass_kg = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("override", "fragments"),
    [
        ("vehicle.nonsense=1", ["--set vehicle.nonsense=1", "unknown key 'vehicle.nonsense'", "mass_kg"]),
        ("vehicle.mass_kg=-1", ["key 'vehicle.mass_kg'", "out of range", "[0.01, 100] kg"]),
        ("vehicle.mass_kg=\"heavy\"", ["key 'vehicle.mass_kg'", "must be a float", "[0.01, 100] kg"]),
        ("controller.disturbance_compensation=1", ["key 'controller.disturbance_compensation'", "true or false"]),
        ("scenario.plant.model=lumped", ["key 'scenario.plant.model'", "'rigid-body'", "'paper'"]),
        ("scenario.wind.mean_m_s=[1, 2]", ["key 'scenario.wind.mean_m_s'", "3 elements"]),
        ("scenario.wind.mean_m_s=[1, 2, 1000]", ["key 'scenario.wind.mean_m_s[2]'", "out of range", "[-100, 100] m/s"]),
        ("sensors.imu.rate_hz=300", ["key 'sensors.imu.rate_hz'", "must divide"]),
        ("link.base_port=80", ["key 'link.base_port'", "[1024, 65000]"]),
        ("nosection.key=1", ["unknown key 'nosection'"]),
        ("vehicle.mass_kg=nan", ["key 'vehicle.mass_kg'", "finite"]),
    ],
)
def test_bad_override_is_named(override: str, fragments: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        load_config("paper-nominal", [override])
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message


def test_bad_file_value_names_the_file_and_key(config_copy: Path) -> None:
    path = config_copy / "vehicle.toml"
    path.write_text(path.read_text().replace("mass_kg = 0.65", "mass_kg = 1000.0"))
    with pytest.raises(ConfigError) as info:
        load_config("paper-nominal", config_dir=config_copy)
    assert str(path) in str(info.value)
    assert "vehicle.mass_kg" in str(info.value) and "[0.01, 100] kg" in str(info.value)


def test_unknown_key_in_scenario_file_names_the_scenario_file(config_copy: Path) -> None:
    path = config_copy / "scenarios" / "paper-wind.toml"
    path.write_text(path.read_text() + "\n[scenario.wind.extra]\nfoo = 1\n")
    with pytest.raises(ConfigError) as info:
        load_config("paper-wind", config_dir=config_copy)
    assert str(path) in str(info.value) and "unknown key 'scenario.wind.extra'" in str(info.value)


def test_bad_gust_entry_is_named(config_copy: Path) -> None:
    path = config_copy / "scenarios" / "paper-wind.toml"
    path.write_text(path.read_text().replace("duration_s = 2.0", "duration_s = -2.0"))
    with pytest.raises(ConfigError) as info:
        load_config("paper-wind", config_dir=config_copy)
    assert "scenario.wind.gusts[0].duration_s" in str(info.value) and str(path) in str(info.value)


def test_invalid_toml_names_the_file(config_copy: Path) -> None:
    path = config_copy / "sensors.toml"
    path.write_text("[sensors.imu\nrate_hz = 1")
    with pytest.raises(ConfigError) as info:
        load_config("paper-nominal", config_dir=config_copy)
    assert str(path) in str(info.value) and "invalid TOML" in str(info.value)


def test_unknown_scenario_lists_the_available_ones() -> None:
    with pytest.raises(ConfigError) as info:
        load_config("no-such-scenario")
    assert "unknown scenario 'no-such-scenario'" in str(info.value) and "paper-nominal" in str(info.value)


def test_missing_config_dir(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="configuration directory not found"):
        load_config("paper-nominal", config_dir=tmp_path / "nope")


def test_omega_hover_matches_weight() -> None:
    v = load_config("paper-nominal").vehicle
    assert 4 * v.thrust_coeff_n_s2 * v.omega_hover_rad_s**2 == pytest.approx(v.mass_kg * v.gravity_m_s2)
    assert math.isclose(v.omega_max_rad_s, math.sqrt(125 / (4 * 3.1e-5)))
