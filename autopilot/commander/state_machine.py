"""The commander's state machine: flight modes, arming, takeoff/land, missions, GUIDED targets,
with the land detector (``land_detector``) and the failsafes (``failsafes``) it runs.

Pure logic: no I/O and no clock reads. Each control step the caller gives it the simulated time
(``t_us``), the latest :class:`NavState` and the link facts it measured (:class:`LinkStatus`:
how long the plant and the GCS have been silent, on the wall clock); requests from MAVLink are
method calls returning a :class:`Decision`. Outputs: :attr:`Commander.reference` (the reference
source the flight core tracks), :attr:`Commander.motors_enabled`, and queued :class:`Event`s
(STATUSTEXT, MISSION_ITEM_REACHED, mode changes) drained with :meth:`Commander.drain_events`.

The trajectories come from a :class:`Planner` (``autopilot.commander.planner``); each is a
reference source that also reports progress through ``update(t_s, nav, landed)``.

Behaviour (ArduCopter numbers, see ``autopilot.modes``); arming checks, land detector and
failsafes are described in ``arming``, ``land_detector`` and ``failsafes``:

* Arming in AUTO starts the mission (as PX4's Mission mode); MAV_CMD_MISSION_START also starts
  (or restarts from its first item) it when armed. A mission started on the ground whose first
  item is not a takeoff climbs to that item's altitude first (the planner does this).
* Entering a mode armed flies its :data:`~autopilot.modes.MODE_ACTION`.
* Takeoff (NAV_TAKEOFF, or PX4 AUTO/TAKEOFF): armed and on the ground; the vehicle switches to
  GUIDED and climbs to the commanded altitude above home (``takeoff_alt_default_m`` if none),
  then holds there.
* Landed (ON_GROUND): the flight core holds the controllers and stops the rotors
  (``ground_contact``); below ``touchdown_alt_m`` in a descent the estimator is told a
  touchdown is expected (``touchdown_expected``).
* Disarming in flight needs force (21196): the motors stop at once.
* Upload while flying a mission: the flown trajectory continues; the new mission is used on the
  next AUTO entry (``mission_changed``).
* Flying level (the position-loss failsafe, :class:`~autopilot.commander.failsafes.Level`):
  every reference is wrapped in a :class:`~autopilot.commander.planner.LevelTrajectory` (the
  flight core flies its altitude only, attitude level); GUIDED position targets are refused; a
  failsafe's RTL becomes LAND; when the fixes return the current mode is re-planned from where
  the vehicle is.
* A landing the estimator cannot see touch down (no position and no baro fix, or a failed IMU)
  disarms :data:`BLIND_LAND_WAIT_S` after the landing reference has reached its floor, below
  the ground (``navigation.land_floor_m``), if the land detector has not fired before
  (``DisarmReason.LAND_TIMEOUT``).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Callable, Sequence

import numpy as np

from autopilot.commander.arming import ArmingFailure, first_failed_check
from autopilot.commander.failsafes import (LANDING_MODES, Disarm, EnterMode, FailsafeAction, Failsafes, Level, Say,
                                           fence_breached)
from autopilot.commander.land_detector import DESCENT_INTENT_MARGIN_M, LandDetector, LandInputs
from autopilot.commander.mission_run import MissionRun, mission_valid
from autopilot.commander.planner import LevelTrajectory
from autopilot.commander.types import (ACCEPT, FLYING_STATES, Decision, DisarmReason, Event, EventKind, LandedState,
                                       LinkStatus, MissionSource, MissionState, Planner, Result, SensorHealth, Severity,
                                       SystemState, Trajectory, TrajectoryEvent, TrajectoryEventKind,
                                       VehicleStatus)
from autopilot.failsafe_config import FailsafeConfig
from autopilot.loop_timing import OverrunStatus
from autopilot.modes import (BOOT_MODE, MODE_ACTION, REFUSAL_REASON, SUPPORTED_MODES, FlightMode, ModeAction, ModeRequest,
                             mode_name)
from autopilot.nav_state import NavState
from autopilot.navigation.mission import SpeedKind

#: A new trajectory continues from the current reference state when the vehicle is this close (m).
CONTINUITY_RADIUS_M = 1.0
#: A landing that cannot see its touchdown disarms this long after its reference has reached
#: the floor below the ground (s).
BLIND_LAND_WAIT_S = 2.0
#: The landing reference counts as at its floor: below the ground plane by this much (m) and no
#: longer descending faster than :data:`FLOOR_SPEED_M_S` (m/s).
FLOOR_DEPTH_M = 0.05
FLOOR_SPEED_M_S = 0.01


class Commander:
    """The vehicle's state machine (see the module docstring).

    Args:
        failsafe: failsafe and landing-detector settings.
        planner: trajectory builder.
        mission: the mission store (read only here, except set_current).
        initial_pos_m: where the vehicle starts (world ENU, m), for the first hold reference.
        initial_yaw_rad: its yaw (ENU, rad from east, counter-clockwise).
    """

    def __init__(self, failsafe: FailsafeConfig, planner: Planner, mission: MissionSource,
                 initial_pos_m: Sequence[float] = (0.0, 0.0, 0.0), initial_yaw_rad: float = 0.0) -> None:
        self.fs = failsafe
        self.planner = planner
        self.mission = mission
        self.mode: FlightMode = BOOT_MODE
        self.armed = False
        self.motors_enabled = False
        self.landed_state = LandedState.ON_GROUND
        self.system_state = SystemState.BOOT
        self.t_s = 0.0
        self.nav: NavState | None = None
        self.sensors = SensorHealth()
        self.plant_ok = False
        self.link = LinkStatus()
        self._pos = np.asarray(initial_pos_m, float).reshape(3).copy()
        self._yaw = float(initial_yaw_rad)
        self.reference: Trajectory = planner.hold(0.0, self._pos, self._yaw, smooth=False)
        self._reference_updates = 0  # reference.update() calls (the reference-now cache's key)
        self._ref_now_cache: tuple[Trajectory, float, int, np.ndarray] | None = None
        self._events: deque[Event] = deque(maxlen=200)
        self.failsafes = Failsafes()
        self.land_detector = LandDetector()
        self._armed_at_s = 0.0
        self._took_off = False
        self.run = MissionRun()
        self._guided_target: tuple[np.ndarray, float | None] | None = None
        self.thrust_ratio: float | None = None
        self.level = False  # flying level: references on their altitude only (position lost, wind)
        self._level_trim = True
        self._floor_since_s: float | None = None  # a blind landing's reference at its floor since

    # ---- outputs and views --------------------------------------------------------------------
    def _emit(self, kind: EventKind, text: str = "", severity: Severity = Severity.INFO, seq: int = -1) -> None:
        self._events.append(Event(kind, text, severity, seq))

    def say(self, text: str, severity: Severity = Severity.INFO) -> None:
        """Queue a STATUSTEXT."""
        self._emit(EventKind.STATUSTEXT, text, severity)

    def drain_events(self) -> list[Event]:
        out = list(self._events)
        self._events.clear()
        return out

    @property
    def flying(self) -> bool:
        return self.armed and self.landed_state in FLYING_STATES

    @property
    def ground_contact(self) -> bool:
        """Armed and resting on the ground (before a takeoff, or landed): the flight core holds
        its controllers with the rotors stopped and the estimator applies its ground model."""
        return self.armed and self.landed_state == LandedState.ON_GROUND

    @property
    def vehicle_status(self) -> VehicleStatus:
        """This step's decisions for the flight core (:meth:`FlightCore.set_status`)."""
        return VehicleStatus(self.armed, self.motors_enabled, self.ground_contact, self.land_suspected,
                             self.touchdown_expected, self.landed_state == LandedState.ON_GROUND)

    @property
    def touchdown_expected(self) -> bool:
        """Descending (landing or commanded down) within ``touchdown_alt_m`` of the ground: the
        estimator allows for a sudden stop of the vertical velocity."""
        nav = self.nav
        if not self.armed or nav is None or self.landed_state not in (LandedState.IN_AIR, LandedState.LANDING):
            return False
        alt = float(nav.pos_m[2])
        return alt <= self.fs.touchdown_alt_m and self.reference_z_now() <= alt + DESCENT_INTENT_MARGIN_M

    @property
    def land_suspected(self) -> bool:
        """The land detector's conditions hold but not yet for ``land_detect_s`` (PX4's
        "ground contact" stage): the flight core levels its attitude references."""
        return self.armed and self.land_detector.suspected(self.landed_state)

    @property
    def loop_ok(self) -> bool:
        """The control loop serves every frame (SYS_STATUS control health)."""
        return self.failsafes.loop_ok

    @property
    def loop_status(self) -> OverrunStatus | None:
        return self.failsafes.loop_status

    @property
    def fence_ok(self) -> bool:
        return not self.fs.fence_enabled or not fence_breached(self.fs, self._pos)

    @property
    def pos_m(self) -> np.ndarray:
        """The estimated position (world ENU, m; a copy)."""
        return self._pos.copy()

    @property
    def motors_ok(self) -> bool:
        """The mixer is not saturated most of the time (SYS_STATUS MOTOR_OUTPUTS health)."""
        return self.failsafes.motors_ok

    def reference_pos_now(self) -> np.ndarray:
        """The reference's position (world ENU, m) at the current time."""
        return self._reference_now().copy()

    def reference_z_now(self) -> float:
        """The reference's z (world ENU, m) at the current time. A failing reference raises:
        it must not read as "on the ground" to the land detector and the failsafes."""
        return float(self._reference_now()[2])

    def _reference_now(self) -> np.ndarray:
        """The reference position at ``t_s``, evaluated once per (reference, time, update): the
        land detector, the failsafes and the status read it several times a frame."""
        ref, t_s, updates = self.reference, self.t_s, self._reference_updates
        cached = self._ref_now_cache
        if cached is not None and cached[0] is ref and cached[1] == t_s and cached[2] == updates:
            return cached[3]
        pos = np.asarray(ref.preview(t_s, 0.0, 1)[0], float)
        self._ref_now_cache = (ref, t_s, updates, pos)
        return pos

    def describe(self) -> str:
        return (f"mode {mode_name(self.mode)} armed {self.armed} landed {self.landed_state.name} "
                f"state {self.system_state.name}")

    # ---- trajectory helpers -------------------------------------------------------------------
    def _vel(self) -> np.ndarray | None:
        return None if self.nav is None else np.asarray(self.nav.vel_m_s, float)

    def _set_reference(self, traj: Trajectory) -> None:
        if self.level and not isinstance(traj, LevelTrajectory):
            traj = LevelTrajectory(traj, self._level_trim)
        self.reference = traj
        self._guided_target = None

    def _set_level(self, on: bool, trim: bool = True) -> None:
        """Fly level (no horizontal position control; ``trim``: still cancelling the estimated
        horizontal disturbance) or with position control again."""
        if on:
            trim = trim and self._level_trim  # once told not to fight the wind, it does not
            if self.level and trim == self._level_trim:
                return
            self.level, self._level_trim = True, trim
            ref = self.reference
            self._set_reference(ref.inner if isinstance(ref, LevelTrajectory) else ref)
            return
        if not self.level:
            return
        self.level, self._level_trim = False, True
        ref = self.reference
        if isinstance(ref, LevelTrajectory):
            self.reference = ref.inner
        if self.armed and self.flying:
            # the estimate jumped back onto the fixes: re-plan the mode from where it is
            self._enter(self.mode, "position restored")

    def _start_state(self) -> tuple[np.ndarray, np.ndarray | None, float]:
        """Where a new trajectory starts: the current reference state (continuity) when armed
        and the vehicle is within ``CONTINUITY_RADIUS_M`` of it, else the vehicle's own
        position and velocity (world ENU, m, m/s; yaw rad). A failing reference raises."""
        if self.armed:
            st = self.reference.state(self.t_s)
            pos = np.asarray(st.pos_enu_m, float)
            if np.all(np.isfinite(pos)) and float(np.linalg.norm(pos - self._pos)) <= CONTINUITY_RADIUS_M:
                return pos.copy(), np.asarray(st.vel_enu_m_s, float).copy(), float(st.yaw_rad)
        return self._pos.copy(), self._vel(), self._yaw

    def _hold_here(self, smooth: bool = True) -> None:
        self._set_reference(self.planner.hold(self.t_s, self._pos, self._yaw, self._vel(), smooth=smooth))

    @property
    def mission_flying(self) -> bool:
        """True while AUTO flies a mission (the protocol refuses MISSION_CLEAR_ALL then)."""
        return self.mode == FlightMode.AUTO and self.run.active and self.armed

    def mission_progress(self) -> tuple[int, int, MissionState]:
        """(current seq, total, state) for MISSION_CURRENT."""
        return self.run.progress(self.mission, self.mode == FlightMode.AUTO)

    # ---- arming ---------------------------------------------------------------------------------
    def arming_failure(self, mode: FlightMode | None = None) -> ArmingFailure | None:
        """The first failed arming check (for ``mode``, default the current one), or None."""
        return first_failed_check(plant_ok=self.plant_ok, nav=self.nav, sensors=self.sensors, loop_ok=self.loop_ok,
                                  loop_status=self.loop_status, mode=self.mode if mode is None else mode,
                                  mission_valid=mission_valid(self.mission))

    def arming_check(self, mode: FlightMode | None = None) -> str | None:
        """The first failed arming check as a message, or None if the vehicle may arm."""
        failure = self.arming_failure(mode)
        return None if failure is None else failure.message

    def arm(self, force: bool = False) -> Decision:
        if self.armed:
            return ACCEPT
        failure = self.arming_failure()
        if failure is not None and (not force or not failure.check.forceable):
            self.say(f"Arm: {failure.message}", Severity.CRITICAL)
            return Decision(failure.check.result, failure.message)
        self.armed = True
        self.motors_enabled = True
        self._armed_at_s = self.t_s
        self._took_off = False
        self.land_detector.reset()
        self.failsafes.rearm()
        self.level, self._level_trim = False, True  # a new flight: the failsafes act again if they must
        self._floor_since_s = None
        forced = failure is not None
        self._emit(EventKind.ARMED, "Armed" + (" (forced)" if forced else ""), Severity.INFO)
        self.say("Armed" + (f" (forced: {failure.message})" if failure is not None else ""), Severity.INFO)
        if self.mode == FlightMode.AUTO:
            self._start_mission(self.mission.current_seq)
        else:
            self._hold_here(smooth=False)
        return ACCEPT

    def disarm(self, force: bool = False, reason: DisarmReason | None = None) -> Decision:
        if not self.armed:
            return ACCEPT
        if self.flying and not force:
            self.say("Disarm refused: flying (force with 21196)", Severity.WARNING)
            return Decision(Result.DENIED, "flying")
        self._do_disarm(reason or (DisarmReason.FORCED if force else DisarmReason.COMMANDED))
        return ACCEPT

    def _do_disarm(self, reason: DisarmReason) -> None:
        self.armed = False
        self.motors_enabled = False
        self.run.active = False
        self._took_off = False
        self._emit(EventKind.ARMED, "Disarmed")
        self.say(f"Disarmed ({reason})", Severity.INFO)
        if self.landed_state != LandedState.ON_GROUND and not reason.known_on_ground:
            self.landed_state = LandedState.UNDEFINED
        else:
            self.landed_state = LandedState.ON_GROUND
        self._hold_here(smooth=False)

    # ---- modes ----------------------------------------------------------------------------------
    def set_mode(self, req: ModeRequest | FlightMode) -> Decision:
        if isinstance(req, FlightMode):
            req = ModeRequest(req)
        if req.mode is None:
            self.say(f"Mode change refused: {req.reason}", Severity.WARNING)
            return Decision(Result.UNSUPPORTED, req.reason)
        mode = req.mode
        if mode not in SUPPORTED_MODES:
            reason = REFUSAL_REASON.get(mode, f"{mode.name} not supported")
            self.say(f"Mode change refused: {reason}", Severity.WARNING)
            return Decision(Result.UNSUPPORTED, reason)
        if req.takeoff:
            return self.takeoff(math.nan)
        if mode == FlightMode.AUTO and not mission_valid(self.mission):
            self.say("Mode AUTO refused: no valid mission", Severity.WARNING)
            return Decision(Result.DENIED, "no valid mission")
        if mode == self.mode and mode != FlightMode.AUTO:
            return ACCEPT
        return self._enter(mode)

    def _enter(self, mode: FlightMode, reason: str = "") -> Decision:
        """Switch to ``mode`` (supported) and, armed, fly its ``MODE_ACTION``."""
        previous = self.mode
        self.mode = mode
        if previous != mode:
            self._emit(EventKind.MODE, mode.name)
            self.say(f"Mode {mode.name}" + (f" ({reason})" if reason else ""), Severity.INFO)
        if not self.armed:
            self._hold_here(smooth=False)
            return ACCEPT
        action = MODE_ACTION[mode]
        if action is ModeAction.MISSION:
            if previous == FlightMode.AUTO and self.run.active:
                return ACCEPT  # already flying it
            self._start_mission(self.mission.current_seq)
        else:
            pos, vel, yaw = self._start_state()
            self._set_reference(self._MODE_ENTRY[action](self, pos, vel, yaw))
        if mode != FlightMode.AUTO and self.run.active:
            self.run.active = False  # paused; the next AUTO entry restarts from the current item
        return ACCEPT

    def _fly_hold_smooth(self, pos: np.ndarray, vel: np.ndarray | None, yaw: float) -> Trajectory:
        return self.planner.hold(self.t_s, pos, yaw, vel, smooth=True)

    def _fly_hold_here(self, pos: np.ndarray, vel: np.ndarray | None, yaw: float) -> Trajectory:
        return self.planner.hold(self.t_s, pos, yaw, vel, smooth=False)

    def _fly_land(self, pos: np.ndarray, vel: np.ndarray | None, yaw: float) -> Trajectory:
        return self.planner.land(self.t_s, pos, yaw, vel)

    def _fly_rtl(self, pos: np.ndarray, vel: np.ndarray | None, yaw: float) -> Trajectory:
        if self.landed_state == LandedState.ON_GROUND:
            return self.planner.land(self.t_s, pos, yaw, vel)  # nowhere to return from
        return self.planner.rtl(self.t_s, pos, yaw, vel)

    #: The reference each mode action flies from the start state (MISSION is handled apart).
    _MODE_ENTRY: dict[ModeAction, Callable[["Commander", np.ndarray, np.ndarray | None, float], Trajectory]] = {
        ModeAction.HOLD_SMOOTH: _fly_hold_smooth,
        ModeAction.HOLD_HERE: _fly_hold_here,
        ModeAction.LAND: _fly_land,
        ModeAction.RTL: _fly_rtl,
    }

    # ---- flight commands ------------------------------------------------------------------------
    def takeoff(self, alt_m: float) -> Decision:
        """Climb to ``alt_m`` above home (NaN or <= 0: ``takeoff_alt_default_m``) in GUIDED."""
        if not self.armed:
            self.say("Takeoff refused: not armed", Severity.WARNING)
            return Decision(Result.DENIED, "not armed")
        if self.landed_state != LandedState.ON_GROUND:
            self.say("Takeoff refused: already flying", Severity.WARNING)
            return Decision(Result.DENIED, "already flying")
        if not math.isfinite(alt_m) or alt_m <= 0.0:
            alt_m = self.fs.takeoff_alt_default_m
        if self.mode != FlightMode.GUIDED:
            self.mode = FlightMode.GUIDED
            self._emit(EventKind.MODE, FlightMode.GUIDED.name)
        self._set_reference(self.planner.takeoff(self.t_s, self._pos, self._yaw, float(alt_m)))
        self._took_off = True
        self.landed_state = LandedState.TAKEOFF
        self.say(f"Takeoff to {alt_m:.1f} m", Severity.INFO)
        return ACCEPT

    def land(self) -> Decision:
        return self.set_mode(FlightMode.LAND)

    def rtl(self) -> Decision:
        return self.set_mode(FlightMode.RTL)

    def mission_start(self, first_seq: int = 0) -> Decision:
        if not mission_valid(self.mission):
            self.say("Mission start refused: no valid mission", Severity.WARNING)
            return Decision(Result.DENIED, "no valid mission")
        if not self.armed:
            self.say("Mission start refused: not armed", Severity.WARNING)
            return Decision(Result.DENIED, "not armed")
        if first_seq and not self.mission.set_current(int(first_seq)):
            return Decision(Result.DENIED, f"no item {first_seq}")
        if not first_seq:
            self.mission.set_current(0)
        if self.mode != FlightMode.AUTO:
            self.mode = FlightMode.AUTO
            self._emit(EventKind.MODE, FlightMode.AUTO.name)
            self.say("Mode AUTO (mission start)")
        self._start_mission(self.mission.current_seq)
        return ACCEPT

    def _start_mission(self, seq: int) -> None:
        on_ground = self.landed_state == LandedState.ON_GROUND
        self._set_reference(self.planner.mission(self.t_s, self._pos, self._yaw, self.mission.plan, int(seq),
                                                 on_ground, self._vel()))
        self.run.start(seq, self.mission.generation)
        if on_ground:
            self._took_off = True
            self.landed_state = LandedState.TAKEOFF
        self._emit(EventKind.MISSION_CURRENT, seq=int(seq))
        self.say(f"Mission started at item {seq}")

    def guided_target(self, pos_m: Sequence[float], yaw_rad: float | None = None) -> Decision:
        """A GUIDED position target (world ENU, m; yaw ENU rad, None: keep; from
        SET_POSITION_TARGET_* or DO_REPOSITION)."""
        target = np.asarray(pos_m, float).reshape(3)
        if not np.all(np.isfinite(target)):
            return Decision(Result.DENIED, "target not finite")
        if self.mode != FlightMode.GUIDED:
            return Decision(Result.DENIED, "not in GUIDED")
        if self.level:
            return Decision(Result.DENIED, "no position estimate (flying level)")
        if self.fs.fence_enabled and fence_breached(self.fs, target):
            return Decision(Result.DENIED, "target outside the geofence")
        if not self.flying:
            return Decision(Result.DENIED, "not flying (take off first)")
        prev = self._guided_target
        if prev is not None and float(np.linalg.norm(prev[0] - target)) < 0.01 and prev[1] == yaw_rad:
            return ACCEPT  # the same target streamed again: keep flying the current go-to
        pos, vel, yaw = self._start_state()
        self._set_reference(self.planner.goto(self.t_s, pos, yaw, target, yaw_rad, vel))
        self._guided_target = (target.copy(), yaw_rad)
        self.landed_state = LandedState.IN_AIR
        return ACCEPT

    def change_speed(self, kind: SpeedKind | str, speed_m_s: float | None) -> Decision:
        """MAV_CMD_DO_CHANGE_SPEED: the cruise, climb or descent speed (m/s; -1 no change, -2 or
        None the default) of the trajectories built afterwards. DENIED out of (0, max]."""
        if self.planner.set_speed(SpeedKind(kind), speed_m_s):
            return ACCEPT
        return Decision(Result.DENIED, "speed out of range")

    def set_mission_current(self, seq: int) -> Decision:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: in AUTO the mission jumps there."""
        if not self.mission.set_current(int(seq)):
            return Decision(Result.DENIED, f"no item {seq}")
        if self.mode == FlightMode.AUTO and self.armed and self.run.active:
            self._start_mission(self.mission.current_seq)
        else:
            self.run.complete = False
            self._emit(EventKind.MISSION_CURRENT, seq=self.mission.current_seq)
        return ACCEPT

    def mission_changed(self) -> None:
        """The stored mission was replaced or cleared (upload-while-flying policy above)."""
        if self.mission_flying:
            self.say("New mission stored; it flies on the next AUTO entry", Severity.NOTICE)
        else:
            self.run.complete = False
        if not mission_valid(self.mission) and self.mode == FlightMode.AUTO and not self.armed:
            self._enter(BOOT_MODE, "mission cleared")

    def plant_restarted(self) -> None:
        """The plant started a new session (vehicle back at its initial state): disarm, on ground."""
        self.say("Plant restarted: vehicle reset", Severity.WARNING)
        if self.armed:
            self._do_disarm(DisarmReason.PLANT_RESTARTED)
        self.landed_state = LandedState.ON_GROUND
        self.failsafes.emergency = False
        self.nav = None

    # ---- the step -------------------------------------------------------------------------------
    def step(self, t_us: int, nav: NavState | None, link: LinkStatus,
             sensors: SensorHealth | None = None, thrust_ratio: float | None = None,
             loop: OverrunStatus | None = None) -> None:
        """Advance the state machine to simulated time ``t_us`` (call every control step, and
        on a wall-clock tick while the plant is silent). ``thrust_ratio``: commanded U1 over the
        learnt hover thrust (flight core), for the land detector; ``loop``: the control loop's
        overrun status (``autopilot.loop_timing.OverrunMonitor``)."""
        self.t_s = t_us * 1e-6
        if nav is not None:
            self.thrust_ratio = None if thrust_ratio is None else float(thrust_ratio)
        self.link = link
        if sensors is not None:
            self.sensors = sensors
        self.plant_ok = (link.plant_silence_s <= self.fs.plant_timeout_s and not link.plant_gone
                         and (nav is not None or self.nav is not None))
        if nav is not None:
            self.nav = nav
            self._pos = np.asarray(nav.pos_m, float).copy()
            self._yaw = float(nav.euler_rad[2])
        fsafe = self.failsafes
        self._apply(fsafe.plant(self))
        if loop is not None:
            self._apply(fsafe.overrun(self, loop))
        if nav is not None:
            self._apply(fsafe.sensors(self, self.sensors))
        if self.armed and nav is not None:
            self._progress(nav)
            self._detect_landing(nav)
            if self.armed:
                self._apply(fsafe.estimator(self, nav, self.sensors))
                self._apply(fsafe.saturation(self, self.sensors))
                self._check_blind_landing()
            self._apply(fsafe.fence(self))
            self._apply(fsafe.gcs(self))
        self._update_system_state()

    def _check_blind_landing(self) -> None:
        """Disarm a landing that cannot see its touchdown once its reference has waited at the
        floor for ``BLIND_LAND_WAIT_S`` (see the module docstring)."""
        s = self.sensors
        blind = not s.imu_ok or (self.level and not s.position_ok)
        if not (blind and self.flying and self.mode in LANDING_MODES):
            self._floor_since_s = None
            return
        st = self.reference.state(self.t_s)
        at_floor = (float(st.pos_enu_m[2]) < -FLOOR_DEPTH_M and float(st.vel_enu_m_s[2]) >= -FLOOR_SPEED_M_S)
        if not at_floor:
            self._floor_since_s = None
            return
        if self._floor_since_s is None:
            self._floor_since_s = self.t_s
        if self.t_s - self._floor_since_s >= BLIND_LAND_WAIT_S:
            self._floor_since_s = None
            self.say("Landing without touchdown detection: disarming at the landing timeout", Severity.WARNING)
            self._do_disarm(DisarmReason.LAND_TIMEOUT)

    def _apply(self, actions: list[FailsafeAction]) -> None:
        """Carry out failsafe actions, in order."""
        for action in actions:
            match action:
                case Say(text, severity):
                    self.say(text, severity)
                case EnterMode(mode, reason):
                    if self.level and mode == FlightMode.RTL:
                        # no position to return on (a fence breach of a dead-reckoned estimate, a
                        # GCS loss): come down here instead of climbing to the RTL altitude
                        mode = FlightMode.LAND
                    self._enter(mode, reason)
                case Disarm(reason):
                    self._do_disarm(reason)
                case Level(on, trim):
                    self._set_level(on, trim)

    # -- trajectory progress --
    def _progress(self, nav: NavState) -> None:
        landed = self.landed_state == LandedState.ON_GROUND and self._took_off
        self._reference_updates += 1  # the trajectory may answer differently from now on
        for ev in self.reference.update(self.t_s, nav, landed):
            self._ON_PROGRESS[ev.kind](self, ev)

    def _on_item_reached(self, ev: TrajectoryEvent) -> None:
        if self.run.first_reach(ev.seq):
            self._emit(EventKind.ITEM_REACHED, seq=ev.seq)

    def _on_current(self, ev: TrajectoryEvent) -> None:
        self.run.seq = ev.seq
        if self.run.active:
            self.mission.set_current(ev.seq)
        self._emit(EventKind.MISSION_CURRENT, seq=ev.seq)

    def _on_complete(self, ev: TrajectoryEvent) -> None:
        if self.run.finish():
            self._emit(EventKind.MISSION_COMPLETE)
            self.say("Mission complete")

    def _on_takeoff_complete(self, ev: TrajectoryEvent) -> None:
        if self.landed_state == LandedState.TAKEOFF:
            self.landed_state = LandedState.IN_AIR
        self.say("Takeoff complete")

    def _on_arrived(self, ev: TrajectoryEvent) -> None:
        """A GUIDED go-to reached its target: it holds there by itself; nothing is reported
        (MAVLink has no message for it)."""

    _ON_PROGRESS: dict[TrajectoryEventKind, Callable[["Commander", TrajectoryEvent], None]] = {
        TrajectoryEventKind.ITEM_REACHED: _on_item_reached,
        TrajectoryEventKind.CURRENT: _on_current,
        TrajectoryEventKind.COMPLETE: _on_complete,
        TrajectoryEventKind.TAKEOFF_COMPLETE: _on_takeoff_complete,
        TrajectoryEventKind.ARRIVED: _on_arrived,
    }

    # -- land detector --
    def _detect_landing(self, nav: NavState) -> None:
        inp = LandInputs(
            t_s=self.t_s, alt_m=float(nav.pos_m[2]), vel_m_s=np.asarray(nav.vel_m_s, float),
            ref_z_m=self.reference_z_now(), thrust_ratio=self.thrust_ratio,
            landing_mode=self.mode in LANDING_MODES, guided=self.mode == FlightMode.GUIDED,
            mission_continues=self.run.continues and self.mode == FlightMode.AUTO,
            took_off=self._took_off, armed_at_s=self._armed_at_s,
            thrust_only_descent=self.failsafes.sensor_latch.imu_failed,
        )
        verdict = self.land_detector.update(self.fs, self.landed_state, inp)
        self.landed_state = verdict.state
        if verdict.touchdown:
            self.say("Landed")
            if not self.reference.kind.sees_touchdown:
                self._hold_here(smooth=False)  # landing trajectories must see the touchdown
        if verdict.disarm is not None:
            self._do_disarm(verdict.disarm)

    def _update_system_state(self) -> None:
        nav = self.nav
        if self.failsafes.emergency:
            self.system_state = SystemState.EMERGENCY
        elif self.armed and self.failsafes.critical:
            self.system_state = SystemState.CRITICAL
        elif self.armed:
            self.system_state = SystemState.ACTIVE
        elif nav is None or not nav.converged:
            self.system_state = SystemState.BOOT if not self.plant_ok else SystemState.CALIBRATING
        else:
            self.system_state = SystemState.STANDBY
