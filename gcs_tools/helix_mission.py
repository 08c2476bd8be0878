"""The helix as a MAVLink mission: its items, frames and the QGC ``.waypoints`` / ``.plan`` files
(pure: no link, no clock; :mod:`gcs_tools.helix` flies it).

The mission (vehicle seq numbers; +1 for all when a home item is sent, see ``--home-item``):

====  ======================================================================================
0     MAV_CMD_DO_CHANGE_SPEED, ground speed |v| = sqrt(0.5^2 + 0.1^2) ~ 0.51 m/s, the helix's
      speed, so the flight keeps the paper's timing
1     MAV_CMD_NAV_TAKEOFF to the start altitude above home (``--no-takeoff-item`` drops it)
2..   MAV_CMD_NAV_WAYPOINT at the helix samples, the first at (1, 0, start_alt) ENU (``--phase-deg P``:
      the helix rotated by P degrees about home, first point (cos P, sin P, start_alt))
last  MAV_CMD_NAV_LAND below the last helix point (``--end rtl``: NAV_RETURN_TO_LAUNCH)
====  ======================================================================================

Frames (``--frame``): ``global-rel`` MAV_FRAME_GLOBAL_RELATIVE_ALT (3; latitude/longitude around
home by a local tangent plane on WGS-84, altitude above home), ``local-ned`` MAV_FRAME_LOCAL_NED
(1; x north, y east, z down, metres from the local origin), ``local-enu`` MAV_FRAME_LOCAL_ENU
(4; x east, y north, z up). DO_CHANGE_SPEED uses MAV_FRAME_MISSION (2). Global waypoints travel
as degE7 integers (~1.1 cm north-south resolution); local ones as metres*1e4.

The ``.waypoints`` file (QGC WPL 110, tab separated: seq current frame command p1 p2 p3 p4 x y z
autocontinue) has an ArduPilot/Mission Planner style home row 0 (frame 0 MAV_FRAME_GLOBAL,
NAV_WAYPOINT at home, altitude AMSL, current = 1) followed by the items above as rows 1..n, so
MAVProxy ``wp load`` and ``pymavlink.mavwp.MAVWPLoader`` load it (``wp load`` uploads row 0 as
item 0, which ArduPilot treats as home; a vehicle that treats seq 0 as a mission item would get a
waypoint at home on the ground first - strip row 0 for such vehicles, as this tool does).
The ``.plan`` file is QGroundControl's JSON plan (``plannedHomePosition``, SimpleItems, NaN as
null); QGC only displays global frames.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

os.environ.setdefault("MAVLINK20", "1")

from gcs_tools.api import Home, MissionItem, home_item, mavlink  # noqa: E402
from gcs_tools.geodesy import enu_to_latlon  # noqa: E402
from gcs_tools.helix_path import HELIX_SPEED_M_S, Helix, sample_times  # noqa: E402

FRAMES = {
    "global-rel": mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    "local-ned": mavlink.MAV_FRAME_LOCAL_NED,
    "local-enu": mavlink.MAV_FRAME_LOCAL_ENU,
}

#: Default home when no vehicle is asked (``--no-fly``): the stack's config/home.toml site.
DEFAULT_HOME = Home(47.397742, 8.545594, 488.0)

#: Default helix time between waypoints (s). Chord sagitta on the 1 m radius: 1 - cos(spacing/4).
DEFAULT_SPACING_S = 0.5


@dataclass(frozen=True, slots=True)
class HelixMission:
    """The items (vehicle seqs from 0, no home item) and where the helix sits in them."""

    items: tuple[MissionItem, ...]
    helix: Helix
    times_s: tuple[float, ...]
    frame: str
    home: Home
    first_helix_seq: int
    last_helix_seq: int
    end_seq: int
    speed_m_s: float

    def with_home_item(self) -> tuple[MissionItem, ...]:
        """Items with an ArduPilot-style home item at seq 0 (all seqs shift by one)."""
        return (home_item(self.home.lat_deg, self.home.lon_deg, self.home.alt_amsl_m), *self.items)

    def metadata(self, home_item_sent: bool) -> dict[str, Any]:
        """What ``gcs-plot`` needs to rebuild the reference (written as helix.json)."""
        off = 1 if home_item_sent else 0
        helix: dict[str, Any] = {"duration_s": self.helix.duration_s, "start_alt_m": self.helix.start_alt_m,
                                 "formula": "x=cos(t/2), y=sin(t/2), z=t/10+start_alt (ENU m around home)"}
        if self.helix.phase_deg != 0.0:  # the paper's helix keeps its metadata as it was
            helix["phase_deg"] = self.helix.phase_deg
            helix["formula"] = "x=cos(t/2+phase), y=sin(t/2+phase), z=t/10+start_alt (ENU m around home)"
        return {
            "helix": helix,
            "frame": self.frame,
            "points": len(self.times_s),
            "speed_m_s": self.speed_m_s,
            "home": {"lat_deg": self.home.lat_deg, "lon_deg": self.home.lon_deg,
                     "alt_amsl_m": self.home.alt_amsl_m},
            "home_item_sent": home_item_sent,
            "seq": {"first_helix": self.first_helix_seq + off, "last_helix": self.last_helix_seq + off,
                    "end": self.end_seq + off, "count": len(self.items) + off},
        }


def _point_item(command: int, frame: str, enu: Sequence[float], home: Home, **params: float) -> MissionItem:
    e, n, u = (float(v) for v in enu)
    f = FRAMES[frame]
    if frame == "global-rel":
        lat, lon = enu_to_latlon(e, n, home.lat_deg, home.lon_deg, home.alt_amsl_m)
        x, y, z = float(lat), float(lon), u
    elif frame == "local-ned":
        x, y, z = n, e, -u
    else:
        x, y, z = e, n, u
    return MissionItem(command=command, frame=f, x=x, y=y, z=z, **params)


def build_mission(
    helix: Helix,
    home: Home,
    frame: str = "global-rel",
    points: int | None = None,
    spacing_s: float | None = None,
    takeoff_item: bool = True,
    end: str = "land",
    yaw_deg: float = math.nan,
    speed_m_s: float = HELIX_SPEED_M_S,
) -> HelixMission:
    """Sample ``helix`` into a mission (see the module docstring for the item layout)."""
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    if end not in ("land", "rtl"):
        raise ValueError(f"end must be land or rtl, got {end!r}")
    t = sample_times(helix.duration_s, points, spacing_s)
    pts = helix.position_enu_m(t)
    items: list[MissionItem] = [
        MissionItem(command=mavlink.MAV_CMD_DO_CHANGE_SPEED, frame=mavlink.MAV_FRAME_MISSION,
                    param1=1.0, param2=float(speed_m_s), param3=-1.0, current=True)
    ]
    if takeoff_item:
        items.append(_point_item(mavlink.MAV_CMD_NAV_TAKEOFF, frame, (0.0, 0.0, helix.start_alt_m), home))
    first = len(items)
    for p in pts:
        items.append(_point_item(mavlink.MAV_CMD_NAV_WAYPOINT, frame, p, home, param4=float(yaw_deg)))
    last = len(items) - 1
    if end == "land":
        items.append(_point_item(mavlink.MAV_CMD_NAV_LAND, frame, (pts[-1][0], pts[-1][1], 0.0), home,
                                 param4=float(yaw_deg)))
    else:
        items.append(MissionItem(command=mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mavlink.MAV_FRAME_MISSION))
    return HelixMission(tuple(items), helix, tuple(float(v) for v in t), frame, home, first, last,
                        len(items) - 1, float(speed_m_s))


# ---- files ---------------------------------------------------------------------------------


def _num(v: float, digits: int) -> str:
    if math.isnan(v):
        return "nan"
    return f"{v:.{digits}f}"


def write_waypoints(path: str | Path, mission: HelixMission) -> Path:
    """Write the QGC WPL 110 file: home row 0 (frame 0, AMSL) then the items as rows 1..n."""
    path = Path(path)
    rows = [home_item(mission.home.lat_deg, mission.home.lon_deg, mission.home.alt_amsl_m)]
    rows += list(mission.items)
    lines = ["QGC WPL 110"]
    for seq, it in enumerate(rows):
        xy_digits = 10 if it.frame in (0, 3, 5, 6, 10, 11) else 6
        current = 1 if seq == 0 else 0
        lines.append("\t".join([
            str(seq), str(current), str(it.frame), str(it.command),
            _num(it.param1, 6), _num(it.param2, 6), _num(it.param3, 6), _num(it.param4, 6),
            _num(it.x, xy_digits), _num(it.y, xy_digits), _num(it.z, 6),
            "1" if it.autocontinue else "0",
        ]))
    path.write_text("\n".join(lines) + "\n")
    return path


def load_waypoints(path: str | Path) -> tuple[Home | None, list[MissionItem]]:
    """Read a QGC WPL 110 file with pymavlink's loader: (home from row 0 or None, items).

    Row 0 is taken as home (and not returned as an item) when it is a NAV_WAYPOINT in
    MAV_FRAME_GLOBAL, the Mission Planner / MAVProxy convention.
    """
    from pymavlink import mavwp

    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    msgs = [loader.wp(i) for i in range(loader.count())]
    items = [MissionItem.from_mavlink(m) for m in msgs]
    home = None
    if items and items[0].frame == mavlink.MAV_FRAME_GLOBAL and items[0].command == mavlink.MAV_CMD_NAV_WAYPOINT:
        home = Home(items[0].x, items[0].y, items[0].z)
        items = items[1:]
    return home, items


def write_plan(path: str | Path, mission: HelixMission) -> Path:
    """Write a QGroundControl ``.plan`` JSON file (format version 2 mission)."""
    path = Path(path)
    qitems = []
    for i, it in enumerate(mission.items):
        params = [it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z]
        params = [None if (isinstance(p, float) and math.isnan(p)) else p for p in params]
        q: dict[str, Any] = {
            "autoContinue": bool(it.autocontinue),
            "command": int(it.command),
            "doJumpId": i + 1,
            "frame": int(it.frame),
            "params": params,
            "type": "SimpleItem",
        }
        if it.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            q["AMSLAltAboveTerrain"] = None
            q["Altitude"] = it.z
            q["AltitudeMode"] = 1
        qitems.append(q)
    plan = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "gcs_tools",
        "mission": {
            "cruiseSpeed": mission.speed_m_s,
            "firmwareType": mavlink.MAV_AUTOPILOT_GENERIC,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": mission.speed_m_s,
            "items": qitems,
            "plannedHomePosition": [mission.home.lat_deg, mission.home.lon_deg, mission.home.alt_amsl_m],
            "vehicleType": mavlink.MAV_TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    path.write_text(json.dumps(plan, indent=2, allow_nan=False) + "\n")
    return path


def write_mission_files(out_dir: str | Path, mission: HelixMission, stem: str = "helix",
                        home_item_sent: bool = False) -> dict[str, Path]:
    """Write ``<stem>.waypoints``, ``<stem>.plan`` and ``<stem>.json`` (metadata) to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = out / f"{stem}.json"
    meta.write_text(json.dumps(mission.metadata(home_item_sent), indent=2) + "\n")
    return {
        "waypoints": write_waypoints(out / f"{stem}.waypoints", mission),
        "plan": write_plan(out / f"{stem}.plan", mission),
        "metadata": meta,
    }
