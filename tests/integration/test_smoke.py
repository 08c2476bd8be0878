"""End-to-end smoke of the everyday ground-station paths on ONE shared stack (the default tier):
``sim-vehicle`` (ground-start, lockstep, ``--speedup max``) started once for the session and put
back between tests by ``helpers.shared_stack`` (disarm, mission clear, parameters back, plant
RESET). Each path is flown once and short; the full-length versions (long hovers, full helices,
both scenarios, repeats) are in the soak tier.

- arm, take off, hover, LAND, disarm over MAVLink, checked on the plant's truth;
- a short mission (three waypoints) uploaded, verified by download, flown in AUTO, landed;
- parameters: set, get, list, a refused out-of-range value, and undone after the test;
- one failure injection (MAV_CMD_INJECT_FAILURE, compass off): ACCEPTED, reported, hover held;
- signing: provisioned with SETUP_SIGNING, an unsigned PARAM_SET dropped, the same one signed
  accepted, signing removed again (the full attack list and the restart are in the soak tier);
- the shared stack itself: a test's PARAM_SET and mission are gone for the next test.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest

from gcs_tools.api import MissionItem, ParamError, connect, mavlink
from gcs_tools.geodesy import enu_to_latlon
from gcs_tools.link import apply_signing, passphrase_to_key
from gcs_tools.signing import provision
from helpers.shared_stack import sim_time_s

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

HOVER_ALT_M = 1.5
HOVER_TOL_M = 0.3


def _hover_for(v, sim_s: float) -> tuple[float, float]:
    """Pump until ``sim_s`` of simulated time passed; returns (start, end) simulated s."""
    t0 = sim_time_s(v)
    v.wait_for(lambda: sim_time_s(v) >= t0 + sim_s, 60, f"{sim_s} s of simulated hover")
    return t0, t0 + sim_s


def _land_and_disarm(v) -> None:
    v.land()
    v.wait_for(lambda: not v.armed, 60, "the vehicle to land and disarm")


def test_arm_takeoff_hover_land(shared_vehicle, shared_stack) -> None:
    v = shared_vehicle
    v.set_mode("GUIDED")
    v.arm()
    v.takeoff(HOVER_ALT_M, wait_s=60, tol_m=0.1)
    t0, t1 = _hover_for(v, 3.0)
    _land_and_disarm(v)
    texts = [t.text for t in v.statustexts]
    assert any("Disarmed" in t for t in texts), texts
    truth = shared_stack.truth(until_s=t1)
    hold = (truth.t_s >= t0 + 1.0) & (truth.t_s <= t1)
    dist = np.linalg.norm(truth.pos_m[hold] - [0.0, 0.0, HOVER_ALT_M], axis=1)
    assert hold.sum() > 400 and dist.max() < HOVER_TOL_M, f"hover {dist.max():.3f} m from the hover point"
    end = shared_stack.truth()
    assert end.pos_m[-1, 2] <= 0.0 and np.hypot(*end.pos_m[-1, :2]) < HOVER_TOL_M, end.pos_m[-1]
    print(f"smoke hover: max {dist.max():.3f} m from (0, 0, {HOVER_ALT_M}); landed at {end.pos_m[-1].round(3)}")


def test_short_mission_upload_verify_fly(shared_vehicle, shared_stack) -> None:
    v = shared_vehicle
    home = v.home()
    north_east_m = [(2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]
    items = [MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, frame=mavlink.MAV_FRAME_GLOBAL,
                         x=home.lat_deg, y=home.lon_deg, z=home.alt_amsl_m)]
    items.append(MissionItem(command=mavlink.MAV_CMD_NAV_TAKEOFF, z=2.0))
    for n, e in north_east_m:
        lat, lon = enu_to_latlon(e, n, home.lat_deg, home.lon_deg, home.alt_amsl_m)
        items.append(MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, z=2.0, x=float(lat), y=float(lon)))
    items.append(MissionItem(command=mavlink.MAV_CMD_NAV_LAND))
    v.mission.upload(items)
    v.mission.verify(items, skip_seq0=True)
    v.set_mode("GUIDED")
    v.arm()
    v.mission_start()
    v.wait_for(lambda: not v.armed, 120, "the mission to fly, land and disarm")
    reached = v.reached_seqs()
    assert {2, 3, 4} <= reached, f"waypoints reached: {sorted(reached)}"
    end = shared_stack.truth()
    # the last waypoint is 2 m east of home: landed there
    assert end.pos_m[-1, 2] <= 0.0 and math.dist(end.pos_m[-1, :2], (2.0, 0.0)) < 0.5, end.pos_m[-1]
    assert end.pos_m[:, 2].max() < 2.0 + HOVER_TOL_M


def test_parameters_set_get_list_and_range(shared_vehicle) -> None:
    v = shared_vehicle
    names = v.params.list()
    assert len(names) > 50 and "SIM_WIND_SPD" in names
    assert v.params.set("SIM_WIND_SPD", 3.0) == pytest.approx(3.0)
    assert v.params.get("SIM_WIND_SPD")[0] == pytest.approx(3.0)
    with pytest.raises(ParamError):
        v.params.set("SIM_WIND_SPD", 1e6)  # out of range: refused, the old value stays
    assert v.params.get("SIM_WIND_SPD")[0] == pytest.approx(3.0)
    home = v.home()
    v.mission.upload([MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, frame=mavlink.MAV_FRAME_GLOBAL,
                                  x=home.lat_deg, y=home.lon_deg, z=home.alt_amsl_m),
                      MissionItem(command=mavlink.MAV_CMD_NAV_TAKEOFF, z=3.0)])
    assert len(v.mission.download()) == 2  # left for the next test to find gone


def test_the_previous_tests_changes_are_undone(shared_vehicle, shared_stack) -> None:
    """Runs after the parameter test: the shared stack put the parameter and the mission back."""
    v = shared_vehicle
    assert v.params.get("SIM_WIND_SPD")[0] == pytest.approx(shared_stack.params0["SIM_WIND_SPD"][0])
    assert len(v.mission.download()) <= 1  # at most the home row
    assert shared_stack.resets >= 1 and shared_stack.tests_run >= 1


def test_failure_injection_compass_off_reported_hover_held(shared_vehicle, shared_stack) -> None:
    v = shared_vehicle
    ack = v.command_long(mavlink.MAV_CMD_INJECT_FAILURE, [mavlink.FAILURE_UNIT_SENSOR_MAG,
                                                          mavlink.FAILURE_TYPE_OFF, 0], check=False)
    assert ack.result == mavlink.MAV_RESULT_DENIED, "injection must be refused while SYS_FAILURE_EN = 0"
    v.params.set("SYS_FAILURE_EN", 1)
    v.set_mode("GUIDED")
    v.arm()
    v.takeoff(2.0, wait_s=60, tol_m=0.1)
    _hover_for(v, 1.0)
    ack = v.command_long(mavlink.MAV_CMD_INJECT_FAILURE, [mavlink.FAILURE_UNIT_SENSOR_MAG,
                                                          mavlink.FAILURE_TYPE_OFF, 0], check=False)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    t0, t1 = _hover_for(v, 4.0)
    texts = [t.text for t in v.statustexts]
    assert any(t.startswith("EKF: heading lost") for t in texts), texts
    assert v.mode == "GUIDED" and v.armed, "a compass loss is flown through (no failsafe)"
    truth = shared_stack.truth(until_s=t1)
    hold = (truth.t_s >= t0) & (truth.t_s <= t1)
    dist = np.linalg.norm(truth.pos_m[hold] - [0.0, 0.0, 2.0], axis=1)
    assert dist.max() < HOVER_TOL_M, f"hover lost after the compass failure: {dist.max():.3f} m"
    _land_and_disarm(v)


def test_signing_drops_an_unsigned_frame_and_accepts_a_signed_one(shared_vehicle, shared_stack) -> None:
    v = shared_vehicle
    key = passphrase_to_key("smoke-test signing key")
    name = "NAV_CRUISE_SPEED"
    before = v.params.get(name)[0]
    provision(v, key)  # SETUP_SIGNING (unsigned: no key yet); this link signs from now on
    try:
        u = connect(shared_stack.sim.connect_string, timeout_s=20)  # unsigned: reads, its sends are dropped
        try:
            u.conn.mav.param_set_send(u.target_system, u.target_component, name.encode(), before + 1.0,
                                      mavlink.MAV_PARAM_TYPE_REAL32)
            # the same connection now signs: its frames are handled in order, so the answer to
            # this signed read comes after whatever the vehicle made of the unsigned PARAM_SET
            apply_signing(u.conn, key, link_id=7)
            assert u.params.get(name)[0] == pytest.approx(before), "the unsigned PARAM_SET was applied"
            assert u.params.set(name, before + 1.0) == pytest.approx(before + 1.0)  # signed: accepted
            u.wait_for(lambda: any(t.text.startswith("Signing: dropped") for t in u.statustexts), 10,
                       "the vehicle's report of the dropped unsigned frames")
        finally:
            u.close()
    finally:
        provision(v, None)  # signed with the key: signing off again for the next test
    assert v.params.get(name)[0] == pytest.approx(before + 1.0)  # unsigned again, and it answers


def test_the_plan_on_mavlink_and_zenoh_while_flying(shared_vehicle, shared_stack) -> None:
    """The controller's plan (docs/mavlink.md "The controller's plan", docs/plant-link.md
    ``<prefix>/<I>/plan``): 5 points ahead of the vehicle on MAVLink while it flies, the full
    horizons on zenoh (a tool connected to the autopilot's ``--plan-listen`` endpoint)."""
    import threading

    import zenoh

    from autopilot.control.plan_codec import decode_plan
    from autopilot.plant_link.transport import autopilot_zenoh_config

    v = shared_vehicle
    plans = []
    v._rx_listeners.append(lambda m: plans.append(m) if m.get_type() == "TRAJECTORY_REPRESENTATION_WAYPOINTS" else None)
    got: list[bytes] = []
    first = threading.Event()

    def on_plan(sample) -> None:
        got.append(bytes(sample.payload.to_bytes()))
        first.set()

    session = zenoh.open(autopilot_zenoh_config([f"tcp/127.0.0.1:{shared_stack.plan_port}"], [], 10.0, True))
    try:
        sub = session.declare_subscriber("quad/0/plan", on_plan)
        v.set_mode("GUIDED")
        v.arm()
        v.takeoff(HOVER_ALT_M, wait_s=60, tol_m=0.1)
        _hover_for(v, 2.0)
        assert first.wait(30.0), "no plan on quad/0/plan within 30 s of flight"
        _land_and_disarm(v)
        sub.undeclare()
    finally:
        session.close()
    assert len(plans) >= 10, f"{len(plans)} TRAJECTORY_REPRESENTATION_WAYPOINTS while flying"
    last = plans[-1]
    assert last.valid_points == 5 and all(math.isfinite(z) for z in last.pos_z)
    # hovering at 1.5 m: every point of the plan is near the hover point (NED z = -1.5)
    hover_plans = [m for m in plans if abs(m.pos_z[0] + HOVER_ALT_M) < 0.1]
    assert hover_plans and all(abs(z + HOVER_ALT_M) < HOVER_TOL_M for z in hover_plans[-1].pos_z)
    decoded = [decode_plan(p)[1] for p in got]
    assert len(decoded) >= 10
    assert decoded[-1].position_enu_m.shape[0] >= 5 and decoded[-1].attitude_rad.shape[1] == 3
    span_mav = (plans[-1].time_usec - plans[0].time_usec) * 1e-6
    span_zenoh = (decoded[-1].outer_t_us - decoded[0].outer_t_us) * 1e-6
    print(f"plan: {len(plans)} MAVLink plans over {span_mav:.1f} s, {len(decoded)} zenoh plans over "
          f"{span_zenoh:.1f} s ({len(got[-1])} bytes each)")
