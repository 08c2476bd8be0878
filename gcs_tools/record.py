"""Telemetry recorder (``gcs-record``): a .tlog, a CSV of the flight-relevant messages, a CSV of the plans.

Library use (what ``gcs-helix --out DIR`` does)::

    rec = Recorder(vehicle, out_dir, stem="helix")   # listens on the vehicle's one link
    rec.start()        # requests the streams, opens the files
    ...                # everything that pumps the link records
    rec.stop()

Standalone: ``gcs-record --connect tcp:127.0.0.1:5760 --out DIR [--duration S]`` records until
Ctrl-C or the duration.

The .tlog
---------
pymavlink's / MAVProxy's telemetry log: for each message an 8-byte big-endian unsigned
timestamp (microseconds since the Unix epoch, wall clock at receipt or send) followed by the raw
MAVLink frame. ``mavlogdump.py FILE.tlog`` and ``mavutil.mavlink_connection(FILE.tlog)`` read it.
Messages in both directions are logged (as MAVProxy does), so the mission upload and commands are
in the log; readers tell them apart by source system.

The CSV (one row per message; columns a message does not have are empty)
--------------------------------------------------------------------------
================= ===============================================================================
column            meaning
================= ===============================================================================
t_recv_s          wall-clock receive time, s since the Unix epoch
t_boot_s          vehicle time, s since its boot: the message's time_boot_ms; SIM_STATE has no
                  timestamp, so it gets the latest time_boot_ms received from the vehicle before it
msg               LOCAL_POSITION_NED | ATTITUDE | POSITION_TARGET_LOCAL_NED | SIM_STATE
x_ned_m ...       position, MAVLink NED (x north, y east, z down), m: LOCAL_POSITION_NED and
z_ned_m           POSITION_TARGET_LOCAL_NED relative to the vehicle's local origin; SIM_STATE
                  converted from lat/lon/alt to NED around HOME_POSITION (empty until home known)
vx_ned_m_s ...    velocity NED, m/s (same messages; SIM_STATE vn/ve/vd)
e_m, n_m, u_m     the same position in the paper's ENU frame (east, north, up), m
roll_rad ...      attitude (ATTITUDE, SIM_STATE), rad, MAVLink FRD body in NED (yaw from north,
yaw_rad           clockwise); POSITION_TARGET_LOCAL_NED's yaw target in yaw_rad
p_rad_s ...       body rates (ATTITUDE roll/pitch/yawspeed, SIM_STATE x/y/zgyro), rad/s
lat_deg, lon_deg  SIM_STATE position (deg, from lat_int/lon_int when filled), alt_amsl_m metres
type_mask,        POSITION_TARGET_LOCAL_NED's bitmask and MAV_FRAME; ignored fields are left empty
coordinate_frame
================= ===============================================================================

The plan CSV (``<stem>-plan.csv``: one row per predicted point of every outer-MPC plan)
------------------------------------------------------------------------------------------
================= ===============================================================================
column            meaning
================= ===============================================================================
t_recv_s          wall-clock receive time, s since the Unix epoch
t_plan_s          when the vehicle made the plan: TRAJECTORY_REPRESENTATION_WAYPOINTS.time_usec, s
                  (the vehicle's clock; simulated time under SITL)
point             index of the predicted point, 0 = the nearest in time
x_ned_m ...       predicted position, local NED of home, m (``docs/mavlink.md``)
vx_ned_m_s ...    predicted velocity NED, m/s
e_m, n_m, u_m     the same position in ENU, m
yaw_rad           the reference yaw, rad (from north, clockwise)
================= ===============================================================================
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import signal
import struct
import sys
import time
from pathlib import Path
from typing import Any, Iterator

os.environ.setdefault("MAVLINK20", "1")

from gcs_tools.api import GcsError, Home, SimState, Vehicle, connect, mavlink  # noqa: E402
from gcs_tools.geodesy import latlon_to_enu  # noqa: E402
from gcs_tools.link import add_signing_arguments, signing_key  # noqa: E402
from gcs_tools.plan import plan_from_msg  # noqa: E402

CSV_COLUMNS: tuple[str, ...] = (
    "t_recv_s", "t_boot_s", "msg",
    "x_ned_m", "y_ned_m", "z_ned_m", "vx_ned_m_s", "vy_ned_m_s", "vz_ned_m_s",
    "e_m", "n_m", "u_m",
    "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s",
    "lat_deg", "lon_deg", "alt_amsl_m",
    "type_mask", "coordinate_frame",
)

#: Columns of the plan CSV (``<stem>-plan.csv``, see the module docstring).
PLAN_CSV_COLUMNS: tuple[str, ...] = (
    "t_recv_s", "t_plan_s", "point",
    "x_ned_m", "y_ned_m", "z_ned_m", "vx_ned_m_s", "vy_ned_m_s", "vz_ned_m_s",
    "e_m", "n_m", "u_m", "yaw_rad",
)

#: Message types in the CSV.
CSV_MESSAGES: tuple[str, ...] = (
    "LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED", "SIM_STATE",
)

#: Streams the recorder asks for (message id, Hz scale: 1 = the recording rate).
STREAMS: tuple[tuple[int, float], ...] = (
    (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1.0),
    (mavlink.MAVLINK_MSG_ID_ATTITUDE, 1.0),
    (mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 1.0),
    (mavlink.MAVLINK_MSG_ID_SIM_STATE, 1.0),
    (mavlink.MAVLINK_MSG_ID_TRAJECTORY_REPRESENTATION_WAYPOINTS, 0.4),  # the MPC's plan (10 Hz at 25)
    (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0.4),
    (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 0.2),
)

_PT_POS_IGNORE = 1 | 2 | 4
_PT_VEL_IGNORE = 8 | 16 | 32
_PT_YAW_IGNORE = 1024


class TlogWriter:
    """Append MAVLink frames to a .tlog (8-byte big-endian epoch-microseconds + frame)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f = open(self.path, "wb")
        self.count = 0

    def write(self, msg: Any, t_s: float | None = None) -> None:
        """Log one message (``t_s``: wall time, s since the epoch; default now)."""
        buf = msg.get_msgbuf()
        if not buf:
            return
        usec = int((time.time() if t_s is None else t_s) * 1e6) & ~3
        self._f.write(struct.pack(">Q", usec) + bytes(buf))
        self.count += 1

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


