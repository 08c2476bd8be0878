"""The MPCs' plan on the wire (docs/mavlink.md, "The controller's plan"), through the real frame
path (``param_rig.Rig``: the process's own frame handling fed by ``sitl.plant.Plant``).

TRAJECTORY_REPRESENTATION_WAYPOINTS carries the outer MPC's prediction decimated to 5 points
over its horizon, in the local NED frame of home; DEBUG_VECT ``DIST_ACC`` the disturbance
estimate; NAMED_VALUE_FLOAT ``THR_GAIN`` the thrust-gain estimate; ACTUATOR_OUTPUT_STATUS the
commanded rotor speeds. The plan is checked against the flight that follows it: the outer
MPC's 0.6 s prediction made in steady flight is where the vehicle then is, within centimetres.
"""

from __future__ import annotations

import math

import numpy as np
from param_rig import GCS, Rig
from pymavlink.dialects.v20 import common as mavlink

from autopilot import frames
from autopilot.control.plan import ControllerPlan
from autopilot.mavlink.telemetry import PLAN_POINTS

#: The prediction 0.6 s ahead against where the vehicle then is (m), in a steady climb/hover.
PREDICTION_MATCH_M = 0.03


def _sent(rig: Rig, mtype: str, since: int = 0) -> list:
    return [m for _, m in rig.ep.sent[since:] if m.get_type() == mtype]


def _fly(rig: Rig, frames_n: int) -> list[tuple[float, np.ndarray]]:
    """Step ``frames_n`` frames; (t_s, true position ENU) of each."""
    out = []
    for _ in range(frames_n):
        rig.step()
        out.append((rig.frame.t_us * 1e-6, rig.plant.truth().pos_m.copy()))
    return out


def _airborne_rig(overrides: list[str] | None = None) -> Rig:
    """A ground start armed (once the checks pass) and told to take off to 1.5 m."""
    rig = Rig(overrides=overrides, scenario="ground-start")
    c = rig.proc.commander
    for _ in range(3000):
        if c.arming_check() is None:
            break
        rig.step()
    rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    rig.ep.inject(GCS.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 1.5))
    return rig


def test_no_plan_while_held_on_the_ground() -> None:
    rig = Rig(scenario="ground-start")
    rig.step(300)
    assert rig.proc.core.controller_plan() is None
    assert not _sent(rig, "TRAJECTORY_REPRESENTATION_WAYPOINTS")
    assert _sent(rig, "DEBUG_VECT") and _sent(rig, "NAMED_VALUE_FLOAT")  # estimates: always
    rotors = _sent(rig, "ACTUATOR_OUTPUT_STATUS")
    assert rotors and rotors[-1].active == 0b1111 and not any(rotors[-1].actuator[:4])


def test_the_plan_on_the_wire_is_the_outer_mpcs_prediction_and_comes_true() -> None:
    rig = _airborne_rig()
    n0 = len(rig.ep.sent)
    track = _fly(rig, 1500)  # 6 s: lift-off, climb to 1.5 m, hover
    plans = _sent(rig, "TRAJECTORY_REPRESENTATION_WAYPOINTS", n0)
    # 10 Hz default, from release on (the first frames are the spool-up)
    assert 50 <= len(plans) <= 61, len(plans)
    core = rig.proc.core
    plan = core.controller_plan()
    assert isinstance(plan, ControllerPlan)
    hp = core.outer.hp
    assert plan.position_enu_m.shape == (hp, 3) and plan.velocity_enu_m_s.shape == (hp, 3)
    assert plan.attitude_rad.shape == (core.inner.hp, 3)
    idx = plan.decimated_indices(PLAN_POINTS)
    assert list(idx) == [round((i + 1) * hp / PLAN_POINTS) - 1 for i in range(PLAN_POINTS)]

    t_track = np.array([t for t, _ in track])
    p_track = np.array([p for _, p in track])
    checked = 0
    for m in plans:
        assert m.valid_points == PLAN_POINTS
        assert all(c == 0xFFFF for c in m.command)
        assert all(math.isnan(v) for v in m.acc_x) and all(math.isnan(v) for v in m.vel_yaw)
        assert all(math.isfinite(v) for v in m.pos_x + m.pos_y + m.pos_z + m.vel_x + m.pos_yaw)
        t_plan = m.time_usec * 1e-6
        if t_plan < t_track[0] + 2.5:  # judge the prediction once the climb is steady
            continue
        last = PLAN_POINTS - 1
        t_end = t_plan + (idx[last] + 1) * core.outer_dt_s
        if t_end > t_track[-1]:
            break
        k = int(np.argmin(np.abs(t_track - t_end)))
        predicted_enu = frames.ned_to_enu(np.array([m.pos_x[last], m.pos_y[last], m.pos_z[last]]))
        assert np.linalg.norm(predicted_enu - p_track[k]) < PREDICTION_MATCH_M, (t_plan, predicted_enu, p_track[k])
        checked += 1
    assert checked >= 20


