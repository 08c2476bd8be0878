"""EKF_KIND and the other estimator parameters: every kind the schema allows works when switched
(disarmed), truth included; a kind that cannot be fed is refused with a STATUSTEXT."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from param_rig import Rig, statustexts

from autopilot.configuration import load_config
from autopilot.configuration.schema import EstimatorConfig
from autopilot.control.truth_estimator import TruthEstimator
from autopilot.estimation import ErrorStateEkf, make_estimator


def test_every_kind_the_schema_allows_is_built_by_make_estimator() -> None:
    field = next(f for f in dataclasses.fields(EstimatorConfig) if f.name == "kind")
    kinds = field.metadata["choices"]
    cfg = load_config()
    built = {kind: type(make_estimator(cfg, kind)) for kind in kinds}
    assert built == {"ekf": ErrorStateEkf, "truth": TruthEstimator}
    with pytest.raises(ValueError):
        make_estimator(cfg, "complementary")


def test_switching_to_truth_while_disarmed_flies_on_truth() -> None:
    rig = Rig()
    rig.step(3)
    value, texts = rig.param_set("EKF_KIND", 1)
    proc = rig.proc
    assert value.param_value == 1.0, texts
    rig.step(5)
    nav = proc.core.nav
    assert nav is not None and nav.t_us == proc._last_t_us  # estimated on this very frame ...
    truth = proc.truth.decode(proc.truth.by_frame[rig.frame.frame - 1])
    assert np.array_equal(nav.pos_m, truth.pos_m)  # ... from the plant's truth
    assert not any("skipped" in t for t in _texts(rig))
    assert isinstance(proc.estimator, TruthEstimator) and proc.estimator_kind == "truth"


def test_switching_from_truth_to_ekf_builds_and_feeds_the_ekf() -> None:
    rig = Rig(["estimator.kind=truth"])
    rig.step(3)
    assert isinstance(rig.proc.estimator, TruthEstimator)
    value, _ = rig.param_set("EKF_KIND", 0)
    assert value.param_value == 0.0
    proc = rig.proc
    assert isinstance(proc.estimator, ErrorStateEkf) and proc.estimator_kind == "ekf"
    rig.step(5)
    assert proc.core.nav is not None and proc.core.nav.t_us == proc._last_t_us


def test_truth_is_refused_when_the_plant_publishes_none() -> None:
    rig = Rig(publish_truth=False)
    rig.step(3)
    value, texts = rig.param_set("EKF_KIND", 1)
    assert value.param_value == 0.0  # unchanged value re-sent
    assert any("truth" in t for t in texts), texts
    assert isinstance(rig.proc.estimator, ErrorStateEkf)
    assert rig.proc.registry.config.estimator.kind == "ekf"


def test_a_core_step_that_cannot_run_is_reported_not_only_logged() -> None:
    rig = Rig(["estimator.kind=truth"], publish_truth=False)  # configured so: nothing to refuse
    rig.step(3)
    assert any("Flight core step skipped" in t for t in _texts(rig))


def test_estimator_kind_change_while_armed_applies_at_disarm() -> None:
    rig = Rig()
    rig.step(3)
    rig.arm()  # on the ground: EKF_KIND is only refused in flight
    value, texts = rig.param_set("EKF_KIND", 1)
    assert value.param_value == 1.0
    assert any("next disarm" in t for t in texts), texts
    proc = rig.proc
    assert isinstance(proc.estimator, ErrorStateEkf) and proc.estimator_kind == "ekf"
    rig.step(3)  # the running EKF is still fed (no truth expected of it)
    assert proc.core.nav.t_us == proc._last_t_us
    rig.disarm()
    rig.step(2)
    assert isinstance(proc.estimator, TruthEstimator) and proc.estimator_kind == "truth"
    assert proc.core.nav.t_us == proc._last_t_us


def test_noise_parameters_reach_the_ekf() -> None:
    rig = Rig()
    rig.step(2)
    rig.param_set("EKF_NOISE_SOURCE", 1)  # the EKF's own noise figures, not [sensors.*]
    value, _ = rig.param_set("EKF_GYRO_NOISE", 0.01)
    assert value.param_value == pytest.approx(0.01)
    assert rig.proc.estimator.sig_g == pytest.approx(0.01)
    rig.param_set("EKF_DIST_WALK", 0.1)
    assert rig.proc.estimator.cfg.disturbance_walk_m_s2_sqrt_s == pytest.approx(0.1)


def _texts(rig: Rig) -> list[str]:
    return statustexts([m for _, m in rig.ep.sent])
