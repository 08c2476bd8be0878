"""Parameter registry: ids, ranges, REAL32 values, frozen Config updates, in-flight safety."""

from __future__ import annotations

import dataclasses
import math

import pytest

from autopilot.configuration import load_config
from autopilot.configuration.loader import iter_leaves
from autopilot.parameters import (
    PARAM_ID_MAX_LEN,
    PARAM_ID_OVERRIDES,
    SECTION_PREFIX,
    ParameterError,
    ParameterRegistry,
    build_specs,
    generated_id,
    to_real32,
)


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture()
def reg(config):
    return ParameterRegistry(config)


def test_every_numeric_setting_of_the_parameter_sections_is_a_parameter(config, reg) -> None:
    keys = {s.key for s in reg.specs}
    for section in SECTION_PREFIX:
        obj = getattr(config, section, None) or reg.section(section)
        for key, value, f in iter_leaves(obj, section):
            if isinstance(value, str) and not f.metadata.get("choices"):
                continue
            if isinstance(value, tuple):
                assert all(f"{key}[{i}]" in keys for i in range(len(value))), key
            else:
                assert key in keys, key
    assert any(k.startswith("failsafe.") for k in keys)
    assert any(k.startswith("controller.") for k in keys)


def test_ids_unique_short_and_ascii(reg) -> None:
    ids = [s.param_id for s in reg.specs]
    assert len(ids) == len(set(ids))
    for pid in ids:
        assert 1 <= len(pid) <= PARAM_ID_MAX_LEN and pid.isascii() and pid == pid.upper(), pid


def test_override_table_names_existing_keys(reg) -> None:
    keys = {s.key.split("[")[0] for s in reg.specs}
    stale = [k for k in PARAM_ID_OVERRIDES if k not in keys]
    assert not stale, f"overrides for keys that do not exist: {stale}"


def test_generated_id_rule() -> None:
    assert generated_id("vehicle.mass_kg") == "VEH_MASS"
    assert generated_id("estimator.accel_bias_walk_m_s2_sqrt_s") == "EKF_ACC_BIA_WAL"
    assert generated_id("controller.outer.position_weight[2]").startswith("MPC_OUT_POS_W")
    assert generated_id("controller.outer.position_weight[2]").endswith("2")
    assert len(generated_id("navigation.an_extremely_long_descriptive_name_of_things_m")) <= 16


def test_collision_detected_in_extra_section() -> None:
    @dataclasses.dataclass(frozen=True)
    class Bare:
        pass

    @dataclasses.dataclass(frozen=True)
    class Twin:
        speed_m_s: float = 1.0
        speed_m: float = 2.0

    with pytest.raises(ValueError, match="collision"):
        build_specs(Bare(), extras={"failsafe": Twin()})


def test_set_returns_a_new_frozen_config_and_leaves_the_old(reg, config) -> None:
    pid = "FS_FENCE_ALT"
    before = reg.get(pid)
    new_cfg = reg.set(pid, 42.5)
    assert reg.get(pid) == 42.5
    assert reg.section("failsafe").fence_alt_max_m == 42.5
    assert new_cfg is reg.config
    # the original Config object is untouched
    fs_old = getattr(config, "failsafe", None)
    if fs_old is not None:
        assert fs_old.fence_alt_max_m == before
    assert reg.version == 1


def test_tuple_element_and_bool_and_choice(reg) -> None:
    tuple_spec = next(s for s in reg.specs if s.element is not None and s.kind == "float")
    reg.set(tuple_spec.param_id, tuple_spec.default * 2 if tuple_spec.default else 0.5)
    leaf = reg.config
    for part in tuple_spec.path:
        leaf = getattr(leaf, part)
    assert isinstance(leaf, tuple)
    bool_spec = next(s for s in reg.specs if s.kind == "bool")
    reg.set(bool_spec.param_id, 0.0)
    assert reg.get(bool_spec.param_id) == 0.0
    with pytest.raises(ParameterError) as e:
        reg.set(bool_spec.param_id, 0.5)
    assert e.value.reason == "type"
    kind = reg.spec("EKF_KIND")
    assert kind.kind == "choice" and kind.choices[0] == "ekf"
    reg.set("EKF_KIND", 1)
    assert reg.config.estimator.kind == "truth"


def test_range_type_unknown_and_in_flight_refusals(reg) -> None:
    spec = reg.spec("FS_FENCE_ALT")
    with pytest.raises(ParameterError) as e:
        reg.set("FS_FENCE_ALT", spec.hi * 10)
    assert e.value.reason == "range"
    with pytest.raises(ParameterError) as e:
        reg.set("FS_FENCE_ALT", math.nan)
    assert e.value.reason == "type"
    with pytest.raises(ParameterError) as e:
        reg.set("NO_SUCH_PARAM", 1.0)
    assert e.value.reason == "unknown"
    with pytest.raises(ParameterError) as e:
        reg.set("FS_GCS_ACT", 1.5)
    assert e.value.reason == "type"
    # unsafe in flight: a rate / horizon / the vehicle model / home
    for pid in ("MPC_OUT_RATE", "VEH_MASS", "HOME_LAT"):
        assert not reg.spec(pid).safe_in_flight
        with pytest.raises(ParameterError) as e:
            reg.set(pid, reg.get(pid), flying=True)
        assert e.value.reason == "in_flight"
    # safe in flight: failsafe settings, weights
    reg.set("FS_FENCE_RAD", 123.0, flying=True)
    assert reg.spec("FS_FENCE_RAD").safe_in_flight


def test_cross_field_validation_is_refused_and_config_unchanged(reg) -> None:
    before = reg.config
    with pytest.raises(ParameterError) as e:
        reg.set("MPC_INN_RATE", 500.0)  # must equal the IMU rate
    assert e.value.reason == "invalid"
    assert reg.config is before


def test_real32_round_trip_keeps_the_float64_value(reg) -> None:
    pid = "VEH_MASS"
    exact = reg.get(pid)
    reg.set(pid, to_real32(exact))  # what a GCS echoes back after reading the REAL32
    assert reg.get(pid) == exact


def test_index_order_is_stable(reg) -> None:
    for i, spec in enumerate(reg.specs):
        assert reg.by_index(i) is spec and reg.index_of(spec.param_id) == i
    with pytest.raises(ParameterError):
        reg.by_index(len(reg))
