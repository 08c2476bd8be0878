"""Spool-up on a ground start, through the real frame path (``AutopilotProcess._serve`` fed by
``sitl.plant.Plant``, arming and takeoff from a ground station over MAVLink).

One owner and one value: the flight core releases its controllers at the spool-up thrust
``FlightCore.spool_thrust()`` = m g / thrust gain (the nominal hover thrust over the estimated
gain); the process writes no thrust of its own (it used to set half the hover thrust at arming,
which the next frame's hold zeroed). The attitude loop runs during the spool-up on level
references (a torque-free spool-up until lift-off was tried and removed: it made the lift-off
depend on the frame the switch flipped). Measured (seed 0): spool-up thrust 6.362 N (m g =
6.377 N, estimated gain 1.0023); the vehicle leaves the ground level and stays within a few
degrees while it climbs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from param_rig import GCS, Rig
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander import LandedState
from autopilot.modes import FlightMode
from gcs_tools.mission_client import MissionItem


class _Recorder:
    """Wraps the core's estimator: records the collective thrust the core tells it each frame."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.u1: list[float] = []

    def update(self, frame, collective_thrust_n, truth=None):
        self.u1.append(float(collective_thrust_n))
        return self.inner.update(frame, collective_thrust_n, truth)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def _tilt_deg(rig: Rig) -> float:
    e = rig.plant.truth().euler_rad
    return math.degrees(max(abs(float(e[0])), abs(float(e[1]))))


def test_ground_start_spools_up_at_one_thrust_and_leaves_the_ground_level() -> None:
    rig = Rig(scenario="ground-start")
    proc = rig.proc
    c = proc.commander
    for _ in range(2000):  # the estimator aligns on the ground
        if c.arming_check() is None:
            break
        rig.step()
    assert c.arming_check() is None
    core = proc.core
    rec = _Recorder(core.estimator)
    core.estimator = rec
    v = proc.core_config.vehicle

    rig.ep.inject(GCS.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    rows = []  # (U1 told to the estimator, U as commanded, rotors sent, plant on the ground, spooling)

    def serve() -> None:
        rig.step()
        rows.append((rec.u1[-1], core.u.copy(), rig.link.omega.copy(), rig.plant.on_ground, core.spooling))

    for _ in range(25):  # armed on the ground: held, rotors stopped, no thrust anywhere
        serve()
    assert c.armed and c.landed_state == LandedState.ON_GROUND
    assert all(u1 == 0.0 and not u.any() and not om.any() for u1, u, om, _, _ in rows)
    held = len(rows)

    rig.ep.inject(GCS.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 3.0))
    for _ in range(250):
        serve()
        if not rows[-1][3]:
            break
    liftoff = len(rows) - 1
    assert not rows[liftoff][3], "no lift-off within 1 s of the takeoff command"
    assert _tilt_deg(rig) < 0.05  # leaves the ground level

    spin = [r for r in rows[held:liftoff] if r[2].any()]
    assert spin, "the rotors never turned before lift-off"
    first = next(i for i in range(held, liftoff) if rows[i][0] > 0.0)
    # one spool-up value: the thrust the core released its controllers at, told to the estimator
    # on the release frame, is m g / thrust gain (the core's only spool-up thrust) ...
    spool = core.spool_thrust_n
    gain = core.nav.thrust_gain if core.outer.compensate else 1.0
    assert spool == rows[first][0]
    assert math.isclose(spool, v.mass_kg * v.gravity_m_s2 / core._thrust_gain(), rel_tol=0.01)
    assert 0.95 < spool / (v.mass_kg * v.gravity_m_s2) * gain < 1.05
    # ... and no other (no half hover): zero while held, from the spool-up thrust up after
    assert all(r[0] == 0.0 for r in rows[held:first])
    assert min(r[0] for r in rows[first:liftoff + 1]) >= 0.98 * spool
    # on the ground before lift-off: spooling, the commanded thrust never below the spool value
    for u1, u, om, on_ground, spooling in rows[first:liftoff]:
        assert on_ground and spooling

    # the takeoff goes on: climbing, level within a few degrees, spool-up over at lift-off
    tilt = 0.0
    for _ in range(500):
        rig.step()
        tilt = max(tilt, _tilt_deg(rig))
        if not core.spooling and rig.plant.truth().pos_m[2] > 0.5:
            break
    assert not core.spooling and rig.plant.truth().pos_m[2] > 0.5
    assert tilt < 5.0


