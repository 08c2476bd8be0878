"""The commander's vocabulary: MAVLink-mirroring enums, decisions, events, link facts, and the
interfaces it uses (trajectories, planner, mission store).

The ``IntEnum`` values mirror pymavlink's ``common`` dialect (MAV_RESULT, MAV_SEVERITY,
MAV_LANDED_STATE, MAV_STATE, MISSION_STATE): the MAVLink layer sends them unchanged.
``tests/unit/test_mavlink_enums.py`` checks every member against the dialect, so this module
keeps no dependency on the wire library.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from autopilot.estimator_interface import NavState
from autopilot.navigation.mission import SpeedKind

if TYPE_CHECKING:
    from autopilot.navigation.trajectory import RefState

# ---- MAVLink-mirroring enums ------------------------------------------------------------------


class Result(enum.IntEnum):
    """MAV_RESULT (COMMAND_ACK result)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Severity(enum.IntEnum):
    """MAV_SEVERITY (STATUSTEXT severity)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class SystemState(enum.IntEnum):
    """MAV_STATE (HEARTBEAT system_status)."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6


class MissionState(enum.IntEnum):
    """MISSION_STATE (MISSION_CURRENT mission_state)."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


#: Landed states in which an armed vehicle is flying (not resting on the ground).
FLYING_STATES = frozenset({LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING})

# ---- decisions, events, facts -----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Decision:
    """The answer to a request: ``result`` becomes the COMMAND_ACK result, ``reason`` says why."""

    result: Result
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == Result.ACCEPTED


ACCEPT = Decision(Result.ACCEPTED)


class EventKind(enum.StrEnum):
    """What an :class:`Event` asks the MAVLink layer to send. ``StrEnum``: the values are the
    names the MAVLink layer compares against (``ev.kind == "statustext"``)."""

    STATUSTEXT = "statustext"
    ITEM_REACHED = "item_reached"  # MISSION_ITEM_REACHED(seq)
    MISSION_CURRENT = "mission_current"  # MISSION_CURRENT changed (seq)
    MODE = "mode"  # the flight mode changed (text: its name)
    ARMED = "armed"  # armed or disarmed (text: "Armed..." / "Disarmed")
    MISSION_COMPLETE = "mission_complete"


@dataclass(frozen=True, slots=True)
class Event:
    """Something the MAVLink layer reports (drained with ``Commander.drain_events``)."""

    kind: EventKind
    text: str = ""
    severity: Severity = Severity.INFO
    seq: int = -1


class DisarmReason(enum.StrEnum):
    """Why the vehicle disarmed; the value is the wording of the "Disarmed (...)" STATUSTEXT."""

    COMMANDED = "commanded"
    FORCED = "forced"
    LANDED = "landed"  # the land detector, ``land_disarm_delay_s`` after touchdown
    IDLE = "idle"  # armed on the ground without taking off for ``auto_disarm_idle_s``
    PLANT_LINK_LOST = "plant link lost"
    PLANT_RESTARTED = "plant restarted"
    LAND_TIMEOUT = "landing timeout"  # a landing without the aiding to detect touchdown
    IMU_FAILED = "IMU failed"  # armed on the ground when the IMU failed
    CRASH = "crash"  # the crash check: attitude lost for CRASH_CHECK_S (flipped, tumbling)

    @property
    def known_on_ground(self) -> bool:
        """The land detector (or a landing's timeout) decided it: the vehicle is on the ground
        (else a disarm in flight leaves the landed state UNDEFINED)."""
        return self in (DisarmReason.LANDED, DisarmReason.IDLE, DisarmReason.LAND_TIMEOUT)


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """Facts measured by the process on the wall clock (seconds)."""

    plant_silence_s: float = 0.0  # time since the last sensor frame
    gcs_silence_s: float | None = None  # time since the last GCS heartbeat (None: never seen)
    #: the plant runs in lockstep and has not announced a stop: its silence pauses simulated
    #: time for the vehicle too (nothing falls), so it is waited for, not failsafed
    plant_lockstep: bool = False
    #: the plant's liveliness token went while its frames were arriving: the plant process is
    #: gone (killed, exited), not paused; its silence is not waited for
    #: (``PlantLinkClient.plant_gone``; never true for a plant that declares no token)
    plant_gone: bool = False


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """What the commander decided for the flight core at a control step (as PX4's commander
    publishes ``vehicle_status``; the controllers own their outputs).

    ``ground_contact``: armed and resting on the ground (the core holds its controllers with the
    rotors stopped); ``motors_enabled``: the rotors may turn; ``land_suspected``: the land
    detector's first stage (attitude level, thrust non-increasing); ``touchdown_expected``:
    descending close to the ground (told to the estimator); ``landed``: the landed state is
    ON_GROUND, armed or not. A release from a rest on the ground (ground contact, or motors off
    while landed) into running motors off the ground starts a spool-up: a takeoff command after
    arming, and arming in AUTO, where the mission's takeoff begins in the arming step itself."""

    armed: bool = False
    motors_enabled: bool = False
    ground_contact: bool = False
    land_suspected: bool = False
    touchdown_expected: bool = False
    landed: bool = False


@dataclass(frozen=True, slots=True)
class SensorHealth:
    """What the vehicle knows of its sensors and actuators at a control step (True = ok).

    The process's view (fixes arriving) and the flight core's (the estimator's aiding and input
    checks, the mixer and the controller limits: ``FlightCore.sensor_health``) combined.
    ``estimator_ok``: the estimate is sound apart from lost fixes and a failed IMU (None: not
    known, the commander then attributes an unhealthy estimate to lost fixes itself).
    ``mixer_saturated``: the mixer had to apply its priority at the last inner step;
    ``control_saturated``: that, or the outer MPC at its tilt or thrust limit;
    ``attitude_error_rad``: the largest roll/pitch error to the attitude reference (rad).
    """

    imu_ok: bool = True
    position_ok: bool = True
    heading_ok: bool = True
    baro_ok: bool = True
    imu_fault: str = ""
    estimator_ok: bool | None = None
    mixer_saturated: bool = False
    control_saturated: bool = False
    attitude_error_rad: float = 0.0


# ---- trajectory interface ---------------------------------------------------------------------


class TrajectoryKind(enum.Enum):
    """What a trajectory flies."""

    HOLD = "hold"
    GOTO = "goto"
    MISSION = "mission"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"

    @property
    def sees_touchdown(self) -> bool:
        """The trajectory reacts to a touchdown itself (its landing leg waits for it), so the
        commander keeps it after the land detector fires instead of holding on the ground."""
        return self in (TrajectoryKind.MISSION, TrajectoryKind.LAND, TrajectoryKind.RTL)


class TrajectoryEventKind(enum.Enum):
    """Progress a trajectory reports from ``update``."""

    ITEM_REACHED = "item_reached"  # mission item ``seq`` reached
    CURRENT = "current"  # mission item ``seq`` is now in progress
    COMPLETE = "complete"  # the mission is finished
    TAKEOFF_COMPLETE = "takeoff_complete"  # a commanded takeoff reached its altitude
    ARRIVED = "arrived"  # a go-to reached its target


@dataclass(frozen=True, slots=True)
class TrajectoryEvent:
    """Progress reported by a trajectory; ``seq`` for mission items (-1 otherwise)."""

    kind: TrajectoryEventKind
    seq: int = -1


class Trajectory(Protocol):
    """A reference source with progress (world ENU, metres, simulated seconds)."""

    @property
    def kind(self) -> TrajectoryKind: ...

    def preview(self, t_s: float, dt_s: float, n: int) -> np.ndarray: ...

    def yaw_rad(self, t_s: float) -> float: ...

    def state(self, t_s: float) -> RefState: ...

    def update(self, t_s: float, nav: NavState, landed: bool) -> list[TrajectoryEvent]: ...


class Planner(Protocol):
    """Builds trajectories (world ENU, metres, radians; ``t_s`` simulated seconds)."""

    def hold(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None,
             smooth: bool = True) -> Trajectory: ...

    def takeoff(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, alt_m: float) -> Trajectory: ...

    def land(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None) -> Trajectory: ...

    def rtl(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, vel_m_s: np.ndarray | None = None) -> Trajectory: ...

    def goto(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, target_m: np.ndarray,
             target_yaw_rad: float | None, vel_m_s: np.ndarray | None = None) -> Trajectory: ...

    def mission(self, t_s: float, pos_m: np.ndarray, yaw_rad: float, plan: Any, start_seq: int,
                on_ground: bool, vel_m_s: np.ndarray | None = None) -> Trajectory: ...

    def set_speed(self, kind: SpeedKind, speed_m_s: float | None) -> bool: ...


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
