"""The SIM_ parameter group (docs/failures.md): listed from the plant link's table, starting from
the scenario, range-checked, forwarded to the plant, re-sent to a new plant epoch. Through an
AutopilotProcess built in-process (param_rig) with a plant link that records its SIM messages."""

from __future__ import annotations

import math

import pytest
from param_rig import EPOCH, GCS, FakePlantLink, Rig
from pymavlink.dialects.v20 import common as mavlink

from autopilot.configuration import load_config
from autopilot.param_registry import ParameterRegistry, sim_field
from autopilot.plant_link import SensorMessage
from autopilot.plant_link.sim_settings import SIM_SETTINGS, scenario_values
from sitl.plant import Plant

#: A scenario with mean wind (east 3, north 4: 5 m/s from 216.87 deg), turbulence and drag.
WINDY = ["scenario.wind.mean_m_s=[3.0, 4.0, 0.0]", "scenario.wind.turbulence.sigma_m_s=[0.5, 1.5, 0.2]",
         "scenario.wind.drag.linear_n_s_m=[0.3, 0.3, 0.3]"]


class SimLink(FakePlantLink):
    """The plant link of param_rig plus ``send_sim``, recorded as (name, value)."""

    def __init__(self, fail: bool = False) -> None:
        super().__init__()
        self.sims: list[tuple[str, float]] = []
        self.fail = fail

    def send_sim(self, name: str, value: float) -> None:
        if self.fail:
            raise RuntimeError("plant link not open")
        self.sims.append((name, float(value)))


def _rig(overrides: list[str] | None = None, link: SimLink | None = None) -> Rig:
    rig = Rig(overrides)
    rig.link = link or SimLink()
    rig.proc._link = rig.link
    return rig


def _restart_plant(rig: Rig, epoch: int) -> None:
    """A new plant (new epoch, starting from the scenario) serves its first frame."""
    rig.plant = Plant(rig.config, seed=1)
    rig.frame = rig.plant.initial_frame()
    rig.proc._serve(rig.link, [SensorMessage(epoch, 0, rig.frame)])
    rig.frame = rig.plant.advance(rig.link.omega)


def test_every_sim_setting_is_a_typed_ranged_documented_parameter() -> None:
    reg = ParameterRegistry(load_config())
    for s in SIM_SETTINGS:
        spec = reg.spec(s.name)
        assert spec.key == f"sim.{sim_field(s.name)}"
        assert (spec.lo, spec.hi) == (s.lo, s.hi), s.name
        assert spec.kind == ("int" if s.integer else "float"), s.name
        assert spec.doc == s.doc and spec.doc
        assert spec.unit == ("" if s.unit == "-" else s.unit)
        assert spec.safe_in_flight, s.name  # weather and failures change in flight: the point
        assert s.name in reg.describe()
    assert len([p for p in reg.specs if p.param_id.startswith("SIM_")]) == len(SIM_SETTINGS)


def test_starting_values_are_the_scenarios() -> None:
    config = load_config(None, WINDY)
    reg = ParameterRegistry(config)
    expected = scenario_values(config)
    for name, value in expected.items():
        assert reg.get(name) == pytest.approx(value), name
    assert reg.get("SIM_WIND_SPD") == pytest.approx(5.0)
    assert reg.get("SIM_WIND_DIR") == pytest.approx(math.degrees(math.atan2(3.0, 4.0)) + 180.0)
    assert reg.get("SIM_WIND_TURB") == pytest.approx(1.5)
    assert reg.get("SIM_DRAG_LIN") == pytest.approx(0.3)
    # and the default scenario's: calm, nothing failed
    calm = ParameterRegistry(load_config())
    assert calm.get("SIM_WIND_SPD") == 0.0 and calm.get("SIM_ENGINE_MUL") == 1.0 and calm.get("SIM_GPS_DISABLE") == 0.0


def test_param_set_is_forwarded_to_the_plant_and_echoed() -> None:
    rig = _rig()
    rig.step(2)
    value, texts = rig.param_set("SIM_WIND_SPD", 7.5)
    assert value.param_value == pytest.approx(7.5)
    assert rig.proc.registry.get("SIM_WIND_SPD") == pytest.approx(7.5)
    assert rig.link.sims == [("SIM_WIND_SPD", 7.5)]
    value, _ = rig.param_set("SIM_IMU_FAIL", 2)
    assert value.param_value == 2.0
    assert rig.link.sims[-1] == ("SIM_IMU_FAIL", 2.0)
    assert not texts


@pytest.mark.parametrize("name, bad", [("SIM_WIND_SPD", 31.0), ("SIM_WIND_SPD", -1.0), ("SIM_GUST_LEN", 0.05),
                                       ("SIM_ENGINE_FAIL", 16.0), ("SIM_IMU_FAIL", 1.5), ("SIM_GPS_DISABLE", 2.0),
                                       ("SIM_MASS_SCALE", 0.1), ("SIM_ACC_BIAS_Z", float("nan"))])
