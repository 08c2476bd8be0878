"""The land detector on its own: conditions, timing, the on-ground phase (disarm delays, a
mission that continues after a land item)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autopilot.commander import DisarmReason, LandDetector, LandedState, LandInputs
from autopilot.failsafe_config import FailsafeConfig

CFG = FailsafeConfig(land_detect_s=0.4, land_disarm_delay_s=1.0, auto_disarm_idle_s=5.0)
DT = 0.02


def _inputs(t_s: float, **kw) -> LandInputs:
    base = dict(t_s=t_s, alt_m=0.0, vel_m_s=np.zeros(3), ref_z_m=-0.3, thrust_ratio=0.2, landing_mode=True,
                guided=False, mission_continues=False, took_off=True, armed_at_s=0.0)
    base.update(kw)
    return LandInputs(**base)


def _run(det: LandDetector, state: LandedState, t0: float, t1: float, **kw):
    """Step from t0 to t1 (s); every verdict."""
    out = []
    for t in np.arange(t0, t1 + 1e-9, DT):
        v = det.update(CFG, state, _inputs(float(t), **kw))
        state = v.state
        out.append((float(t), v))
    return out


def test_touchdown_after_land_detect_s_then_disarm_after_the_delay() -> None:
    det = LandDetector()
    assert det.update(CFG, LandedState.LANDING, _inputs(0.0)).state == LandedState.LANDING
    assert det.suspected(LandedState.LANDING)
    verdicts = _run(det, LandedState.LANDING, DT, 2.0)
    touch = [t for t, v in verdicts if v.touchdown]
    assert touch == [pytest.approx(0.4)]
    assert verdicts[-1][1].state == LandedState.ON_GROUND and not det.suspected(LandedState.ON_GROUND)
    disarms = [(t, v.disarm) for t, v in verdicts if v.disarm is not None]
    assert disarms[0] == (pytest.approx(1.4), DisarmReason.LANDED)


def test_each_condition_is_needed() -> None:
    for kw in (dict(alt_m=CFG.landed_alt_m + 0.01), dict(vel_m_s=np.array([0.0, 0.0, -CFG.landed_speed_m_s - 0.01])),
               dict(vel_m_s=np.array([CFG.land_xy_speed_m_s + 0.01, 0.0, 0.0])), dict(ref_z_m=0.06),
               dict(thrust_ratio=CFG.land_thr_frac + 0.01)):
        det = LandDetector()
        verdicts = _run(det, LandedState.IN_AIR, 0.0, 3.0, **kw)
        assert all(v.state != LandedState.ON_GROUND for _, v in verdicts), kw
        assert not det.suspected(LandedState.IN_AIR)
    # unknown thrust: the thrust condition is skipped
    assert any(v.touchdown for _, v in _run(LandDetector(), LandedState.IN_AIR, 0.0, 1.0, thrust_ratio=None))


def test_suspected_while_the_conditions_hold_and_reset_when_they_break() -> None:
    det = LandDetector()
    det.update(CFG, LandedState.LANDING, _inputs(0.0))
    assert det.suspected(LandedState.LANDING)
    det.update(CFG, LandedState.LANDING, _inputs(0.2, thrust_ratio=1.0))
    assert not det.suspected(LandedState.LANDING)
    # the timer restarts: 0.4 s from here
    verdicts = _run(det, LandedState.LANDING, 0.3, 1.0)
    assert [t for t, v in verdicts if v.touchdown] == [pytest.approx(0.7)]


def test_mode_transitions_takeoff_in_air_landing() -> None:
    det = LandDetector()
    high = dict(alt_m=1.0, ref_z_m=1.0, landing_mode=False)
    assert det.update(CFG, LandedState.TAKEOFF, _inputs(0.0, **high)).state == LandedState.IN_AIR
    assert det.update(CFG, LandedState.TAKEOFF, _inputs(0.0, guided=True, **high)).state == LandedState.TAKEOFF
    assert det.update(CFG, LandedState.IN_AIR, _inputs(0.0, alt_m=1.0, ref_z_m=1.0)).state == LandedState.LANDING


def test_idle_disarm_only_without_a_takeoff() -> None:
    det = LandDetector()
    verdicts = _run(det, LandedState.ON_GROUND, 0.0, 6.0, took_off=False, armed_at_s=0.5)
    first = next(t for t, v in verdicts if v.disarm is not None)
    assert first == pytest.approx(5.5)
    assert verdicts[-1][1].disarm == DisarmReason.IDLE
    no_idle = dataclasses.replace(CFG, auto_disarm_idle_s=0.0)
    det = LandDetector()
    assert det.update(no_idle, LandedState.ON_GROUND, _inputs(100.0, took_off=False)).disarm is None


def test_a_continuing_mission_waits_on_the_ground_then_takes_off_again() -> None:
    det = LandDetector()
    verdicts = _run(det, LandedState.ON_GROUND, 0.0, 3.0, mission_continues=True, ref_z_m=0.0)
    assert all(v.state == LandedState.ON_GROUND and v.disarm is None for _, v in verdicts)
    v = det.update(CFG, LandedState.ON_GROUND, _inputs(3.1, mission_continues=True, ref_z_m=0.25))
    assert v.state == LandedState.TAKEOFF and det.since_s is None


def test_a_thrust_only_descent_lands_without_waiting_for_the_reference() -> None:
    """IMU failed: the vehicle sinks on thrust alone, below a LAND reference still high above it;
    the other conditions still apply (a reference above alone keeps it flying otherwise)."""
    above = dict(ref_z_m=1.5)
    assert not any(v.touchdown for _, v in _run(LandDetector(), LandedState.LANDING, 0.0, 3.0, **above))
    verdicts = _run(LandDetector(), LandedState.LANDING, 0.0, 3.0, thrust_only_descent=True, **above)
    touch = [t for t, v in verdicts if v.touchdown]
    assert touch == [pytest.approx(CFG.land_detect_s)]
    for kw in (dict(alt_m=CFG.landed_alt_m + 0.01), dict(vel_m_s=np.array([0.0, 0.0, -CFG.landed_speed_m_s - 0.01])),
               dict(thrust_ratio=CFG.land_thr_frac + 0.01)):
        assert not any(v.touchdown for _, v in _run(LandDetector(), LandedState.LANDING, 0.0, 3.0,
                                                    thrust_only_descent=True, **above, **kw)), kw