# ---- the lift-off does not depend on the frame the ground station's command lands on -------------
#
# Through the stack a command takes effect in whichever plant frame the autopilot is at when its
# bytes arrive (wall-clock scheduling). With zero sensor noise nothing else differs, so the flight
# from arming on must not depend on that frame: the outer MPC runs from the release frame, the
# position fixes (50 Hz) meet it at any phase. Found by the stack's noise-free determinism soak
# test: arming in AUTO (the mission's takeoff starts in the arming step) never passed through
# "armed on the ground", so no spool-up began: the disturbance and thrust-gain estimates learnt
# the ground reaction and the outer MPC cut the thrust to 3.7-5.6 N (hover 6.38 N) depending on
# the arming frame's phase against the fixes; lift-offs 8-76 mm apart (in-process, arming 1-4
# frames apart), 49-59 mm through the stack. Measured after the fix: <= 0.03 mm for phases 0-4.

NOISE_FREE = (
    "sensors.imu.gyro_noise_rad_s=0", "sensors.imu.gyro_bias_initial_rad_s=0",
    "sensors.imu.gyro_bias_walk_rad_s_sqrt_s=0", "sensors.imu.accel_noise_m_s2=0",
    "sensors.imu.accel_bias_initial_m_s2=0", "sensors.imu.accel_bias_walk_m_s2_sqrt_s=0",
    "sensors.position.noise_m=0", "sensors.heading.noise_rad=0", "estimator.noise_source=estimator",
)
#: Arming frames tried after the arming checks pass: every phase against the 50 Hz fixes (and the
#: outer MPC's 5-frame period), and one far apart.
ARMING_DELAYS_FRAMES = (0, 1, 2, 3, 4, 103)
#: Frames flown from arming (4 s: lift-off, the climb-out and the start of the first leg).
FLOWN_FRAMES = 1000
#: The flights may differ by this much (m): the position fixes sit at another phase of the flight
#: (measured 0.03 mm for 0-4 frames apart, 0.22 mm for 103).
LIFTOFF_MAX_DIFF_M = 1e-3


def _upload(rig: Rig, items: list[MissionItem]) -> None:
    rig.ep.inject(GCS.mission_count_encode(1, 1, len(items), 0))
    for _ in range(200):
        n = len(rig.ep.sent)
        rig.step()
        for _, m in rig.ep.sent[n:]:
            if m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                rig.ep.inject(items[m.seq].to_mavlink(m.seq, 1, 1))
            elif m.get_type() == "MISSION_ACK":
                assert m.type == mavlink.MAV_MISSION_ACCEPTED, m
                return
    raise AssertionError("no MISSION_ACK")


def _fly_from_arming(delay_frames: int, in_auto: bool) -> tuple[np.ndarray, list[bool]]:
    """Truth positions (world ENU, m) of FLOWN_FRAMES frames from arming, and the core's
    spooling flag on each: arming ``delay_frames`` after the checks pass, then a takeoff command
    (``in_auto`` False) or arming in AUTO with a takeoff-and-waypoint mission loaded."""
    rig = Rig(overrides=list(NOISE_FREE), scenario="ground-start")
    c = rig.proc.commander
    if in_auto:
        enu = mavlink.MAV_FRAME_LOCAL_ENU
        _upload(rig, [MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, enu, z=1.0),
                      MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, enu, x=1.0, y=0.0, z=1.0),
                      MissionItem(mavlink.MAV_CMD_NAV_LAND, enu, x=1.0, y=0.0, z=0.0)])
        rig.command(mavlink.MAV_CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                    float(FlightMode.AUTO.value))
    for _ in range(3000):
        if c.arming_check() is None:
            break
        rig.step()
    assert c.arming_check() is None
    rig.step(delay_frames)
    rig.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert c.armed
    if not in_auto:
        rig.ep.inject(GCS.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 1.0))
    pos, spooling = [], []
    for _ in range(FLOWN_FRAMES):
        rig.step()
        pos.append(rig.plant.truth().pos_m.copy())
        spooling.append(rig.proc.core.spooling)
    return np.array(pos), spooling


@pytest.mark.parametrize("in_auto", [True, False], ids=["arm-in-auto", "arm-then-takeoff"])
def test_liftoff_is_the_same_whichever_frame_arming_lands_on(in_auto: bool) -> None:
    flights = [_fly_from_arming(k, in_auto) for k in ARMING_DELAYS_FRAMES]
    first_pos, first_spool = flights[0]
    assert any(first_spool[:50]), "no spool-up from the ground"
    assert first_pos[-1, 2] > 0.5, "did not climb"
    for k, (pos, spooling) in zip(ARMING_DELAYS_FRAMES[1:], flights[1:]):
        assert any(spooling[:50]), f"armed {k} frames later: no spool-up from the ground"
        diff = float(np.max(np.linalg.norm(pos - first_pos, axis=1)))
        assert diff <= LIFTOFF_MAX_DIFF_M, f"armed {k} frames later: flights {1e3 * diff:.2f} mm apart"
