"""Replay for ``gcs-web``: a .tlog turned into what the live view draws, to scrub through in the page.

:func:`replay_tlog` reads a telemetry log (pymavlink's / MAVProxy's .tlog, as ``gcs-record`` and
``gcs-helix --out`` write it) and feeds every vehicle's messages to its own
:class:`~gcs_tools.web.model.VehicleModel` (one per system that sent a vehicle HEARTBEAT, keys
``r<sysid>``), so a replay holds exactly what the live view would have shown: rows, plans,
STATUSTEXTs, and the status changes as a timeline (``events``: vehicle time, mode, armed) that the
page reads at the scrubbed instant. The mission is the last one uploaded or downloaded in the
log (MISSION_ITEM_INT in either direction), placed around the vehicle's home.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from gcs_tools.errors import mavlink
from gcs_tools.geodesy import latlon_to_enu
from gcs_tools.mission_client import MissionItem
from gcs_tools.web.live import mission_enu
from gcs_tools.web.model import VehicleModel

#: A log bigger than this (bytes) is refused (a 1 h flight at the default rates is ~40 MB).
MAX_TLOG_BYTES = 200_000_000


class ReplayError(ValueError):
    """The file is not a readable .tlog, or holds no vehicle."""


def replay_tlog(path: str | Path, name: str | None = None) -> dict[str, Any]:
    """The replay of a .tlog: ``{"name", "messages", "vehicles": {key: snapshot + "events"}}``
    (snapshots as :meth:`VehicleModel.snapshot`; ``events``: [{t, mode, armed}] at each change)."""
    from pymavlink import mavutil

    p = Path(path)
    if p.stat().st_size > MAX_TLOG_BYTES:
        raise ReplayError(f"{p.name}: larger than {MAX_TLOG_BYTES // 1_000_000} MB")
    try:
        mlog = mavutil.mavlink_connection(str(p), notimestamps=False)
    except Exception as e:  # noqa: BLE001 - pymavlink raises anything on a bad file
        raise ReplayError(f"{p.name}: not a telemetry log ({e})") from None
    models: dict[int, VehicleModel] = {}
    events: dict[int, list[dict[str, Any]]] = {}
    missions: dict[int, dict[int, MissionItem]] = {}
    count = 0
    try:
        while True:
            try:
                m = mlog.recv_match()
            except Exception:  # noqa: BLE001 - a truncated last frame ends the log
                break
            if m is None:
                break
            t = m.get_type()
            if t == "BAD_DATA":
                continue
            count += 1
            src = m.get_srcSystem()
            if t in ("MISSION_COUNT", "MISSION_ITEM_INT"):
                owner = src if src in models else int(getattr(m, "target_system", 0))  # from / to the vehicle
                if t == "MISSION_COUNT":
                    missions[owner] = {}
                else:
                    missions.setdefault(owner, {})[int(m.seq)] = MissionItem.from_mavlink(m)
            if src not in models:
                if t != "HEARTBEAT" or m.type == mavlink.MAV_TYPE_GCS or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                    continue
                models[src] = VehicleModel(f"r{src}", p.name)
                events[src] = []
            model = models[src]
            model.on_message(m)
            st = model.status
            ev = events[src]
            if t == "HEARTBEAT" and (not ev or (ev[-1]["mode"], ev[-1]["armed"]) != (st["mode"], st["armed"])):
                ev.append({"t": st["t"], "mode": st["mode"], "armed": st["armed"]})
    finally:
        mlog.close()
    if not models:
        raise ReplayError(f"{p.name}: no vehicle HEARTBEAT in {count} messages (not a vehicle's log?)")
    origin = next((mm.status["home"] for mm in models.values() if mm.status["home"]), None)
    out: dict[str, Any] = {"name": name or p.name, "messages": count, "vehicles": {}}
    for sysid, model in sorted(models.items()):
        home = model.status["home"]
        items = [it for _, it in sorted(missions.get(sysid, {}).items())]
        model.set_status(link="replay", mission=mission_enu(items, home))
        if home is not None and origin is not None:
            e, n = latlon_to_enu(home[0], home[1], origin[0], origin[1], origin[2])
            model.set_status(offset=[round(float(e), 4), round(float(n), 4), round(home[2] - origin[2], 4)])
        model.take_update()  # everything into the snapshot
        snap = model.snapshot()
        snap["events"] = events[sysid]
        out["vehicles"][model.key] = snap
    return out


def replay_bytes(data: bytes, name: str = "upload.tlog") -> dict[str, Any]:
    """:func:`replay_tlog` of a log's bytes (the page's upload), through a temporary file."""
    if len(data) > MAX_TLOG_BYTES:
        raise ReplayError(f"{name}: larger than {MAX_TLOG_BYTES // 1_000_000} MB")
    fd, tmp = tempfile.mkstemp(suffix=".tlog", prefix="gcs-web-replay-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        return replay_tlog(tmp, name)
    finally:
        os.unlink(tmp)