class RowBuilder:
    """Turns vehicle messages into CSV rows (dicts keyed by :data:`CSV_COLUMNS`).

    Stateful: remembers home (from HOME_POSITION, or given) for SIM_STATE's NED/ENU columns,
    and the latest time_boot_ms for SIM_STATE's t_boot_s. ``vehicle_sysid``: only messages from
    that system (None: lock onto the first vehicle HEARTBEAT; before it, accept any system but
    255, the usual GCS id).
    """

    def __init__(self, home: Home | None = None, vehicle_sysid: int | None = None) -> None:
        self.home = home
        self.vehicle_sysid = vehicle_sysid
        self.t_boot_s: float | None = None

    def _accept(self, msg: Any) -> bool:
        src = msg.get_srcSystem()
        if self.vehicle_sysid is None:
            if msg.get_type() == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS and src != 255:
                self.vehicle_sysid = src
                return True
            return src != 255
        return src == self.vehicle_sysid

    def row(self, msg: Any, t_recv_s: float) -> dict[str, Any] | None:
        """The CSV row of ``msg`` or None (other types, other systems)."""
        if not self._accept(msg):
            return None
        mt = msg.get_type()
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None:
            self.t_boot_s = tb * 1e-3
        if mt == "HOME_POSITION":
            self.home = Home(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            return None
        if mt not in CSV_MESSAGES:
            return None
        r: dict[str, Any] = {"t_recv_s": f"{t_recv_s:.6f}", "msg": mt,
                             "t_boot_s": "" if self.t_boot_s is None else f"{self.t_boot_s:.3f}"}
        if mt == "LOCAL_POSITION_NED":
            _put_pos(r, msg.x, msg.y, msg.z)
            _put_vel(r, msg.vx, msg.vy, msg.vz)
        elif mt == "ATTITUDE":
            _put(r, roll_rad=msg.roll, pitch_rad=msg.pitch, yaw_rad=msg.yaw,
                 p_rad_s=msg.rollspeed, q_rad_s=msg.pitchspeed, r_rad_s=msg.yawspeed)
        elif mt == "POSITION_TARGET_LOCAL_NED":
            tm = int(msg.type_mask)
            if not tm & _PT_POS_IGNORE:
                _put_pos(r, msg.x, msg.y, msg.z)
            if not tm & _PT_VEL_IGNORE:
                _put_vel(r, msg.vx, msg.vy, msg.vz)
            if not tm & _PT_YAW_IGNORE:
                _put(r, yaw_rad=msg.yaw)
            r["type_mask"] = tm
            r["coordinate_frame"] = int(msg.coordinate_frame)
        elif mt == "SIM_STATE":
            s = SimState.from_msg(msg)
            _put(r, roll_rad=s.roll_rad, pitch_rad=s.pitch_rad, yaw_rad=s.yaw_rad,
                 p_rad_s=msg.xgyro, q_rad_s=msg.ygyro, r_rad_s=msg.zgyro)
            r["lat_deg"] = f"{s.lat_deg:.9f}"
            r["lon_deg"] = f"{s.lon_deg:.9f}"
            r["alt_amsl_m"] = f"{s.alt_amsl_m:.4f}"
            _put_vel(r, s.vn_m_s, s.ve_m_s, s.vd_m_s)
            if self.home is not None:
                e, n = latlon_to_enu(s.lat_deg, s.lon_deg, self.home.lat_deg, self.home.lon_deg, self.home.alt_amsl_m)
                _put_pos(r, float(n), float(e), self.home.alt_amsl_m - s.alt_amsl_m)
        return r


def _fmt(v: float) -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{float(v):.6f}"


def _put(r: dict[str, Any], **kw: float) -> None:
    for k, v in kw.items():
        r[k] = _fmt(v)


def _put_pos(r: dict[str, Any], x: float, y: float, z: float) -> None:
    _put(r, x_ned_m=x, y_ned_m=y, z_ned_m=z, e_m=y, n_m=x, u_m=-z)


def _put_vel(r: dict[str, Any], vx: float, vy: float, vz: float) -> None:
    _put(r, vx_ned_m_s=vx, vy_ned_m_s=vy, vz_ned_m_s=vz)


class CsvWriter:
    """The documented telemetry CSV (see the module docstring)."""

    def __init__(self, path: str | Path, home: Home | None = None, vehicle_sysid: int | None = None) -> None:
        self.path = Path(path)
        self._f = open(self.path, "w", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=CSV_COLUMNS, restval="")
        self._w.writeheader()
        self.builder = RowBuilder(home, vehicle_sysid)
        self.count = 0

    def write(self, msg: Any, t_recv_s: float | None = None) -> None:
        r = self.builder.row(msg, time.time() if t_recv_s is None else t_recv_s)
        if r is not None:
            self._w.writerow(r)
            self.count += 1

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


class PlanCsvWriter:
    """The plan CSV (see the module docstring): the points of every plan from one vehicle
    (``vehicle_sysid``; None: any system but 255, the usual ground station)."""

    def __init__(self, path: str | Path, vehicle_sysid: int | None = None) -> None:
        self.path = Path(path)
        self.vehicle_sysid = vehicle_sysid
        self._f = open(self.path, "w", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=PLAN_CSV_COLUMNS, restval="")
        self._w.writeheader()
        self.count = 0  # plans written

    def write(self, msg: Any, t_recv_s: float | None = None) -> None:
        """Write the points of ``msg`` if it is a plan of the vehicle (else nothing)."""
        src = msg.get_srcSystem()
        if (self.vehicle_sysid is not None and src != self.vehicle_sysid) or (
                self.vehicle_sysid is None and src == 255):
            return
        plan = plan_from_msg(msg)
        if plan is None:
            return
        t = time.time() if t_recv_s is None else t_recv_s
        enu = plan.enu_m
        for i in range(len(plan)):
            r: dict[str, Any] = {"t_recv_s": f"{t:.6f}", "t_plan_s": f"{plan.t_s:.6f}", "point": i}
            _put_pos(r, *plan.pos_ned_m[i])
            _put_vel(r, *plan.vel_ned_m_s[i])
            _put(r, e_m=enu[i, 0], n_m=enu[i, 1], u_m=enu[i, 2], yaw_rad=plan.yaw_rad[i])
            self._w.writerow(r)
        self.count += 1

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def rows_from_tlog(path: str | Path, vehicle_sysid: int | None = None) -> Iterator[dict[str, Any]]:
    """CSV rows (as dicts) built from a .tlog, exactly as the live recorder would write them."""
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path))
    b = RowBuilder(None, vehicle_sysid)
    try:
        while True:
            m = mlog.recv_match()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                continue
            r = b.row(m, float(getattr(m, "_timestamp", 0.0)))
            if r is not None:
                yield r
    finally:
        mlog.close()


