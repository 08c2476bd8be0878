"""What the live view shows of one vehicle, built from its MAVLink messages (pure: no I/O, no clock).

:class:`VehicleModel` takes every message of one system (:meth:`VehicleModel.on_message`) and
keeps what the page draws, as JSON-ready values:

* **rows**: one per LOCAL_POSITION_NED (the vehicle's estimate), with the latest value of every
  other series held (columns :data:`COLUMNS`): time ``t`` (s, the vehicle's ``time_boot_ms``:
  simulated time under SITL), position ``x y z`` and reference ``rx ry rz``
  (POSITION_TARGET_LOCAL_NED: the one of the row's own instant when it comes right after the
  position, else the latest before it) in ENU metres around the vehicle's home (x east, y north,
  z up), the position error ``err`` (m, |position - reference|), attitude ``roll pitch yaw`` (deg,
  ATTITUDE: FRD body in NED, yaw from north clockwise), rotor speeds ``w1..w4`` (rpm), the
  disturbance estimate ``de dn du`` (m/s^2, ENU) and the thrust gain ``gain``; None where not
  known yet;
* **plans**: the outer MPC's plans (``t``: vehicle s when made, ``p``: ENU points around home);
* **status**: mode, armed, system status, landed state, health flags (SYS_STATUS sensors present,
  enabled, healthy), home, the mission (ENU waypoints) and the current item (MISSION_CURRENT seq
  and total), the latest link state, the weather and
  failure parameters last reported (PARAM_VALUE of ``SIM_*`` and ``SYS_FAILURE_EN``);
* **texts**: the STATUSTEXT log (vehicle time, severity, text; chunks joined).

The page adds ``status.offset`` (ENU m of this vehicle's home from the fleet's first home) to draw
a fleet in one scene.

Two readers: the live server takes what is new since its last call (:meth:`take_update`) and
gives a page that connects everything up to that call (:meth:`snapshot`), so snapshot + updates
is every row exactly once; replay (:mod:`gcs_tools.web.replay`) feeds a whole .tlog and takes one
snapshot. Bounded: at most ``max_rows`` rows, ``max_plans`` plans and ``max_texts`` texts
(oldest dropped). Thread-safe: the link thread feeds, the server thread reads.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from typing import Any

from gcs_tools.errors import mavlink
from gcs_tools.plan import ROTORS, disturbance_ned, finite_or_none, plan_from_msg, rotor_rpm, thrust_gain

#: The columns of a row (see the module docstring).
COLUMNS: tuple[str, ...] = (
    "t", "x", "y", "z", "rx", "ry", "rz", "err", "roll", "pitch", "yaw",
    "w1", "w2", "w3", "w4", "de", "dn", "du", "gain",
)

#: SYS_STATUS sensor bits -> short names (MAV_SYS_STATUS_SENSOR, without the prefix).
SENSOR_NAMES: dict[int, str] = {
    bit: e.name.removeprefix("MAV_SYS_STATUS_SENSOR_").removeprefix("MAV_SYS_STATUS_")
    for bit, e in mavlink.enums["MAV_SYS_STATUS_SENSOR"].items()
    if not e.name.endswith("ENUM_END") and bit and bit & (bit - 1) == 0
}

_POS_IGNORE = 1 | 2 | 4
#: PARAM_VALUEs kept in ``status.params`` (the weather, the failures and their switch).
SHOWN_PARAM_PREFIXES = ("SIM_", "SYS_FAILURE_EN")  # POSITION_TARGET_LOCAL_NED type_mask: x, y, z ignored


def _r(v: float | None, nd: int = 4) -> float | None:
    if v is None:
        return None
    f = finite_or_none(v)
    return None if f is None else round(f, nd)


def mode_name(hb: Any) -> str:
    """The HEARTBEAT's mode as pymavlink names it (ArduCopter / PX4 names)."""
    from pymavlink import mavutil

    try:
        return str(mavutil.mode_string_v10(hb))
    except Exception:  # pragma: no cover - odd autopilot types
        return f"mode {int(hb.custom_mode)}"


def health_flags(msg: Any) -> list[dict[str, Any]]:
    """SYS_STATUS -> [{name, enabled, healthy}] for every sensor bit present."""
    present = int(msg.onboard_control_sensors_present)
    enabled = int(msg.onboard_control_sensors_enabled)
    health = int(msg.onboard_control_sensors_health)
    out = []
    for bit, name in sorted(SENSOR_NAMES.items()):
        if present & bit:
            out.append({"name": name, "enabled": bool(enabled & bit), "healthy": bool(health & bit)})
    return out


