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
from param_rig import GCS, Rig
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander import LandedState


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