def test_out_of_range_or_fractional_is_refused_and_nothing_is_sent(name: str, bad: float) -> None:
    rig = _rig()
    rig.step(2)
    before = rig.proc.registry.get(name)
    value, texts = rig.param_set(name, bad)
    assert value.param_value == pytest.approx(before)  # the unchanged value, as for every parameter
    assert rig.proc.registry.get(name) == before
    assert any(name in t for t in texts), texts
    assert rig.link.sims == []


def test_set_before_the_plant_is_up_is_sent_at_its_first_frame() -> None:
    rig = _rig()
    proc = rig.proc
    rig.ep.inject(GCS.param_set_encode(1, 1, b"SIM_GPS_DISABLE", 1.0, mavlink.MAV_PARAM_TYPE_REAL32))
    rig.ep.inject(GCS.param_set_encode(1, 1, b"SIM_WIND_DIR", 90.0, mavlink.MAV_PARAM_TYPE_REAL32))
    proc._idle_step()  # no plant: the loop still serves MAVLink
    assert proc.registry.get("SIM_GPS_DISABLE") == 1.0
    assert [m.param_value for m in rig.ep.of_type("PARAM_VALUE")] == [1.0, 90.0]
    assert rig.link.sims == []
    rig.step()  # the plant's first frame
    assert sorted(rig.link.sims) == [("SIM_GPS_DISABLE", 1.0), ("SIM_WIND_DIR", 90.0)]
    rig.step(3)
    assert len(rig.link.sims) == 2  # once


def test_a_new_plant_epoch_gets_every_value_that_differs_from_the_scenario() -> None:
    rig = _rig(WINDY)
    rig.step(2)
    rig.param_set("SIM_MASS_SCALE", 1.5)
    rig.param_set("SIM_WIND_SPD", 8.0)
    rig.param_set("SIM_BARO_DISABLE", 1)
    rig.param_set("SIM_BARO_DISABLE", 0)  # back to the scenario's: not re-sent
    rig.param_set("SIM_WIND_TURB", 1.5)  # the scenario's value already: nothing changes
    assert rig.link.sims == [("SIM_MASS_SCALE", 1.5), ("SIM_WIND_SPD", 8.0), ("SIM_BARO_DISABLE", 1.0),
                             ("SIM_BARO_DISABLE", 0.0)]
    rig.link.sims.clear()
    rig.step(2)  # the same plant: nothing re-sent
    assert rig.link.sims == []
    _restart_plant(rig, EPOCH + 1)
    assert rig.proc.stats.plant_restarts == 1
    assert sorted(rig.link.sims) == [("SIM_MASS_SCALE", 1.5), ("SIM_WIND_SPD", 8.0)]
    # the parameters still show them
    assert rig.proc.registry.get("SIM_MASS_SCALE") == 1.5


def test_every_gust_set_starts_a_gust_other_same_value_sets_send_nothing() -> None:
    rig = _rig()
    rig.step(2)
    rig.param_set("SIM_GUST_SPD", 6.0)
    rig.param_set("SIM_GUST_SPD", 6.0)  # the same value: a second gust
    rig.param_set("SIM_WIND_SPD", 0.0)  # the value in force: nothing
    assert rig.link.sims == [("SIM_GUST_SPD", 6.0), ("SIM_GUST_SPD", 6.0)]
    rig.param_set("SIM_GUST_SPD", 0.0)
    rig.param_set("SIM_GUST_SPD", 0.0)  # 0 starts no gust
    assert rig.link.sims[2:] == [("SIM_GUST_SPD", 0.0)]


def test_a_gust_is_an_event_and_is_not_repeated_to_a_restarted_plant() -> None:
    rig = _rig()
    rig.step(2)
    rig.param_set("SIM_GUST_SPD", 6.0)
    rig.param_set("SIM_DRAG_LIN", 2.0)
    rig.link.sims.clear()
    _restart_plant(rig, EPOCH + 1)
    assert rig.link.sims == [("SIM_DRAG_LIN", 2.0)]  # the state setting, not the gust
    assert rig.proc.registry.get("SIM_GUST_SPD") == 6.0


def test_a_link_that_cannot_send_keeps_the_parameter_and_the_next_epoch_gets_it() -> None:
    rig = _rig(link=SimLink(fail=True))
    rig.step(2)
    value, texts = rig.param_set("SIM_DRAG_LIN", 2.0)
    assert value.param_value == pytest.approx(2.0)
    assert rig.proc.sim.send_errors == 1
    rig.link.fail = False
    _restart_plant(rig, EPOCH + 7)
    assert rig.link.sims == [("SIM_DRAG_LIN", 2.0)]


def test_sim_settings_are_refused_by_nothing_in_flight() -> None:
    """In flight (armed, climbing) a SIM_ set is accepted and forwarded like on the ground."""
    rig = _rig()
    rig.step(3)
    rig.arm()
    rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, 3.0)
    rig.step(250)
    assert rig.proc.commander.flying
    value, texts = rig.param_set("SIM_WIND_SPD", 3.0)
    assert value.param_value == pytest.approx(3.0) and not any("flying" in t for t in texts)
    assert rig.link.sims[-1] == ("SIM_WIND_SPD", 3.0)
