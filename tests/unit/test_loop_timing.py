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