class VehicleModel:
    """One vehicle's live-view state (see the module docstring). ``key``: how the page names the
    vehicle (e.g. ``v0``); ``connect``: the connection string shown."""

    def __init__(self, key: str, connect: str = "", max_rows: int = 36_000, max_plans: int = 6_000,
                 max_texts: int = 500) -> None:
        self.key = key
        self.connect = connect
        self._lock = threading.Lock()
        self._rows: deque[list[Any]] = deque(maxlen=max_rows)
        self._plans: deque[dict[str, Any]] = deque(maxlen=max_plans)
        self._texts: deque[dict[str, Any]] = deque(maxlen=max_texts)
        self._new_rows: list[list[Any]] = []
        self._new_plans: list[dict[str, Any]] = []
        self._new_texts: list[dict[str, Any]] = []
        self._status_dirty = True
        self.sysid: int | None = None
        self.status: dict[str, Any] = {
            "key": key, "connect": connect, "link": "connecting", "sysid": None, "mode": None,
            "armed": None, "system_status": None, "landed_state": None, "health": [], "home": None,
            "offset": [0.0, 0.0, 0.0], "mission": [], "t": None, "messages": 0, "signing": False,
            "params": {}, "mission_seq": None, "mission_total": None,
        }
        # latest values held between LOCAL_POSITION_NED samples
        self._ref: tuple[float, float, float] | None = None
        self._att: tuple[float, float, float] | None = None
        self._rpm: list[float | None] = [None] * ROTORS
        self._dist: tuple[float, float, float] | None = None
        self._gain: float | None = None
        self._t_s: float | None = None
        self._text_chunk: tuple[int, int] | None = None  # (id, last chunk_seq) of the last STATUSTEXT

    # -- feeding -------------------------------------------------------------------------------
    def set_status(self, **kw: Any) -> None:
        """Set status fields from outside the messages (link state, mission, offset, signing)."""
        with self._lock:
            self.status.update(kw)
            self._status_dirty = True

    def on_message(self, msg: Any) -> None:
        """Take one message; messages of other systems than the first vehicle seen are ignored."""
        src = msg.get_srcSystem()
        t = msg.get_type()
        if self.sysid is None:
            if t != "HEARTBEAT" or msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            self.sysid = src
            with self._lock:
                self.status["sysid"] = src
        if src != self.sysid:
            return
        if t == "HEARTBEAT" and msg.get_srcComponent() != 1 and msg.type in (
                mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_CAMERA):
            return
        with self._lock:
            self.status["messages"] += 1
            tb = getattr(msg, "time_boot_ms", None)
            if tb is not None:
                self._t_s = tb * 1e-3
            handler = _HANDLERS.get(t)
            if handler is not None:
                handler(self, msg)

    def _hb(self, msg: Any) -> None:
        mode = mode_name(msg)
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        ss = int(msg.system_status)
        if (mode, armed, ss) != (self.status["mode"], self.status["armed"], self.status["system_status"]):
            self.status.update(mode=mode, armed=armed, system_status=ss)
            self._status_dirty = True

    def _sys_status(self, msg: Any) -> None:
        h = health_flags(msg)
        if h != self.status["health"]:
            self.status["health"] = h
            self._status_dirty = True

    def _ext_state(self, msg: Any) -> None:
        ls = int(msg.landed_state)
        if ls != self.status["landed_state"]:
            self.status["landed_state"] = ls
            self._status_dirty = True

    def _mission_current(self, msg: Any) -> None:
        seq, total = int(msg.seq), int(getattr(msg, "total", 0) or 0)
        if (seq, total) != (self.status["mission_seq"], self.status["mission_total"]):
            self.status.update(mission_seq=seq, mission_total=total)
            self._status_dirty = True

    def _home(self, msg: Any) -> None:
        home = [msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3]
        if home != self.status["home"]:
            self.status["home"] = home
            self._status_dirty = True

    def _text(self, msg: Any) -> None:
        text = str(msg.text)
        tid = int(getattr(msg, "id", 0) or 0)
        chunk = int(getattr(msg, "chunk_seq", 0) or 0)
        if tid and self._text_chunk is not None and self._text_chunk == (tid, chunk - 1) and self._texts:
            self._texts[-1]["text"] += text  # a later chunk of the same text
            self._text_chunk = (tid, chunk)
            if self._new_texts and self._new_texts[-1] is self._texts[-1]:
                return
            self._new_texts.append(self._texts[-1])
            return
        self._text_chunk = (tid, chunk) if tid else None
        entry = {"t": _r(self._t_s, 3), "severity": int(msg.severity), "text": text}
        self._texts.append(entry)
        self._new_texts.append(entry)

    def _param(self, msg: Any) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
        if name.startswith(SHOWN_PARAM_PREFIXES):
            v = _r(msg.param_value, 4)
            if self.status["params"].get(name) != v:
                self.status["params"] = {**self.status["params"], name: v}
                self._status_dirty = True

    def _target(self, msg: Any) -> None:
        if int(msg.type_mask) & _POS_IGNORE:
            return
        self._ref = (float(msg.y), float(msg.x), -float(msg.z))
        # the reference of the same instant as the newest row, sent just after it: complete that
        # row while it is still unsent (the reference is otherwise one sample behind the position)
        if self._new_rows and self._new_rows[-1][0] == round(msg.time_boot_ms * 1e-3, 3):
            row = self._new_rows[-1]
            row[4:7] = [_r(v) for v in self._ref]
            row[7] = _r(math.dist(row[1:4], self._ref), 5) if None not in row[1:4] else None

    def _attitude(self, msg: Any) -> None:
        self._att = (math.degrees(msg.roll), math.degrees(msg.pitch), math.degrees(msg.yaw))

    def _rotors(self, msg: Any) -> None:
        r = rotor_rpm(msg)
        if r is None:
            return
        first, rpm = r
        for i, v in enumerate(rpm):
            if 0 <= first + i < ROTORS:
                self._rpm[first + i] = v

    def _debug_vect(self, msg: Any) -> None:
        d = disturbance_ned(msg)
        if d is not None:
            n, e, down = (float(v) for v in d[1])
            self._dist = (e, n, -down)

    def _named_float(self, msg: Any) -> None:
        g = thrust_gain(msg)
        if g is not None:
            self._gain = g[1]

    def _plan(self, msg: Any) -> None:
        p = plan_from_msg(msg)
        if p is None:
            return
        entry = {"t": round(p.t_s, 4), "p": [[round(float(v), 4) for v in row] for row in p.enu_m]}
        self._plans.append(entry)
        self._new_plans.append(entry)

    def _local_position(self, msg: Any) -> None:
        x, y, z = float(msg.y), float(msg.x), -float(msg.z)
        ref = self._ref
        err = None if ref is None else math.dist((x, y, z), ref)
        att = self._att or (None, None, None)
        dist = self._dist or (None, None, None)
        row = [round(msg.time_boot_ms * 1e-3, 3), _r(x), _r(y), _r(z),
               *(_r(v) for v in (ref or (None, None, None))), _r(err, 5),
               *(_r(v, 3) for v in att), *(_r(v, 1) for v in self._rpm),
               *(_r(v, 4) for v in dist), _r(self._gain, 4)]
        self._rows.append(row)
        self._new_rows.append(row)
        self.status["t"] = row[0]

    # -- reading -------------------------------------------------------------------------------
    def take_update(self) -> dict[str, Any] | None:
        """What is new since the last call (rows, plans, texts; the status when it changed), or
        None when nothing is."""
        with self._lock:
            if not (self._new_rows or self._new_plans or self._new_texts or self._status_dirty):
                return None
            out: dict[str, Any] = {"key": self.key, "rows": self._new_rows, "plans": self._new_plans,
                                   "texts": [dict(t) for t in self._new_texts]}
            if self._status_dirty:
                out["status"] = dict(self.status)
            self._new_rows, self._new_plans, self._new_texts = [], [], []
            self._status_dirty = False
            return out

    def status_brief(self) -> dict[str, Any]:
        """The status alone, plus how many rows and plans are kept (cheap: no history)."""
        with self._lock:
            return {**self.status, "rows": len(self._rows), "plans": len(self._plans)}

    def snapshot(self) -> dict[str, Any]:
        """Everything kept, up to the last :meth:`take_update` (see the module docstring)."""
        with self._lock:
            n_rows = len(self._rows) - len(self._new_rows)
            n_plans = len(self._plans) - len(self._new_plans)
            rows = list(self._rows)[:max(0, n_rows)]
            plans = list(self._plans)[:max(0, n_plans)]
            pending = {id(t) for t in self._new_texts}
            texts = [dict(t) for t in self._texts if id(t) not in pending]
            return {"key": self.key, "columns": list(COLUMNS), "rows": rows, "plans": plans, "texts": texts,
                    "status": dict(self.status)}


_HANDLERS = {
    "HEARTBEAT": VehicleModel._hb,
    "SYS_STATUS": VehicleModel._sys_status,
    "EXTENDED_SYS_STATE": VehicleModel._ext_state,
    "HOME_POSITION": VehicleModel._home,
    "MISSION_CURRENT": VehicleModel._mission_current,
    "STATUSTEXT": VehicleModel._text,
    "PARAM_VALUE": VehicleModel._param,
    "POSITION_TARGET_LOCAL_NED": VehicleModel._target,
    "ATTITUDE": VehicleModel._attitude,
    "ACTUATOR_OUTPUT_STATUS": VehicleModel._rotors,
    "ESC_STATUS": VehicleModel._rotors,
    "ESC_TELEMETRY_1_TO_4": VehicleModel._rotors,
    "RAW_RPM": VehicleModel._rotors,
    "DEBUG_VECT": VehicleModel._debug_vect,
    "NAMED_VALUE_FLOAT": VehicleModel._named_float,
    "TRAJECTORY_REPRESENTATION_WAYPOINTS": VehicleModel._plan,
    "LOCAL_POSITION_NED": VehicleModel._local_position,
}
