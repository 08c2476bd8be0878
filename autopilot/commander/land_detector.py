"""The land detector (ArduCopter / PX4 style), pure logic on simulated time.

Landed when, armed and flying (IN_AIR or LANDING): within ``landed_alt_m`` of the ground,
vertical speed below ``landed_speed_m_s`` and horizontal speed below ``land_xy_speed_m_s``
(PX4's LNDMC_Z_VEL_MAX / LNDMC_XY_VEL_MAX), not commanded upward (the reference is not above
the vehicle: a landing or idle reference; a thrust-only descent after an IMU failure follows no
reference and counts as descending), and the commanded thrust at most ``land_thr_frac`` of
the hover thrust learnt in flight (``thrust_ratio``; the check is skipped when not given), all
for ``land_detect_s``. While the conditions hold but not yet long enough the vehicle is
"suspected" landed (PX4's ground-contact stage; the flight core levels its attitude
references).

On the ground (ON_GROUND): ``land_disarm_delay_s`` after a touchdown the vehicle disarms;
armed without taking off for ``auto_disarm_idle_s`` it also disarms; a mission continuing after
a land item waits there, and takes off again (TAKEOFF) once its reference climbs away.

Also here: TAKEOFF becomes IN_AIR ``landed_alt_m`` + 0.3 m up (except in GUIDED, where the
takeoff trajectory reports completion), and IN_AIR becomes LANDING in LAND or RTL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.commander.types import DisarmReason, LandedState
from autopilot.failsafe_config import FailsafeConfig

#: The reference counts as "not commanding upward" up to this far above the vehicle (m).
DESCENT_INTENT_MARGIN_M = 0.05
#: A mission waiting on the ground takes off again once its reference is this far above (m).
RETAKEOFF_MARGIN_M = 0.2
#: TAKEOFF becomes IN_AIR this far above ``landed_alt_m`` (m).
TAKEOFF_CLEAR_M = 0.3

_AIRBORNE = (LandedState.IN_AIR, LandedState.LANDING)


@dataclass(frozen=True, slots=True)
class LandInputs:
    """One control step's facts for the land detector (world ENU, SI units, simulated time)."""

    t_s: float  # simulated time (s)
    alt_m: float  # estimated height above the home ground plane (ENU z, m)
    vel_m_s: np.ndarray  # estimated velocity (ENU, m/s)
    ref_z_m: float  # the reference's z now (m)
    thrust_ratio: float | None  # commanded U1 over the learnt hover thrust (None: not known)
    landing_mode: bool  # in LAND or RTL
    guided: bool  # in GUIDED (a commanded takeoff reports its own completion)
    mission_continues: bool  # flying an unfinished mission in AUTO (it may land and go on)
    took_off: bool  # took off since arming
    armed_at_s: float  # simulated time of arming (s)
    #: The flight core descends on thrust alone (the IMU failed: no attitude control, at most a
    #: fraction of hover thrust), so the reference does not say where the vehicle goes: it sinks
    #: faster than a LAND reference and would wait on the ground for it (measured: on the ground
    #: 1.5 s after the failure at 2 m, "Landed" 7.5 s after it).
    thrust_only_descent: bool = False


@dataclass(frozen=True, slots=True)
class LandUpdate:
    """The detector's verdict: the new landed state, whether a touchdown was detected in this
    step (report "Landed"), and the disarm it asks for (None: stay armed)."""

    state: LandedState
    touchdown: bool = False
    disarm: DisarmReason | None = None


class LandDetector:
    """Times the landing conditions; the caller applies the verdict (:class:`LandUpdate`)."""

    def __init__(self) -> None:
        #: Since when the landing conditions hold (flying) or the vehicle is landed (on the
        #: ground), simulated s; None when neither.
        self.since_s: float | None = None

    def reset(self) -> None:
        """Forget the timers (on arming)."""
        self.since_s = None

    def suspected(self, state: LandedState) -> bool:
        """Flying with the landing conditions holding, not yet for ``land_detect_s``."""
        return state in _AIRBORNE and self.since_s is not None

    @staticmethod
    def conditions_hold(cfg: FailsafeConfig, inp: LandInputs) -> bool:
        """Low, slow, not commanded upward and (when known) at low thrust."""
        v = inp.vel_m_s
        low_and_slow = (inp.alt_m <= cfg.landed_alt_m and abs(float(v[2])) <= cfg.landed_speed_m_s
                        and math.hypot(float(v[0]), float(v[1])) <= cfg.land_xy_speed_m_s)
        descending_intent = inp.thrust_only_descent or inp.ref_z_m <= inp.alt_m + DESCENT_INTENT_MARGIN_M
        low_thrust = inp.thrust_ratio is None or inp.thrust_ratio <= cfg.land_thr_frac
        return low_and_slow and descending_intent and low_thrust

    def update(self, cfg: FailsafeConfig, state: LandedState, inp: LandInputs) -> LandUpdate:
        """Advance from landed state ``state`` with this step's facts (call while armed)."""
        t = inp.t_s
        if state == LandedState.TAKEOFF and inp.alt_m > cfg.landed_alt_m + TAKEOFF_CLEAR_M and not inp.guided:
            state = LandedState.IN_AIR
        if state == LandedState.IN_AIR and inp.landing_mode:
            state = LandedState.LANDING
        touchdown = False
        if state in _AIRBORNE and self.conditions_hold(cfg, inp):
            if self.since_s is None:
                self.since_s = t
            if t - self.since_s >= cfg.land_detect_s:
                state = LandedState.ON_GROUND
                touchdown = True
                self.since_s = t  # the disarm delay counts from here
        elif state != LandedState.ON_GROUND:
            self.since_s = None
        if state != LandedState.ON_GROUND:
            return LandUpdate(state, touchdown)
        if self.since_s is None:
            self.since_s = t
        if inp.mission_continues:
            # A mission that continues after a landing item: wait, or take off again.
            if inp.ref_z_m > inp.alt_m + RETAKEOFF_MARGIN_M:
                self.since_s = None
                return LandUpdate(LandedState.TAKEOFF, touchdown)
            return LandUpdate(state, touchdown)
        disarm = None
        if inp.took_off and t - self.since_s >= cfg.land_disarm_delay_s:
            disarm = DisarmReason.LANDED
        elif not inp.took_off and cfg.auto_disarm_idle_s > 0 and t - inp.armed_at_s >= cfg.auto_disarm_idle_s:
            disarm = DisarmReason.IDLE
        return LandUpdate(state, touchdown, disarm)
