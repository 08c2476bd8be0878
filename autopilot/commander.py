"""Commander: flight modes, arming, takeoff/land, missions, GUIDED targets and failsafes.

Pure logic: no I/O and no clock reads. Each control step the caller gives it the simulated time
(``t_us``), the latest :class:`NavState` and the link facts it measured (:class:`LinkStatus`:
how long the plant and the GCS have been silent, on the wall clock); requests from MAVLink are
method calls returning a :class:`Decision`. Outputs: :attr:`Commander.reference` (the reference
source the flight core tracks), :attr:`Commander.motors_enabled`, and queued :class:`Event`s
(STATUSTEXT, MISSION_ITEM_REACHED, mode changes) drained with :meth:`Commander.drain_events`.

The trajectories come from a :class:`Planner` (the navigation package's trajectory sources
behind an adapter, ``autopilot.navigation_adapter``); each is a reference source that also
reports progress through ``update(t_s, nav)``.

Behaviour (ArduCopter numbers, see ``autopilot.modes``):

* Arming checks, in order, each refusal naming the check in a STATUSTEXT: plant link up,
  estimator converged, estimator healthy, sensors healthy (IMU, position, heading), mode can be
  armed in (AUTO needs a valid mission; STABILIZE is refused), not already flying. Force-arm
  (param2 21196) skips every check except the plant link (no sensors, no vehicle).
* Arming in AUTO starts the mission (as PX4's Mission mode); MAV_CMD_MISSION_START also starts
  (or restarts from its first item) it when armed. A mission started on the ground whose first
  item is not a takeoff climbs to that item's altitude first (the planner does this).
* Takeoff (NAV_TAKEOFF, or PX4 AUTO/TAKEOFF): armed and on the ground; the vehicle switches to
  GUIDED and climbs to the commanded altitude above home (``takeoff_alt_default_m`` if none),
  then holds there.
* Landing detection (ArduCopter / PX4 land detector): armed, within ``landed_alt_m`` of the
  ground, vertical speed below ``landed_speed_m_s`` and horizontal speed below
  ``land_xy_speed_m_s`` (PX4's LNDMC_Z_VEL_MAX / LNDMC_XY_VEL_MAX), not commanded upward (a
  landing or idle reference), and the commanded thrust at most ``land_thr_frac`` of the hover
  thrust learnt in flight (``thrust_ratio`` from the flight core; skipped when not given), all
  for ``land_detect_s``. While the conditions hold but not yet long enough the flight core
  levels its attitude references (``land_suspected``). Landed (ON_GROUND): the flight core holds
  the controllers and stops the rotors (``ground_contact``); after ``land_disarm_delay_s``
  landed in LAND/RTL/mission-land the vehicle disarms; armed on the ground without taking off
  for ``auto_disarm_idle_s`` also disarms. Below ``touchdown_alt_m`` in a descent the
  estimator is told a touchdown is expected (``touchdown_expected``).
* Disarming in flight needs force (21196): the motors stop at once.
* Failsafes (``FailsafeConfig``): plant link lost while flying -> motors cut and disarm;
  estimator unhealthy for ``estimator_timeout_s`` -> LAND; fence breach -> RTL; GCS heartbeat
  lost (after one was seen, ``gcs_action`` != 0) -> RTL / LAND / LOITER; control loop
  overrunning (frames skipped, ``autopilot.loop_timing``) -> reported at once (STATUSTEXT,
  ``loop_ok`` for SYS_STATUS), and sustained while flying -> BRAKE (hold here), then LAND if it
  has not recovered after ``overrun_hold_s`` (``overrun_action``).
* Upload while flying a mission: the flown trajectory continues; the new mission is used on the
  next AUTO entry (``mission_changed``).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol, Sequence

import numpy as np

from autopilot.failsafe_config import (
    GCS_ACTION_LAND,
    GCS_ACTION_LOITER,
    GCS_ACTION_NONE,
    GCS_ACTION_RTL,
    OVERRUN_ACTION_HOLD_LAND,
    OVERRUN_ACTION_LAND,
    OVERRUN_ACTION_REPORT,
    FailsafeConfig,
)
from autopilot.loop_timing import OverrunLevel, OverrunStatus
from autopilot.modes import BOOT_MODE, REFUSAL_REASON, SUPPORTED_MODES, FlightMode, ModeRequest, mode_name
from autopilot.nav_state import NavState

# ---- results, events ------------------------------------------------------------------------


class Result(enum.IntEnum):
    """Same numbers as MAV_RESULT (the MAVLink layer sends them unchanged)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Severity(enum.IntEnum):
    """Same numbers as MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class LandedState(enum.IntEnum):
    """Same numbers as MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class SystemState(enum.IntEnum):
    """Same numbers as MAV_STATE."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6


class MissionState(enum.IntEnum):
    """Same numbers as MISSION_STATE."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


