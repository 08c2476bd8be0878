"""The seams between the process, the flight core and the estimator are typed (issue 21):
every estimator implements the whole StateEstimator protocol itself, the telemetry builder has
an explicit table of what it builds, the reference kinds the core and the process tell apart
are protocols, and the process writes nothing of the flight core's state."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from autopilot.configuration import load_config
from autopilot.control.truth_estimator import TruthEstimator
from autopilot.estimation.ekf import ErrorStateEkf
from autopilot.mavlink.stream_scheduler import DEFAULT_RATES_HZ
from autopilot.mavlink.telemetry import TelemetryBuilder
from autopilot.estimator_interface import StateEstimator
from autopilot.geodesy import HomeGeodesy
from autopilot.navigation.reference import HelixReference, HoverReference, LevelReference, ReferenceWithState

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL_METHODS = ("update", "reset", "set_ground_contact", "set_touchdown_expected", "note_late_commands", "aiding",
                    "imu_gap_counts")


def test_the_protocol_names_every_method_the_core_calls() -> None:
    members = {n for n in vars(StateEstimator) if not n.startswith("_")}
    assert members == set(PROTOCOL_METHODS)


@pytest.mark.parametrize("cls", [ErrorStateEkf, TruthEstimator])
def test_each_estimator_implements_the_whole_protocol_itself(cls) -> None:
    for name in PROTOCOL_METHODS:
        owner = next((k for k in cls.__mro__ if name in vars(k)), None)
        assert owner is not None and owner is not StateEstimator, f"{cls.__name__}.{name}"
        assert callable(getattr(cls, name))


def test_the_truth_estimator_hints_are_no_ops_and_it_reports_no_aiding() -> None:
    est = TruthEstimator(load_config("paper-nominal"))
    est.set_ground_contact(True, True)
    est.set_touchdown_expected(True)
    est.note_late_commands()
    assert est.aiding() is None and est.imu_gap_counts() is None


def test_the_ekf_reports_its_imu_gaps_typed() -> None:
    from autopilot.estimator_interface import ImuGapCounts

    ekf = ErrorStateEkf(load_config("paper-nominal"))
    assert ekf.imu_gap_counts() == ImuGapCounts(0, 0, 0.0)
    ekf.imu_gaps, ekf.imu_gap_resets, ekf.last_imu_gap_s = 3, 1, 0.25
    assert ekf.imu_gap_counts() == ImuGapCounts(3, 1, 0.25)


def test_the_telemetry_builder_builds_exactly_the_streamed_messages() -> None:
    cfg = load_config("paper-nominal")
    b = TelemetryBuilder(HomeGeodesy.from_config(cfg.home))
    assert set(b.BUILDERS) == set(DEFAULT_RATES_HZ)
    assert b.build("NO_SUCH_MESSAGE", None) is None


def test_reference_kinds_are_protocols() -> None:
    from autopilot.commander.planner import LevelTrajectory, NavigationPlanner

    planner = NavigationPlanner(load_config("ground-start").navigation)
    hold = planner.hold(0.0, np.zeros(3), 0.0, smooth=False)
    assert isinstance(hold, ReferenceWithState) and not isinstance(hold, LevelReference)
    level = LevelTrajectory(hold, trim_disturbance=False)
    assert isinstance(level, LevelReference) and isinstance(level, ReferenceWithState)
    assert level.level_attitude and not level.trim_disturbance
    for plain in (HoverReference((0.0, 0.0, 1.0)), HelixReference()):
        assert not isinstance(plain, ReferenceWithState) and not isinstance(plain, LevelReference)


def test_the_process_writes_none_of_the_flight_cores_state() -> None:
    src = (ROOT / "autopilot" / "process.py").read_text()
    assert not re.search(r"core\.(u|omega_rad_s)\b\s*(\[[^\]]*\])?\s*=", src)
    assert not re.search(r"core\.(inner|outer)\.", src)
