"""Scripted failure and weather sequences (``gcs-failures``) over MAVLink only (docs/failures.md).

::

    gcs-failures [--connect STR] [--out REPORT.json] SCRIPT.toml

The script (TOML)::

    [script]                 # every key optional
    enable = true            # set SYS_FAILURE_EN first (true: 1, false: 0; absent: left alone)
    takeoff_alt_m = 2.0      # arm and take off to this height first (absent: no takeoff)
    mode = "GUIDED"          # mode set before arming (default GUIDED) / at the start
    hover_s = 2.0            # seconds of vehicle time after the takeoff before t = 0
    duration_s = 20.0        # vehicle seconds after t = 0 the run lasts (default: last step + 10)
    stop_when_disarmed = true  # end early once every step ran and the vehicle is disarmed

    [[step]]
    t_s = 3.0                                          # vehicle seconds after t = 0
    inject = {unit = "gps", type = "off", instance = 0}  # MAV_CMD_INJECT_FAILURE

    [[step]]
    t_s = 5.0
    param = {name = "SIM_WIND_SPD", value = 8.0}         # PARAM_SET (echo checked)

Times are the vehicle's ``time_boot_ms`` (SYSTEM_TIME / ATTITUDE / ...: simulated time under
SITL), so a script means the same at any ``--speedup``. ``unit`` is a FAILURE_UNIT name of the
pymavlink dialect, short (``gps``, ``gyro``, ``accel``, ``mag``, ``baro``, ``motor``,
``mavlink_signal``, ...) or full (``FAILURE_UNIT_SENSOR_GPS``); ``type`` likewise for FAILURE_TYPE
(``ok``, ``off``, ``stuck``, ``garbage``, ``wrong``, ``slow``, ``delayed``, ``intermittent``).

The report (printed; JSON with ``--out``): per step the ACK result, the first STATUSTEXT after it
that mentions the failure and its delay (detection), the modes taken after it and the mode it
ended in (failsafe), the largest horizontal distance (LOCAL_POSITION_NED) from where the vehicle
was at the step; overall every STATUSTEXT, mode, armed and landed-state change with its vehicle
time, and the final state. Bad scripts exit 2 with the file and key named; link errors exit 1.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from gcs_tools.api import GcsError, Vehicle, connect, mavlink  # noqa: E402
from gcs_tools.errors import MAV_RESULT, enum_name  # noqa: E402
from gcs_tools.link import add_signing_arguments, signing_key  # noqa: E402

#: name (lower case, short and full) -> FAILURE_UNIT_* value of the dialect
UNITS: dict[str, int] = {}
for _v, _e in mavlink.enums["FAILURE_UNIT"].items():
    if _e.name.endswith("ENUM_END"):
        continue
    UNITS[_e.name.lower()] = _v
    UNITS[_e.name.lower().removeprefix("failure_unit_sensor_").removeprefix("failure_unit_system_")] = _v
#: name (lower case, short and full) -> FAILURE_TYPE_* value of the dialect
TYPES: dict[str, int] = {}
for _v, _e in mavlink.enums["FAILURE_TYPE"].items():
    if _e.name.endswith("ENUM_END"):
        continue
    TYPES[_e.name.lower()] = _v
    TYPES[_e.name.lower().removeprefix("failure_type_")] = _v

#: words a STATUSTEXT about a unit's failure contains (lower case); "Failure injected" excluded
_UNIT_WORDS = {
    mavlink.FAILURE_UNIT_SENSOR_GPS: ("position", "gps"),
    mavlink.FAILURE_UNIT_SENSOR_MAG: ("heading", "mag"),
    mavlink.FAILURE_UNIT_SENSOR_BARO: ("barometer", "baro"),
    mavlink.FAILURE_UNIT_SENSOR_GYRO: ("imu", "gyro"),
    mavlink.FAILURE_UNIT_SENSOR_ACCEL: ("imu", "accel"),
    mavlink.FAILURE_UNIT_SYSTEM_MOTOR: ("motor", "saturation", "attitude control"),
    mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: ("gcs", "mavlink"),
}
_PARAM_WORDS = {
    "SIM_GPS_DISABLE": _UNIT_WORDS[mavlink.FAILURE_UNIT_SENSOR_GPS],
    "SIM_MAG_DISABLE": _UNIT_WORDS[mavlink.FAILURE_UNIT_SENSOR_MAG],
    "SIM_BARO_DISABLE": _UNIT_WORDS[mavlink.FAILURE_UNIT_SENSOR_BARO],
    "SIM_IMU_FAIL": ("imu",),
    "SIM_ENGINE_MUL": _UNIT_WORDS[mavlink.FAILURE_UNIT_SYSTEM_MOTOR],
    "SIM_ENGINE_FAIL": _UNIT_WORDS[mavlink.FAILURE_UNIT_SYSTEM_MOTOR],
}
_WIND_WORDS = ("wind", "saturation", "attitude control")
_IGNORED_PREFIXES = ("failure injected", "failure cleared")

LANDED_STATE = mavlink.enums["MAV_LANDED_STATE"]


class ScriptError(ValueError):
    """A bad script: the message names the file and the key."""


@dataclass(frozen=True)
class Step:
    t_s: float
    kind: str  # "inject" or "param"
    unit: int = 0
    type: int = 0
    instance: int = 0
    name: str = ""
    value: float = 0.0

    @property
    def label(self) -> str:
        if self.kind == "inject":
            u = enum_name(mavlink.enums["FAILURE_UNIT"], self.unit).removeprefix("FAILURE_UNIT_")
            t = enum_name(mavlink.enums["FAILURE_TYPE"], self.type).removeprefix("FAILURE_TYPE_")
            return f"inject {u} {t} instance {self.instance}"
        return f"param {self.name}={self.value:g}"

    def words(self) -> tuple[str, ...]:
        if self.kind == "inject":
            return _UNIT_WORDS.get(self.unit, ())
        if self.name in _PARAM_WORDS:
            return _PARAM_WORDS[self.name]
        return _WIND_WORDS if self.name.startswith(("SIM_WIND", "SIM_GUST", "SIM_DRAG")) else ()


@dataclass(frozen=True)
class Script:
    path: str
    steps: tuple[Step, ...]
    enable: bool | None = None
    takeoff_alt_m: float | None = None
    mode: str | None = None
    hover_s: float = 0.0
    duration_s: float | None = None
    stop_when_disarmed: bool = True

    @property
    def end_s(self) -> float:
        if self.duration_s is not None:
            return self.duration_s
        return (max(s.t_s for s in self.steps) if self.steps else 0.0) + 10.0


def _num(path: str, key: str, v: Any, lo: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScriptError(f"{path}: {key}: expected a number, got {v!r}")
    if lo is not None and v < lo:
        raise ScriptError(f"{path}: {key}: must be >= {lo:g}, got {v!r}")
    return float(v)


def _name(path: str, key: str, v: Any, table: dict[str, int], what: str) -> int:
    if isinstance(v, bool):
        raise ScriptError(f"{path}: {key}: expected a {what} name, got {v!r}")
    if isinstance(v, int):
        if v in table.values():
            return v
        raise ScriptError(f"{path}: {key}: {v} is not a {what} value of the dialect")
    if not isinstance(v, str) or v.strip().lower() not in table:
        short = sorted(k for k in table if not k.startswith("failure_"))
        raise ScriptError(f"{path}: {key}: unknown {what} {v!r}; known: {', '.join(short)}")
    return table[v.strip().lower()]


_SCRIPT_KEYS = {"enable", "takeoff_alt_m", "mode", "hover_s", "duration_s", "stop_when_disarmed"}


def parse_script(path: str | Path) -> Script:
    """Read and check a script; raises :class:`ScriptError` naming the file and the key."""
    p = str(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except OSError as e:
        raise ScriptError(f"{p}: cannot read: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ScriptError(f"{p}: not a TOML file: {e}") from None
    unknown = sorted(set(doc) - {"script", "step"})
    if unknown:
        raise ScriptError(f"{p}: {unknown[0]}: unknown table (expected [script] and [[step]])")
    head = doc.get("script", {})
    if not isinstance(head, dict):
        raise ScriptError(f"{p}: script: expected a table [script]")
    bad = sorted(set(head) - _SCRIPT_KEYS)
    if bad:
        raise ScriptError(f"{p}: script.{bad[0]}: unknown key; known: {', '.join(sorted(_SCRIPT_KEYS))}")
    kw: dict[str, Any] = {}
    for key in ("enable", "stop_when_disarmed"):
        if key in head:
            if not isinstance(head[key], bool):
                raise ScriptError(f"{p}: script.{key}: expected true or false, got {head[key]!r}")
            kw[key] = head[key]
    if "takeoff_alt_m" in head:
        kw["takeoff_alt_m"] = _num(p, "script.takeoff_alt_m", head["takeoff_alt_m"], 0.0)
    for key in ("hover_s", "duration_s"):
        if key in head:
            kw[key] = _num(p, f"script.{key}", head[key], 0.0)
    if "mode" in head:
        if not isinstance(head["mode"], str) or not head["mode"].strip():
            raise ScriptError(f"{p}: script.mode: expected a mode name, got {head['mode']!r}")
        kw["mode"] = head["mode"].strip().upper()
    rows = doc.get("step", [])
    if not isinstance(rows, list):
        raise ScriptError(f"{p}: step: expected [[step]] rows")
    steps = []
    for i, row in enumerate(rows):
        k = f"step[{i}]"
        if not isinstance(row, dict):
            raise ScriptError(f"{p}: {k}: expected a table")
        if "t_s" not in row:
            raise ScriptError(f"{p}: {k}.t_s: missing key")
        t = _num(p, f"{k}.t_s", row["t_s"], 0.0)
        kinds = [x for x in ("inject", "param") if x in row]
        if len(kinds) != 1:
            raise ScriptError(f"{p}: {k}: needs exactly one of 'inject' or 'param', got {kinds or 'neither'}")
        extra = sorted(set(row) - {"t_s", kinds[0]})
        if extra:
            raise ScriptError(f"{p}: {k}.{extra[0]}: unknown key")
        body = row[kinds[0]]
        if not isinstance(body, dict):
            raise ScriptError(f"{p}: {k}.{kinds[0]}: expected an inline table")
        if kinds[0] == "inject":
            for key in ("unit", "type"):
                if key not in body:
                    raise ScriptError(f"{p}: {k}.inject.{key}: missing key")
            extra = sorted(set(body) - {"unit", "type", "instance"})
            if extra:
                raise ScriptError(f"{p}: {k}.inject.{extra[0]}: unknown key")
            unit = _name(p, f"{k}.inject.unit", body["unit"], UNITS, "FAILURE_UNIT")
            ftype = _name(p, f"{k}.inject.type", body["type"], TYPES, "FAILURE_TYPE")
            inst = body.get("instance", 0)
            if isinstance(inst, bool) or not isinstance(inst, int) or inst < 0:
                raise ScriptError(f"{p}: {k}.inject.instance: expected an integer >= 0, got {inst!r}")
            steps.append(Step(t, "inject", unit=unit, type=ftype, instance=inst))
        else:
            for key in ("name", "value"):
                if key not in body:
                    raise ScriptError(f"{p}: {k}.param.{key}: missing key")
            extra = sorted(set(body) - {"name", "value"})
            if extra:
                raise ScriptError(f"{p}: {k}.param.{extra[0]}: unknown key")
            name = body["name"]
            if not isinstance(name, str) or not name or len(name) > 16:
                raise ScriptError(f"{p}: {k}.param.name: expected a parameter id (1-16 characters), got {name!r}")
            steps.append(Step(t, "param", name=name, value=_num(p, f"{k}.param.value", body["value"])))
    steps.sort(key=lambda s: s.t_s)
    return Script(p, tuple(steps), **kw)


# ---- running ------------------------------------------------------------------------------------


@dataclass
class Recorder:
    """Listener: vehicle time, every STATUSTEXT, mode/armed/landed change, positions."""

    vehicle: Vehicle
    boot_s: float | None = None
    texts: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    positions: list[tuple[float, float, float, float]] = field(default_factory=list)  # (t, n, e, d)
    mode: str | None = None
    armed: bool | None = None
    landed: int | None = None

    def __call__(self, msg: Any) -> None:
        v = self.vehicle
        if v.target_system and msg.get_srcSystem() != v.target_system:
            return
        mtype = msg.get_type()
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None and mtype in ("SYSTEM_TIME", "ATTITUDE", "LOCAL_POSITION_NED",
                                          "GLOBAL_POSITION_INT", "HIGHRES_IMU", "SCALED_IMU"):
            self.boot_s = t_ms * 1e-3
        t = self.boot_s
        if mtype == "STATUSTEXT":
            st = v.statustexts[-1] if v.statustexts else None  # chunks joined by the link
            text = st.text if st is not None else str(msg.text)
            if self.texts and int(getattr(msg, "chunk_seq", 0) or 0) > 0:
                self.texts[-1]["text"] = text  # a further chunk of the last text
            else:
                self.texts.append({"t_s": t, "severity": int(msg.severity), "text": text})
        elif mtype == "HEARTBEAT" and msg.get_srcComponent() == v.target_component:
            if msg.type == mavlink.MAV_TYPE_GCS:
                return
            from pymavlink import mavutil

            mode = mavutil.mode_string_v10(msg)
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if mode != self.mode:
                # HEARTBEATs come at 1 Hz of wall time (seconds of vehicle time under speedup):
                # the vehicle's own "Mode NAME" STATUSTEXT since the last mode event dates it better
                t_prev = max((e["t_s"] for e in self.events if e["event"] == "mode" and e["t_s"] is not None),
                             default=-math.inf)
                said = [x["t_s"] for x in self.texts if x["t_s"] is not None and x["t_s"] >= t_prev
                        and (x["text"] == f"Mode {mode}" or x["text"].startswith(f"Mode {mode} "))]
                self.events.append({"t_s": said[-1] if said else t, "event": "mode", "value": mode,
                                    "heartbeat_t_s": t})
                self.mode = mode
            if armed != self.armed:
                self.events.append({"t_s": t, "event": "armed" if armed else "disarmed", "value": armed})
                self.armed = armed
        elif mtype == "EXTENDED_SYS_STATE":
            if msg.landed_state != self.landed:
                self.landed = int(msg.landed_state)
                self.events.append({"t_s": t, "event": "landed_state",
                                    "value": enum_name(LANDED_STATE, self.landed).removeprefix("MAV_LANDED_STATE_")})
        elif mtype == "LOCAL_POSITION_NED":
            self.positions.append((msg.time_boot_ms * 1e-3, float(msg.x), float(msg.y), float(msg.z)))


def _wait_boot(v: Vehicle, rec: Recorder, t_boot_s: float, wall_limit_s: float, stop=None) -> None:
    """Pump until the vehicle's clock reaches ``t_boot_s`` (or ``stop()``); LinkLost if silent."""
    end = time.monotonic() + wall_limit_s
    while rec.boot_s is None or rec.boot_s < t_boot_s:
        if stop is not None and stop():
            return
        v.check_link()
        if time.monotonic() > end:
            raise GcsError(f"the vehicle clock did not reach {t_boot_s:.1f} s within {wall_limit_s:g} s of wall time")
        v.recv(0.1)


