"""MAV_CMD_INJECT_FAILURE (420): the failure-injection policy of the vehicle (PX4's semantics,
``docs/failures.md``), :class:`FailureInjector`.

Refused unless ``SYS_FAILURE_EN`` = 1; a sensor or motor failure sets SIM_ parameters through
the parameter protocol (so they show the new values and the plant gets them), a MAVLink-signal
failure mutes the endpoint's receive side; OK puts back what that unit's injection changed. The
command arrives through the command protocol (:mod:`autopilot.mavlink.commands`), which sends
the :class:`~autopilot.mavlink.commands.Outcome` this returns as the COMMAND_ACK.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import KW_ONLY, dataclass, field
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot.mavlink.commands import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Command, Outcome  # noqa: E402
from autopilot.param_registry import ParameterError  # noqa: E402
from autopilot.plant_link.sim_settings import IMU_GARBAGE, IMU_OFF, IMU_STUCK, SIM_BY_NAME  # noqa: E402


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


@dataclass(eq=False)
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

    failure: Callable[[], Any]
    get: Callable[[str], float]
    set_values: Callable[[dict[str, float]], None]
    _: KW_ONLY
    mute: Callable[[float], None] | None = None
    unmute: Callable[[], None] = lambda: None
    muted: Callable[[], bool] = lambda: False
    statustext: Callable[[int, str], None] = lambda sev, text: None
    wall_clock: Callable[[], float] = time.monotonic
    # restore group -> values before injection
    _saved: dict[str, dict[str, float]] = field(default_factory=dict, init=False, repr=False)
    _mute_started_s: float | None = field(default=None, init=False, repr=False)
    injected: int = field(default=0, init=False)
    cleared: int = field(default=0, init=False)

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
