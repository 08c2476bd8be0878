"""The failsafe checks on their own, against a plain view of the vehicle: which actions each
returns, in order, and that each fires once per occurrence."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from autopilot.commander import Disarm, DisarmReason, EnterMode, Failsafes, LinkStatus, Say, Severity, fence_breached
from autopilot.failsafe_config import GCS_ACTION_LAND, GCS_ACTION_LOITER, OVERRUN_ACTION_LAND, FailsafeConfig
from autopilot.loop_timing import OverrunLevel, OverrunStatus
from autopilot.modes import FlightMode
from autopilot.estimator_interface import NavState


@dataclasses.dataclass
class View:
    """A vehicle as the failsafes read it."""

    fs: FailsafeConfig = dataclasses.field(default_factory=FailsafeConfig)
    t_s: float = 10.0
    armed: bool = True
    flying: bool = True
    mode: FlightMode = FlightMode.GUIDED
    link: LinkStatus = dataclasses.field(default_factory=LinkStatus)
    nav: NavState | None = None
    pos_m: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 3.0]))
    ref_z_m: float = 3.0

    def reference_z_now(self) -> float:
        return self.ref_z_m


def _nav(healthy: bool) -> NavState:
    return NavState(0, np.zeros(3), np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                    converged=True, healthy=healthy)


def _kinds(actions) -> list[type]:
    return [type(a) for a in actions]


def test_plant_link_lost_in_flight_cuts_the_motors_once_and_restores() -> None:
    f, v = Failsafes(), View(link=LinkStatus(plant_silence_s=1.0))
    actions = f.plant(v)
    assert _kinds(actions) == [Say, Disarm] and actions[1].reason == DisarmReason.PLANT_LINK_LOST
    assert actions[0].severity == Severity.CRITICAL and f.emergency
    assert f.plant(v) == []  # latched
    v.link, v.nav = LinkStatus(), _nav(True)
    assert f.plant(v) == [Say("Plant link restored", Severity.NOTICE)] and not f.emergency
    f2 = Failsafes()
    assert f2.plant(View(armed=False, flying=False, link=LinkStatus(math.inf))) == [
        Say("Plant link: no sensor data yet (is the plant running?)", Severity.WARNING)]


def test_estimator_failsafe_after_the_timeout_unless_already_landing() -> None:
    fs = FailsafeConfig(estimator_timeout_s=0.5)
    f, v = Failsafes(), View(fs=fs)
    assert f.estimator(v, _nav(False)) == []
    v.t_s += 0.5
    actions = f.estimator(v, _nav(False))
    assert actions == [Say("Failsafe: estimator unhealthy -> LAND", Severity.CRITICAL),
                       EnterMode(FlightMode.LAND, "estimator failsafe")]
    assert f.critical and f.estimator(v, _nav(False)) == []
    assert f.estimator(v, _nav(True)) == [] and not f.critical
    f, v = Failsafes(), View(fs=fs, ref_z_m=-0.5)  # descending onto the ground already
    f.estimator(v, _nav(False))
    v.t_s += 1.0
    assert f.estimator(v, _nav(False)) == [Say("Estimator unhealthy while landing", Severity.WARNING)]


def test_fence_breach_rtl_once_and_not_from_a_landing_mode() -> None:
    fs = FailsafeConfig(fence_radius_m=5.0, fence_alt_max_m=10.0)
    assert fence_breached(fs, np.array([4.0, 3.1, 0.0])) and not fence_breached(fs, np.array([3.0, 4.0, 10.0]))
    f, v = Failsafes(), View(fs=fs, pos_m=np.array([6.0, 0.0, 3.0]))
    assert _kinds(f.fence(v)) == [Say, EnterMode] and f.fence(v) == []
    v.pos_m = np.zeros(3)
    assert f.fence(v) == [] and not f.latch.fence_triggered
    v.pos_m, v.mode = np.array([0.0, 0.0, 11.0]), FlightMode.LAND
    assert f.fence(v) == [Say("Failsafe: fence breach (altitude 11.0 m), already in LAND", Severity.CRITICAL)]


def test_gcs_failsafe_actions_table() -> None:
    for action, mode in ((GCS_ACTION_LAND, FlightMode.LAND), (GCS_ACTION_LOITER, FlightMode.LOITER), (99, FlightMode.RTL)):
        f = Failsafes()
        v = View(fs=FailsafeConfig(gcs_action=action, gcs_timeout_s=2.0), link=LinkStatus(0.0, 3.0))
        assert f.gcs(v)[-1] == EnterMode(mode, "GCS failsafe")
        v.link = LinkStatus(0.0, 0.5)
        assert f.gcs(v) == [Say("GCS link restored", Severity.NOTICE)]
    # RTL while in LAND: keep landing
    f = Failsafes()
    v = View(fs=FailsafeConfig(gcs_action=1, gcs_timeout_s=2.0), link=LinkStatus(0.0, 3.0), mode=FlightMode.LAND)
    assert _kinds(f.gcs(v)) == [Say]


def _loop(level: OverrunLevel) -> OverrunStatus:
    return OverrunStatus(level=level, skipped_window=10, window_fraction=0.2, worst_step_s=0.05,
                         skipped_total=10)


def test_overrun_land_action_and_recovery_report() -> None:
    f, v = Failsafes(), View(fs=FailsafeConfig(overrun_action=OVERRUN_ACTION_LAND))
    actions = f.overrun(v, _loop(OverrunLevel.SUSTAINED))
    assert _kinds(actions) == [Say, Say, EnterMode] and actions[2] == EnterMode(FlightMode.LAND, "overrun failsafe")
    assert not f.loop_ok and f.critical
    assert f.overrun(v, _loop(OverrunLevel.OK)) == [Say("Control loop keeps up again", Severity.NOTICE)]
    assert f.loop_ok and not f.critical


def test_lockstep_plant_silence_is_a_pause_then_gone_after_its_own_timeout() -> None:
    """A lockstep plant's silence stops simulated time for the vehicle too: reported and waited
    for (no motor cut, which would drop the vehicle at the next frame), until
    ``plant_lockstep_timeout_s`` of silence says the plant is gone."""
    fs = FailsafeConfig(plant_timeout_s=0.5, plant_lockstep_timeout_s=20.0)
    f, v = Failsafes(), View(fs=fs, armed=True, flying=True, nav=_nav(True))
    v.link = LinkStatus(2.0, None, True)
    assert f.plant(v) == [Say("Plant link silent 2.0 s: lockstep paused", Severity.WARNING)]
    v.link = LinkStatus(10.0, None, True)
    assert f.plant(v) == [] and not f.emergency
    v.link = LinkStatus(0.0, None, True)
    assert f.plant(v) == [Say("Plant link back: lockstep simulation resumed", Severity.NOTICE)]
    v.link = LinkStatus(21.0, None, True)
    acts = f.plant(v)
    assert _kinds(acts) == [Say, Disarm] and "motors cut" in acts[0].text and f.emergency
    v.link = LinkStatus(0.6, None, False)  # a free-running plant: the short timeout cuts at once
    f2 = Failsafes()
    assert _kinds(f2.plant(v)) == [Say, Disarm]


def test_a_gone_plant_is_lost_at_once_lockstep_or_not_and_restored_when_frames_return() -> None:
    """The plant's liveliness token went while its frames arrived (``LinkStatus.plant_gone``):
    the process is gone, so its silence is not waited for as a lockstep pause."""
    fs = FailsafeConfig(plant_timeout_s=0.5, plant_lockstep_timeout_s=20.0)
    f, v = Failsafes(), View(fs=fs, armed=True, flying=True, nav=_nav(True))
    v.link = LinkStatus(0.05, None, True, plant_gone=True)
    acts = f.plant(v)
    assert _kinds(acts) == [Say, Disarm] and acts[0] == Say("Plant link lost: plant gone, motors cut",
                                                            Severity.CRITICAL)
    assert acts[1] == Disarm(DisarmReason.PLANT_LINK_LOST) and f.emergency
    v.link = LinkStatus(3.0, None, True, plant_gone=True)
    assert f.plant(v) == []  # reported once
    v.link = LinkStatus(3.0, None, True)  # a new plant's token: its frames are not there yet
    assert f.plant(v) == []
    v.link = LinkStatus(0.0, None, True)
    assert f.plant(v) == [Say("Plant link restored", Severity.NOTICE)] and not f.emergency
    # disarmed: only reported
    f2, v2 = Failsafes(), View(fs=fs, armed=False, flying=False, nav=_nav(True))
    v2.link = LinkStatus(0.0, None, False, plant_gone=True)
    assert f2.plant(v2) == [Say("Plant link lost: plant gone", Severity.WARNING)]
    # a token never seen or present: the silence rules alone, as before
    f3, v3 = Failsafes(), View(fs=fs, armed=True, flying=True, nav=_nav(True))
    v3.link = LinkStatus(2.0, None, True, plant_gone=False)
    assert f3.plant(v3) == [Say("Plant link silent 2.0 s: lockstep paused", Severity.WARNING)]