def run(v: Vehicle, script: Script, log=print, wall_limit_s: float = 600.0) -> dict:
    """Run ``script`` against a connected vehicle; the report (a JSON-able dict)."""
    rec = Recorder(v)
    v.add_listener(rec)
    try:
        return _run(v, script, rec, log, wall_limit_s)
    finally:
        v.remove_listener(rec)


def _run(v: Vehicle, script: Script, rec: Recorder, log, wall_limit_s: float) -> dict:
    _wait_boot(v, rec, 0.0, 30.0)
    if rec.mode is None and v.last("HEARTBEAT") is not None:
        rec(v.last("HEARTBEAT"))  # the state before anything happens (connect() kept that HEARTBEAT)
    if script.enable is not None:
        v.params.set("SYS_FAILURE_EN", 1.0 if script.enable else 0.0)
        log(f"SYS_FAILURE_EN = {int(script.enable)}")
    if script.takeoff_alt_m is not None:
        mode = script.mode or "GUIDED"
        if v.mode != mode:
            v.set_mode(mode)
        v.arm_when_ready(timeout_s=120.0)
        v.takeoff(script.takeoff_alt_m, wait_s=120.0)
        log(f"took off to {script.takeoff_alt_m:g} m at vehicle t {rec.boot_s:.2f} s")
    elif script.mode and v.mode != script.mode:
        v.set_mode(script.mode)
    _wait_boot(v, rec, (rec.boot_s or 0.0) + script.hover_s, wall_limit_s)
    t0 = rec.boot_s
    log(f"script start at vehicle t {t0:.2f} s")
    steps: list[dict] = []
    for step in script.steps:
        _wait_boot(v, rec, t0 + step.t_s, wall_limit_s)
        t_sent = rec.boot_s
        pos = rec.positions[-1] if rec.positions else None
        n_texts = len(rec.texts)
        if step.kind == "inject":
            try:
                ack = v.command_long(mavlink.MAV_CMD_INJECT_FAILURE,
                                     [step.unit, step.type, step.instance], check=False)
                result = enum_name(MAV_RESULT, ack.result).removeprefix("MAV_RESULT_")
            except GcsError as e:
                result = f"FAILED: {e}"
        else:
            try:
                echo = v.params.set(step.name, step.value)
                result = "ACCEPTED" if math.isclose(echo, step.value, rel_tol=1e-6, abs_tol=1e-9) else f"ECHO {echo:g}"
            except GcsError as e:
                result = f"FAILED: {e}"
        steps.append({"t_s": step.t_s, "step": step.label, "sent_t_s": round(t_sent - t0, 3),
                      "result": result, "_text0": n_texts, "_pos": pos, "_t_boot": t_sent, "_words": step.words()})
        log(f"t {t_sent - t0:7.2f} s  {step.label}: {result}")
    t_end = t0 + script.end_s

    def done() -> bool:
        return script.stop_when_disarmed and rec.armed is False and rec.boot_s is not None \
            and rec.boot_s > (steps[-1]["_t_boot"] if steps else t0) + 1.0

    _wait_boot(v, rec, t_end, wall_limit_s, stop=done)
    v.pump(0.3)  # trailing texts
    t_last = rec.boot_s
    # per-step analysis
    for i, s in enumerate(steps):
        t_next = steps[i + 1]["_t_boot"] if i + 1 < len(steps) else math.inf
        words = s.pop("_words")
        s["detection"] = None
        for tx in rec.texts[s.pop("_text0"):]:
            low = tx["text"].lower()
            if low.startswith(_IGNORED_PREFIXES) or not any(w in low for w in words):
                continue
            s["detection"] = {"text": tx["text"], "t_s": round(tx["t_s"] - t0, 3),
                              "delay_s": round(tx["t_s"] - s["_t_boot"], 3)}
            break
        tb = s.pop("_t_boot")
        s["modes_after"] = [{"t_s": round(e["t_s"] - t0, 3), "mode": e["value"]} for e in rec.events
                            if e["event"] == "mode" and e["t_s"] is not None and tb <= e["t_s"] < t_next]
        modes_before = [e["value"] for e in rec.events if e["event"] == "mode"
                        and (e["t_s"] is None or e["t_s"] < t_next)]
        s["mode_end"] = modes_before[-1] if modes_before else rec.mode
        pos = s.pop("_pos")
        if pos is not None:
            d = [math.hypot(n - pos[1], e - pos[2]) for t, n, e, _ in rec.positions if t >= tb]
            s["max_horizontal_m"] = round(max(d), 3) if d else 0.0
        else:
            s["max_horizontal_m"] = None
    last_pos = rec.positions[-1] if rec.positions else None
    report = {
        "script": script.path,
        "start_boot_s": round(t0, 3),
        "end_s": round(t_last - t0, 3),
        "steps": steps,
        "final": {
            "mode": rec.mode, "armed": rec.armed,
            "landed_state": None if rec.landed is None else enum_name(LANDED_STATE, rec.landed).removeprefix("MAV_LANDED_STATE_"),
            "local_position_ned": None if last_pos is None else [round(x, 3) for x in last_pos[1:]],
        },
        "statustexts": [dict(tx, t_s=None if tx["t_s"] is None else round(tx["t_s"] - t0, 3)) for tx in rec.texts],
        "events": [{k: (None if x is None else round(x - t0, 3)) if k.endswith("t_s") else x
                    for k, x in e.items()} for e in rec.events],
    }
    return report


