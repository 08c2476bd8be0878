"""Commander state machine on simulated time, with the real navigation planner and a kinematic
vehicle that follows its reference exactly (no control loop: fast and deterministic)."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.commander import (
    Commander,
    EventKind,
    LandedState,
    LinkStatus,
    NavigationPlanner,
    Result,
    SensorHealth,
    TrajectoryKind,
)
from autopilot.failsafe_config import GCS_ACTION_RTL, FailsafeConfig
from autopilot.modes import MODE_ACTION, FlightMode, ModeAction, decode_do_set_mode
from autopilot.estimator_interface import NavState
from autopilot.navigation.config import NavigationConfig
from autopilot.geodesy import HomeGeodesy
from autopilot.navigation.mission import MissionItem, MissionStore

DT_US = 20_000
FRAME = HomeGeodesy(47.397742, 8.545594, 488.0)


class Sim:
    def __init__(self, fs: FailsafeConfig | None = None, nav_cfg: NavigationConfig | None = None) -> None:
        self.nav_cfg = nav_cfg or NavigationConfig(climb_speed_m_s=1.0, land_speed_m_s=1.0, cruise_speed_m_s=2.0,
                                                   accel_m_s2=2.0)
        self.store = MissionStore(FRAME, self.nav_cfg)
        self.c = Commander(fs or FailsafeConfig(), NavigationPlanner(self.nav_cfg), self.store)
        self.t_us = 0
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.converged = True
        self.healthy = True
        self.plant_silence_s = 0.0
        self.gcs_silence_s: float | None = None
        self.events: list = []
        self.offset = np.zeros(3)  # added to the position the vehicle flies (drift)
        self.thrust_ratio: float | None = None  # flight core's U1 / hover thrust (None: not given)
        self.refs: list[float] = []  # reference z at each step
        self.monitor = None  # an OverrunMonitor fed by the test (None: no loop status given)
        self.skip_per_step = 0  # frames the loop skips before each step

    def nav(self) -> NavState:
        return NavState(self.t_us, self.pos.copy(), self.vel.copy(), np.zeros(3), np.array([1.0, 0, 0, 0]),
                        np.zeros(3), converged=self.converged, healthy=self.healthy)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.t_us += DT_US
            if self.c.motors_enabled and not self.c.ground_contact:  # the flight core holds on the ground
                ref = self.c.reference.preview(self.t_us * 1e-6, 0.0, 1)[0] + self.offset
                new = np.array([ref[0], ref[1], max(ref[2], 0.0)])
            else:
                new = np.array([self.pos[0], self.pos[1], max(self.pos[2] - 0.2, 0.0)])  # falls
            self.vel = (new - self.pos) / (DT_US * 1e-6)
            self.pos = new
            loop = None if self.monitor is None else self.monitor.record(self.t_us, self.skip_per_step)
            self.c.step(self.t_us, self.nav(), LinkStatus(self.plant_silence_s, self.gcs_silence_s), SensorHealth(),
                        thrust_ratio=self.thrust_ratio, loop=loop)
            self.refs.append(float(self.c.reference.preview(self.t_us * 1e-6, 0.0, 1)[0][2]))
            self.events += self.c.drain_events()

    def run_until(self, cond, timeout_s: float) -> bool:
        for _ in range(int(timeout_s / (DT_US * 1e-6))):
            self.step()
            if cond():
                return True
        return False

    def texts(self) -> list[str]:
        self.events += self.c.drain_events()
        return [e.text for e in self.events if e.kind == "statustext"]

    def boot(self) -> "Sim":
        self.step(5)
        return self


def _items(*alts_and_offsets, frame=6):
    items = []
    for seq, (north_m, east_m, alt) in enumerate(alts_and_offsets):
        lat, lon, _ = FRAME.enu_to_global_int(np.array([east_m, north_m, 0.0]), relative_alt=True)
        items.append(MissionItem(seq, frame, 16, x=lat, y=lon, z=float(alt)))
    return items


def test_arming_checks_name_the_failed_check() -> None:
    s = Sim()
    s.converged = False
    s.boot()
    d = s.c.arm()
    assert d.result == Result.DENIED and "estimator not converged" in d.reason
    assert any("estimator not converged" in t for t in s.texts())
    assert not s.c.armed
    # force arm skips the estimator check
    assert s.c.arm(force=True).ok and s.c.armed
    s.c.disarm()
    s.converged = True
    s.plant_silence_s = 5.0
    s.step()
    d = s.c.arm(force=True)
    assert d.result == Result.FAILED and "plant link" in d.reason
    s.plant_silence_s = 0.0
    s.step()
    assert s.c.set_mode(FlightMode.AUTO).result == Result.DENIED  # no mission
    assert s.c.set_mode(FlightMode.STABILIZE).result == Result.UNSUPPORTED
    s.healthy = False
    s.step()
    assert "unhealthy" in s.c.arm().reason


def test_arm_takeoff_land_auto_disarm() -> None:
    s = Sim().boot()
    assert s.c.takeoff(3.0).result == Result.DENIED  # not armed
    assert s.c.arm().ok and s.c.motors_enabled
    assert s.c.takeoff(3.0).ok and s.c.mode == FlightMode.GUIDED
    assert s.c.landed_state == LandedState.TAKEOFF
    assert s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10.0)
    assert s.pos[2] == pytest.approx(3.0, abs=0.05)
    assert s.c.takeoff(5.0).result == Result.DENIED  # already flying
    assert s.c.disarm().result == Result.DENIED  # flying, no force
    assert s.c.land().ok and s.c.mode == FlightMode.LAND
    assert s.run_until(lambda: not s.c.armed, 15.0)
    assert s.c.landed_state == LandedState.ON_GROUND and not s.c.motors_enabled
    assert "Landed" in s.texts() and any("Disarmed (landed)" in t for t in s.texts())


def test_idle_auto_disarm() -> None:
    s = Sim(FailsafeConfig(auto_disarm_idle_s=2.0)).boot()
    s.c.arm()
    assert s.run_until(lambda: not s.c.armed, 3.0)
    assert any("idle" in t for t in s.texts())


def test_px4_takeoff_mode_and_guided_goto_and_loiter() -> None:
    s = Sim().boot()
    s.c.arm()
    assert s.c.set_mode(decode_do_set_mode(1, 4, 2)).ok  # MAVSDK AUTO/TAKEOFF
    assert s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10.0)
    assert s.c.guided_target([4.0, -3.0, 5.0], 0.3).ok
    assert s.run_until(lambda: np.linalg.norm(s.pos - [4.0, -3.0, 5.0]) < 0.02, 15.0)
    assert s.c.set_mode(FlightMode.LOITER).ok
    assert s.c.guided_target([0, 0, 5], None).result == Result.DENIED  # not GUIDED
    s.step(50)
    assert np.linalg.norm(s.pos - [4.0, -3.0, 5.0]) < 0.05


def test_auto_mission_from_the_ground_items_reached_in_order_and_complete() -> None:
    s = Sim().boot()
    res = s.store.replace(_items((0, 0, 3), (3, 0, 3), (3, 3, 4)) + [MissionItem(3, 6, 21)])  # + LAND here (lat = lon = 0)
    assert res.accepted
    assert s.c.set_mode(FlightMode.AUTO).ok and not s.c.armed
    assert s.c.arm().ok  # arming in AUTO starts the mission
    assert s.c.landed_state == LandedState.TAKEOFF
    assert s.run_until(lambda: not s.c.armed, 60.0)
    reached = [e.seq for e in s.events if e.kind == "item_reached"]
    assert reached == [0, 1, 2, 3]
    assert any(e.kind == "mission_complete" for e in s.events)
    assert s.c.mission_progress()[2] == 5  # MISSION_STATE_COMPLETE
    assert np.linalg.norm(s.pos[:2] - [3.0, 3.0]) < 0.05 and s.pos[2] == 0.0


def test_mission_start_command_and_set_current_and_upload_while_flying() -> None:
    s = Sim().boot()
    s.store.replace(_items((0, 0, 3), (2, 0, 3), (4, 0, 3)))
    assert s.c.mission_start().result == Result.DENIED  # not armed
    s.c.arm()
    assert s.c.mission_start().ok and s.c.mode == FlightMode.AUTO
    assert s.run_until(lambda: 0 in [e.seq for e in s.events if e.kind == "item_reached"], 20.0)
    assert s.c.mission_flying
    # a new mission uploaded meanwhile does not change the flown trajectory
    s.store.replace(_items((0, 0, 3), (-5, 0, 3)))
    s.c.mission_changed()
    assert any("next AUTO entry" in t for t in s.texts())
    assert s.run_until(lambda: s.c.mission_progress()[2] == 5 or 2 in [e.seq for e in s.events if e.kind == "item_reached"], 30)
    assert np.linalg.norm(s.pos[:2] - [0.0, 4.0]) < 0.1  # the old mission's last point (north 4 m)


def test_plant_link_loss_cuts_motors() -> None:
    s = Sim().boot()
    s.c.arm()
    s.c.takeoff(3.0)
    s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10)
    s.plant_silence_s = 1.0
    s.step()
    assert not s.c.motors_enabled and not s.c.armed
    assert any("Plant link lost" in t for t in s.texts())
    assert s.c.system_state == 6  # EMERGENCY


def test_gcs_failsafe_only_when_enabled_and_after_a_gcs_was_seen() -> None:
    for action, expect in ((0, FlightMode.GUIDED), (GCS_ACTION_RTL, FlightMode.RTL)):
        s = Sim(FailsafeConfig(gcs_action=action, gcs_timeout_s=2.0)).boot()
        s.c.arm()
        s.c.takeoff(3.0)
        s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10)
        s.gcs_silence_s = None  # never seen: nothing happens
        s.step(10)
        assert s.c.mode == FlightMode.GUIDED
        s.gcs_silence_s = 1.0
        s.step()
        s.gcs_silence_s = 3.0
        s.step()
        assert s.c.mode == expect


def test_estimator_failsafe_lands_and_fence_rtl() -> None:
    s = Sim(FailsafeConfig(estimator_timeout_s=0.5)).boot()
    s.c.arm()
    s.c.takeoff(3.0)
    s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10)
    s.healthy = False
    s.step(30)
    assert s.c.mode == FlightMode.LAND
    assert any("estimator unhealthy" in t for t in s.texts())

    s = Sim(FailsafeConfig(fence_radius_m=5.0)).boot()
    s.c.arm()
    s.c.takeoff(3.0)
    s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10)
    assert s.c.guided_target([8.0, 0.0, 3.0]).result == Result.DENIED  # target outside the fence
    assert s.c.guided_target([4.0, 0.0, 3.0]).ok
    s.offset = np.array([3.0, 0.0, 0.0])  # the vehicle drifts (wind) beyond the fence
    assert s.run_until(lambda: s.c.mode == FlightMode.RTL, 20)
    s.offset = np.zeros(3)
    assert any("fence" in t for t in s.texts())
    assert s.run_until(lambda: not s.c.armed, 40)
    assert np.linalg.norm(s.pos[:2]) < 0.1


def test_forced_disarm_in_flight() -> None:
    s = Sim().boot()
    s.c.arm()
    s.c.takeoff(2.0)
    s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10)
    assert s.c.disarm(force=True).ok and not s.c.motors_enabled


def test_estimator_unhealthy_during_a_mission_landing_keeps_auto_and_completes() -> None:
    s = Sim(FailsafeConfig(estimator_timeout_s=0.2)).boot()
    s.store.replace(_items((0, 0, 2)) + [MissionItem(1, 6, 21)])
    s.c.set_mode(FlightMode.AUTO)
    s.c.arm()
    assert s.run_until(lambda: s.c.reference_z_now() <= 0.0 and s.pos[2] < 0.3, 40)
    s.healthy = False  # e.g. the EKF upset by the touchdown
    assert s.run_until(lambda: not s.c.armed, 20)
    assert s.c.mode == FlightMode.AUTO
    assert any(e.kind == "mission_complete" for e in s.events)
    assert "Estimator unhealthy while landing" in s.texts()


# ---- land detector, touchdown, ground contact ------------------------------------------------------


def _land_from(s: Sim, alt: float = 1.0) -> None:
    assert s.c.arm().ok and s.c.takeoff(alt).ok
    assert s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10.0)
    assert s.c.land().ok


def test_land_detector_waits_for_low_thrust_then_stops_and_disarms() -> None:
    """On the ground with the thrust still near hover (the controller has not let go): not
    landed. Thrust well below hover for land_detect_s: landed, ground contact (the flight core
    stops the rotors), disarm land_disarm_delay_s later."""
    fs = FailsafeConfig(land_detect_s=0.4, land_disarm_delay_s=1.0)
    s = Sim(fs).boot()
    _land_from(s)
    s.thrust_ratio = 1.0
    assert s.run_until(lambda: s.pos[2] == 0.0, 10.0)
    seen_expected = s.c.touchdown_expected
    s.step(int(3.0 / 0.02))
    assert s.c.landed_state == LandedState.LANDING and s.c.armed and "Landed" not in s.texts()
    assert not s.c.ground_contact and not s.c.land_suspected
    assert seen_expected  # descending below touchdown_alt_m
    s.thrust_ratio = 0.3
    s.step()
    assert s.c.land_suspected
    t0 = s.t_us
    assert s.run_until(lambda: s.c.landed_state == LandedState.ON_GROUND, 2.0)
    assert (s.t_us - t0) * 1e-6 == pytest.approx(0.4, abs=0.03)
    assert s.c.ground_contact and s.c.armed and not s.c.land_suspected and not s.c.touchdown_expected
    t1 = s.t_us
    assert s.run_until(lambda: not s.c.armed, 3.0)
    assert (s.t_us - t1) * 1e-6 == pytest.approx(1.0, abs=0.03)
    assert any("Disarmed (landed)" in t for t in s.texts())
    assert not s.c.ground_contact  # disarmed: the motors are off anyway


def test_hover_near_the_ground_is_not_a_landing() -> None:
    """Low and slow at hover thrust (GUIDED hold 0.1 m up) never counts as landed."""
    s = Sim().boot()
    assert s.c.arm().ok and s.c.takeoff(1.0).ok
    assert s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10.0)
    s.c.guided_target([0.0, 0.0, 0.1])
    s.thrust_ratio = 0.95
    s.step(int(8.0 / 0.02))
    assert s.c.landed_state == LandedState.IN_AIR and s.c.armed
    assert not s.c.ground_contact and not s.c.land_suspected


def test_landing_reference_waits_for_the_vehicle_on_the_ground() -> None:
    """The land reference never leads the (stopped) vehicle downwards by more than land_lead_m,
    however long the land detector takes (it used to run on to land_floor_m = -1 m)."""
    nav_cfg = NavigationConfig(climb_speed_m_s=1.0, land_speed_m_s=1.0, cruise_speed_m_s=2.0, accel_m_s2=2.0,
                               land_lead_m=0.3)
    s = Sim(nav_cfg=nav_cfg).boot()
    _land_from(s)
    s.thrust_ratio = 1.0  # no landing detected
    s.step(int(6.0 / 0.02))
    assert s.c.landed_state == LandedState.LANDING and s.pos[2] == 0.0
    assert min(s.refs) >= -0.3 - 1.0 * 0.02 - 1e-9  # one step of descent at most beyond the lead
    assert min(s.refs) < -0.25
    s.thrust_ratio = 0.2
    assert s.run_until(lambda: not s.c.armed, 5.0)


def test_mission_land_then_takeoff_leaves_ground_contact() -> None:
    """A mission continuing after a land item: landed (ground contact, rotors held), then the
    continuation climbs: TAKEOFF, ground contact released (the flight core spools up)."""
    s = Sim().boot()
    items = _items((0, 0, 1.0), (0, 0, 0.0), (0, 0, 1.0))
    items[1] = MissionItem(1, 6, 21, x=items[1].x, y=items[1].y, z=0.0)  # NAV_LAND
    s.store.replace(items)
    s.c.mission_changed()
    s.thrust_ratio = 0.2
    assert s.c.set_mode(FlightMode.AUTO).ok and s.c.arm().ok
    assert s.run_until(lambda: s.c.ground_contact and s.c._took_off and s.c.landed_state == LandedState.ON_GROUND
                       and s.t_us > 3e6, 20.0)
    assert s.run_until(lambda: s.c.landed_state in (LandedState.TAKEOFF, LandedState.IN_AIR), 10.0)
    assert not s.c.ground_contact and s.c.armed


# ---- control-loop overrun failsafe -------------------------------------------------------------


def _hovering(fs: FailsafeConfig) -> Sim:
    from autopilot.loop_timing import OverrunMonitor

    s = Sim(fs).boot()
    s.monitor = OverrunMonitor(1.0, fs.overrun_max_frac, fs.overrun_timeout_s)
    assert s.c.arm().ok and s.c.takeoff(3.0).ok
    assert s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10.0)
    s.step(10)
    assert s.c.loop_ok and s.c.mode == FlightMode.GUIDED
    return s


def test_an_occasional_overrun_is_reported_but_changes_nothing() -> None:
    s = _hovering(FailsafeConfig())
    s.skip_per_step = 1  # every 20 ms step one frame late: 50 % of 1 s... only for one step
    s.step()
    s.skip_per_step = 0
    assert not s.c.loop_ok
    assert any("Control loop overrun" in t for t in s.texts())
    s.step(int(1.5e6 / DT_US))  # the window forgets it
    assert s.c.loop_ok and s.c.mode == FlightMode.GUIDED
    assert any("keeps up again" in t for t in s.texts())
    assert s.c.system_state.name == "ACTIVE"


def test_sustained_overrun_holds_then_lands_and_disarms_where_it_was() -> None:
    s = _hovering(FailsafeConfig(overrun_max_frac=0.2, overrun_timeout_s=1.0, overrun_hold_s=2.0))
    where = s.pos.copy()
    s.skip_per_step = 2  # 2 of every 3 frames skipped
    assert s.run_until(lambda: s.c.mode == FlightMode.BRAKE, 3.0)
    assert s.c.system_state.name == "CRITICAL"
    assert any("Failsafe: control loop overrun -> BRAKE" in t for t in s.texts())
    t_brake = s.t_us
    assert s.run_until(lambda: s.c.mode == FlightMode.LAND, 3.0)
    assert (s.t_us - t_brake) * 1e-6 == pytest.approx(2.0, abs=0.05)
    assert any("still overrunning -> LAND" in t for t in s.texts())
    assert s.run_until(lambda: not s.c.armed, 20.0)
    assert np.linalg.norm(s.pos[:2] - where[:2]) < 0.05  # landed below where it was, never climbed
    assert max(s.refs[-int(25e6 / DT_US):]) <= where[2] + 1e-6


def test_overrun_failsafe_recovery_during_the_hold_keeps_holding() -> None:
    s = _hovering(FailsafeConfig(overrun_timeout_s=0.5, overrun_hold_s=3.0))
    s.skip_per_step = 2
    assert s.run_until(lambda: s.c.mode == FlightMode.BRAKE, 3.0)
    s.skip_per_step = 0
    s.step(int(4e6 / DT_US))
    assert s.c.mode == FlightMode.BRAKE and s.c.armed and s.c.loop_ok
    assert any("loop recovered, holding position" in t for t in s.texts())


def test_overrun_action_report_only_and_land() -> None:
    from autopilot.failsafe_config import OVERRUN_ACTION_LAND, OVERRUN_ACTION_REPORT

    s = _hovering(FailsafeConfig(overrun_action=OVERRUN_ACTION_REPORT, overrun_timeout_s=0.5))
    s.skip_per_step = 3
    s.step(int(3e6 / DT_US))
    assert s.c.mode == FlightMode.GUIDED and not s.c.loop_ok
    s = _hovering(FailsafeConfig(overrun_action=OVERRUN_ACTION_LAND, overrun_timeout_s=0.5))
    s.skip_per_step = 3
    assert s.run_until(lambda: s.c.mode == FlightMode.LAND, 3.0)


def test_arming_refused_while_the_control_loop_overruns() -> None:
    from autopilot.loop_timing import OverrunMonitor

    s = Sim().boot()
    s.monitor = OverrunMonitor()
    s.skip_per_step = 1
    s.step()
    d = s.c.arm()
    assert not d.ok and "control loop overrunning" in d.reason and not s.c.armed
    s.skip_per_step = 0
    s.step(int(1.2e6 / DT_US))  # a clean second
    assert s.c.arm().ok


# ---- mode entry table ---------------------------------------------------------------------------

#: The trajectory each mode action flies when entered in flight (AUTO needs a mission: below).
ACTION_KIND = {ModeAction.HOLD_SMOOTH: TrajectoryKind.HOLD, ModeAction.HOLD_HERE: TrajectoryKind.HOLD,
               ModeAction.LAND: TrajectoryKind.LAND, ModeAction.RTL: TrajectoryKind.RTL}


@pytest.mark.parametrize("mode", [m for m, a in MODE_ACTION.items() if a is not ModeAction.MISSION])
def test_entering_a_mode_in_flight_flies_its_action(mode: FlightMode) -> None:
    s = Sim().boot()
    assert s.c.arm().ok and s.c.takeoff(3.0).ok
    assert s.run_until(lambda: s.c.landed_state == LandedState.IN_AIR, 10.0)
    assert s.c.guided_target([3.0, 0.0, 3.0]).ok
    s.step(25)  # moving at cruise speed
    if mode == FlightMode.GUIDED:  # GUIDED again would change nothing: come from LOITER's braking
        assert s.c.set_mode(FlightMode.LOITER).ok
    assert s.c.set_mode(mode).ok and s.c.mode == mode
    assert s.c.reference.kind == ACTION_KIND[MODE_ACTION[mode]]
    moving = float(np.linalg.norm(s.c.reference.state(s.t_us * 1e-6).vel_enu_m_s))
    if MODE_ACTION[mode] is ModeAction.HOLD_HERE:
        assert moving == 0.0  # held where entered
    elif MODE_ACTION[mode] is ModeAction.HOLD_SMOOTH:
        assert moving > 0.5  # brakes from the current speed
    s.events += s.c.drain_events()
    mode_events = [e for e in s.events if e.kind == EventKind.MODE]
    assert mode_events[-1].text == mode.name and mode_events[-1].kind == "mode"  # StrEnum: the wire name


def test_rtl_on_the_ground_lands_and_auto_entry_starts_the_mission() -> None:
    s = Sim().boot()
    s.store.replace(_items((0, 0, 2), (2, 0, 2)))
    assert s.c.arm().ok
    assert s.c.set_mode(FlightMode.RTL).ok and s.c.reference.kind == TrajectoryKind.LAND
    assert s.c.set_mode(FlightMode.AUTO).ok and s.c.reference.kind == TrajectoryKind.MISSION
    ref = s.c.reference
    assert s.c.set_mode(FlightMode.AUTO).ok and s.c.reference is ref  # re-entry keeps flying it
