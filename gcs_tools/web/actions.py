"""The actions the live view offers, as MAVLink through the ground-station API (:mod:`gcs_tools.api`).

Each action is a name and a JSON object of arguments (what the page POSTs), checked here before
anything is sent (:func:`check`: :class:`ActionError` names the problem) and run on the vehicle's
own link thread (:func:`run`), which signs every frame when a signing key is configured.

============== ===================================================================================
action         what is sent
============== ===================================================================================
arm            mode GUIDED unless in GUIDED or AUTO (MAV_CMD_DO_SET_MODE), then
               MAV_CMD_COMPONENT_ARM_DISARM 1; a refusal says the vehicle's reason (STATUSTEXT)
disarm         MAV_CMD_COMPONENT_ARM_DISARM 0
takeoff        ``alt_m`` (m above home, default 1): GUIDED and arm when disarmed, then
               MAV_CMD_NAV_TAKEOFF
mission_start  MAV_CMD_MISSION_START (mode AUTO when unsupported)
land           MAV_CMD_NAV_LAND (mode LAND when unsupported)
rtl            MAV_CMD_NAV_RETURN_TO_LAUNCH
set_params     ``params``: {name: value} of the weather and failure parameters
               (:data:`SETTABLE`), each a PARAM_SET checked by its echo
inject_failure ``unit``, ``type`` (``gcs-failures``' names: gps, mag, baro, gyro, accel, motor,
               mavlink_signal; ok, off, stuck, garbage, slow, ...), ``instance`` (default 0):
               ``SYS_FAILURE_EN`` = 1 first when it is not, then MAV_CMD_INJECT_FAILURE
============== ===================================================================================
"""

from __future__ import annotations

import math
import re
from typing import Any

from gcs_tools.errors import mavlink
from gcs_tools.vehicle import Vehicle

#: Parameters the page may set: the simulator's weather and failures (``SIM_*``,
#: ``docs/failures.md``) and the failure-injection switch.
SETTABLE = re.compile(r"^(SIM_[A-Z0-9_]{1,12}|SYS_FAILURE_EN)$")
#: The weather the page's buttons set (name -> (unit, low, high)) — any SIM_ name is accepted.
WEATHER: dict[str, tuple[str, float, float]] = {
    "SIM_WIND_SPD": ("m/s", 0.0, 30.0),
    "SIM_WIND_DIR": ("deg", 0.0, 360.0),
    "SIM_WIND_TURB": ("m/s", 0.0, 10.0),
    "SIM_GUST_SPD": ("m/s", 0.0, 30.0),
    "SIM_GUST_DIR": ("deg", 0.0, 360.0),
    "SIM_GUST_LEN": ("s", 0.1, 60.0),
}
ACTIONS = ("arm", "disarm", "takeoff", "mission_start", "land", "rtl", "set_params", "inject_failure")


class ActionError(ValueError):
    """An action the page asked for is unknown or its arguments are wrong."""


def _number(args: dict[str, Any], key: str, default: float | None = None) -> float:
    v = args.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ActionError(f"{key} must be a finite number, got {v!r}")
    return float(v)


def check(name: str, args: dict[str, Any]) -> dict[str, Any]:
    """The checked arguments of action ``name`` (raises :class:`ActionError`)."""
    from gcs_tools.failures import TYPES, UNITS

    if name not in ACTIONS:
        raise ActionError(f"unknown action {name!r}; known: {', '.join(ACTIONS)}")
    if not isinstance(args, dict):
        raise ActionError("the arguments must be a JSON object")
    if name == "takeoff":
        alt = _number(args, "alt_m", 1.0)
        if not 0.2 <= alt <= 100.0:
            raise ActionError(f"alt_m must be within 0.2..100 m, got {alt:g}")
        return {"alt_m": alt}
    if name == "set_params":
        params = args.get("params")
        if not isinstance(params, dict) or not params:
            raise ActionError("params must be a non-empty object {name: value}")
        out = {}
        for k, v in params.items():
            if not isinstance(k, str) or not SETTABLE.match(k):
                raise ActionError(f"parameter {k!r} cannot be set from the page (SIM_* and SYS_FAILURE_EN only)")
            out[k] = _number(params, k)
        return {"params": out}
    if name == "inject_failure":
        unit, ftype = str(args.get("unit", "")).lower(), str(args.get("type", "")).lower()
        if unit not in UNITS:
            raise ActionError(f"unknown failure unit {unit!r}")
        if ftype not in TYPES:
            raise ActionError(f"unknown failure type {ftype!r}")
        inst = _number(args, "instance", 0)
        if inst != int(inst) or not 0 <= inst <= 16:
            raise ActionError(f"instance must be an integer 0..16, got {inst:g}")
        return {"unit": UNITS[unit], "type": TYPES[ftype], "instance": int(inst),
                "label": f"{unit} {ftype} (instance {int(inst)})"}
    return {}


def run(vehicle: Vehicle, name: str, args: dict[str, Any]) -> str:
    """Run a checked action (:func:`check`) on ``vehicle``; returns what was done (one line).
    Raises the API's :class:`~gcs_tools.errors.GcsError` when the vehicle refuses or is silent."""
    if name == "arm":
        if vehicle.mode not in ("GUIDED", "AUTO"):
            vehicle.set_mode("GUIDED")
        vehicle.arm()
        return f"armed in {vehicle.mode}"
    if name == "disarm":
        vehicle.disarm()
        return "disarmed"
    if name == "takeoff":
        if not vehicle.armed:
            vehicle.set_mode("GUIDED")
            vehicle.arm()
        vehicle.takeoff(args["alt_m"])
        return f"taking off to {args['alt_m']:g} m"
    if name == "mission_start":
        vehicle.mission_start()
        return "mission started"
    if name == "land":
        vehicle.land()
        return "landing"
    if name == "rtl":
        vehicle.return_to_launch()
        return "returning to launch"
    if name == "set_params":
        done = []
        for k, v in args["params"].items():
            got = vehicle.params.set(k, v)
            done.append(f"{k} = {got:g}")
        return ", ".join(done)
    if name == "inject_failure":
        enabled, _ = vehicle.params.get("SYS_FAILURE_EN")
        if enabled != 1.0:
            vehicle.params.set("SYS_FAILURE_EN", 1.0)
        vehicle.command_long(mavlink.MAV_CMD_INJECT_FAILURE, [args["unit"], args["type"], args["instance"]])
        return f"failure injected: {args['label']}"
    raise ActionError(f"unknown action {name!r}")  # pragma: no cover - check() ran first
