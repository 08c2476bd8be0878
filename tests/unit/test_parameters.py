"""Parameter registry: ids, ranges, REAL32 values, frozen Config updates, in-flight safety."""

from __future__ import annotations

import dataclasses
import math

import pytest

from autopilot.configuration import load_config
from autopilot.config_loader import iter_leaves
from autopilot.param_ids import PARAM_ID_MAX_LEN, PARAM_ID_OVERRIDES, SECTION_PREFIX, full_word_id, generated_id, param_id_for
from autopilot.param_registry import ParameterError, ParameterRegistry, build_specs, to_real32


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


def test_every_id_is_the_full_word_form_or_named_by_hand(reg) -> None:
    """The generator's cut forms (EKF_AL_MA_AC_DE) are never a public name: a key whose words do
    not fit must be in PARAM_ID_OVERRIDES."""
    cut = [(s.key, s.param_id) for s in reg.specs
           if s.key.split("[")[0] not in PARAM_ID_OVERRIDES and full_word_id(s.key) != s.param_id]
    assert not cut, f"name these keys in PARAM_ID_OVERRIDES: {cut}"


#: Short tokens (<= 2 letters) an id may use: prefixes and the usual abbreviations.
SHORT_TOKENS = {"FS", "IN", "W", "DU", "P0", "B", "EN", "HC", "HP", "HZ", "N", "SC", "XY", "L1", "L2", "BW", "J",
                "U1", "U2", "U3", "U4",
                "X", "Y", "Z"}  # body-axis suffixes, as ArduPilot's INS_GYROFFS_X and SIM_GYR1_BIAS_X


def test_ids_read_like_px4_or_ardupilot(reg) -> None:
    ids = {s.param_id for s in reg.specs}
    for pid in ("EKF_ALGN_ACC_DEV", "MPC_IN_OMEGA_MIN", "MPC_OUT_TILT_MAX", "NAV_ACC_RAD", "EKF_HDG_GATE",
                "MPC_OUT_POS_W_0", "EKF_GYRO_B_WALK", "EKF_P0_POS"):
        assert pid in ids, pid
    odd = {(pid, t) for pid in ids for t in pid.split("_")[1:] if len(t) <= 2 and not t.isdigit()
           and t not in SHORT_TOKENS}
    assert not odd, f"unexplained short tokens: {sorted(odd)}"
    # the explicit names are unique and fit, tuple elements included
    assert len(set(PARAM_ID_OVERRIDES.values())) == len(PARAM_ID_OVERRIDES)
    assert all(len(param_id_for(f"{k}[9]")) <= PARAM_ID_MAX_LEN for k in PARAM_ID_OVERRIDES)


def test_old_ids_are_gone_from_tests_scripts_and_docs() -> None:
    """No test, script or document quotes a parameter id the registry does not have."""
    import pathlib
    import re

    from pymavlink.dialects.v20 import common as mavlink

    root = pathlib.Path(__file__).resolve().parents[2]
    known = {s.param_id for s in ParameterRegistry(load_config()).specs}
    # quoted ('X', "X", b"X", `X`): MAVLink message and command names excepted
    pattern = re.compile(r"""["'`]((?:MPC|EKF|NAV|FS|VEH|HOME)_[A-Z0-9_]+)["'`]""")
    # examples of the cut rule, and a fake vehicle's own parameter (test_gcs_api)
    allowed = {"EKF_AL_MA_AC_DE", "EKF_ACC_BIA_WAL", "MPC_INN_MI_RO_SP", "MPC_Q_POS"}
    stale = []
    for sub in ("tests", "gcs_tools", "docs", "README.md"):
        paths = [root / sub] if sub.endswith(".md") else sorted((root / sub).rglob("*"))
        for path in paths:
            if path.suffix not in (".py", ".md", ".toml", ".txt", ".params", ".parm") or not path.is_file():
                continue
            for m in pattern.finditer(path.read_text(errors="replace")):
                pid = m.group(1)
                if (pid in known or pid in allowed or any(k.startswith(pid) for k in known)  # a prefix
                        or hasattr(mavlink, f"MAVLINK_MSG_ID_{pid}")
                        or hasattr(mavlink, f"MAV_CMD_{pid}")):
                    continue
                stale.append(f"{path.relative_to(root)}: {pid}")
    assert not stale, stale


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
    for pid in ("MPC_OUT_RATE_HZ", "VEH_MASS", "HOME_LAT"):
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
        reg.set("MPC_IN_RATE_HZ", 500.0)  # must equal the IMU rate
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


# ---- ownership: subscribers check, then apply ------------------------------------------------


def test_subscribers_apply_the_new_section_in_order(reg) -> None:
    seen = []
    reg.subscribe("failsafe", lambda fs: seen.append(("a", fs.fence_alt_max_m)))
    reg.subscribe("failsafe", lambda fs: seen.append(("b", fs.fence_alt_max_m)), check=lambda fs: None)
    reg.subscribe("navigation", lambda nav: seen.append(("nav", nav.cruise_speed_m_s)))
    reg.set("FS_FENCE_ALT", 50.0)
    assert seen == [("a", 50.0), ("b", 50.0)]
    assert reg.section_version("failsafe") == 1 and reg.section_version("navigation") == 0
    assert reg.version == 1


def test_a_refusing_check_leaves_everything_unchanged(reg) -> None:
    applied = []
    before = reg.config
    reg.subscribe("failsafe", applied.append, check=lambda fs: "not now" if fs.fence_alt_max_m > 60 else None)
    with pytest.raises(ParameterError) as e:
        reg.set("FS_FENCE_ALT", 70.0)
    assert e.value.reason == "refused" and "not now" in str(e.value)
    assert reg.config is before and reg.version == 0 and not applied
    reg.set("FS_FENCE_ALT", 55.0)
    assert [fs.fence_alt_max_m for fs in applied] == [55.0]


def test_a_failing_apply_restores_the_old_value_everywhere(reg) -> None:
    got = []
    reg.subscribe("failsafe", lambda fs: got.append(fs.fence_alt_max_m))

    def broken(fs) -> None:
        raise RuntimeError("cannot")

    reg.subscribe("failsafe", broken)
    old = reg.get("FS_FENCE_ALT")
    with pytest.raises(ParameterError) as e:
        reg.set("FS_FENCE_ALT", 77.0)
    assert e.value.reason == "failed"
    assert reg.get("FS_FENCE_ALT") == old
    assert got == [77.0, old]  # the first subscriber was given the old section back


def test_a_check_that_raises_refuses_instead_of_crashing(reg) -> None:
    def check(fs):
        raise KeyError("bug")

    reg.subscribe("failsafe", lambda fs: None, check=check)
    with pytest.raises(ParameterError) as e:
        reg.set("FS_FENCE_ALT", 70.0)
    assert e.value.reason == "refused"


def test_setting_the_value_in_force_notifies_nobody(reg) -> None:
    applied = []
    reg.subscribe("failsafe", applied.append, check=lambda fs: "refused")
    reg.set("FS_FENCE_ALT", reg.get("FS_FENCE_ALT"))  # a GCS re-sending what it read
    assert not applied and reg.version == 0


def test_subscribe_to_an_unknown_section_is_an_error(reg) -> None:
    with pytest.raises(ValueError):
        reg.subscribe("sensors", lambda s: None)