@dataclass(frozen=True, slots=True)
class Decision:
    result: Result
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == Result.ACCEPTED


ACCEPT = Decision(Result.ACCEPTED)


@dataclass(frozen=True, slots=True)
class Event:
    """Something the MAVLink layer reports: ``kind`` is "statustext", "item_reached",
    "mission_current", "mode", "armed" or "mission_complete"."""

    kind: str
    text: str = ""
    severity: Severity = Severity.INFO
    seq: int = -1


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """Facts measured by the process on the wall clock."""

    plant_silence_s: float = 0.0  # time since the last sensor frame
    gcs_silence_s: float | None = None  # time since the last GCS heartbeat (None: never seen)


@dataclass(frozen=True, slots=True)
class SensorHealth:
    imu_ok: bool = True
    position_ok: bool = True
    heading_ok: bool = True


# ---- trajectory interface -------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TrajectoryEvent:
    """Progress reported by a trajectory: ``kind`` in {"item_reached", "current", "complete",
    "takeoff_complete", "arrived"}; ``seq`` for mission items."""

    kind: str
    seq: int = -1


class Trajectory(Protocol):
    """A reference source with progress (world ENU)."""

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray: ...

    def yaw_rad(self, t_s: float) -> float: ...

    def update(self, t_s: float, nav: NavState, landed: bool) -> list[TrajectoryEvent]: ...


class Planner(Protocol):
    """Builds trajectories (implemented by the navigation package behind an adapter)."""

    def hold(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None,
             smooth: bool = True) -> Trajectory: ...

    def takeoff(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, alt_m: float) -> Trajectory: ...

    def land(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None) -> Trajectory: ...

    def rtl(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None) -> Trajectory: ...

    def goto(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, target_m: np.ndarray,
             target_yaw_rad: float | None, vel_m_s: np.ndarray | None = None) -> Trajectory: ...

    def mission(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, plan: Any, start_seq: int,
                on_ground: bool, vel_m_s: np.ndarray | None = None) -> Trajectory: ...

    def set_speed(self, kind: str, speed_m_s: float | None) -> bool: ...


class MissionSource(Protocol):
    """What the commander reads of the mission store."""

    @property
    def count(self) -> int: ...

    @property
    def current_seq(self) -> int: ...

    @property
    def plan(self) -> Any: ...

    @property
    def generation(self) -> int: ...

    def set_current(self, seq: int) -> bool: ...


# ---- commander ------------------------------------------------------------------------------

FLYING_STATES = frozenset({LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING})
LANDING_MODES = frozenset({FlightMode.LAND, FlightMode.RTL})
#: An ongoing control-loop overrun is re-reported this often (simulated seconds).
OVERRUN_REPORT_INTERVAL_S = 5.0


@dataclass
class _FailsafeLatch:
    estimator_bad_since_s: float | None = None
    estimator_triggered: bool = False
    fence_triggered: bool = False
    gcs_triggered: bool = False
    plant_triggered: bool = False
    overrun_reported_s: float | None = None   # last overrun STATUSTEXT (simulated s)
    overrun_triggered: bool = False
    overrun_hold_since_s: float | None = None  # the failsafe's BRAKE hold started


