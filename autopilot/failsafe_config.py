"""Failsafe settings (section ``[failsafe]``), all exposed as parameters (``FS_*``).

Actions, in the order the commander checks them each step:

* plant-link loss: no sensor frame for ``plant_timeout_s`` while flying -> motors cut (as an ESC
  with no signal would); reported with STATUSTEXT and SYS_STATUS health; recovers when the plant
  returns (disarmed, on the ground).
* estimator unhealthy for ``estimator_timeout_s`` while flying -> LAND.
* geofence (``fence_enabled``): altitude above home > ``fence_alt_max_m`` or horizontal distance
  from home > ``fence_radius_m`` -> RTL (LAND if already returning and still outside).
* GCS heartbeat loss (``gcs_action`` != 0): once a GCS heartbeat has been seen, none for
  ``gcs_timeout_s`` while flying -> action. Off by default, as in ArduPilot (FS_GCS_ENABLE=0)
  and PX4 (NAV_DLL_ACT=0).
* control-loop overrun (``autopilot.loop_timing``): any frame the loop could not control in
  time is reported (STATUSTEXT, SYS_STATUS control health); more than ``overrun_max_frac`` of
  the frames of a 1 s window skipped for ``overrun_timeout_s`` while flying -> ``overrun_action``
  (default: hold position in BRAKE, then LAND if the loop has not recovered after
  ``overrun_hold_s``). It only ever makes the vehicle stop and come down, never climb or fly on.
* position fixes lost (the estimator's sensor timeout, ``EKF_SENS_TIMEOUT``): reported at once;
  the vehicle dead-reckons on the IMU holding its reference for ``pos_timeout_s``, then
  ``pos_act``: 0 report only, 1 LAND (default) with level attitude (no horizontal position
  control: it descends where it is instead of chasing a drifting estimate), 2 hold the altitude
  with level attitude (ALT_HOLD-like). Never a fly-away: without position the horizontal
  references are not flown.
* IMU failed (the estimator's input checks: dead, frozen or implausible samples) while flying ->
  LAND with zero torques and level attitude; disarm on the ground (land detector, or the
  landing timeout once the landing reference has reached its floor).
* control saturation (mixer priority, tilt or thrust limit) sustained with a growing position
  error (wind beyond what the rotors hold) -> ``wind_act``: 0 report only, 1 LAND; with a
  growing attitude error (a motor lost) -> LAND.

Speeds and the RTL altitude are navigation settings (``[navigation]``, ``NAV_*``).
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.config_loader import param

#: Values of ``gcs_action`` (REAL32 parameter FS_GCS_ACT).
GCS_ACTION_NONE = 0
GCS_ACTION_RTL = 1
GCS_ACTION_LAND = 2
GCS_ACTION_LOITER = 3

#: Values of ``overrun_action`` (FS_OVR_ACT).
OVERRUN_ACTION_REPORT = 0
OVERRUN_ACTION_HOLD_LAND = 1
OVERRUN_ACTION_LAND = 2

#: Values of ``pos_act`` (FS_POS_ACT): what to do once position fixes have been lost for
#: ``pos_timeout_s``.
POS_ACTION_REPORT = 0
POS_ACTION_LAND = 1
POS_ACTION_ALT_HOLD = 2

#: Values of ``wind_act`` (FS_WIND_ACT): sustained saturation with a growing position error.
WIND_ACTION_REPORT = 0
WIND_ACTION_LAND = 1


@dataclass(frozen=True)
class FailsafeConfig:
    plant_timeout_s: float = param(0.5, unit="s", lo=0.01, hi=60.0,
                                   doc="no sensor frame for this long while flying -> cut motors (a lockstep "
                                       "plant: reported only, simulated time is paused)")
    plant_lockstep_timeout_s: float = param(20.0, unit="s", lo=0.5, hi=3600.0,
                                            doc="a lockstep plant silent this long (wall clock) -> taken as gone: "
                                                "motors cut, disarm")
    estimator_timeout_s: float = param(1.0, unit="s", lo=0.0, hi=60.0,
                                       doc="estimator unhealthy for this long while flying -> LAND")
    gcs_action: int = param(GCS_ACTION_NONE, lo=0, hi=3,
                            doc="GCS heartbeat loss action: 0 none, 1 RTL, 2 LAND, 3 LOITER")
    gcs_timeout_s: float = param(5.0, unit="s", lo=0.5, hi=600.0,
                                 doc="GCS heartbeat silence (wall clock) that triggers gcs_action")
    fence_enabled: bool = param(True, doc="geofence on altitude and radius around home -> RTL")
    fence_alt_max_m: float = param(100.0, unit="m", lo=1.0, hi=10000.0, doc="maximum altitude above home")
    fence_radius_m: float = param(300.0, unit="m", lo=1.0, hi=100000.0, doc="maximum horizontal distance from home")
    land_disarm_delay_s: float = param(1.0, unit="s", lo=0.0, hi=60.0,
                                       doc="landed (rotors stopped) this long -> auto-disarm")
    auto_disarm_idle_s: float = param(10.0, unit="s", lo=0.0, hi=600.0,
                                      doc="armed on the ground without a takeoff this long -> disarm (0: never)")
    takeoff_alt_default_m: float = param(2.5, unit="m", lo=0.2, hi=1000.0,
                                         doc="takeoff altitude when NAV_TAKEOFF gives none (or a mission climbs)")
    landed_speed_m_s: float = param(0.15, unit="m/s", lo=0.01, hi=2.0,
                                    doc="landing detector: vertical speed below this near the ground counts as landed")
    land_xy_speed_m_s: float = param(1.0, unit="m/s", lo=0.01, hi=5.0,
                                       doc="landing detector: horizontal speed below this counts as landed")
    landed_alt_m: float = param(0.15, unit="m", lo=0.0, hi=5.0,
                                doc="landing detector: height above home below this counts as on the ground")
    land_thr_frac: float = param(0.8, lo=0.05, hi=1.0,
                                     doc="landing detector: commanded thrust at most this fraction of the hover thrust")
    touchdown_alt_m: float = param(0.5, unit="m", lo=0.0, hi=10.0,
                                   doc="descending below this height above home: touchdown expected (estimator)")
    land_detect_s: float = param(0.5, unit="s", lo=0.05, hi=10.0,
                                      doc="landing detector: all conditions this long -> landed (rotors stop)")
    overrun_action: int = param(OVERRUN_ACTION_HOLD_LAND, lo=0, hi=2,
                                doc="sustained control-loop overrun: 0 report only, 1 hold (BRAKE) then LAND, 2 LAND")
    overrun_max_frac: float = param(0.2, lo=0.01, hi=1.0,
                                    doc="control-loop overrun: fraction of the frames of a 1 s window skipped above which the loop is failing")
    overrun_timeout_s: float = param(1.0, unit="s", lo=0.0, hi=60.0,
                                     doc="control loop failing this long (simulated time) while flying -> overrun_action")
    overrun_hold_s: float = param(3.0, unit="s", lo=0.0, hi=600.0,
                                  doc="overrun failsafe hold: still failing after this long -> LAND")
    pos_timeout_s: float = param(5.0, unit="s", lo=0.0, hi=120.0,
                            doc="position fixes lost: dead-reckon on the IMU this long before pos_act")
    pos_act: int = param(POS_ACTION_LAND, lo=0, hi=2,
                         doc="position lost for pos_timeout_s: 0 report only, 1 LAND level (descend in place), "
                             "2 hold altitude level")
    crash_check: bool = param(True, doc="crash check (ArduPilot's): armed with a roll/pitch error above 30 deg "
                                         "for 2 s (flipped, tumbling, stuck on its side) -> disarm")
    wind_act: int = param(WIND_ACTION_LAND, lo=0, hi=1,
                          doc="control saturated with a growing position error (wind beyond limits): 0 report, 1 LAND")
