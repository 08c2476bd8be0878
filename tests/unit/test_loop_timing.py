"""Backlog planning and overrun accounting of the control loop (autopilot.loop_timing)."""

from __future__ import annotations

import pytest

from autopilot.loop_timing import OverrunLevel, OverrunMonitor, plan_backlog


def test_plan_backlog_controls_the_newest_and_estimates_the_rest() -> None:
    plan = plan_backlog([1])
    assert plan.control == 1 and plan.estimate_only == () and plan.dropped == 0 and plan.skipped == 0
    plan = plan_backlog([1, 2, 3, 4], max_catchup=8)
    assert plan.control == 4 and plan.estimate_only == (1, 2, 3) and plan.dropped == 0 and plan.skipped == 3
    plan = plan_backlog(list(range(20)), max_catchup=5)
    assert plan.control == 19 and plan.estimate_only == (14, 15, 16, 17, 18)
    assert plan.dropped == 14 and plan.skipped == 19
    with pytest.raises(ValueError):
        plan_backlog([])


def test_overrun_monitor_levels_over_a_sliding_window() -> None:
    m = OverrunMonitor(window_s=1.0, max_fraction=0.2, sustain_s=0.5)
    t = 0
    for _ in range(250):  # 1 s of frames, all served
        t += 4000
        assert m.record(t, 0).level == OverrunLevel.OK
    t += 4000
    st = m.record(t, 1, step_s=0.012)
    assert st.level == OverrunLevel.OVERRUN and st.skipped_window == 1 and st.worst_step_s == 0.012
    # every other frame skipped: 50 % > 20 %, sustained after 0.5 s
    levels = []
    for _ in range(200):
        t += 8000
        levels.append(m.record(t, 1).level)
    first_sustained = levels.index(OverrunLevel.SUSTAINED)
    assert 0.45 <= first_sustained * 0.008 <= 0.9
    assert m.skipped_total == 201
    # served again: OVERRUN while the window still holds skips, then OK
    for _ in range(200):
        t += 4000
        st = m.record(t, 0)
    assert st.level == OverrunLevel.OVERRUN and st.window_fraction < 0.2
    for _ in range(100):
        t += 4000
        st = m.record(t, 0)
    assert st.level == OverrunLevel.OK and st.window_fraction == 0.0


def test_overrun_monitor_survives_a_clock_reset() -> None:
    m = OverrunMonitor()
    for k in range(1, 100):
        m.record(k * 4000, 1)
    st = m.record(4000, 0)  # plant restarted: time went back
    assert st.skipped_window == 0 and st.level == OverrunLevel.OK


def test_speedup_monitor_reports_a_slow_lockstep_run_and_its_recovery() -> None:
    from autopilot.loop_timing import SpeedupMonitor

    m = SpeedupMonitor(threshold=0.9, samples=3)
    assert m.update(True, 20.0, 19.0) is None
    assert m.update(True, 20.0, 12.0) is None and m.update(True, 20.0, 12.0) is None
    text = m.update(True, 20.0, 12.5)
    assert text is not None and "x12.50 of x20" in text and m.slow
    assert m.update(True, 20.0, 12.0) is None  # said once
    assert "back" in m.update(True, 20.0, 19.5)
    assert not m.slow
    # unpaced (requested 0) and free-running runs are never slow
    for _ in range(5):
        assert m.update(True, 0.0, 3.0) is None
        assert m.update(False, 1.0, 0.5) is None


def test_sys_status_control_health_follows_the_loop() -> None:
    from autopilot.mavlink.telemetry import SENSOR_BITS, HealthFlags, TelemetryBuilder, VehicleSnapshot
    from autopilot.geodesy import HomeGeodesy

    b = TelemetryBuilder(HomeGeodesy(47.0, 8.0, 400.0))
    ctl = SENSOR_BITS["rate_ctl"] | SENSOR_BITS["att_ctl"] | SENSOR_BITS["z_ctl"] | SENSOR_BITS["xy_ctl"]
    _, _, ok = b.sensor_bits(VehicleSnapshot(t_us=0, armed=True, health=HealthFlags()))
    _, _, late = b.sensor_bits(VehicleSnapshot(t_us=0, armed=True, health=HealthFlags(control_loop_ok=False)))
    assert ok & ctl == ctl and late & ctl == 0
    assert late & SENSOR_BITS["ahrs"]  # the estimate itself is fine