class Commander:
    """The vehicle's state machine (see the module docstring).

    Args:
        failsafe: failsafe and landing-detector settings.
        planner: trajectory builder.
        mission: the mission store (read only here, except set_current).
        initial_pos_m: where the vehicle starts (ENU), for the first hold reference.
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
        self._events: deque[Event] = deque(maxlen=200)
        self._latch = _FailsafeLatch()
        self._landed_since_s: float | None = None
        self._armed_at_s = 0.0
        self._took_off = False
        self._mission_active = False
        self._mission_complete = False
        self._mission_generation_flown: int | None = None
        self._mission_seq = 0
        self._reached: set[int] = set()
        self._emergency = False
        self._guided_target: tuple[np.ndarray, float | None] | None = None
        self.thrust_ratio: float | None = None
        self.loop_ok = True  # the control loop serves every frame (SYS_STATUS control health)
        self.loop_status: OverrunStatus | None = None

    # ---- small helpers ------------------------------------------------------------------------
    def _emit(self, kind: str, text: str = "", severity: Severity = Severity.INFO, seq: int = -1) -> None:
        self._events.append(Event(kind, text, severity, seq))

    def say(self, text: str, severity: Severity = Severity.INFO) -> None:
        self._emit("statustext", text, severity)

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
    def touchdown_expected(self) -> bool:
        """Descending (landing or commanded down) within ``touchdown_alt_m`` of the ground: the
        estimator allows for a sudden stop of the vertical velocity."""
        nav = self.nav
        if not self.armed or nav is None or self.landed_state not in (LandedState.IN_AIR, LandedState.LANDING):
            return False
        alt = float(nav.pos_m[2])
        return alt <= self.fs.touchdown_alt_m and self._reference_z_now() <= alt + 0.05

    @property
    def land_suspected(self) -> bool:
        """The land detector's conditions hold but not yet for ``land_detect_s`` (PX4's
        "ground contact" stage): the flight core levels its attitude references."""
        return (self.armed and self.landed_state in (LandedState.IN_AIR, LandedState.LANDING)
                and self._landed_since_s is not None)

    @property
    def pos_m(self) -> np.ndarray:
        return self._pos.copy()

    def _vel(self) -> np.ndarray | None:
        return None if self.nav is None else np.asarray(self.nav.vel_m_s, float)

    def _set_reference(self, traj: Trajectory) -> None:
        self.reference = traj
        self._guided_target = None

    def _start_state(self) -> tuple[np.ndarray, np.ndarray | None, float]:
        """Where a new trajectory starts: the current reference state (continuity) when the
        vehicle is within 1 m of it, else the vehicle's own position and velocity."""
        state = getattr(self.reference, "state", None)
        if state is not None and self.armed:
            try:
                st = state(self.t_s)
                pos = np.asarray(st.pos_enu_m, float)
                if np.all(np.isfinite(pos)) and float(np.linalg.norm(pos - self._pos)) <= 1.0:
                    return pos.copy(), np.asarray(st.vel_enu_m_s, float).copy(), float(st.yaw_rad)
            except Exception:
                pass
        return self._pos.copy(), self._vel(), self._yaw

    def _hold_here(self, smooth: bool = True) -> None:
        self._set_reference(self.planner.hold(self.t_s, self._pos, self._yaw, self._vel(), smooth=smooth))

    def _mission_valid(self) -> bool:
        plan = self.mission.plan
        return self.mission.count > 0 and plan is not None and len(getattr(plan, "steps", ())) > 0

    @property
    def mission_flying(self) -> bool:
        """True while AUTO flies a mission (the protocol refuses MISSION_CLEAR_ALL then)."""
        return self.mode == FlightMode.AUTO and self._mission_active and self.armed

    def mission_progress(self) -> tuple[int, int, MissionState]:
        """(current seq, total, state) for MISSION_CURRENT."""
        total = self.mission.count
        if total == 0:
            return 0, 0, MissionState.NO_MISSION
        if self._mission_complete and self._mission_generation_flown == self.mission.generation:
            return max(0, total - 1), total, MissionState.COMPLETE
        if self._mission_active and self._mission_generation_flown == self.mission.generation:
            state = MissionState.ACTIVE if self.mode == FlightMode.AUTO else MissionState.PAUSED
            return self._mission_seq, total, state
        return self.mission.current_seq, total, MissionState.NOT_STARTED

    # ---- arming ---------------------------------------------------------------------------
    def arming_check(self, mode: FlightMode | None = None) -> str | None:
        """The first failed arming check as a message, or None if the vehicle may arm."""
        mode = self.mode if mode is None else mode
        nav = self.nav
        if not self.plant_ok:
            return "plant link down (no sensor data)"
        if nav is None or not nav.converged:
            return "estimator not converged"
        if not nav.healthy:
            return "estimator unhealthy"
        if not self.sensors.imu_ok:
            return "IMU unhealthy"
        if not self.sensors.position_ok:
            return "position sensor unhealthy"
        if not self.sensors.heading_ok:
            return "heading sensor unhealthy"
        if not self.loop_ok:  # as PX4's CPU-load pre-arm check: do not take off on a loop that is late
            frac = self.loop_status.window_fraction if self.loop_status is not None else 0.0
            return f"control loop overrunning ({100.0 * frac:.0f} % of frames skipped)"
        if mode not in SUPPORTED_MODES:
            return f"mode {mode.name} cannot be armed"
        if mode == FlightMode.AUTO and not self._mission_valid():
            return "AUTO needs a valid mission"
        return None

    def arm(self, force: bool = False) -> Decision:
        if self.armed:
            return ACCEPT
        problem = self.arming_check()
        if problem is not None and (not force or problem.startswith("plant link")):
            self.say(f"Arm: {problem}", Severity.CRITICAL)
            return Decision(Result.FAILED if problem.startswith("plant") else Result.DENIED, problem)
        self.armed = True
        self.motors_enabled = True
        self._armed_at_s = self.t_s
        self._took_off = False
        self._landed_since_s = None
        self._latch = _FailsafeLatch(plant_triggered=self._latch.plant_triggered)
        self._emit("armed", "Armed" + (" (forced)" if force and problem else ""), Severity.INFO)
        self.say("Armed" + (" (forced: " + problem + ")" if force and problem else ""), Severity.INFO)
        if self.mode == FlightMode.AUTO:
            self._start_mission(self.mission.current_seq)
        else:
            self._hold_here(smooth=False)
        return ACCEPT

    def disarm(self, force: bool = False, reason: str = "") -> Decision:
        if not self.armed:
            return ACCEPT
        if self.flying and not force:
            self.say("Disarm refused: flying (force with 21196)", Severity.WARNING)
            return Decision(Result.DENIED, "flying")
        self._do_disarm(reason or ("forced" if force else "commanded"))
        return ACCEPT

    def _do_disarm(self, reason: str) -> None:
        self.armed = False
        self.motors_enabled = False
        self._mission_active = False
        self._took_off = False
        self._emit("armed", "Disarmed")
        self.say(f"Disarmed ({reason})", Severity.INFO)
        if self.landed_state != LandedState.ON_GROUND and reason not in ("landed", "idle"):
            self.landed_state = LandedState.UNDEFINED
        else:
            self.landed_state = LandedState.ON_GROUND
        self._hold_here(smooth=False)

    # ---- modes ----------------------------------------------------------------------------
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
        if mode == FlightMode.AUTO and not self._mission_valid():
            self.say("Mode AUTO refused: no valid mission", Severity.WARNING)
            return Decision(Result.DENIED, "no valid mission")
        if mode == self.mode and mode != FlightMode.AUTO:
            return ACCEPT
        return self._enter(mode)

    def _enter(self, mode: FlightMode, reason: str = "") -> Decision:
        previous = self.mode
        self.mode = mode
        if previous != mode:
            self._emit("mode", mode.name)
            self.say(f"Mode {mode.name}" + (f" ({reason})" if reason else ""), Severity.INFO)
        if not self.armed:
            self._hold_here(smooth=False)
            return ACCEPT
        pos, vel, yaw = self._start_state()
        on_ground = self.landed_state == LandedState.ON_GROUND
        if mode == FlightMode.AUTO:
            if previous == FlightMode.AUTO and self._mission_active:
                return ACCEPT
            self._start_mission(self.mission.current_seq)
        elif mode in (FlightMode.LOITER, FlightMode.POSHOLD):
            self._set_reference(self.planner.hold(self.t_s, pos, yaw, vel, smooth=True))
        elif mode in (FlightMode.BRAKE, FlightMode.ALT_HOLD, FlightMode.GUIDED):
            self._set_reference(self.planner.hold(self.t_s, pos, yaw, vel, smooth=mode == FlightMode.GUIDED))
        elif mode == FlightMode.LAND:
            self._set_reference(self.planner.land(self.t_s, pos, yaw, vel))
        elif mode == FlightMode.RTL:
            if on_ground:
                self._set_reference(self.planner.land(self.t_s, pos, yaw, vel))
            else:
                self._set_reference(self.planner.rtl(self.t_s, pos, yaw, vel))
        if mode != FlightMode.AUTO and self._mission_active:
            self._mission_active = False  # paused; the next AUTO entry restarts from the current item
        return ACCEPT

    # ---- flight commands ------------------------------------------------------------------------
    def takeoff(self, alt_m: float) -> Decision:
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
            self._emit("mode", FlightMode.GUIDED.name)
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
        if not self._mission_valid():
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
            self._emit("mode", FlightMode.AUTO.name)
            self.say("Mode AUTO (mission start)")
        self._start_mission(self.mission.current_seq)
        return ACCEPT

    def _start_mission(self, seq: int) -> None:
        on_ground = self.landed_state == LandedState.ON_GROUND
        self._set_reference(self.planner.mission(self.t_s, self._pos, self._yaw, self.mission.plan, int(seq),
                                                 on_ground, self._vel()))
        self._mission_active = True
        self._mission_complete = False
        self._mission_generation_flown = self.mission.generation
        self._mission_seq = int(seq)
        self._reached = set()
        if on_ground:
            self._took_off = True
            self.landed_state = LandedState.TAKEOFF
        self._emit("mission_current", seq=int(seq))
        self.say(f"Mission started at item {seq}")

    def guided_target(self, pos_m: Sequence[float], yaw_rad: float | None = None) -> Decision:
        """A GUIDED position target (world ENU; from SET_POSITION_TARGET_* or DO_REPOSITION)."""
        target = np.asarray(pos_m, float).reshape(3)
        if not np.all(np.isfinite(target)):
            return Decision(Result.DENIED, "target not finite")
        if self.mode != FlightMode.GUIDED:
            return Decision(Result.DENIED, "not in GUIDED")
        if self.fs.fence_enabled and (target[2] > self.fs.fence_alt_max_m
                                      or math.hypot(target[0], target[1]) > self.fs.fence_radius_m):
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

    def change_speed(self, kind: str, speed_m_s: float | None) -> Decision:
        if self.planner.set_speed(kind, speed_m_s):
            return ACCEPT
        return Decision(Result.DENIED, "speed out of range")

    def set_mission_current(self, seq: int) -> Decision:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: in AUTO the mission jumps there."""
        if not self.mission.set_current(int(seq)):
            return Decision(Result.DENIED, f"no item {seq}")
        if self.mode == FlightMode.AUTO and self.armed and self._mission_active:
            self._start_mission(self.mission.current_seq)
        else:
            self._mission_complete = False
            self._emit("mission_current", seq=self.mission.current_seq)
        return ACCEPT

    def mission_changed(self) -> None:
        """The stored mission was replaced or cleared (upload-while-flying policy above)."""
        if self.mission_flying:
            self.say("New mission stored; it flies on the next AUTO entry", Severity.NOTICE)
        else:
            self._mission_complete = False
        if not self._mission_valid() and self.mode == FlightMode.AUTO and not self.armed:
            self._enter(BOOT_MODE, "mission cleared")

    def plant_restarted(self) -> None:
        """The plant started a new session (vehicle back at its initial state): disarm, on ground."""
        self.say("Plant restarted: vehicle reset", Severity.WARNING)
        if self.armed:
            self._do_disarm("plant restarted")
        self.landed_state = LandedState.ON_GROUND
        self._emergency = False
        self.nav = None

    # ---- the step ---------------------------------------------------------------------------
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
        self.plant_ok = link.plant_silence_s <= self.fs.plant_timeout_s and (nav is not None or self.nav is not None)
        if nav is not None:
            self.nav = nav
            self._pos = np.asarray(nav.pos_m, float).copy()
            self._yaw = float(nav.euler_rad[2])
        self._failsafe_plant()
        if loop is not None:
            self._failsafe_overrun(loop)
        if self.armed and nav is not None:
            self._progress(nav)
            self._landing_detector(nav)
            self._failsafe_estimator(nav)
            self._failsafe_fence()
            self._failsafe_gcs()
        self._update_system_state()

    def _progress(self, nav: NavState) -> None:
        update = getattr(self.reference, "update", None)
        if update is None:
            return
        landed = self.landed_state == LandedState.ON_GROUND and self._took_off
        for ev in update(self.t_s, nav, landed):
            if ev.kind == "item_reached":
                if ev.seq not in self._reached:
                    self._reached.add(ev.seq)
                    self._emit("item_reached", seq=ev.seq)
            elif ev.kind == "current":
                self._mission_seq = ev.seq
                if self._mission_active:
                    self.mission.set_current(ev.seq)
                self._emit("mission_current", seq=ev.seq)
            elif ev.kind == "complete":
                if self._mission_active and not self._mission_complete:
                    self._mission_complete = True
                    self._emit("mission_complete")
                    self.say("Mission complete")
            elif ev.kind == "takeoff_complete":
                if self.landed_state == LandedState.TAKEOFF:
                    self.landed_state = LandedState.IN_AIR
                self.say("Takeoff complete")
            elif ev.kind == "arrived":
                pass

    def _landing_detector(self, nav: NavState) -> None:
        alt = float(nav.pos_m[2])
        v = np.asarray(nav.vel_m_s, float)
        low_and_slow = (alt <= self.fs.landed_alt_m and abs(float(v[2])) <= self.fs.landed_speed_m_s
                        and math.hypot(float(v[0]), float(v[1])) <= self.fs.land_xy_speed_m_s)
        descending_intent = self._reference_z_now() <= alt + 0.05
        if self.landed_state == LandedState.TAKEOFF and alt > self.fs.landed_alt_m + 0.3:
            if self.mode != FlightMode.GUIDED:
                self.landed_state = LandedState.IN_AIR
        if self.landed_state in (LandedState.IN_AIR,) and self.mode in LANDING_MODES:
            self.landed_state = LandedState.LANDING
        low_thrust = self.thrust_ratio is None or self.thrust_ratio <= self.fs.land_thr_frac
        if (self.landed_state in (LandedState.IN_AIR, LandedState.LANDING) and low_and_slow and descending_intent
                and low_thrust):
            if self._landed_since_s is None:
                self._landed_since_s = self.t_s
            if self.t_s - self._landed_since_s >= self.fs.land_detect_s:
                self.landed_state = LandedState.ON_GROUND
                self._landed_since_s = self.t_s  # the disarm delay counts from here
                self.say("Landed")
                if getattr(self.reference, "kind", "") not in ("mission", "land", "rtl"):
                    self._hold_here(smooth=False)  # landing trajectories must see the touchdown
        elif self.landed_state != LandedState.ON_GROUND:
            self._landed_since_s = None
        if self.landed_state == LandedState.ON_GROUND:
            if self._landed_since_s is None:
                self._landed_since_s = self.t_s
            landed_for = self.t_s - self._landed_since_s
            if self._mission_active and not self._mission_complete and self.mode == FlightMode.AUTO:
                # A mission that continues after a landing item: wait, or take off again.
                if self._reference_z_now() > alt + 0.2:
                    self.landed_state = LandedState.TAKEOFF
                    self._landed_since_s = None
                return
            if self._took_off and landed_for >= self.fs.land_disarm_delay_s:
                self._do_disarm("landed")
            elif (not self._took_off and self.fs.auto_disarm_idle_s > 0
                  and self.t_s - self._armed_at_s >= self.fs.auto_disarm_idle_s):
                self._do_disarm("idle")

    def _reference_z_now(self) -> float:
        try:
            return float(self.reference.preview(self.t_s, 0.0, 1)[0][2])
        except Exception:
            return 0.0

    # ---- failsafes -------------------------------------------------------------------------
    def _failsafe_plant(self) -> None:
        if self.link.plant_silence_s > self.fs.plant_timeout_s:
            if not self._latch.plant_triggered:
                self._latch.plant_triggered = True
                silence = self.link.plant_silence_s
                if self.armed:
                    self._emergency = self.flying
                    self.say(f"Plant link lost for {silence:.1f} s: motors cut", Severity.CRITICAL)
                    self._do_disarm("plant link lost")
                elif math.isfinite(silence):
                    self.say(f"Plant link lost (no sensor data for {silence:.1f} s)", Severity.WARNING)
                else:
                    self.say("Plant link: no sensor data yet (is the plant running?)", Severity.WARNING)
        elif self._latch.plant_triggered and self.nav is not None:
            self._latch.plant_triggered = False
            self._emergency = False
            self.say("Plant link restored", Severity.NOTICE)

    def _failsafe_estimator(self, nav: NavState) -> None:
        if nav.healthy:
            self._latch.estimator_bad_since_s = None
            self._latch.estimator_triggered = False
            return
        if self._latch.estimator_bad_since_s is None:
            self._latch.estimator_bad_since_s = self.t_s
        if (self.flying and not self._latch.estimator_triggered
                and self.t_s - self._latch.estimator_bad_since_s >= self.fs.estimator_timeout_s):
            self._latch.estimator_triggered = True
            if self._reference_z_now() <= 0.0:
                # Already descending onto the ground (LAND, RTL or a mission's land item):
                # switching to LAND would change nothing but the mission state.
                self.say("Estimator unhealthy while landing", Severity.WARNING)
                return
            self.say("Failsafe: estimator unhealthy -> LAND", Severity.CRITICAL)
            if self.mode != FlightMode.LAND:
                self._enter(FlightMode.LAND, "estimator failsafe")

    def _failsafe_fence(self) -> None:
        if not self.fs.fence_enabled or not self.flying:
            return
        alt = float(self._pos[2])
        dist = float(math.hypot(self._pos[0], self._pos[1]))
        breach = alt > self.fs.fence_alt_max_m or dist > self.fs.fence_radius_m
        if breach and not self._latch.fence_triggered:
            self._latch.fence_triggered = True
            what = f"altitude {alt:.1f} m" if alt > self.fs.fence_alt_max_m else f"distance {dist:.1f} m"
            self.say(f"Failsafe: fence breach ({what}) -> RTL", Severity.CRITICAL)
            if self.mode not in LANDING_MODES:
                self._enter(FlightMode.RTL, "fence")
        elif not breach:
            self._latch.fence_triggered = False

    @property
    def fence_ok(self) -> bool:
        if not self.fs.fence_enabled:
            return True
        return (float(self._pos[2]) <= self.fs.fence_alt_max_m
                and math.hypot(self._pos[0], self._pos[1]) <= self.fs.fence_radius_m)

    def _failsafe_gcs(self) -> None:
        action = int(self.fs.gcs_action)
        silence = self.link.gcs_silence_s
        if action == GCS_ACTION_NONE or silence is None:
            return
        if silence <= self.fs.gcs_timeout_s:
            if self._latch.gcs_triggered:
                self._latch.gcs_triggered = False
                self.say("GCS link restored", Severity.NOTICE)
            return
        if not self.flying or self._latch.gcs_triggered:
            return
        self._latch.gcs_triggered = True
        target = {GCS_ACTION_RTL: FlightMode.RTL, GCS_ACTION_LAND: FlightMode.LAND,
                  GCS_ACTION_LOITER: FlightMode.LOITER}.get(action, FlightMode.RTL)
        self.say(f"Failsafe: GCS lost {silence:.1f} s -> {target.name}", Severity.CRITICAL)
        if self.mode != target and not (target == FlightMode.RTL and self.mode == FlightMode.LAND):
            self._enter(target, "GCS failsafe")

    def _failsafe_overrun(self, loop: OverrunStatus) -> None:
        """Report frames the loop could not control in time; act when it is sustained."""
        self.loop_status = loop
        latch = self._latch
        if loop.level == OverrunLevel.OK:
            if not self.loop_ok:
                self.loop_ok = True
                latch.overrun_reported_s = None
                self.say("Control loop keeps up again", Severity.NOTICE)
            if latch.overrun_triggered:
                latch.overrun_triggered = False
                if latch.overrun_hold_since_s is not None:
                    latch.overrun_hold_since_s = None
                    self.say("Overrun failsafe: loop recovered, holding position", Severity.NOTICE)
            return
        self.loop_ok = False
        if latch.overrun_reported_s is None or self.t_s - latch.overrun_reported_s >= OVERRUN_REPORT_INTERVAL_S:
            latch.overrun_reported_s = self.t_s
            self.say(f"Control loop overrun: {loop.skipped_window} frames skipped in 1 s "
                     f"({100.0 * loop.window_fraction:.0f} %, worst pass {loop.worst_step_s * 1e3:.0f} ms)",
                     Severity.WARNING)
        action = int(getattr(self.fs, "overrun_action", OVERRUN_ACTION_HOLD_LAND))
        if loop.level != OverrunLevel.SUSTAINED or action == OVERRUN_ACTION_REPORT or not self.flying:
            return
        if not latch.overrun_triggered:
            latch.overrun_triggered = True
            if self.mode in LANDING_MODES:
                self.say("Failsafe: control loop overrun while landing", Severity.CRITICAL)
            elif action == OVERRUN_ACTION_LAND:
                self.say("Failsafe: control loop overrun -> LAND", Severity.CRITICAL)
                self._enter(FlightMode.LAND, "overrun failsafe")
            else:
                hold_s = float(self.fs.overrun_hold_s)
                self.say(f"Failsafe: control loop overrun -> BRAKE, LAND in {hold_s:.0f} s", Severity.CRITICAL)
                latch.overrun_hold_since_s = self.t_s
                self._enter(FlightMode.BRAKE, "overrun failsafe")
            return
        since = latch.overrun_hold_since_s
        if since is not None and self.t_s - since >= float(self.fs.overrun_hold_s):
            latch.overrun_hold_since_s = None
            if self.mode == FlightMode.BRAKE:
                self.say("Failsafe: control loop still overrunning -> LAND", Severity.CRITICAL)
                self._enter(FlightMode.LAND, "overrun failsafe")

    def _update_system_state(self) -> None:
        nav = self.nav
        if self._emergency:
            self.system_state = SystemState.EMERGENCY
        elif self.armed and (self._latch.estimator_triggered or self._latch.fence_triggered or self._latch.gcs_triggered
                             or self._latch.overrun_triggered):
            self.system_state = SystemState.CRITICAL
        elif self.armed:
            self.system_state = SystemState.ACTIVE
        elif nav is None or not nav.converged:
            self.system_state = SystemState.BOOT if not self.plant_ok else SystemState.CALIBRATING
        else:
            self.system_state = SystemState.STANDBY

    def describe(self) -> str:
        return (f"mode {mode_name(self.mode)} armed {self.armed} landed {self.landed_state.name} "
                f"state {self.system_state.name}")



# ---- the navigation package behind the Planner interface ------------------------------------

#: Synthetic seq numbers of commander-built single-step missions (never reported as items).
_SEQ_TAKEOFF = -1
_SEQ_LAND = -2
_SEQ_RTL = -3


class _NavTrajectory:
    """Wraps a navigation source (HoldSource, GotoSource, MissionTrajectory) as a Trajectory."""

    def __init__(self, source: Any, kind: str) -> None:
        self.source = source
        self.kind = kind  # "hold", "goto", "mission", "takeoff", "land", "rtl"
        self._last_current: int | None = None
        self._complete = False
        self._arrived = False

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray:
        return self.source.preview(t_s, dt_s, n)

    def preview_states(self, t_s: float, dt_s: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.source.preview_states(t_s, dt_s, n)

    def yaw_rad(self, t_s: float) -> float:
        return self.source.yaw_rad(t_s)

    def state(self, t_s: float) -> Any:
        return self.source.state(t_s)

    def position(self, t_s: float) -> np.ndarray:
        return self.source.position(t_s)

    def velocity(self, t_s: float) -> np.ndarray:
        return self.source.velocity(t_s)

    def update(self, t_s: float, nav: NavState, landed: bool) -> list[TrajectoryEvent]:
        reached = self.source.update(t_s, np.asarray(nav.pos_m, float), landed)
        events: list[TrajectoryEvent] = []
        for seq in reached:
            if seq >= 0:
                events.append(TrajectoryEvent("item_reached", int(seq)))
            elif seq == _SEQ_TAKEOFF:
                events.append(TrajectoryEvent("takeoff_complete"))
        if self.kind == "goto" and getattr(self.source, "reached", False) and not self._arrived:
            self._arrived = True
            events.append(TrajectoryEvent("arrived"))
        if self.kind == "mission":
            cur = self.source.current_seq
            if cur is not None and cur != self._last_current and cur >= 0:
                self._last_current = int(cur)
                events.append(TrajectoryEvent("current", int(cur)))
            if self.source.complete and not self._complete:
                self._complete = True
                events.append(TrajectoryEvent("complete"))
        return events


class NavigationPlanner:
    """:class:`Planner` on ``autopilot.navigation.trajectory`` (HoldSource, GotoSource,
    MissionTrajectory). Takeoff, land and RTL are one-step missions with negative seq numbers.

    MAV_CMD_DO_CHANGE_SPEED sets the cruise speed of trajectories built afterwards (go-to,
    the next mission start); DO_CHANGE_SPEED *items* inside a mission apply in flight.
    """

    def __init__(self, nav_cfg: Any, home_enu_m: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.cfg = nav_cfg
        self.home = np.asarray(home_enu_m, float).reshape(3)
        self.cruise_speed_m_s: float | None = None

    def _steps_mission(self, t_s: float, pos: np.ndarray, yaw: float, steps: Sequence[Any], on_ground: bool,
                       kind: str) -> _NavTrajectory:
        from autopilot.navigation.trajectory import MissionTrajectory

        src = MissionTrajectory(steps, self.cfg, t_s, pos, yaw, on_ground=on_ground,
                                cruise_speed_m_s=self.cruise_speed_m_s, home_enu_m=self.home)
        return _NavTrajectory(src, kind)

    def hold(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None,
             smooth: bool = True) -> _NavTrajectory:
        from autopilot.navigation.trajectory import HoldSource

        if smooth and vel_m_s is not None:
            return _NavTrajectory(HoldSource.braking(pos_m, vel_m_s, yaw_rad, t_s, self.cfg), "hold")
        return _NavTrajectory(HoldSource(pos_m, yaw_rad, t_s), "hold")

    def takeoff(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, alt_m: float) -> _NavTrajectory:
        from autopilot.navigation.mission import PlanStep, StepKind

        alt = max(float(alt_m), float(self.cfg.takeoff_min_alt_m))
        step = PlanStep(_SEQ_TAKEOFF, StepKind.TAKEOFF, (math.nan, math.nan, alt))
        return self._steps_mission(t_s, pos_m, yaw_rad, [step], True, "takeoff")

    def land(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None) -> _NavTrajectory:
        from autopilot.navigation.mission import PlanStep, StepKind

        return self._steps_mission(t_s, pos_m, yaw_rad, [PlanStep(_SEQ_LAND, StepKind.LAND)], False, "land")

    def rtl(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None) -> _NavTrajectory:
        from autopilot.navigation.mission import PlanStep, StepKind

        return self._steps_mission(t_s, pos_m, yaw_rad, [PlanStep(_SEQ_RTL, StepKind.RTL)], False, "rtl")

    def goto(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, target_m: np.ndarray,
             target_yaw_rad: float | None, vel_m_s: np.ndarray | None = None) -> _NavTrajectory:
        from autopilot.navigation.trajectory import GotoSource

        src = GotoSource(pos_m, target_m, t_s, self.cfg, speed_m_s=self.cruise_speed_m_s, start_yaw_rad=yaw_rad,
                         yaw_rad=target_yaw_rad, start_vel_enu_m_s=vel_m_s)
        return _NavTrajectory(src, "goto")

    def mission(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, plan: Any, start_seq: int,
                on_ground: bool, vel_m_s: np.ndarray | None = None) -> _NavTrajectory:
        steps = plan.steps[plan.step_index_for_seq(int(start_seq)):]
        return self._steps_mission(t_s, pos_m, yaw_rad, steps, on_ground, "mission")

    def set_speed(self, kind: str, speed_m_s: float | None) -> bool:
        """kind "cruise" (ground/air speed); None or <= 0 ... -2 resets to the default."""
        if speed_m_s is None or speed_m_s == -2.0:
            self.cruise_speed_m_s = None
            return True
        if speed_m_s == -1.0:
            return True
        if not (math.isfinite(speed_m_s) and 0.0 < speed_m_s <= self.cfg.max_speed_m_s):
            return False
        if kind == "cruise":
            self.cruise_speed_m_s = float(speed_m_s)
        return True


__all__ = [
    "Commander", "Decision", "Event", "LandedState", "LinkStatus", "MissionState", "Planner", "Result",
    "SensorHealth", "Severity", "SystemState", "Trajectory", "TrajectoryEvent", "NavigationPlanner",
]