def format_report(r: dict) -> str:
    out = [f"script {r['script']}: {r['end_s']:.1f} s of vehicle time"]
    for s in r["steps"]:
        det = s["detection"]
        det_s = f"'{det['text']}' after {det['delay_s']:.2f} s" if det else "none"
        modes = " -> ".join(f"{m['mode']} ({m['t_s']:.1f} s)" for m in s["modes_after"]) or "no change"
        dev = "-" if s["max_horizontal_m"] is None else f"{s['max_horizontal_m']:.2f} m"
        out.append(f"  t {s['t_s']:g} s {s['step']}: {s['result']}; detected: {det_s}; modes: {modes}; "
                   f"ended in {s['mode_end']}; max horizontal {dev}")
    f = r["final"]
    out.append(f"  final: mode {f['mode']}, {'armed' if f['armed'] else 'disarmed'}, landed state "
               f"{f['landed_state']}, LOCAL_POSITION_NED {f['local_position_ned']}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="gcs-failures",
                                 description="Run a scripted sequence of failure injections (TOML) over MAVLink.")
    ap.add_argument("script", help="TOML script ([script], [[step]]); see docs/failures.md")
    ap.add_argument("--connect", default="tcp:127.0.0.1:5760", help="pymavlink connection string")
    ap.add_argument("--timeout-s", type=float, default=30.0, help="seconds to wait for the vehicle")
    ap.add_argument("--wall-limit-s", type=float, default=600.0, help="wall seconds any one wait may take")
    ap.add_argument("--out", help="write the report as JSON to this file")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    add_signing_arguments(ap)
    a = ap.parse_args(argv)
    try:
        script = parse_script(a.script)
    except ScriptError as e:
        print(f"gcs-failures: error: {e}", file=sys.stderr)
        return 2
    log = (lambda *_: None) if a.quiet else (lambda s: print(s, flush=True))
    try:
        with connect(a.connect, timeout_s=a.timeout_s, signing_key=signing_key(a)) as v:
            report = run(v, script, log=log, wall_limit_s=a.wall_limit_s)
    except GcsError as e:
        print(f"gcs-failures: error: {e}", file=sys.stderr)
        return 1
    print(format_report(report))
    if a.out:
        Path(a.out).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
