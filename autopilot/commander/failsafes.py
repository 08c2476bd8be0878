"""Failsafes (``FailsafeConfig``), pure logic on simulated time and the process's link facts.

* Plant link lost (no sensor frame for ``plant_timeout_s``) while armed -> motors cut and disarm
  (EMERGENCY when it happened in flight); disarmed, only reported. A lockstep plant's silence
  (``LinkStatus.plant_lockstep``) is only reported ("paused, waiting"): simulated time is paused
  with it; after ``plant_lockstep_timeout_s`` it is taken as gone (motors cut, disarm). A plant
  whose liveliness token went while its frames were arriving (``LinkStatus.plant_gone``: the
  process was killed or exited) is lost at once, lockstep or not.
* Estimator unhealthy for ``estimator_timeout_s`` while flying -> LAND (only reported when the
  reference is already descending onto the ground).
* Fence breach (``fence_alt_max_m`` above home, ``fence_radius_m`` from home) -> RTL.
* GCS heartbeat lost for ``gcs_timeout_s`` (after one was seen, ``gcs_action`` != 0) while
  flying -> RTL / LAND / LOITER.
* Control loop overrunning (frames skipped, ``autopilot.loop_timing``) -> reported at once
  (STATUSTEXT, ``loop_ok`` for SYS_STATUS) and every ``OVERRUN_REPORT_INTERVAL_S``; sustained
  while flying -> BRAKE (hold here), then LAND if it has not recovered after ``overrun_hold_s``
  (``overrun_action``; or LAND at once, or report only).

* Sensors (:meth:`Failsafes.sensors`, on :class:`~autopilot.commander.types.SensorHealth`):
  every loss and return of position fixes, heading fixes and the barometer is reported
  ("EKF: position lost" ... "EKF: position restored"; a sensor never seen is not "lost"). Position
  lost while flying: dead reckoning holding the reference for ``pos_timeout_s``, then ``pos_act``
  (report / LAND level / hold altitude level: :class:`Level` makes the commander fly its
  references on their altitude only). Heading lost: yaw from the gyro, no failsafe. IMU failed
  (the estimator's input checks): "EKF: IMU failed (<fault>)"; flying -> LAND (the flight core
  flies level with zero torques), armed on the ground -> disarm.
* Control saturation (:meth:`Failsafes.saturation`): the share of control steps with the mixer
  saturated, over :data:`SAT_TAU_S` (low-pass), above :data:`SAT_ON_FRACTION` -> "Motor
  saturation" (every :data:`SAT_REPORT_INTERVAL_S` while it lasts; ``motors_ok`` false for
  SYS_STATUS MOTOR_OUTPUTS); the mixer saturated with a roll/pitch error above
  :data:`LOSS_OF_CONTROL_ATT_RAD` for :data:`LOSS_OF_CONTROL_S` (a motor lost) -> LAND; control
  saturated (mixer, tilt or thrust limit) with a position error above :data:`WIND_POS_ERR_M`
  that keeps growing, for :data:`WIND_SUSTAIN_S` -> "Wind beyond limits", then ``wind_act``
  (report / LAND flown level without fighting the wind: drifting with it, not climbing).
* Crash check (``crash_check``, ArduPilot's): armed with a roll/pitch error above
  :data:`CRASH_ATT_ERR_RAD` for :data:`CRASH_CHECK_S` -> "Crash: disarming", disarm.

Each check reads the vehicle through :class:`FailsafeView` and returns the actions to take, in
order (:class:`Say`, :class:`EnterMode`, :class:`Disarm`); the commander carries them out
before the next check runs, so each check sees the previous one's effect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from autopilot.commander.types import DisarmReason, LinkStatus, SensorHealth, Severity
from autopilot.failsafe_config import (
    GCS_ACTION_LAND,
    GCS_ACTION_LOITER,
    GCS_ACTION_NONE,
    GCS_ACTION_RTL,
    OVERRUN_ACTION_LAND,
    OVERRUN_ACTION_REPORT,
    POS_ACTION_ALT_HOLD,
    POS_ACTION_REPORT,
    WIND_ACTION_LAND,
    FailsafeConfig,
)
from autopilot.loop_timing import OverrunLevel, OverrunStatus
from autopilot.modes import FlightMode
from autopilot.estimator_interface import NavState

#: An ongoing control-loop overrun is re-reported this often (simulated seconds).
OVERRUN_REPORT_INTERVAL_S = 5.0
#: Modes that already bring the vehicle down (a failsafe does not switch away from them).
LANDING_MODES = frozenset({FlightMode.LAND, FlightMode.RTL})
#: Control saturation: low-pass time constant of the share of saturated control steps (s), the
#: share above which the mixer counts as saturated (and below which it is ok again), and the
#: interval of the "Motor saturation" report while it lasts (simulated s). 0.25 s: a motor lost
#: at hover is reported (~0.2 s of continuous saturation) before the crash it usually ends in
#: (~0.7 s), which at 0.5 s could come first and latch the IMU failure on the impact.
SAT_TAU_S = 0.25
SAT_ON_FRACTION = 0.5
SAT_OFF_FRACTION = 0.1
SAT_REPORT_INTERVAL_S = 5.0
#: Loss of control (a motor off): mixer saturated and roll/pitch error above this (rad) ...
LOSS_OF_CONTROL_ATT_RAD = 0.35
#: ... for this long (s) -> LAND.
LOSS_OF_CONTROL_S = 0.3
#: Crash check (ArduPilot's CRASH_CHECK_ANGLE_DEVIATION_DEG / CRASH_CHECK_TRIGGER_SEC): armed
#: with a roll/pitch error above this (rad, 30 deg) ...
CRASH_ATT_ERR_RAD = math.radians(30.0)
#: ... for this long (s) -> disarm (``crash_check``): a vehicle on its back or tumbling is not
#: flown back, and rotors spinning on the ground are the hazard.
CRASH_CHECK_S = 2.0
#: Wind beyond limits: control saturated with a position error above this (m) ...
WIND_POS_ERR_M = 2.0
#: ... growing by at least this much per second (m/s) ...
WIND_POS_ERR_GROWTH_M_S = 0.1
#: ... for this long (s).
WIND_SUSTAIN_S = 1.0

#: The mode each ``gcs_action`` switches to (unknown values: RTL).
GCS_ACTION_MODE: dict[int, FlightMode] = {
    GCS_ACTION_RTL: FlightMode.RTL,
    GCS_ACTION_LAND: FlightMode.LAND,
    GCS_ACTION_LOITER: FlightMode.LOITER,
}


# ---- actions -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Say:
    """Send a STATUSTEXT."""

    text: str
    severity: Severity = Severity.INFO


@dataclass(frozen=True, slots=True)
class EnterMode:
    """Switch to ``mode`` (the "Mode X (reason)" STATUSTEXT names ``reason``)."""

    mode: FlightMode
    reason: str


@dataclass(frozen=True, slots=True)
class Disarm:
    """Disarm now (motors cut)."""

    reason: DisarmReason


@dataclass(frozen=True, slots=True)
class Level:
    """Fly the references on their altitude only, with level attitude (``on``), or with
    position control again (the commander re-plans the current mode from where it is)."""

    on: bool
    #: keep cancelling the estimated horizontal disturbance (position lost: the trim that was
    #: level), or not (wind beyond limits: fighting it saturates and climbs; drift with it)
    trim: bool = True


FailsafeAction = Say | EnterMode | Disarm | Level


class FailsafeView(Protocol):
    """What the failsafes read of the vehicle (implemented by the commander)."""

    @property
    def fs(self) -> FailsafeConfig: ...

    @property
    def t_s(self) -> float: ...  # simulated time (s)

    @property
    def armed(self) -> bool: ...

    @property
    def flying(self) -> bool: ...

    @property
    def mode(self) -> FlightMode: ...

    @property
    def link(self) -> LinkStatus: ...

    @property
    def nav(self) -> NavState | None: ...

    @property
    def pos_m(self) -> np.ndarray: ...  # estimated position (world ENU, m)

    def reference_z_now(self) -> float: ...  # the reference's z now (m)

    def reference_pos_now(self) -> np.ndarray: ...  # the reference's position now (world ENU, m)


def fence_breached(cfg: FailsafeConfig, pos_m: np.ndarray) -> bool:
    """``pos_m`` (ENU, m, home at the origin) is above ``fence_alt_max_m`` or farther than
    ``fence_radius_m`` horizontally from home (whether or not the fence is enabled)."""
    return float(pos_m[2]) > cfg.fence_alt_max_m or math.hypot(float(pos_m[0]), float(pos_m[1])) > cfg.fence_radius_m


@dataclass
class FailsafeLatch:
    """Which failsafes have fired (each acts once per occurrence) and their timers (simulated s)."""

    estimator_bad_since_s: float | None = None
    estimator_triggered: bool = False
    fence_triggered: bool = False
    gcs_triggered: bool = False
    plant_triggered: bool = False
    plant_paused: bool = False  # a lockstep plant is silent: reported as a pause, waited for
    overrun_reported_s: float | None = None  # last overrun STATUSTEXT
    overrun_triggered: bool = False
    overrun_hold_since_s: float | None = None  # the failsafe's BRAKE hold started


    pos_acted: bool = False  # pos_act was carried out for this loss (also "report only")
    pos_triggered: bool = False  # ... and it flies level (LAND or hold altitude)
    imu_triggered: bool = False  # the IMU failsafe acted (LAND or disarm)
    wind_triggered: bool = False
    loss_of_control_triggered: bool = False


@dataclass
class SensorPresence:
    """Lost / restored of one aiding sensor: it can be "lost" only once it was ok (a sensor
    never seen, e.g. booting or not fitted, is not lost). :meth:`update` returns the transition."""

    seen: bool = False
    lost_since_s: float | None = None  # simulated time (s) it was lost, None while ok

    @property
    def lost(self) -> bool:
        return self.lost_since_s is not None

    def update(self, ok: bool, t_s: float) -> tuple[str, float] | None:
        """``("lost", 0.0)`` when ``ok`` turns false after the sensor was seen, ``("restored",
        seconds it was lost)`` when it turns true again, else None."""
        if ok:
            self.seen = True
            if self.lost_since_s is None:
                return None
            lost_s, self.lost_since_s = t_s - self.lost_since_s, None
            return "restored", lost_s
        if self.seen and self.lost_since_s is None:
            self.lost_since_s = t_s
            return "lost", 0.0
        return None


@dataclass
class SensorLatch:
    """What the vehicle has said about its sensors (kept across flights: a sensor's state is not
    a flight's)."""

    position: SensorPresence = field(default_factory=SensorPresence)
    heading: SensorPresence = field(default_factory=SensorPresence)
    baro: SensorPresence = field(default_factory=SensorPresence)
    imu_failed: bool = False


@dataclass
class SaturationState:
    """Low-pass shares of saturated control steps and the timers of the saturation checks."""

    mixer_fraction: float = 0.0
    control_fraction: float = 0.0
    mixer_saturated: bool = False  # mixer_fraction above SAT_ON_FRACTION (hysteresis)
    reported_s: float | None = None
    last_t_s: float | None = None
    loc_since_s: float | None = None  # loss-of-control conditions hold since
    crash_since_s: float | None = None  # crash-check conditions hold since
    wind_since_s: float | None = None  # wind conditions hold since
    wind_reported: bool = False
    err_hist: list = field(default_factory=list)  # (t_s, horizontal position error m)


class Failsafes:
    """The failsafe checks and their latched state (see the module docstring)."""

    def __init__(self) -> None:
        self.latch = FailsafeLatch()
        self.sensor_latch = SensorLatch()
        self.sat = SaturationState()
        self.emergency = False  # the plant link was lost in flight (MAV_STATE_EMERGENCY)
        self.loop_ok = True  # the control loop serves every frame (SYS_STATUS control health)
        self.loop_status: OverrunStatus | None = None

    def rearm(self) -> None:
        """A new flight: every latch cleared but the plant link's (still lost or not)."""
        self.latch = FailsafeLatch(plant_triggered=self.latch.plant_triggered, plant_paused=self.latch.plant_paused)
        self.sat = SaturationState()

    @property
    def critical(self) -> bool:
        """A failsafe other than the plant link has fired (MAV_STATE_CRITICAL while armed)."""
        la = self.latch
        return (la.estimator_triggered or la.fence_triggered or la.gcs_triggered or la.overrun_triggered
                or la.pos_triggered or la.imu_triggered or la.wind_triggered or la.loss_of_control_triggered)

    @property
    def motors_ok(self) -> bool:
        """The mixer is not saturated most of the time (SYS_STATUS MOTOR_OUTPUTS health)."""
        return not self.sat.mixer_saturated

    @property
    def level(self) -> bool:
        """The position-loss failsafe flies level (no horizontal position control)."""
        return self.latch.pos_triggered

    def plant(self, v: FailsafeView) -> list[FailsafeAction]:
        latch = self.latch
        silence = v.link.plant_silence_s
        if v.link.plant_gone:
            # the plant's liveliness token went while its frames were arriving: the process is
            # gone (killed, exited), so there is nothing to wait for, lockstep or not
            if latch.plant_triggered:
                return []
            latch.plant_triggered = True
            latch.plant_paused = False
            if v.armed:
                self.emergency = v.flying
                return [Say("Plant link lost: plant gone, motors cut", Severity.CRITICAL),
                        Disarm(DisarmReason.PLANT_LINK_LOST)]
            return [Say("Plant link lost: plant gone", Severity.WARNING)]
        if v.link.plant_lockstep and v.fs.plant_timeout_s < silence <= v.fs.plant_lockstep_timeout_s:
            # lockstep (as ArduPilot and PX4 SITL): simulated time stops with the plant's
            # frames, so the vehicle is where it was when they resume; cutting the motors now
            # would drop it out of the sky at the next frame (a busy machine, a fleet)
            if latch.plant_paused or latch.plant_triggered:
                return []
            latch.plant_paused = True
            return [Say(f"Plant link silent {silence:.1f} s: lockstep paused",
                        Severity.WARNING)]
        timeout = v.fs.plant_lockstep_timeout_s if v.link.plant_lockstep else v.fs.plant_timeout_s
        if silence > timeout:
            if latch.plant_triggered:
                return []
            latch.plant_triggered = True
            if v.armed:
                self.emergency = v.flying
                return [Say(f"Plant link lost for {silence:.1f} s: motors cut", Severity.CRITICAL),
                        Disarm(DisarmReason.PLANT_LINK_LOST)]
            if math.isfinite(silence):
                return [Say(f"Plant link lost (no sensor data for {silence:.1f} s)", Severity.WARNING)]
            return [Say("Plant link: no sensor data yet (is the plant running?)", Severity.WARNING)]
        if (latch.plant_triggered or latch.plant_paused) and v.nav is not None:
            paused_only = not latch.plant_triggered
            latch.plant_triggered = latch.plant_paused = False
            self.emergency = False
            return [Say("Plant link back: lockstep simulation resumed" if paused_only else "Plant link restored",
                        Severity.NOTICE)]
        return []

    def estimator(self, v: FailsafeView, nav: NavState, sensors: SensorHealth | None = None) -> list[FailsafeAction]:
        """Estimator unhealthy for ``estimator_timeout_s`` while flying -> LAND. Lost fixes and
        a failed IMU have failsafes of their own (:meth:`sensors`): with ``sensors`` the
        estimate counts as bad only when it is unsound apart from them (``estimator_ok``; when
        that is not known, an unhealthy estimate with a fix lost or the IMU failed is theirs)."""
        latch = self.latch
        s = sensors if sensors is not None else SensorHealth()
        if not s.imu_ok:
            ok = True  # the IMU failsafe has it (an estimate without IMU cannot be sound)
        elif s.estimator_ok is not None:
            ok = s.estimator_ok
        else:
            ok = nav.healthy or not (s.position_ok and s.heading_ok and s.imu_ok)
        if ok:
            latch.estimator_bad_since_s = None
            latch.estimator_triggered = False
            return []
        if latch.estimator_bad_since_s is None:
            latch.estimator_bad_since_s = v.t_s
        if (not v.flying or latch.estimator_triggered
                or v.t_s - latch.estimator_bad_since_s < v.fs.estimator_timeout_s):
            return []
        latch.estimator_triggered = True
        if v.reference_z_now() <= 0.0:
            # Already descending onto the ground (LAND, RTL or a mission's land item):
            # switching to LAND would change nothing but the mission state.
            return [Say("Estimator unhealthy while landing", Severity.WARNING)]
        actions: list[FailsafeAction] = [Say("Failsafe: estimator unhealthy -> LAND", Severity.CRITICAL)]
        if not s.position_ok:
            latch.pos_triggered = True
            actions.append(Level(True))  # no position: descend where it is
        if v.mode != FlightMode.LAND:
            actions.append(EnterMode(FlightMode.LAND, "estimator failsafe"))
        return actions

    # ---- sensors ---------------------------------------------------------------------------

    def sensors(self, v: FailsafeView, s: SensorHealth) -> list[FailsafeAction]:
        """Report sensor losses and returns; act on position loss and IMU failure (module
        docstring). Call every step with a navigation state, armed or not."""
        return self._imu(v, s) + self._position(v, s) + self._heading_baro(v, s)

    def _imu(self, v: FailsafeView, s: SensorHealth) -> list[FailsafeAction]:
        sl, la = self.sensor_latch, self.latch
        if s.imu_ok:
            if sl.imu_failed:
                sl.imu_failed = False
                la.imu_triggered = False
                return [Say("EKF: IMU restored", Severity.NOTICE)]
            return []
        actions: list[FailsafeAction] = []
        if not sl.imu_failed:
            sl.imu_failed = True
            actions.append(Say(f"EKF: IMU failed ({s.imu_fault or 'unknown'})", Severity.CRITICAL))
        if la.imu_triggered or not v.armed:
            return actions
        la.imu_triggered = True
        if not v.flying:
            # on the ground with no attitude measurement: do not take off, stop the rotors
            return actions + [Disarm(DisarmReason.IMU_FAILED)]
        if v.mode in LANDING_MODES and v.reference_z_now() <= 0.0:
            return actions + [Say("Failsafe: IMU failed while landing", Severity.CRITICAL)]
        actions.append(Say("Failsafe: IMU failed -> LAND (level, no torque)", Severity.CRITICAL))
        if v.mode != FlightMode.LAND:
            actions.append(EnterMode(FlightMode.LAND, "IMU failsafe"))
        return actions

    def _position(self, v: FailsafeView, s: SensorHealth) -> list[FailsafeAction]:
        la, pos = self.latch, self.sensor_latch.position
        cfg = v.fs
        change = pos.update(s.position_ok, v.t_s)
        actions: list[FailsafeAction] = []
        if change is not None and change[0] == "restored":
            actions.append(Say(f"EKF: position restored (lost {change[1]:.1f} s)", Severity.NOTICE))
            la.pos_acted = False
            if la.pos_triggered:
                la.pos_triggered = False
                actions.append(Level(False))
            return actions
        if not pos.lost:
            return actions  # ok, or never had a fix (booting): nothing lost
        if change is not None:
            text = "EKF: position lost"
            if v.flying:
                text += f", dead reckoning ({float(cfg.pos_timeout_s):g} s)"
            actions.append(Say(text, Severity.WARNING))
        if not v.flying or la.pos_acted:
            return actions
        lost_s = v.t_s - pos.lost_since_s
        if lost_s < float(cfg.pos_timeout_s):
            return actions
        la.pos_acted = True
        action = int(cfg.pos_act)
        if action == POS_ACTION_REPORT:
            return actions + [Say(f"Failsafe: position lost for {lost_s:.1f} s (report only, dead reckoning on)",
                                  Severity.CRITICAL)]
        la.pos_triggered = True
        if action == POS_ACTION_ALT_HOLD:
            actions += [Say("Failsafe: position lost -> ALT_HOLD (level, holding altitude)", Severity.CRITICAL),
                        Level(True)]
            if v.mode != FlightMode.ALT_HOLD:
                actions.append(EnterMode(FlightMode.ALT_HOLD, "position failsafe"))
            return actions
        actions += [Say("Failsafe: position lost -> LAND (level, descending in place)", Severity.CRITICAL), Level(True)]
        if v.mode != FlightMode.LAND:
            actions.append(EnterMode(FlightMode.LAND, "position failsafe"))
        return actions

    def _heading_baro(self, v: FailsafeView, s: SensorHealth) -> list[FailsafeAction]:
        """Heading and barometer: reported, no failsafe (the EKF degrades: yaw from the gyro,
        altitude from the position fixes)."""
        sl = self.sensor_latch
        actions: list[FailsafeAction] = []
        for presence, ok, lost_text, restored_text in (
                (sl.heading, s.heading_ok, "EKF: heading lost, yaw from the gyro", "EKF: heading restored"),
                (sl.baro, s.baro_ok, "EKF: barometer lost, altitude from the position fixes",
                 "EKF: barometer restored")):
            change = presence.update(ok, v.t_s)
            if change is not None:
                lost = change[0] == "lost"
                actions.append(Say(lost_text if lost else restored_text,
                                   Severity.WARNING if lost else Severity.NOTICE))
        return actions

    # ---- control saturation ----------------------------------------------------------------

    def saturation(self, v: FailsafeView, s: SensorHealth) -> list[FailsafeAction]:
        """Mixer / control saturation, loss of control and wind beyond limits (module
        docstring). Call every control step with a navigation state while armed."""
        st, la = self.sat, self.latch
        t = v.t_s
        dt = 0.0 if st.last_t_s is None else max(0.0, t - st.last_t_s)
        st.last_t_s = t
        k = min(1.0, dt / SAT_TAU_S)
        st.mixer_fraction += k * ((1.0 if s.mixer_saturated else 0.0) - st.mixer_fraction)
        st.control_fraction += k * ((1.0 if s.control_saturated else 0.0) - st.control_fraction)
        actions: list[FailsafeAction] = []
        if st.mixer_fraction >= SAT_ON_FRACTION:
            st.mixer_saturated = True
        elif st.mixer_fraction <= SAT_OFF_FRACTION:
            st.mixer_saturated = False
            st.reported_s = None
        if st.mixer_saturated and (st.reported_s is None or t - st.reported_s >= SAT_REPORT_INTERVAL_S):
            st.reported_s = t
            actions.append(Say(f"Motor saturation ({100.0 * st.mixer_fraction:.0f} % of steps)", Severity.WARNING))
        if v.fs.crash_check and s.attitude_error_rad > CRASH_ATT_ERR_RAD:
            if st.crash_since_s is None:
                st.crash_since_s = t
            if t - st.crash_since_s >= CRASH_CHECK_S:
                st.crash_since_s = None
                return actions + [Say(f"Crash: disarming (roll/pitch error {s.attitude_error_rad:.2f} rad for "
                                      f"{CRASH_CHECK_S:.0f} s)", Severity.CRITICAL), Disarm(DisarmReason.CRASH)]
        else:
            st.crash_since_s = None
        if not v.flying:
            st.loc_since_s = st.wind_since_s = None
            st.err_hist.clear()
            return actions
        # a motor lost: the mixer cannot give the torque and the attitude runs away
        if st.mixer_saturated and s.attitude_error_rad > LOSS_OF_CONTROL_ATT_RAD:
            if st.loc_since_s is None:
                st.loc_since_s = t
            if t - st.loc_since_s >= LOSS_OF_CONTROL_S and not la.loss_of_control_triggered:
                la.loss_of_control_triggered = True
                actions.append(Say(f"Failsafe: loss of attitude control (attitude error "
                                   f"{s.attitude_error_rad:.2f} rad, motor?) -> LAND", Severity.CRITICAL))
                if v.mode != FlightMode.LAND:
                    actions.append(EnterMode(FlightMode.LAND, "loss of control"))
        else:
            st.loc_since_s = None
        # wind beyond limits: saturated and drifting away from the reference
        ref = v.reference_pos_now()
        pos = v.pos_m
        err = float(np.linalg.norm(ref - pos))
        st.err_hist.append((t, err))
        while st.err_hist and t - st.err_hist[0][0] > 1.0:
            st.err_hist.pop(0)
        t0, e0 = st.err_hist[0]
        growing = t - t0 >= 0.5 and (err - e0) / (t - t0) >= WIND_POS_ERR_GROWTH_M_S
        if st.control_fraction >= SAT_ON_FRACTION and err > WIND_POS_ERR_M and growing and not self.level:
            if st.wind_since_s is None:
                st.wind_since_s = t
            if t - st.wind_since_s >= WIND_SUSTAIN_S and not st.wind_reported:
                st.wind_reported = True
                land = int(v.fs.wind_act) == WIND_ACTION_LAND
                actions.append(Say(f"Wind beyond limits: position error {err:.1f} m and growing"
                                   + (" -> LAND" if land else ""), Severity.CRITICAL))
                if land and not la.wind_triggered:
                    la.wind_triggered = True
                    # the rotors cannot hold the position: stop fighting the wind horizontally
                    # (at the tilt limit the thrust goes into a climb) and come down, drifting
                    actions.append(Level(True, trim=False))
                    if v.mode != FlightMode.LAND:
                        actions.append(EnterMode(FlightMode.LAND, "wind failsafe"))
        else:
            st.wind_since_s = None
            if err < WIND_POS_ERR_M:
                st.wind_reported = False
        return actions

    def fence(self, v: FailsafeView) -> list[FailsafeAction]:
        cfg = v.fs
        if not cfg.fence_enabled or not v.flying:
            return []
        pos = v.pos_m
        breach = fence_breached(cfg, pos)
        if not breach:
            self.latch.fence_triggered = False
            return []
        if self.latch.fence_triggered:
            return []
        self.latch.fence_triggered = True
        alt = float(pos[2])
        what = f"altitude {alt:.1f} m" if alt > cfg.fence_alt_max_m else f"distance {math.hypot(pos[0], pos[1]):.1f} m"
        if v.mode in LANDING_MODES:  # already coming down: not turned back (ArduPilot's rule)
            return [Say(f"Failsafe: fence breach ({what}), already in {v.mode.name}", Severity.CRITICAL)]
        return [Say(f"Failsafe: fence breach ({what}) -> RTL", Severity.CRITICAL),
                EnterMode(FlightMode.RTL, "fence")]

    def gcs(self, v: FailsafeView) -> list[FailsafeAction]:
        action = int(v.fs.gcs_action)
        silence = v.link.gcs_silence_s
        if action == GCS_ACTION_NONE or silence is None:
            return []
        if silence <= v.fs.gcs_timeout_s:
            if self.latch.gcs_triggered:
                self.latch.gcs_triggered = False
                return [Say("GCS link restored", Severity.NOTICE)]
            return []
        if not v.flying or self.latch.gcs_triggered:
            return []
        self.latch.gcs_triggered = True
        target = GCS_ACTION_MODE.get(action, FlightMode.RTL)
        actions: list[FailsafeAction] = [Say(f"Failsafe: GCS lost {silence:.1f} s -> {target.name}", Severity.CRITICAL)]
        # LAND already comes down where it is: an RTL failsafe does not fly it home again.
        if v.mode != target and not (target == FlightMode.RTL and v.mode == FlightMode.LAND):
            actions.append(EnterMode(target, "GCS failsafe"))
        return actions

    def overrun(self, v: FailsafeView, loop: OverrunStatus) -> list[FailsafeAction]:
        """Report frames the loop could not control in time; act when it is sustained."""
        self.loop_status = loop
        latch = self.latch
        actions: list[FailsafeAction] = []
        if loop.level == OverrunLevel.OK:
            if not self.loop_ok:
                self.loop_ok = True
                latch.overrun_reported_s = None
                actions.append(Say("Control loop keeps up again", Severity.NOTICE))
            if latch.overrun_triggered:
                latch.overrun_triggered = False
                if latch.overrun_hold_since_s is not None:
                    latch.overrun_hold_since_s = None
                    actions.append(Say("Overrun failsafe: loop recovered, holding position", Severity.NOTICE))
            return actions
        self.loop_ok = False
        if latch.overrun_reported_s is None or v.t_s - latch.overrun_reported_s >= OVERRUN_REPORT_INTERVAL_S:
            latch.overrun_reported_s = v.t_s
            actions.append(Say(f"Control loop overrun: {loop.skipped_window} frames skipped in 1 s "
                               f"({100.0 * loop.window_fraction:.0f} %, worst pass {loop.worst_step_s * 1e3:.0f} ms)",
                               Severity.WARNING))
        action = int(v.fs.overrun_action)
        if loop.level != OverrunLevel.SUSTAINED or action == OVERRUN_ACTION_REPORT or not v.flying:
            return actions
        if not latch.overrun_triggered:
            latch.overrun_triggered = True
            if v.mode in LANDING_MODES:
                actions.append(Say("Failsafe: control loop overrun while landing", Severity.CRITICAL))
            elif action == OVERRUN_ACTION_LAND:
                actions += [Say("Failsafe: control loop overrun -> LAND", Severity.CRITICAL),
                            EnterMode(FlightMode.LAND, "overrun failsafe")]
            else:
                hold_s = float(v.fs.overrun_hold_s)
                latch.overrun_hold_since_s = v.t_s
                actions += [Say(f"Failsafe: control loop overrun -> BRAKE, LAND in {hold_s:.0f} s", Severity.CRITICAL),
                            EnterMode(FlightMode.BRAKE, "overrun failsafe")]
            return actions
        since = latch.overrun_hold_since_s
        if since is not None and v.t_s - since >= float(v.fs.overrun_hold_s):
            latch.overrun_hold_since_s = None
            if v.mode == FlightMode.BRAKE:
                actions += [Say("Failsafe: control loop still overrunning -> LAND", Severity.CRITICAL),
                            EnterMode(FlightMode.LAND, "overrun failsafe")]
        return actions
