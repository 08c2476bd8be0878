"""One PARAM_SET per parameter section reaches the behaviour of the consumer that owns it
(failsafe, navigation, controller, vehicle; estimator and home have their own files), through an
AutopilotProcess built in-process (param_rig)."""

from __future__ import annotations

import numpy as np
import pytest
from param_rig import Rig, statustexts
from pymavlink.dialects.v20 import common as mavlink

from autopilot.loop_timing import OverrunLevel
from autopilot.navigation.mission import FRAME_LOCAL_NED, MissionItem


@pytest.fixture()
def rig() -> Rig:
    r = Rig()
    r.step(3)
    return r


def _overrun_level(monitor, skipped_every: int, frames: int = 400, t0_us: int = 10_000_000):
    """Feed ``frames`` controlled passes at 250 Hz, one frame skipped before every
    ``skipped_every``-th; the monitor's level at the end."""
    status = None
    for k in range(frames):
        status = monitor.record(t0_us + k * 4000, 1 if k % skipped_every == 0 else 0)
    return status.level


def test_failsafe_overrun_threshold_changes_what_the_monitor_reports(rig: Rig) -> None:
    proc = rig.proc
    # half the frames skipped: above the default FS_OVR_FRAC 0.2 -> failing, sustained
    assert proc.registry.get("FS_OVR_FRAC") == pytest.approx(0.2)
    proc.overruns.reset()
    assert _overrun_level(proc.overruns, 2) == OverrunLevel.SUSTAINED
    value, _ = rig.param_set("FS_OVR_FRAC", 0.6)
    assert value.param_value == pytest.approx(0.6)
    proc.overruns.reset()
    assert _overrun_level(proc.overruns, 2) == OverrunLevel.OVERRUN  # reported, not a failsafe
    rig.param_set("FS_OVR_FRAC", 0.2)
    rig.param_set("FS_OVR_TIMEOUT", 60.0)  # failing, but not for long enough
    proc.overruns.reset()
    assert _overrun_level(proc.overruns, 2) == OverrunLevel.OVERRUN
    # the commander reads the same section object
    assert proc.commander.fs is proc.registry.section("failsafe")
    assert proc.commander.fs.overrun_timeout_s == pytest.approx(60.0)


def test_failsafe_gcs_timeout_reaches_the_commander(rig: Rig) -> None:
    value, _ = rig.param_set("FS_GCS_TIMEOUT", 42.0)
    assert value.param_value == pytest.approx(42.0)
    assert rig.proc.commander.fs.gcs_timeout_s == pytest.approx(42.0)


def test_failsafe_default_takeoff_altitude_changes_the_takeoff(rig: Rig) -> None:
    rig.param_set("FS_TKOFF_ALT", 7.0)
    rig.arm()
    rig.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, float("nan"))
    ref = rig.proc.commander.reference
    assert ref.state(1e6).pos_enu_m[2] == pytest.approx(7.0, abs=0.05)  # where the climb ends


def test_navigation_cruise_speed_changes_the_trajectory(rig: Rig) -> None:
    proc = rig.proc
    target = np.array([100.0, 0.0, 5.0])

    def mid_leg_speed() -> float:
        tr = proc.planner.goto(0.0, np.zeros(3), 0.0, target, None)
        return float(np.linalg.norm(tr.state(20.0).vel_enu_m_s))

    assert mid_leg_speed() == pytest.approx(1.0, rel=0.02)
    value, _ = rig.param_set("NAV_CRUISE_SPEED", 3.0)
    assert value.param_value == pytest.approx(3.0)
    assert mid_leg_speed() == pytest.approx(3.0, rel=0.02)


def test_navigation_limit_the_stored_mission_breaks_is_refused(rig: Rig) -> None:
    proc = rig.proc
    item = MissionItem(0, FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT, x=int(300 * 1e4), y=0, z=-20.0)
    assert proc.store.replace([item]).accepted
    value, texts = rig.param_set("NAV_MAX_DISTANCE", 200.0)
    assert value.param_value == pytest.approx(10000.0)  # unchanged
    assert any("mission" in t for t in texts), texts
    assert proc.store.cfg.max_distance_m == 10000.0 and proc.planner.cfg.max_distance_m == 10000.0
    value, _ = rig.param_set("NAV_MAX_DISTANCE", 400.0)  # still covers the mission
    assert value.param_value == pytest.approx(400.0)
    assert proc.store.cfg.max_distance_m == 400.0 and proc.planner.cfg.max_distance_m == 400.0


def test_controller_limit_reaches_the_mpc_after_disarm(rig: Rig) -> None:
    proc = rig.proc
    old = proc.core.outer.u_max[1]
    rig.arm()
    value, texts = rig.param_set("MPC_OUT_TILT_MAX", 0.3)
    assert value.param_value == pytest.approx(0.3)
    assert any("next disarm" in t for t in texts), texts
    assert proc.core.outer.u_max[1] == old  # armed: the running MPC keeps its limits
    rig.disarm()
    rig.step()
    assert proc.core.outer.u_max[1] == pytest.approx(0.3)
    assert proc.core_config == proc.registry.config


def test_controller_weight_disarmed_is_in_the_mpc_at_once(rig: Rig) -> None:
    core_before = rig.proc.core
    value, _ = rig.param_set("MPC_OUT_POS_W_2", 5.0)
    assert value.param_value == pytest.approx(5.0)
    core = rig.proc.core
    assert core is not core_before
    assert core.config.controller.outer.position_weight[2] == pytest.approx(5.0)


def test_vehicle_model_reaches_the_controller(rig: Rig) -> None:
    rig.param_set("VEH_MASS", 0.8)
    assert rig.proc.core.outer.mass == pytest.approx(0.8)
    assert rig.proc.core_config.vehicle.mass_kg == pytest.approx(0.8)


def test_a_controller_value_the_core_cannot_be_built_with_is_refused(rig: Rig) -> None:
    proc = rig.proc
    core = proc.core
    # control horizon longer than the prediction horizon: in range, but no MPC can be built
    hp = proc.registry.get("MPC_OUT_HP")
    value, texts = rig.param_set("MPC_OUT_HC", hp + 5)
    assert value.param_value == proc.registry.get("MPC_OUT_HC") != hp + 5
    assert texts and "MPC_OUT_HC" in texts[-1], texts
    assert proc.core is core


def test_a_deferred_change_that_cannot_be_built_at_disarm_is_reverted(rig: Rig, monkeypatch) -> None:
    proc = rig.proc
    core, old = proc.core, proc.registry.get("MPC_OUT_TILT_MAX")
    rig.arm()
    rig.param_set("MPC_OUT_TILT_MAX", 0.3)
    assert proc.registry.get("MPC_OUT_TILT_MAX") == pytest.approx(0.3)

    def broken(config):
        raise ValueError("solver setup failed")

    monkeypatch.setattr(proc, "_new_core", broken)  # what an in-flight change could meet at disarm
    n = len(rig.ep.sent)
    rig.disarm()
    rig.step()
    assert proc.core is core and proc.registry.get("MPC_OUT_TILT_MAX") == old
    assert proc.core_config == proc.registry.config
    sent = [m for _, m in rig.ep.sent[n:]]
    echoed = [m for m in sent if m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_OUT_TILT_MAX"]
    assert echoed and echoed[-1].param_value == pytest.approx(old)
    assert any("not applied" in t for t in statustexts(sent))