def test_estimates_and_rotor_speeds_on_the_wire() -> None:
    rig = _airborne_rig()
    n0 = len(rig.ep.sent)
    _fly(rig, 750)
    nav = rig.proc.core.nav
    d = [m for m in _sent(rig, "DEBUG_VECT", n0) if m.name == "DIST_ACC"]
    g = [m for m in _sent(rig, "NAMED_VALUE_FLOAT", n0) if m.name == "THR_GAIN"]
    r = _sent(rig, "ACTUATOR_OUTPUT_STATUS", n0)
    assert len(d) >= 25 and len(g) >= 25 and len(r) >= 25
    assert abs(g[-1].value - nav.thrust_gain) < 0.01
    ned = frames.enu_to_ned(nav.disturbance_accel_m_s2)
    assert np.allclose([d[-1].x, d[-1].y, d[-1].z], ned, atol=0.05)
    w = np.array(r[-1].actuator[:4])
    hover = rig.proc.core.mixer.hover_speed(rig.config.vehicle.mass_kg, rig.config.vehicle.gravity_m_s2)
    assert np.all(np.abs(w - hover) < 0.2 * hover), (w, hover)


# ---- the full horizon on zenoh: <prefix>/<I>/plan ------------------------------------------------


def test_plan_codec_round_trip_and_rejects_bad_bytes() -> None:
    import pytest

    from autopilot.control.plan_codec import PLAN_HEADER_BYTES, PlanDecodeError, decode_plan, encode_plan

    rig = _airborne_rig()
    _fly(rig, 500)
    plan = rig.proc.core.controller_plan()
    data = encode_plan(plan, instance=3)
    hp, hpi = plan.position_enu_m.shape[0], plan.attitude_rad.shape[0]
    hu, hui = plan.outer_inputs.shape[0], plan.inner_inputs.shape[0]
    assert len(data) == PLAN_HEADER_BYTES + 8 * 3 * (3 * hp + hu + 2 * hpi + hui)
    instance, back = decode_plan(data)
    assert instance == 3
    for name in ("position_enu_m", "velocity_enu_m_s", "reference_enu_m", "outer_inputs", "attitude_rad",
                 "body_rates_rad_s", "inner_inputs"):
        assert np.array_equal(getattr(back, name), getattr(plan, name)), name
    assert (back.outer_t_us, back.inner_t_us, back.outer_dt_s, back.inner_dt_s, back.yaw_rad) == (
        plan.outer_t_us, plan.inner_t_us, plan.outer_dt_s, plan.inner_dt_s, plan.yaw_rad)
    for bad, why in ((data[:10], "shorter"), (b"XXXX" + data[4:], "magic"), (data[:-8], "header says"),
                     (data[:4] + b"\x09\x00" + data[6:], "version")):
        with pytest.raises(PlanDecodeError, match=why):
            decode_plan(bad)


def test_the_process_publishes_the_plan_at_its_rate_and_only_while_flying() -> None:
    from autopilot.control.plan_codec import decode_plan

    rig = _airborne_rig()
    assert not rig.link.plans  # held on the ground: no plan
    _fly(rig, 1250)  # 5 s
    plans = [decode_plan(p)[1] for p in rig.link.plans]
    # link.plan_rate_hz = 10 by default: one per 0.1 s of simulated time from release on
    assert 45 <= len(plans) <= 51, len(plans)
    gaps = np.diff([p.outer_t_us for p in plans])
    assert np.all((gaps >= 80_000) & (gaps <= 120_000)), gaps
    last = plans[-1]
    assert last.position_enu_m.shape == (rig.proc.core.outer.hp, 3)
    # the plan starts where the vehicle is and ends near the reference it tracks
    nav = rig.proc.core.nav
    assert np.linalg.norm(last.position_enu_m[0] - nav.pos_m) < 0.05
    assert np.linalg.norm(last.position_enu_m[-1] - last.reference_enu_m[-1]) < 0.1


def test_plan_rate_zero_publishes_nothing() -> None:
    rig = _airborne_rig(["link.plan_rate_hz=0"])
    _fly(rig, 500)
    assert rig.proc.core.controller_plan() is not None and not rig.link.plans
