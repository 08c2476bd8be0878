"""COMMAND_LONG / COMMAND_INT dispatcher: every command gets exactly one final COMMAND_ACK.

Commands are normalised into :class:`Command` (COMMAND_INT's lat/lon e7 become degrees) and
dispatched to a :class:`CommandTarget` (the vehicle glue in ``autopilot.mavlink.server``), which
returns an :class:`Outcome`.

Retransmissions (mavlink.io command protocol): a COMMAND_LONG resend carries a higher
``confirmation``. A command with confirmation > 0 that repeats the last command from the same
source (system, component, command id, same parameters) within ``DEDUPE_WINDOW_S`` is **not**
executed again: the cached ACK is re-sent. COMMAND_INT has no confirmation field: an identical
COMMAND_INT from the same source within ``INT_DEDUPE_WINDOW_S`` is treated as a resend.
A COMMAND_LONG with confirmation 0 is always a new command.

Long-running commands (MAV_CMD_PREFLIGHT_CALIBRATION: estimator re-alignment) answer
MAV_RESULT_IN_PROGRESS with a progress percentage about every ``PROGRESS_PERIOD_S`` and then the
final result; the same command arriving while it runs gets TEMPORARILY_REJECTED. Takeoff, land
and RTL are acknowledged at once (ACCEPTED), like PX4 and ArduPilot, because pymavlink scripts
and MAVSDK wait for that.

MAV_CMD_INJECT_FAILURE (420) is :class:`FailureInjector` (PX4's semantics, ``docs/failures.md``):
refused unless ``SYS_FAILURE_EN`` = 1; a sensor or motor failure sets SIM_ parameters through
the parameter protocol (so they show the new values and the plant gets them), a MAVLink-signal
failure mutes the endpoint's receive side; OK puts back what that unit's injection changed.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot.parameters import ParameterError  # noqa: E402
from autopilot.plant_link.sim_settings import IMU_GARBAGE, IMU_OFF, IMU_STUCK, SIM_BY_NAME  # noqa: E402

DEDUPE_WINDOW_S = 5.0
INT_DEDUPE_WINDOW_S = 1.0
PROGRESS_PERIOD_S = 0.5

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
CANCELLED = 6  # MAV_RESULT_CANCELLED

GLOBAL_INT_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})


@dataclass(frozen=True, slots=True)
class Command:
    """A command, whichever message carried it.

    ``x``, ``y``, ``z`` are param5..7: for COMMAND_INT in a global frame x, y are latitude and
    longitude in degrees (converted from deg * 1e7); a COMMAND_INT x = y = 0 means "not set"
    and is NaN here. ``frame`` is MAV_FRAME_GLOBAL for COMMAND_LONG (MAVLink's convention:
    altitude AMSL unless the command says otherwise).
    """

    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    frame: int
    is_int: bool
    confirmation: int
    link_id: int
    source: tuple[int, int]

    @property
    def params(self) -> tuple[float, ...]:
        return (self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z)

    @classmethod
    def from_message(cls, msg: Any, link_id: int) -> "Command":
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        if msg.get_type() == "COMMAND_INT":
            frame = int(msg.frame)
            if frame in GLOBAL_INT_FRAMES:
                if msg.x == 0 and msg.y == 0:
                    x = y = math.nan
                else:
                    x, y = msg.x / 1e7, msg.y / 1e7
            else:
                x, y = float(msg.x), float(msg.y)
            return cls(int(msg.command), float(msg.param1), float(msg.param2), float(msg.param3),
                       float(msg.param4), x, y, float(msg.z), frame, True, 0, link_id, src)
        return cls(int(msg.command), float(msg.param1), float(msg.param2), float(msg.param3),
                   float(msg.param4), float(msg.param5), float(msg.param6), float(msg.param7),
                   mavlink.MAV_FRAME_GLOBAL, False, int(msg.confirmation), link_id, src)


class LongRunning(Protocol):
    """A command still executing: ``poll(now_s)`` -> (done, final result, progress 0..100)."""

    def poll(self, now_s: float) -> tuple[bool, int, int]: ...


@dataclass(frozen=True)
class Outcome:
    result: int
    text: str = ""  # STATUSTEXT to send (e.g. the failed arming check)
    severity: int = mavlink.MAV_SEVERITY_INFO
    result_param2: int = 0
    running: LongRunning | None = None  # set with result IN_PROGRESS


class CommandTarget(Protocol):
    """What the dispatcher needs from the vehicle (implemented by the server glue)."""

    def execute(self, cmd: Command, now_s: float) -> Outcome: ...


@dataclass
class _Cached:
    key: tuple[Any, ...]
    outcome_result: int
    result_param2: int
    when_s: float


@dataclass
class _Running:
    cmd: Command
    running: LongRunning
    last_progress_s: float
    progress: int = 0


@dataclass
class DispatcherStats:
    executed: int = 0
    deduplicated: int = 0
    busy_rejected: int = 0
    errors: int = 0
    by_result: dict[int, int] = field(default_factory=dict)


class CommandDispatcher:
    """Decodes, de-duplicates and acknowledges commands; the target executes them."""

    MESSAGE_TYPES = frozenset({"COMMAND_LONG", "COMMAND_INT"})

    def __init__(self, target: CommandTarget, send: Callable[[Any, int | None], None],
                 system_id: int = 1, component_id: int = 1,
                 statustext: Callable[[int, str], None] = lambda sev, text: None) -> None:
        self.target = target
        self._send = send
        self.statustext = statustext
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._last: dict[tuple[int, int, int], _Cached] = {}
        self._running: dict[int, _Running] = {}  # command id -> running
        self.stats = DispatcherStats()

    def _ack(self, cmd: Command, result: int, progress: int = 0, result_param2: int = 0) -> None:
        self.stats.by_result[result] = self.stats.by_result.get(result, 0) + 1
        self._send(self.mav.command_ack_encode(cmd.command, result, progress, result_param2,
                                               cmd.source[0], cmd.source[1]), cmd.link_id)

    def handle(self, msg: Any, link_id: int, now_s: float) -> bool:
        if msg.get_type() not in self.MESSAGE_TYPES:
            return False
        cmd = Command.from_message(msg, link_id)
        self.dispatch(cmd, now_s)
        return True

    def dispatch(self, cmd: Command, now_s: float) -> None:
        ckey = (cmd.source[0], cmd.source[1], cmd.command)
        key = (cmd.is_int, cmd.frame, tuple(round(p, 6) if math.isfinite(p) else str(p) for p in cmd.params))
        cached = self._last.get(ckey)
        window = INT_DEDUPE_WINDOW_S if cmd.is_int else DEDUPE_WINDOW_S
        is_resend = cmd.is_int or cmd.confirmation > 0
        if is_resend and cached is not None and cached.key == key and now_s - cached.when_s <= window:
            self.stats.deduplicated += 1
            running = self._running.get(cmd.command)
            if running is not None and running.cmd.source == cmd.source:
                self._ack(cmd, IN_PROGRESS, running.progress)
            else:
                self._ack(cmd, cached.outcome_result, 0, cached.result_param2)
            return
        if cmd.command in self._running:
            self.stats.busy_rejected += 1
            self._ack(cmd, TEMPORARILY_REJECTED)
            return
        try:
            outcome = self.target.execute(cmd, now_s)
        except Exception as exc:  # the MAVLink boundary: a handler bug fails the command (ACK FAILED,
            # STATUSTEXT, stats.errors) instead of killing the link and the autopilot
            self.stats.errors += 1
            outcome = Outcome(FAILED, f"command {cmd.command} failed: {exc}"[:150], mavlink.MAV_SEVERITY_ERROR)
        self.stats.executed += 1
        if outcome.text:
            self.statustext(outcome.severity, outcome.text)
        self._last[ckey] = _Cached(key, outcome.result, outcome.result_param2, now_s)
        if outcome.result == IN_PROGRESS and outcome.running is not None:
            self._running[cmd.command] = _Running(cmd, outcome.running, now_s)
            self._ack(cmd, IN_PROGRESS, 0)
            return
        self._ack(cmd, outcome.result, 0, outcome.result_param2)

    def tick(self, now_s: float) -> None:
        """Progress reports and final ACKs of long-running commands."""
        for cid, run in list(self._running.items()):
            try:
                done, result, progress = run.running.poll(now_s)
            except Exception as exc:  # as in dispatch: the command fails, reported, the link lives
                self.stats.errors += 1
                self.statustext(mavlink.MAV_SEVERITY_ERROR, f"command {run.cmd.command} failed: {exc}"[:150])
                done, result, progress = True, FAILED, 0
            run.progress = int(max(0, min(100, progress)))
            if done:
                del self._running[cid]
                ckey = (run.cmd.source[0], run.cmd.source[1], run.cmd.command)
                if ckey in self._last:
                    self._last[ckey].outcome_result = result
                self._ack(run.cmd, result)
            elif now_s - run.last_progress_s >= PROGRESS_PERIOD_S:
                run.last_progress_s = now_s
                self._ack(run.cmd, IN_PROGRESS, run.progress)


# ---- MAV_CMD_INJECT_FAILURE -----------------------------------------------------------------

#: Dialect names of the failure units and types (for STATUSTEXTs): ``gps``, ``stuck``, ...
FAILURE_UNIT_NAMES: dict[int, str] = {
    v: k[len("FAILURE_UNIT_"):].lower().replace("sensor_", "").replace("system_", "")
    for k, v in vars(mavlink).items() if k.startswith("FAILURE_UNIT_") and not k.endswith("ENUM_END")}
FAILURE_TYPE_NAMES: dict[int, str] = {
    v: k[len("FAILURE_TYPE_"):].lower()
    for k, v in vars(mavlink).items() if k.startswith("FAILURE_TYPE_") and not k.endswith("ENUM_END")}

#: Sensor units: unit -> (restore group, label). Gyro and accelerometer are one IMU in this plant:
#: either unit fails both, and an OK of either restores it.
_SENSOR_UNITS: dict[int, tuple[str, str]] = {
    mavlink.FAILURE_UNIT_SENSOR_GYRO: ("imu", "IMU (gyro and accelerometer)"),
    mavlink.FAILURE_UNIT_SENSOR_ACCEL: ("imu", "IMU (gyro and accelerometer)"),
    mavlink.FAILURE_UNIT_SENSOR_MAG: ("mag", "compass"),
    mavlink.FAILURE_UNIT_SENSOR_BARO: ("baro", "barometer"),
    mavlink.FAILURE_UNIT_SENSOR_GPS: ("gps", "GPS"),
}
#: restore group -> failure type -> the SIM_ settings it sets (docs/failures.md's table).
_SENSOR_FAILURES: dict[str, dict[int, dict[str, float]]] = {
    "imu": {mavlink.FAILURE_TYPE_OFF: {"SIM_IMU_FAIL": float(IMU_OFF)},
            mavlink.FAILURE_TYPE_STUCK: {"SIM_IMU_FAIL": float(IMU_STUCK)},
            mavlink.FAILURE_TYPE_GARBAGE: {"SIM_IMU_FAIL": float(IMU_GARBAGE)}},
    "mag": {mavlink.FAILURE_TYPE_OFF: {"SIM_MAG_DISABLE": 1.0}},
    "baro": {mavlink.FAILURE_TYPE_OFF: {"SIM_BARO_DISABLE": 1.0}},
    "gps": {mavlink.FAILURE_TYPE_OFF: {"SIM_GPS_DISABLE": 1.0}},
}
#: Motor failure type -> SIM_ENGINE_MUL (the motors are chosen by SIM_ENGINE_FAIL's mask).
_MOTOR_FAILURES: dict[int, float] = {mavlink.FAILURE_TYPE_OFF: 0.0, mavlink.FAILURE_TYPE_SLOW: 0.5}
#: Motors the plant has: SIM_ENGINE_FAIL's bits (0..15 -> 4).
N_MOTORS = int(SIM_BY_NAME["SIM_ENGINE_FAIL"].hi).bit_length()


def _whole(v: float) -> int | None:
    """A command parameter that must be a whole number, or None (NaN, fractional, absurd)."""
    if not math.isfinite(v) or v != math.floor(v) or abs(v) > 2**31:
        return None
    return int(v)


def _motor_list(mask: int) -> str:
    return ", ".join(str(i + 1) for i in range(N_MOTORS) if mask >> i & 1)


class FailureInjector:
    """MAV_CMD_INJECT_FAILURE (``docs/failures.md``): param1 unit, param2 type, param3 instance.

    ======================= ========================================================= ======
    unit                    OFF / STUCK / GARBAGE / SLOW                               OK
    ======================= ========================================================= ======
    SENSOR_GYRO, _ACCEL     ``SIM_IMU_FAIL`` 1 / 2 / 3 (one IMU: either unit, both)    restore
    SENSOR_MAG              OFF: ``SIM_MAG_DISABLE`` 1                                 restore
    SENSOR_BARO             OFF: ``SIM_BARO_DISABLE`` 1                                restore
    SENSOR_GPS              OFF: ``SIM_GPS_DISABLE`` 1                                 restore
    SYSTEM_MOTOR            OFF: motor's bit in ``SIM_ENGINE_FAIL``, ``SIM_ENGINE_MUL``
                            0; SLOW: bit set, ``SIM_ENGINE_MUL`` 0.5                   restore
    SYSTEM_MAVLINK_SIGNAL   OFF: inbound MAVLink dropped for ``SYS_FAILURE_SIG`` s      (a)
    ======================= ========================================================= ======

    Everything else is UNSUPPORTED (never a silent ACCEPTED). Instance: motors 1..4, 0 = all;
    sensors and the MAVLink signal have one instance (0 or 1); another is DENIED. Disabled
    (``SYS_FAILURE_EN`` 0): DENIED. An accepted injection and every clear say what they did in
    a STATUSTEXT.

    Restore: the first injection of a unit (``imu``, ``mag``, ``baro``, ``gps``, ``motor``)
    remembers the values of the SIM_ settings it changes; an OK of that unit sets them back
    (a later injection of the same unit before the OK keeps the first memory). Motors: OK with
    instance 0 restores the mask and multiplier; OK with instance k clears motor k's bit, and
    the multiplier too when no injected motor is left. ``SIM_ENGINE_MUL`` is one multiplier for
    every motor in the mask: motor 1 OFF then motor 2 SLOW leaves both at 0.5 (said in the text).

    (a) A MAVLink-signal failure cannot be cleared over MAVLink (the vehicle hears nothing); it
    ends after ``SYS_FAILURE_SIG`` s of wall time (0: at restart) and :meth:`tick` announces it.

    Args:
        failure: the ``failure`` section in force (``enabled``, ``signal_loss_s``).
        get: current value of a parameter.
        set_values: sets SIM_ parameters as PARAM_SETs do (raises ParameterError if refused).
        mute: mutes the MAVLink receive side for a wall-clock duration (inf: until restart);
            None if the endpoint cannot.
        unmute, muted: end the mute; whether it is on.
        statustext: ``statustext(severity, text)`` for the end of a mute.
    """

    def __init__(self, failure: Callable[[], Any], get: Callable[[str], float],
                 set_values: Callable[[dict[str, float]], None], *,
                 mute: Callable[[float], None] | None = None, unmute: Callable[[], None] = lambda: None,
                 muted: Callable[[], bool] = lambda: False,
                 statustext: Callable[[int, str], None] = lambda sev, text: None,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self.failure = failure
        self.get = get
        self.set_values = set_values
        self.mute = mute
        self.unmute = unmute
        self.muted = muted
        self.statustext = statustext
        self.wall_clock = wall_clock
        self._saved: dict[str, dict[str, float]] = {}  # restore group -> values before injection
        self._mute_started_s: float | None = None
        self.injected = 0
        self.cleared = 0

    def active(self) -> dict[str, dict[str, float]]:
        """The injected units (restore group -> the SIM_ values an OK would put back)."""
        return {k: dict(v) for k, v in self._saved.items()}

    # ---- the command ------------------------------------------------------------------------
    def execute(self, cmd: Command) -> Outcome:
        if not self.failure().enabled:
            return Outcome(DENIED, "Failure injection disabled (SYS_FAILURE_EN)", mavlink.MAV_SEVERITY_WARNING)
        unit, ftype = _whole(cmd.param1), _whole(cmd.param2)
        uname = FAILURE_UNIT_NAMES.get(unit, f"unit {cmd.param1:g}") if unit is not None else f"unit {cmd.param1:g}"
        tname = FAILURE_TYPE_NAMES.get(ftype, f"type {cmd.param2:g}") if ftype is not None else f"type {cmd.param2:g}"
        instance = _whole(cmd.param3)
        if unit in _SENSOR_UNITS:
            return self._sensor(unit, ftype, tname, instance, cmd.param3)
        if unit == mavlink.FAILURE_UNIT_SYSTEM_MOTOR:
            return self._motor(ftype, tname, instance, cmd.param3)
        if unit == mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL:
            return self._mavlink_signal(ftype, tname, instance, cmd.param3)
        return self._unsupported(f"{uname} {tname}")

    @staticmethod
    def _unsupported(what: str) -> Outcome:
        return Outcome(UNSUPPORTED, f"Failure injection: {what} not supported", mavlink.MAV_SEVERITY_WARNING)

    @staticmethod
    def _bad_instance(label: str, raw: float, allowed: str) -> Outcome:
        return Outcome(DENIED, f"Failure injection: {label} instance {raw:g} does not exist ({allowed})",
                       mavlink.MAV_SEVERITY_WARNING)

    def _inject(self, group: str, values: dict[str, float], text: str) -> Outcome:
        """Set ``values``, remembering (first injection of ``group`` only) what they were."""
        saved = dict(self._saved.get(group, {}))
        for name in values:
            saved.setdefault(name, self.get(name))
        try:
            self.set_values(values)
        except ParameterError as exc:
            return Outcome(FAILED, f"Failure injection failed: {exc}"[:150], mavlink.MAV_SEVERITY_WARNING)
        self._saved[group] = saved
        self.injected += 1
        return Outcome(ACCEPTED, f"Failure injected: {text}", mavlink.MAV_SEVERITY_WARNING)

    def _restore(self, group: str, label: str, values: dict[str, float] | None = None) -> Outcome:
        """Set back what ``group``'s injection changed (or ``values``, a partial restore)."""
        saved = self._saved.get(group)
        if saved is None:
            return Outcome(ACCEPTED, f"Failure injection: no {label} failure to clear")
        restore = dict(saved) if values is None else values
        try:
            self.set_values(restore)
        except ParameterError as exc:
            return Outcome(FAILED, f"Failure clear failed: {exc}"[:150], mavlink.MAV_SEVERITY_WARNING)
        if values is None:
            del self._saved[group]
        self.cleared += 1
        shown = ", ".join(f"{k} {v:g}" for k, v in restore.items())
        return Outcome(ACCEPTED, f"Failure cleared: {label} ({shown})", mavlink.MAV_SEVERITY_NOTICE)

    def _sensor(self, unit: int, ftype: int | None, tname: str, instance: int | None, raw: float) -> Outcome:
        group, label = _SENSOR_UNITS[unit]
        table = _SENSOR_FAILURES[group]
        if ftype != mavlink.FAILURE_TYPE_OK and ftype not in table:
            return self._unsupported(f"{label} {tname}")
        if instance not in (0, 1):
            return self._bad_instance(label, raw, "0 or 1: there is one")
        if ftype == mavlink.FAILURE_TYPE_OK:
            return self._restore(group, label)
        return self._inject(group, table[ftype], f"{label} {tname}")

    def _motor(self, ftype: int | None, tname: str, instance: int | None, raw: float) -> Outcome:
        if ftype != mavlink.FAILURE_TYPE_OK and ftype not in _MOTOR_FAILURES:
            return self._unsupported(f"motor {tname}")
        if instance is None or not 0 <= instance <= N_MOTORS:
            return self._bad_instance("motor", raw, f"1..{N_MOTORS}, 0 = all")
        bits = (1 << N_MOTORS) - 1 if instance == 0 else 1 << (instance - 1)
        which = "all motors" if instance == 0 else f"motor {instance}"
        mask = int(round(self.get("SIM_ENGINE_FAIL")))
        if ftype == mavlink.FAILURE_TYPE_OK:
            saved = self._saved.get("motor")
            if instance == 0 or saved is None:
                return self._restore("motor", "motor" if instance == 0 else which)
            saved_mask = int(round(saved["SIM_ENGINE_FAIL"]))
            injected = mask & ~saved_mask
            if not injected & bits:
                return Outcome(ACCEPTED, f"Failure injection: no {which} failure to clear")
            if injected & ~bits:  # other injected motors stay failed, with the multiplier
                return self._restore("motor", which, {"SIM_ENGINE_FAIL": float(mask & ~bits)})
            return self._restore("motor", which)
        mul = _MOTOR_FAILURES[ftype]
        new_mask = mask | bits
        text = f"{which} {tname}" + ("" if mul == 0.0 else f" (thrust x{mul:g})")
        if new_mask != bits:  # one multiplier for every motor in the mask
            text += f"; SIM_ENGINE_MUL {mul:g} on motors {_motor_list(new_mask)}"
        return self._inject("motor", {"SIM_ENGINE_FAIL": float(new_mask), "SIM_ENGINE_MUL": mul}, text)

    def _mavlink_signal(self, ftype: int | None, tname: str, instance: int | None, raw: float) -> Outcome:
        if ftype not in (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF) or self.mute is None:
            return self._unsupported(f"MAVLink signal {tname}")
        if instance not in (0, 1):
            return self._bad_instance("MAVLink signal", raw, "0 or 1: every link at once")
        if ftype == mavlink.FAILURE_TYPE_OK:
            # only reachable while not muted (a muted vehicle never hears the OK), or by a caller
            # inside the vehicle; either way nothing stays muted
            if not self.muted():
                return Outcome(ACCEPTED, "Failure injection: no MAVLink signal failure to clear")
            self.unmute()
            self._mute_started_s = None
            self.cleared += 1
            return Outcome(ACCEPTED, "Failure cleared: MAVLink signal", mavlink.MAV_SEVERITY_NOTICE)
        seconds = float(self.failure().signal_loss_s)
        self.mute(math.inf if seconds <= 0.0 else seconds)
        self._mute_started_s = self.wall_clock()
        self.injected += 1
        until = "until restart" if seconds <= 0.0 else f"for {seconds:g} s"
        return Outcome(ACCEPTED, f"Failure injected: MAVLink signal off {until} (nothing received; "
                                 f"telemetry continues)", mavlink.MAV_SEVERITY_WARNING)

    def tick(self) -> None:
        """Announce the end of a MAVLink-signal failure (STATUSTEXT) once its time is up."""
        if self._mute_started_s is not None and not self.muted():
            lasted = self.wall_clock() - self._mute_started_s
            self._mute_started_s = None
            self.cleared += 1
            self.statustext(mavlink.MAV_SEVERITY_NOTICE, f"Failure cleared: MAVLink signal back after {lasted:.0f} s")