def request_streams(vehicle: Vehicle, rate_hz: float = 25.0) -> list[str]:
    """Ask for the recorded streams with MAV_CMD_SET_MESSAGE_INTERVAL (and HOME_POSITION once).

    Refusals are not errors (a real vehicle has no SIM_STATE); falls back to
    REQUEST_DATA_STREAM(ALL) when every interval request is refused or unanswered (old
    firmware). Returns the names of the streams the vehicle refused.
    """
    refused: list[str] = []
    for msg_id, scale in STREAMS:
        name = mavlink.mavlink_map[msg_id].msgname
        try:
            ok = vehicle.set_message_interval(msg_id, max(0.2, rate_hz * scale), check=False)
        except GcsError:
            ok = False
        if not ok:
            refused.append(name)
    if len(refused) == len(STREAMS):
        vehicle.conn.mav.request_data_stream_send(vehicle.target_system, vehicle.target_component,
                                                  mavlink.MAV_DATA_STREAM_ALL, int(rate_hz), 1)
    try:
        vehicle.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION, timeout_s=2.0)
    except GcsError:
        pass
    return refused


class Recorder:
    """Records everything the vehicle's link carries to ``<out_dir>/<stem>.tlog``, the CSV
    ``<out_dir>/<stem>.csv`` and the MPC's plans to ``<out_dir>/<stem>-plan.csv`` while the link
    is pumped (single-threaded, no races)."""

    def __init__(self, vehicle: Vehicle, out_dir: str | Path, stem: str = "flight",
                 rate_hz: float = 25.0, log_sent: bool = True) -> None:
        self.vehicle = vehicle
        self.out_dir = Path(out_dir)
        self.stem = stem
        self.rate_hz = rate_hz
        self.log_sent = log_sent
        self.tlog_path = self.out_dir / f"{stem}.tlog"
        self.csv_path = self.out_dir / f"{stem}.csv"
        self.plan_csv_path = self.out_dir / f"{stem}-plan.csv"
        self.tlog: TlogWriter | None = None
        self.csv: CsvWriter | None = None
        self.plan_csv: PlanCsvWriter | None = None
        self.refused: list[str] = []
        self._last_flush = 0.0

    def _on_rx(self, msg: Any) -> None:
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING:
            return  # a signing key never goes into a log (MAVLink signing spec)
        t = getattr(msg, "_timestamp", None) or time.time()
        assert self.tlog is not None and self.csv is not None and self.plan_csv is not None
        self.tlog.write(msg, t)
        self.csv.write(msg, t)
        self.plan_csv.write(msg, t)
        if t - self._last_flush > 2.0:
            self._last_flush = t
            self.tlog.flush()
            self.csv.flush()
            self.plan_csv.flush()

    def _on_tx(self, msg: Any) -> None:
        assert self.tlog is not None
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING:
            return  # the secret key never goes into a log (MAVLink signing spec)
        self.tlog.write(msg)

    def start(self, request: bool = True) -> None:
        """Open the files, attach to the link and (by default) request the streams."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.tlog = TlogWriter(self.tlog_path)
        self.csv = CsvWriter(self.csv_path, vehicle_sysid=self.vehicle.target_system or None)
        self.plan_csv = PlanCsvWriter(self.plan_csv_path, vehicle_sysid=self.vehicle.target_system or None)
        self.vehicle.add_listener(self._on_rx)
        if self.log_sent:
            self.vehicle.add_listener(self._on_tx, sent=True)
        if request:
            self.refused = request_streams(self.vehicle, self.rate_hz)

    def stop(self) -> None:
        """Detach and close the files."""
        self.vehicle.remove_listener(self._on_rx)
        self.vehicle.remove_listener(self._on_tx)
        for f in (self.tlog, self.csv, self.plan_csv):
            if f is not None:
                f.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="gcs-record", description=__doc__.split("\n")[0])
    ap.add_argument("--connect", default="tcp:127.0.0.1:5760", help="pymavlink connection string")
    ap.add_argument("--out", default=".", help="directory for <stem>.tlog and <stem>.csv")
    ap.add_argument("--stem", default="flight", help="file name stem (default flight)")
    ap.add_argument("--duration", type=float, default=None, help="seconds to record (default: until Ctrl-C)")
    ap.add_argument("--rate-hz", type=float, default=25.0, help="requested stream rate (Hz)")
    ap.add_argument("--timeout-s", type=float, default=10.0, help="seconds to wait for a heartbeat")
    add_signing_arguments(ap)
    a = ap.parse_args(argv)
    try:
        v = connect(a.connect, timeout_s=a.timeout_s, signing_key=signing_key(a))
    except GcsError as e:
        print(f"gcs-record: error: {e}", file=sys.stderr)
        return 2
    rec = Recorder(v, a.out, a.stem, a.rate_hz)
    stop = False

    def on_sigint(*_: Any) -> None:
        nonlocal stop
        stop = True

    old = signal.signal(signal.SIGINT, on_sigint)
    try:
        rec.start()
        if rec.refused:
            print(f"gcs-record: vehicle did not accept streams: {', '.join(rec.refused)}", file=sys.stderr)
        end = math.inf if a.duration is None else time.monotonic() + a.duration
        while not stop and time.monotonic() < end:
            v.recv(0.1)
            v.check_link()
    except GcsError as e:
        print(f"gcs-record: error: {e}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGINT, old)
        rec.stop()
        v.close()
    print(f"tlog: {rec.tlog_path} ({rec.tlog.count if rec.tlog else 0} messages)")
    print(f"csv:  {rec.csv_path} ({rec.csv.count if rec.csv else 0} rows)")
    print(f"plan: {rec.plan_csv_path} ({rec.plan_csv.count if rec.plan_csv else 0} plans)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
