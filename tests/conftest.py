"""Shared pytest fixtures and the two test tiers.

``tests/`` is put on ``sys.path`` so tests can ``from helpers.processes import ...``.

Tiers (README "Tests"): ``--tier default`` (what ``./scripts/run-tests.sh`` and a bare
``pytest`` run: unit, in-process closed loop and a real-process smoke of every user-visible
path, a few minutes), ``--tier soak`` (only the tests marked ``soak``: repeats, full helices,
determinism pairs, campaigns through the stack, network namespaces, router, TLS) and
``--tier all`` (both). A test joins the soak tier with ``@pytest.mark.soak``; the other tier's
tests are deselected, not skipped, so the summary counts only what ran.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

_TESTS = Path(__file__).resolve().parent
if str(_TESTS) not in sys.path:
    sys.path.insert(0, str(_TESTS))

import pytest  # noqa: E402

from helpers.processes import ProcessManager, free_tcp_port  # noqa: E402


TIERS = ("default", "soak", "all")

#: The soak tier beyond the tests marked ``@pytest.mark.soak`` in their modules: node id (a
#: file, or a file::test) -> why it is not in the default tier. Everything here runs in CI's
#: second job (``./scripts/run-tests.sh --soak``); nothing is dropped.
SOAK_TESTS: dict[str, str] = {
    # in-process, long flights or statistics
    "tests/unit/test_campaign.py::test_campaign_writes_rows_resumes_and_reports": "a 2-arm campaign in process",
    "tests/unit/test_ekf.py::test_nees_of_position_velocity_attitude_inside_chi2_bounds": "Monte Carlo NEES",
    "tests/unit/test_ekf.py::test_disturbance_follows_true_aerodynamic_force": "60 s flights on the EKF",
    "tests/unit/test_ekf.py::test_nis_of_each_sensor_inside_chi2_bounds": "statistics over a long flight",
    "tests/unit/test_ekf.py::test_covariance_stays_symmetric_positive_definite": "a long flight",
    "tests/closed_loop/test_closed_loop_truth.py::test_hover_recovers_yaw_offset_the_short_way": "closed loop",
    "tests/closed_loop/test_closed_loop_truth.py::test_compensation_on_beats_off_on_paper_disturbed": "two helices",
    "tests/closed_loop/test_closed_loop_truth.py::test_log_has_the_documented_columns": "closed loop",
    "tests/closed_loop/test_ekf_closed_loop.py::test_paper_nominal_tracked_on_ekf": "a helix on the EKF",
    "tests/closed_loop/test_ekf_closed_loop.py::test_compensation_on_beats_off_on_ekf": "two helices on the EKF",
    "tests/closed_loop/test_ekf_closed_loop.py::test_evaluate_runs_on_the_ekf": "a helix on the EKF",
    "tests/closed_loop/test_failure_detection.py::test_position_loss_alt_hold_then_restored": "closed loop",
    "tests/closed_loop/test_failure_detection.py::test_position_loss_dead_reckons_then_lands_level_in_place": "closed loop",
    "tests/closed_loop/test_failure_detection.py::test_heading_loss_is_reported_and_flown_through": "closed loop",
    "tests/closed_loop/test_failure_detection.py::test_baro_loss_is_reported": "closed loop",
    "tests/closed_loop/test_failure_detection.py::test_imu_failure_lands_without_wild_commands[off]": "closed loop",
    "tests/closed_loop/test_failure_detection.py::test_imu_failure_lands_without_wild_commands[stuck]": "closed loop",
    "tests/closed_loop/test_failure_detection.py::test_degraded_motor_is_absorbed": "closed loop",
    "tests/closed_loop/test_failure_detection.py::test_wind_beyond_limits_is_reported_and_lands_drifting_not_climbing": "closed loop",
    "tests/closed_loop/test_no_jit_in_flight.py::test_flying_compiles_nothing[paper-uncertain-truth]": "closed loop",
    "tests/closed_loop/test_starved_loop.py::test_newest_frame_loop_holds_the_hover_under_stalls[2]": "repeat",
    "tests/closed_loop/test_starved_loop.py::test_a_loop_that_cannot_keep_up_is_declared_sustained": "closed loop",
    # real processes: full helices, determinism pairs, campaigns, router, TLS, namespaces, repeats,
    # 1x-paced runs and every case of a family the smoke flies once
    "tests/integration/test_e2e_helix.py": "full helices and the determinism pairs",
    "tests/integration/test_campaign_through_stack.py": "a campaign through the stack",
    "tests/integration/test_campaign_backends.py": "campaigns, local and Dask",
    "tests/integration/test_zenoh_router.py": "the router, network namespaces",
    "tests/integration/test_zenoh_tls_acl.py": "zenoh TLS and access control",
    "tests/integration/test_e2e_telemetry.py": "telemetry rates at 1x real time",
    "tests/integration/test_failures_e2e.py": "every scripted failure, each on its own stack (the smoke injects one)",
    "tests/integration/test_landing.py": "touchdown in two scenarios (the smoke lands once)",
    "tests/integration/test_lockstep_pause.py": "a plant frozen mid-hover for 12 s, one killed mid-hover",
    "tests/integration/test_sim_params_e2e.py": "every SIM parameter, the MAVLink signal-loss failsafe",
    "tests/integration/test_conformance_plant.py::test_autopilot_flies_the_conformance_plant": "a flight on the conformance plant",
    "tests/integration/test_fleet.py::test_a_dead_child_stops_the_whole_fleet": "fleet",
    "tests/integration/test_fleet.py::test_fleet_ground_station_flies_phase_shifted_helices": "fleet helices",
    "tests/integration/test_signing_e2e.py": "every attack, the restart, MAVProxy's signing (the smoke signs once)",
    "tests/integration/test_autopilot_process.py::test_takeoff_guided_goto_gcs_failsafe_rtl_land_disarm": "long flight",
    "tests/integration/test_sitl_process.py::test_lockstep_speedup_5_paced_no_frame_skipped": "paced run",
    "tests/integration/test_sitl_process.py::test_lockstep_slow_peer_at_speedup_10_no_skip_no_cut_achieved_below_requested": "paced run",
    "tests/integration/test_sitl_process.py::test_free_running_motors_cut_after_command_timeout": "free-running at 1x",
    "tests/integration/test_sitl_process.py::test_non_finite_plant_state_stops_sitl_loudly_instead_of_stalling[paced-x1]": "paced run",
}


def _in_soak_table(nodeid: str) -> bool:
    for key in SOAK_TESTS:
        if nodeid == key or nodeid.startswith(key + "::") or nodeid.startswith(key + "["):
            return True
    return False


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--tier", choices=TIERS, default="default",
                     help="default: unit, closed loop and the end-to-end smoke; soak: the tests marked "
                          "soak; all: both (see README 'Tests')")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if _in_soak_table(item.nodeid):
            item.add_marker(pytest.mark.soak)
        if "shared_vehicle" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("shared_stack"))  # one stack, one worker
    # the tests on the shared stack first, one after the other (stable: their order is kept)
    items.sort(key=lambda item: 0 if "shared_vehicle" in getattr(item, "fixturenames", ()) else 1)
    tier = config.getoption("--tier")
    if tier == "all":
        return
    want_soak = tier == "soak"
    keep, drop = [], []
    for item in items:
        (keep if (item.get_closest_marker("soak") is not None) == want_soak else drop).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


@pytest.fixture
def processes(tmp_path):
    """A :class:`helpers.processes.ProcessManager`; every process it started is killed afterwards."""
    with ProcessManager(tmp_path / "proc-logs") as manager:
        yield manager


@pytest.fixture
def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    return free_tcp_port()


class _SharedStackHolder:
    """Owns the session's shared stack: started by the first test that asks for it, stopped as
    soon as a test that does not use it starts (a lockstep stack at ``--speedup max`` computes
    as fast as it can even when nobody flies it: idle, it would take the cores from every other
    test, free-running ones above all). The shared tests are run one after the other (see
    ``pytest_collection_modifyitems``), so the stack normally starts once per session."""

    def __init__(self, base_dir: Path) -> None:
        self.base_dir = base_dir
        self.stack = None
        self.starts = 0

    def get(self):
        from helpers.shared_stack import SharedStack

        if self.stack is None:
            self.starts += 1
            self.stack = SharedStack(self.base_dir / f"shared-stack-{self.starts}")
        return self.stack

    def close(self) -> None:
        if self.stack is not None:
            stack, self.stack = self.stack, None
            stack.close()


@pytest.fixture(scope="session")
def _shared_stack_holder(tmp_path_factory):
    holder = _SharedStackHolder(tmp_path_factory.mktemp("shared"))
    yield holder
    holder.close()


@pytest.fixture(autouse=True)
def _no_idle_shared_stack(request, _shared_stack_holder):
    """Stop the shared stack before a test that does not use it."""
    if not {"shared_vehicle", "shared_stack"} & set(request.fixturenames):
        _shared_stack_holder.close()
    yield


@pytest.fixture
def shared_stack(_shared_stack_holder):
    """The session's ``sim-vehicle`` (ground-start, lockstep, ``--speedup max``; one per
    pytest-xdist worker), put back between tests (``helpers.shared_stack``)."""
    return _shared_stack_holder.get()


@pytest.fixture
def shared_vehicle(shared_stack):
    """A ground station (``gcs_tools`` Vehicle) on the session's stack: the vehicle is disarmed on
    the ground at home with default parameters when the test starts, and is put back after it."""
    v = shared_stack.begin()
    try:
        yield v
    finally:
        shared_stack.end(v)
