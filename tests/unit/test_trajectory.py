"""Trajectory generator: continuity, speed, the helix, takeoff/land/RTL, progress, preview."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import example, given, HealthCheck, settings
from hypothesis import strategies as st

from autopilot.navigation.config import NavigationConfig
from autopilot.geodesy import HomeGeodesy
from autopilot.navigation.mission import (
    CMD_DO_CHANGE_SPEED,
    CMD_NAV_TAKEOFF,
    CMD_NAV_WAYPOINT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_LOCAL_ENU,
    FRAME_MISSION,
    MissionItem,
    MissionStore,
    PlanStep,
    StepKind,
)
from autopilot.navigation.reference import ReferenceSource
from autopilot.navigation.paths import HermitePath
from autopilot.navigation.speed_profile import SpeedProfile
from autopilot.navigation.trajectory import (
    GotoSource,
    HoldSource,
    MissionTrajectory,
    land_trajectory,
    rtl_trajectory,
    takeoff_trajectory,
)

CFG = NavigationConfig()
FRAME = HomeGeodesy(47.397742, 8.545594, 488.0)
HELIX_SPEED = math.hypot(0.5, 0.1)
START_ALT = 5.0


def helix(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, float)
    return np.stack([np.cos(t / 2), np.sin(t / 2), START_ALT + t / 10], axis=-1)


def wp(p, seq: int = 0, **kw) -> PlanStep:
    return PlanStep(seq, StepKind.WAYPOINT, tuple(float(v) for v in p), **kw)


def run(traj, t_end: float, dt: float = 0.02, follow: bool = True, landed_below: float = -0.3):
    """Step the trajectory as the flight core would with a perfectly tracking vehicle."""
    t, events, current = 0.0, [], []
    ts, ps, vs = [], [], []
    while t <= t_end and not traj.complete:
        s = traj.state(t)
        ts.append(t), ps.append(s.pos_enu_m), vs.append(s.vel_enu_m_s)
        pos = s.pos_enu_m if follow else None
        for seq in traj.update(t, pos, landed=bool(s.pos_enu_m[2] < landed_below)):
            events.append((t, seq))
        current.append(traj.current_seq)
        t = round(t + dt, 9)
    return np.array(ts), np.array(ps), np.array(vs), events, current


# ---- building blocks --------------------------------------------------------------------------------


def test_speed_profile_is_smooth_and_reaches_cruise() -> None:
    prof = SpeedProfile([3.0, 2.0, 4.0], [1.0, 0.4, 1.0], accel_m_s2=0.5)
    tau = np.linspace(-1.0, prof.duration_s + 1.0, 20001)
    s, v, a = prof.evaluate(tau)
    dt = tau[1] - tau[0]
    assert s[0] == 0.0 and s[-1] == pytest.approx(9.0, abs=1e-9)
    assert np.all(np.diff(s) >= -1e-12)
    assert np.max(np.abs(np.diff(v))) < 0.5 * dt * 1.01 + 1e-9  # continuous speed, |a| <= 0.5
    assert np.max(np.abs(a)) <= 0.5 + 1e-9
    assert np.max(np.abs(np.diff(a))) < 0.01  # continuous acceleration
    np.testing.assert_allclose(np.gradient(s, dt)[1:-1], v[1:-1], atol=1e-4)
    assert v.max() == pytest.approx(1.0, abs=1e-9)
    # the slow middle zone is flown at its limit
    t_mid = prof.time_at(np.array([4.0]))[0]
    assert prof.evaluate(np.array([t_mid]))[1][0] == pytest.approx(0.4, abs=1e-9)


def test_short_leg_is_a_smooth_triangle() -> None:
    prof = SpeedProfile([0.1], [5.0], accel_m_s2=1.0)
    s, v, _ = prof.evaluate(np.linspace(0.0, prof.duration_s, 1001))
    assert s[-1] == pytest.approx(0.1) and v.max() < 5.0 and v[-1] == 0.0


def test_hermite_path_is_arc_length_parametrized() -> None:
    pts = np.array([[0, 0, 0], [1, 0.2, 0], [2, 1.5, 0.5], [2.5, 3, 1.0], [4, 3.2, 1.0]], float)
    path = HermitePath.catmull_rom(pts)
    s = np.linspace(0.0, path.length_m, 4001)
    p, v, a = path.evaluate(s, np.ones_like(s), np.zeros_like(s))
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    np.testing.assert_allclose(step, s[1] - s[0], rtol=1e-4)  # unit speed
    np.testing.assert_allclose(path.evaluate(path.seg_start_s, np.zeros(5), np.zeros(5))[0], pts, atol=1e-9)
    line = HermitePath.line(np.zeros(3), np.array([3.0, 4.0, 0.0]))
    assert line.length_m == pytest.approx(5.0, abs=1e-12)
    q = line.evaluate(np.array([2.5]), np.ones(1), np.zeros(1))[0][0]
    np.testing.assert_allclose(q, [1.5, 2.0, 0.0], atol=1e-12)


# ---- helix -----------------------------------------------------------------------------------------


def helix_mission(spacing_s: float, turns: float = 2.0, through_geodesy: bool = True) -> list[PlanStep]:
    """The ground-station helix: DO_CHANGE_SPEED, takeoff, waypoints every ``spacing_s``, through
    MISSION_ITEM_INT quantisation and the mission store (as uploaded)."""
    t = np.arange(0.0, turns * 4 * math.pi + 1e-9, spacing_s)
    items = [MissionItem(0, FRAME_MISSION, CMD_DO_CHANGE_SPEED, param1=1, param2=HELIX_SPEED),
             MissionItem(1, FRAME_GLOBAL_RELATIVE_ALT_INT, CMD_NAV_TAKEOFF, z=START_ALT)]
    for p in helix(t):
        if through_geodesy:
            lat, lon, alt = FRAME.enu_to_global_int(p, relative_alt=True)
            items.append(MissionItem(len(items), FRAME_GLOBAL_RELATIVE_ALT_INT, CMD_NAV_WAYPOINT, x=lat, y=lon,
                                     z=float(np.float32(alt))))
        else:
            items.append(MissionItem(len(items), FRAME_LOCAL_ENU, CMD_NAV_WAYPOINT, x=p[0], y=p[1], z=p[2],
                                     int_encoding=False))
    store = MissionStore(FRAME, CFG)
    assert store.replace(items).accepted
    return list(store.remaining_steps())


@pytest.mark.parametrize("spacing_s", [0.5, 1.0])
def test_helix_waypoints_give_the_helix_within_1cm_at_constant_speed(spacing_s: float) -> None:
    steps = helix_mission(spacing_s)
    traj = MissionTrajectory(steps, CFG, 0.0, [1.0, 0.0, 0.0], on_ground=True)
    # Start on the ground below the first waypoint: climb, then one spline leg (no stops).
    legs = traj._tl.legs
    assert len(legs) == 3 and len(legs[1].markers) == len(steps) - 2
    t0 = legs[0].duration_s
    t_chain = legs[1].duration_s
    tt = np.linspace(t0, t0 + t_chain, 6001)
    pos, vel, _ = traj._tl.evaluate(tt)
    # geometric distance to the true helix
    dense = helix(np.linspace(-0.5, 8 * math.pi + 0.5, 40001))
    inner = (tt > t0 + 3.0) & (tt < t0 + t_chain - 3.0)  # away from the start/stop ramps
    d = np.array([np.min(np.linalg.norm(dense - p, axis=1)) for p in pos[::10]])
    assert d.max() < 0.01, d.max()
    speed = np.linalg.norm(vel, axis=1)
    np.testing.assert_allclose(speed[inner], HELIX_SPEED, atol=1e-6)  # constant, no stop at waypoints
    # Timing: after the start ramp the reference runs on the helix clock with a constant offset.
    t_helix = np.arctan2(pos[inner, 1], pos[inner, 0])
    offset = np.unwrap(t_helix) * 2.0 - (tt[inner] - t0)
    assert np.ptp(offset) < 0.01 / HELIX_SPEED * 2.0 + 0.01


def test_helix_reference_within_1cm_of_helix_at_the_paper_timing() -> None:
    steps = helix_mission(1.0, turns=1.0, through_geodesy=True)
    traj = MissionTrajectory(steps, CFG, 0.0, [1.0, 0.0, START_ALT], on_ground=False)
    legs = traj._tl.legs
    assert len(legs) == 3  # takeoff (already there), chain, final hold
    ramp = 1.5 * HELIX_SPEED / CFG.accel_m_s2
    lag = ramp / 2.0  # a smoothstep ramp from rest lags the helix clock by half its duration
    n = int(legs[1].duration_s / 0.05)
    tt = 0.05 * np.arange(n)
    pos = traj.preview(0.0, 0.05, n)
    inner = (tt > ramp + 0.5) & (tt < legs[1].duration_s - ramp - 0.5)
    err = np.linalg.norm(pos - helix(tt - lag), axis=1)[inner]
    assert err.max() < 0.01, err.max()


# ---- continuity over a full mission ---------------------------------------------------------------


def mixed_steps() -> list[PlanStep]:
    return [
        PlanStep(0, StepKind.CHANGE_SPEED, speed_m_s=1.0),
        PlanStep(1, StepKind.TAKEOFF, (math.nan, math.nan, 2.0)),
        wp((2, 0, 2), 2),
        wp((4, 0.5, 2.2), 3),
        PlanStep(4, StepKind.CHANGE_SPEED, speed_m_s=0.5),
        wp((6, 1.5, 2.2), 4 + 1),
        wp((6, 5, 2.2), 6, hold_s=1.5),  # sharp corner before it, hold at it
        PlanStep(7, StepKind.LOITER_TIME, (3.0, 5.0, 3.0), hold_s=2.0),
        PlanStep(8, StepKind.LAND, (0.0, 5.0, 0.0)),
    ]


def test_mission_reference_is_continuous_and_progress_is_ordered() -> None:
    traj = MissionTrajectory(mixed_steps(), CFG, 0.0, [0.0, 0.0, 0.0], on_ground=True)
    ts, ps, vs, events, current = run(traj, 120.0, dt=0.01)
    assert traj.complete
    dt = 0.01
    dp = np.linalg.norm(np.diff(ps, axis=0), axis=1)
    dv = np.linalg.norm(np.diff(vs, axis=0), axis=1)
    assert dp.max() <= 1.0 * dt + 1e-6  # position continuous, never above the top speed
    land_end = int(np.argmax(ps[:, 2] < -0.3))  # touchdown (the velocity stops there)
    assert dv[: land_end - 1].max() < 3.0 * CFG.accel_m_s2 * dt  # velocity continuous
    assert [seq for _, seq in events] == [0, 1, 2, 3, 4, 5, 6, 7, 8]
    assert current[0] == 1 and current[-1] == 8
    assert all(b >= a for a, b in zip(current, current[1:]))
    speed = np.linalg.norm(vs, axis=1)
    assert speed.max() == pytest.approx(1.0, abs=1e-6)
    # After the DO_CHANGE_SPEED at seq 4 (applies from waypoint 3) the speed is 0.5.
    t3 = next(t for t, s in events if s == 3)
    t5 = next(t for t, s in events if s == 5)
    seg = (ts > t3 + 1.6) & (ts < t5 - 1.6)
    np.testing.assert_allclose(speed[seg], 0.5, atol=1e-6)
    # Hold 1.5 s at waypoint 6 and 2 s loiter at 7: the reference stands still.
    t6 = next(t for t, s in events if s == 6)
    still = (ts > t6) & (ts < t6 + 1.5)
    assert np.ptp(ps[still], axis=0).max() < 1e-9
    t7 = next(t for t, s in events if s == 7)
    assert np.ptp(ps[(ts > t7) & (ts < t7 + 2.0)], axis=0).max() < 1e-9
    np.testing.assert_allclose(ps[np.searchsorted(ts, t7 + 1.0)], [3.0, 5.0, 3.0], atol=1e-9)


def test_sharp_corners_stop_and_legs_are_straight() -> None:
    square = [wp((5, 0, 2), 0), wp((5, 5, 2), 1), wp((0, 5, 2), 2), wp((0, 0, 2), 3)]
    traj = MissionTrajectory(square, CFG, 0.0, [0.0, 0.0, 2.0])
    ts, ps, vs, events, _ = run(traj, 200.0)
    assert [s for _, s in events] == [0, 1, 2, 3]
    # The path is the polyline: one coordinate is always on a side of the square.
    on_side = np.minimum.reduce([np.abs(ps[:, 0] - 5), np.abs(ps[:, 1] - 5), np.abs(ps[:, 0]), np.abs(ps[:, 1])])
    assert on_side.max() < 1e-9
    speed = np.linalg.norm(vs, axis=1)
    for t_evt, _ in events[:-1]:  # at rest at each corner
        assert speed[np.searchsorted(ts, t_evt) - 1] < 0.05
    assert speed.max() == pytest.approx(CFG.cruise_speed_m_s, abs=1e-6)


def test_gentle_turns_are_flown_through() -> None:
    pts = [(3, 0, 2), (6, 1, 2), (9, 3, 2), (12, 6, 2)]
    traj = MissionTrajectory([wp(p, i) for i, p in enumerate(pts)], CFG, 0.0, [0.0, 0.0, 2.0])
    assert len(traj._tl.legs) == 2  # one spline leg + final hold
    ts, ps, vs, events, _ = run(traj, 100.0)
    speed = np.linalg.norm(vs, axis=1)
    for t_evt, seq in events[:-1]:
        i = np.searchsorted(ts, t_evt)
        assert speed[i] == pytest.approx(CFG.cruise_speed_m_s, abs=1e-6)
        assert np.min(np.linalg.norm(ps - np.array(pts[seq]), axis=1)) < 0.02


def test_curvature_limits_speed() -> None:
    t = np.linspace(0.0, 2 * math.pi, 40)
    circle = [wp((0.5 * math.cos(a), 0.5 * math.sin(a), 2.0), i) for i, a in enumerate(t)]
    steps = [PlanStep(99, StepKind.CHANGE_SPEED, speed_m_s=5.0)] + circle
    traj = MissionTrajectory(steps, CFG, 0.0, [0.5, 0.0, 2.0])
    _, ps, vs, _, _ = run(traj, 60.0)
    speed = np.linalg.norm(vs, axis=1)
    assert speed.max() < math.sqrt(CFG.lateral_accel_m_s2 / 2.0) * 1.05  # kappa ~ 1/0.5 m


# ---- takeoff / land / RTL ---------------------------------------------------------------------------


def test_takeoff_profile() -> None:
    traj = MissionTrajectory([PlanStep(0, StepKind.TAKEOFF, (math.nan, math.nan, 3.0))], CFG, 10.0, [1.0, 2.0, 0.0],
                             on_ground=True)
    ts, ps, vs, events, _ = run_from(traj, 10.0, 40.0)
    np.testing.assert_allclose(ps[:, :2], [[1.0, 2.0]] * len(ps), atol=1e-12)  # vertical climb
    assert np.abs(vs[:, 2]).max() == pytest.approx(CFG.climb_speed_m_s, abs=1e-9)
    assert ps[-1, 2] == pytest.approx(3.0, abs=1e-9)
    assert [s for _, s in events] == [0] and traj.complete


def run_from(traj, t0: float, t_end: float, dt: float = 0.02, landed_below: float = -0.3):
    t, events, ts, ps, vs = t0, [], [], [], []
    while t <= t_end:
        s = traj.state(t)
        ts.append(t), ps.append(s.pos_enu_m), vs.append(s.vel_enu_m_s)
        events += [(t, q) for q in traj.update(t, s.pos_enu_m, landed=bool(s.pos_enu_m[2] < landed_below))]
        if traj.complete:
            break
        t = round(t + dt, 9)
    return np.array(ts), np.array(ps), np.array(vs), events, None


def test_land_descends_until_touchdown_is_reported() -> None:
    traj = MissionTrajectory([PlanStep(0, StepKind.LAND)], CFG, 0.0, [2.0, 1.0, 3.0])
    t = 0.0
    while t < 30.0:
        traj.update(t, traj.position(t), landed=False)  # touchdown never reported
        t += 0.05
    p = traj.position(t)
    np.testing.assert_allclose(p, [2.0, 1.0, CFG.land_floor_m], atol=1e-9)  # waits at the floor
    assert not traj.complete and traj.current_seq == 0
    v = [traj.velocity(x)[2] for x in np.linspace(3.0, 5.0, 5)]
    np.testing.assert_allclose(v, -CFG.land_speed_m_s, atol=1e-9)
    assert traj.update(t, [2.0, 1.0, 0.0], landed=True) == [0]
    assert traj.complete
    np.testing.assert_allclose(traj.position(t + 5.0), p, atol=1e-9)


def test_rtl_climbs_flies_home_and_lands() -> None:
    traj = MissionTrajectory([PlanStep(0, StepKind.RTL)], CFG, 0.0, [6.0, 8.0, 2.0])
    ts, ps, vs, events, _ = run_from(traj, 0.0, 200.0)
    assert [s for _, s in events] == [0] and traj.complete
    i_top = int(np.argmax(ps[:, 2] >= CFG.rtl_alt_m - 1e-9))
    np.testing.assert_allclose(ps[:i_top, :2], [[6.0, 8.0]] * i_top, atol=1e-9)  # climb first
    cruise = ps[:, 2] >= CFG.rtl_alt_m - 1e-9
    assert ps[cruise, 2].max() == pytest.approx(CFG.rtl_alt_m, abs=1e-9)  # home at RTL altitude
    low = ps[:, 2] < CFG.rtl_alt_m - 1e-3
    np.testing.assert_allclose(ps[low & (ts > ts[i_top]), :2], 0.0, atol=1e-9)  # descent at home


def test_rtl_from_above_does_not_climb() -> None:
    traj = MissionTrajectory([PlanStep(0, StepKind.RTL)], CFG, 0.0, [3.0, 4.0, 9.0])
    _, ps, _, _, _ = run_from(traj, 0.0, 200.0)
    assert ps[:, 2].max() == pytest.approx(9.0)


def test_ground_start_without_takeoff_climbs_first() -> None:
    steps = [wp((4.0, 0.0, 3.0), 0), wp((8.0, 0.0, 3.0), 1)]
    traj = MissionTrajectory(steps, CFG, 0.0, [0.0, 0.0, 0.0], on_ground=True)
    ts, ps, _, events, current = run(traj, 60.0)
    i = int(np.argmax(ps[:, 2] >= 3.0 - 1e-9))
    np.testing.assert_allclose(ps[:i, :2], 0.0, atol=1e-12)  # vertical, to the item's altitude
    assert [s for _, s in events] == [0, 1] and current[0] == 0
    in_air = MissionTrajectory(steps, CFG, 0.0, [0.0, 0.0, 1.0], on_ground=False)
    assert in_air.state(2.0).pos_enu_m[0] > 0.1  # heads straight for the waypoint


def test_landing_mid_mission_then_continuing() -> None:
    steps = [PlanStep(0, StepKind.TAKEOFF, (math.nan, math.nan, 2.0)), PlanStep(1, StepKind.LAND),
             wp((3.0, 0.0, 2.0), 2)]
    traj = MissionTrajectory(steps, CFG, 0.0, [0.0, 0.0, 0.0], on_ground=True)
    ts, ps, _, events, _ = run(traj, 120.0)
    assert [s for _, s in events] == [0, 1, 2] and traj.complete
    t_land = events[1][0]
    after = ts > t_land + 0.5
    assert ps[after, 2].max() == pytest.approx(2.0)  # took off again
    np.testing.assert_allclose(ps[-1], [3.0, 0.0, 2.0], atol=1e-9)


# ---- progress gating ---------------------------------------------------------------------------------


def test_stop_waits_for_the_vehicle() -> None:
    steps = [wp((3.0, 0.0, 2.0), 0, hold_s=1.0), wp((3.0, 3.0, 2.0), 1)]
    traj = MissionTrajectory(steps, CFG, 0.0, [0.0, 0.0, 2.0])
    t_arrive = traj._tl.legs[0].duration_s
    far = [1.0, 0.0, 2.0]
    for t in np.arange(0.0, t_arrive + 5.0, 0.02):
        assert traj.update(t, far) == []
    assert traj.current_seq == 0
    np.testing.assert_allclose(traj.position(t_arrive + 5.0), [3.0, 0.0, 2.0], atol=1e-12)  # holds
    t = t_arrive + 5.02
    assert traj.update(t, [3.1, 0.0, 2.0]) == [0]
    # the hold starts now, then the next leg
    np.testing.assert_allclose(traj.position(t + 0.9), [3.0, 0.0, 2.0], atol=1e-12)
    traj.update(t + 1.02, [3.0, 0.0, 2.0])
    assert traj.current_seq == 1
    assert traj.position(t + 3.0)[1] > 0.1


def test_pass_through_waypoint_needs_the_vehicle_near_or_past_it() -> None:
    steps = [wp((3.0, 0.0, 2.0), 0), wp((6.0, 0.3, 2.0), 1), wp((9.0, 0.0, 2.0), 2)]
    traj = MissionTrajectory(steps, CFG, 0.0, [0.0, 0.0, 2.0])
    t_pass = traj._tl.legs[0].markers[0].t_rel_s
    assert traj.update(t_pass + 0.1, [1.0, 0.0, 2.0]) == []  # reference past it, vehicle behind
    assert traj.update(t_pass + 0.2, [3.0, 1.0, 2.0]) == [0]  # abeam: past the plane
    assert traj.current_seq == 1


def test_open_loop_progress_follows_the_reference() -> None:
    traj = MissionTrajectory(mixed_steps()[:4], CFG, 0.0, [0.0, 0.0, 0.0], on_ground=True)
    _, _, _, events, _ = run(traj, 100.0, follow=False)
    assert [s for _, s in events] == [0, 1, 2, 3] and traj.complete


def test_empty_mission_is_complete_at_once() -> None:
    traj = MissionTrajectory([], CFG, 0.0, [1.0, 2.0, 3.0], start_yaw_rad=0.4)
    assert traj.complete and traj.current_seq is None
    np.testing.assert_allclose(traj.preview(5.0, 0.1, 3), [[1, 2, 3]] * 3)
    assert traj.yaw_rad(3.0) == pytest.approx(0.4)


# ---- preview ---------------------------------------------------------------------------------------


def test_preview_is_consistent_with_later_states() -> None:
    traj = MissionTrajectory(mixed_steps(), CFG, 0.0, [0.0, 0.0, 0.0], on_ground=True)
    dt, n = 0.02, 50
    previews, actual = {}, {}
    k = 0
    while k * dt < 40.0:
        t = k * dt
        if k % 25 == 0:
            previews[k] = traj.preview(t, dt, n)
        actual[k] = traj.position(t)
        traj.update(t, actual[k])  # perfect tracking: every gate opens on time
        k += 1
    checked = 0
    for k0, pv in previews.items():
        for i in range(n):
            if k0 + i in actual:
                np.testing.assert_allclose(pv[i], actual[k0 + i], atol=1e-9)
                checked += 1
    assert checked > 2000
    t = k * dt
    pv = traj.preview(t, dt, n)
    assert pv.shape == (n, 3)
    np.testing.assert_allclose(pv[7], traj.position(t + 7 * dt), atol=1e-12)
    p, v, a = traj.preview_states(t, dt, n)
    np.testing.assert_allclose(p, pv)
    assert v.shape == a.shape == (n, 3)


def test_sources_implement_the_reference_protocol() -> None:
    sources: list[ReferenceSource] = [
        MissionTrajectory(mixed_steps(), CFG, 0.0, [0, 0, 0], on_ground=True),
        HoldSource([1, 2, 3], 0.3),
        GotoSource([0, 0, 1], [2, 0, 1], 0.0, CFG),
    ]
    for src in sources:
        out = src.preview(1.0, 0.02, 12)
        assert out.shape == (12, 3) and np.all(np.isfinite(out))
        assert isinstance(src.yaw_rad(1.0), float)


# ---- hold, go-to, yaw --------------------------------------------------------------------------------


def test_hold_and_braking() -> None:
    hold = HoldSource([1, 2, 3], 0.5, 0.0)
    np.testing.assert_allclose(hold.preview(0.0, 1.0, 4), [[1, 2, 3]] * 4)
    brake = HoldSource.braking([0, 0, 2], [1.0, 0.0, 0.0], 0.0, 5.0, CFG)
    tt = np.arange(5.0, 12.0, 0.01)
    p, v, _ = brake.preview_states(5.0, 0.01, tt.size)
    np.testing.assert_allclose(v[0], [1.0, 0.0, 0.0], atol=1e-9)  # starts at the current velocity
    assert np.abs(np.diff(v[:, 0])).max() < 1.6 * CFG.accel_m_s2 * 0.01
    assert v[-1, 0] == 0.0 and p[-1, 0] == pytest.approx(0.75 / CFG.accel_m_s2)
    np.testing.assert_allclose(brake.hold_pos_enu_m, p[-1])


def test_goto_straight_and_from_moving_reference() -> None:
    g = GotoSource([0, 0, 2], [4, 3, 2], 1.0, CFG, speed_m_s=0.8)
    ts = np.arange(1.0, 20.0, 0.02)
    p, v, _ = g.preview_states(1.0, 0.02, ts.size)
    cross = np.cross(p - [0, 0, 2], [4 / 5, 3 / 5, 0])
    assert np.abs(cross).max() < 1e-9  # on the straight line
    assert np.linalg.norm(v, axis=1).max() == pytest.approx(0.8, abs=1e-9)
    np.testing.assert_allclose(p[-1], [4, 3, 2], atol=1e-9)
    assert not g.reached
    for t in ts:
        g.update(t, g.position(t))
    assert g.reached
    moving = GotoSource([0, 0, 2], [0, 5, 2], 0.0, CFG, start_vel_enu_m_s=[0.7, 0, 0])
    np.testing.assert_allclose(moving.velocity(0.0), [0.7, 0, 0], atol=1e-9)  # C1 hand-over
    _, vv, _ = moving.preview_states(0.0, 0.01, 2000)
    assert np.abs(np.diff(vv, axis=0)).max() < 0.05
    np.testing.assert_allclose(moving.position(60.0), [0, 5, 2], atol=1e-9)
    fast = GotoSource([0, 0, 2], [20, 0, 2], 0.0, CFG, speed_m_s=0.5, start_vel_enu_m_s=[2.0, 0, 0])
    _, vf, _ = fast.preview_states(0.0, 0.01, 3000)
    assert vf[0, 0] == pytest.approx(2.0) and np.abs(np.diff(vf[:, 0])).max() < 1.6 * CFG.accel_m_s2 * 0.01
    assert vf[1500, 0] == pytest.approx(0.5)  # slowed down to the commanded speed


def test_mode_helpers() -> None:
    to = takeoff_trajectory(CFG, 0.0, [1, 1, 0], 0.2, 4.0)
    assert to.position(60.0)[2] == pytest.approx(4.0)
    for t in np.arange(0.0, 60.0, 0.1):
        to.update(t, to.position(t))
    assert to.complete
    land = land_trajectory(CFG, 0.0, [1, 1, 4], 0.2)
    assert land.position(5.0)[2] < 4.0
    assert land.update(5.0, [1, 1, 0], landed=True) == [0] and land.complete
    rtl = rtl_trajectory(CFG, 0.0, [10, 0, 1], 0.0)
    assert rtl.position(4.0)[2] > 1.0 and rtl.position(4.0)[0] == pytest.approx(10.0)


def test_yaw_ramps_at_the_yaw_rate() -> None:
    steps = [wp((5.0, 0.0, 2.0), 0, yaw_rad=math.pi / 2), wp((5.0, 0.0, 2.0), 1)]
    traj = MissionTrajectory(steps, CFG, 0.0, [0.0, 0.0, 2.0], start_yaw_rad=0.0)
    yaws = np.array([traj.yaw_rad(t) for t in np.arange(0.0, 10.0, 0.01)])
    assert yaws[0] == pytest.approx(0.0) and yaws[-1] == pytest.approx(math.pi / 2)
    assert np.abs(np.diff(yaws)).max() <= math.radians(CFG.yaw_rate_deg_s) * 0.01 * 1.01
    # shortest way round and wrapped: from 3.0 rad to -3.0 rad turns through pi
    wrap = GotoSource([0, 0, 2], [0, 0, 2], 0.0, CFG, start_yaw_rad=3.0, yaw_rad=-3.0)
    ys = np.array([wrap.yaw_rad(t) for t in np.arange(0.0, 3.0, 0.01)])
    assert np.all(np.abs(ys) >= 3.0 - 1e-9) and ys[-1] == pytest.approx(-3.0)


def test_config_defaults_are_consistent() -> None:
    cfg = NavigationConfig()
    cfg.validate()
    from autopilot.config_loader import ConfigError, build_section, read_toml
    from autopilot.configuration import DEFAULT_CONFIG_DIR

    raw = read_toml(DEFAULT_CONFIG_DIR / "navigation.toml")
    built = build_section(NavigationConfig, raw["navigation"], "navigation")
    assert built == cfg
    with pytest.raises(ConfigError, match="cruise_speed_m_s"):
        build_section(NavigationConfig, {"cruise_speed_m_s": 5.0, "max_speed_m_s": 2.0}, "navigation")
    assert dataclasses.replace(cfg, cruise_speed_m_s=0.51).cruise_speed_m_s == 0.51


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(1, 5)), min_size=1, max_size=6),
       st.floats(0.3, 3.0), st.booleans())
@example(points=[(0.0, 0.0078125, 1.0)], speed=1.0, on_ground=True)  # within the 1 cm merge of the climb
def test_random_missions_are_continuous_and_complete(points, speed, on_ground) -> None:
    steps = [PlanStep(0, StepKind.CHANGE_SPEED, speed_m_s=speed)] + [wp(p, i + 1) for i, p in enumerate(points)]
    traj = MissionTrajectory(steps, CFG, 0.0, [0.0, 0.0, 0.0 if on_ground else 2.0], on_ground=on_ground)
    dt = 0.1
    ts, ps, vs, events, current = run(traj, 2000.0, dt=dt, follow=False)
    assert traj.complete
    assert [s for _, s in events] == list(range(len(steps)))
    vmax = max(speed, CFG.climb_speed_m_s)
    assert np.linalg.norm(np.diff(ps, axis=0), axis=1).max() <= vmax * dt + 1e-6
    a_bound = 2.0 * math.hypot(CFG.accel_m_s2, CFG.lateral_accel_m_s2)
    assert np.linalg.norm(np.diff(vs, axis=0), axis=1).max() <= a_bound * dt + 1e-6
    assert np.linalg.norm(vs, axis=1).max() <= vmax + 1e-6
    np.testing.assert_allclose(ps[-1], points[-1], atol=1e-6)


@pytest.mark.parametrize("case", ["landing_mid_mission", "stop_waits"])
def test_cached_evaluation_equals_fresh_evaluation_across_updates(case: str) -> None:
    """The sources' one-entry caches (kept across an update that does not change what the
    evaluation reads) give exactly what a fresh timeline evaluation gives, at every step."""
    if case == "landing_mid_mission":
        steps = [PlanStep(0, StepKind.TAKEOFF, (math.nan, math.nan, 2.0)), PlanStep(1, StepKind.LAND),
                 wp((3.0, 0.0, 2.0), 2)]
        traj = MissionTrajectory(steps, CFG, 0.0, [0.0, 0.0, 0.0], on_ground=True)
    else:
        steps = [wp((3.0, 0.0, 2.0), 0, hold_s=1.0), wp((3.0, 3.0, 2.0), 1)]
        traj = MissionTrajectory(steps, CFG, 0.0, [0.0, 0.0, 2.0])
    t_arrive = traj._tl.legs[0].duration_s
    changes = 0
    for k, t in enumerate(np.arange(0.0, 40.0, 0.04)):
        t = float(t)
        before = traj.preview(t, 0.0, 1)
        if case == "stop_waits":
            pos = [1.0, 0.0, 2.0] if t < t_arrive + 2.0 else traj.position(t)
        else:
            pos = traj.position(t)
        v0 = traj._tl.version
        traj.update(t, pos, landed=pos[2] < 1e-3 and t > 1.0)
        changes += traj._tl.version != v0
        for tt in (t,) if k % 5 else (t, t + 0.02):
            fresh_p, fresh_v, fresh_a = traj._tl.evaluate(np.array([tt]) if tt == t else tt + 0.02 * np.arange(10))
            if tt == t:
                np.testing.assert_array_equal(traj.preview(tt, 0.0, 1), fresh_p)
                np.testing.assert_array_equal(traj.state(tt).pos_enu_m, fresh_p[0])
                np.testing.assert_array_equal(traj.velocity(tt), fresh_v[0])
            else:
                p, v, a = traj.preview_states(tt, 0.02, 10)
                np.testing.assert_array_equal(p, fresh_p)
                np.testing.assert_array_equal(v, fresh_v)
                np.testing.assert_array_equal(a, fresh_a)
            assert traj.yaw_rad(tt) == traj._tl.yaw(tt)
        del before
    assert 0 < changes < k / 2  # progress changes were seen, and most updates kept the caches
