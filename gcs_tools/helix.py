"""Fly the paper's helix (Eq. 19) as a MAVLink mission: ``gcs-helix`` / ``python -m gcs_tools.helix``.

Steps: connect, read home, sample the helix into waypoints, write them as a QGC WPL 110
``.waypoints`` file and a QGC ``.plan`` file, upload with the mission protocol (retries), verify by
download, set the speed, switch to GUIDED, arm, take off to the start altitude, start the mission
(MAV_CMD_MISSION_START, else mode AUTO), show progress, wait for landing and disarm. With
``--out DIR`` the flight is recorded (``helix.tlog``, ``helix.csv``) and plotted (``gcs-plot``).
``--instance I`` flies sim-vehicle instance I (``tcp:127.0.0.1:5760+10I``, e.g. one vehicle of a
``sim-vehicle --count N`` fleet) and ``--phase-deg P`` rotates the helix by P degrees about home;
``gcs-fleet`` (:mod:`gcs_tools.fleet`) flies a whole fleet at once with :func:`fly_helix`.

The mission, its frames and the ``.waypoints`` / ``.plan`` files: :mod:`gcs_tools.helix_mission`.

Exit status: 0 the mission completed, the vehicle landed and disarmed; 2 no vehicle / link lost;
3 arming refused; 4 mission rejected or verify failed; 5 a command or mode change failed;
1 anything else (timeout, mission not completed). Errors are one line on stderr.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402

from gcs_tools.api import (  # noqa: E402
    MISSION_STATE_COMPLETE,
    ArmingRefused,
    CommandFailed,
    GcsError,
    Home,
    MissionItem,
    MissionRejected,
    MissionVerifyFailed,
    NoHeartbeat,
    Vehicle,
    connect,
    home_item,
    mavlink,
)
from gcs_tools.helix_path import Helix, distance_to_helix  # noqa: E402
from gcs_tools.geodesy import latlon_to_enu  # noqa: E402
from gcs_tools.helix_mission import (  # noqa: E402
    DEFAULT_HOME,
    DEFAULT_SPACING_S,
    FRAMES,
    HelixMission,
    build_mission,
    write_mission_files,
)
from gcs_tools.link import add_signing_arguments, signing_key  # noqa: E402

MAV_LANDED_STATE_ON_GROUND = 1


# ---- flight --------------------------------------------------------------------------------


class ExitError(Exception):
    """A failure with its exit status."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def position_enu(vehicle: Vehicle, home: Home) -> tuple[np.ndarray | None, str]:
    """Current position in the helix frame (ENU m around home) and its source name.

    SIM_STATE (simulator truth) when the vehicle sends it, else LOCAL_POSITION_NED (assumed to
    have its origin at home, as in this stack; ArduPilot's EKF origin is usually there too).
    """
    s = vehicle.sim_state()
    if s is not None and vehicle.last_age_s("SIM_STATE") < 1.0:
        e, n = latlon_to_enu(s.lat_deg, s.lon_deg, home.lat_deg, home.lon_deg, home.alt_amsl_m)
        return np.array([float(e), float(n), s.alt_amsl_m - home.alt_amsl_m]), "SIM_STATE"
    lp = vehicle.local_position()
    if lp is not None:
        return np.array(lp.enu_m), "LOCAL_POSITION_NED"
    return None, "none"


def _get_home(vehicle: Vehicle, fallback: Home | None) -> Home:
    try:
        return vehicle.home(timeout_s=3.0)
    except GcsError:
        pass
    g = vehicle.last("GLOBAL_POSITION_INT")
    if g is not None and vehicle.landed_state() in (None, MAV_LANDED_STATE_ON_GROUND):
        return Home(g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3 - g.relative_alt * 1e-3)
    if fallback is not None:
        return fallback
    raise ExitError(1, "vehicle sent no HOME_POSITION (give --home LAT,LON,ALT)")


def fly(vehicle: Vehicle, mission: HelixMission, upload_items: Sequence[MissionItem], home_item_sent: bool,
        timeout_s: float, takeoff_alt_m: float, progress: bool = True, log=print,
        disarm_wait_s: float = 5.0) -> dict[str, Any]:
    """Upload, verify, arm, take off, run the mission and wait for landing and disarm.

    Returns facts about the flight; raises :class:`ExitError` with the exit status on failure.
    """
    t_deadline = time.monotonic() + timeout_s

    def left() -> float:
        return max(1.0, t_deadline - time.monotonic())

    _upload_and_verify(vehicle, upload_items, home_item_sent, log)
    _set_mission_speed(vehicle, mission.speed_m_s, log)
    _arm(vehicle, left)
    t_armed = time.time()
    log(f"armed; taking off to {takeoff_alt_m:g} m")
    t_start = _take_off_and_start(vehicle, takeoff_alt_m, left)
    log("mission started")
    watch = _MissionWatch(vehicle, mission, upload_items, 1 if home_item_sent else 0, t_start, disarm_wait_s,
                          log, progress)
    watch.wait(left)
    return {"flight_wall_s": time.time() - t_armed, "max_live_distance_m": watch.max_err,
            "position_source": watch.src}


def _upload_and_verify(vehicle: Vehicle, upload_items: Sequence[MissionItem], home_item_sent: bool, log) -> None:
    """Upload the mission and read it back (exit status 4 if refused or different)."""
    try:
        vehicle.mission.upload(upload_items)
        log(f"uploaded {len(upload_items)} items")
        vehicle.mission.verify(upload_items, skip_seq0=home_item_sent)
        log("verified by download")
    except (MissionRejected, MissionVerifyFailed) as e:
        raise ExitError(4, str(e)) from None


def _set_mission_speed(vehicle: Vehicle, speed_m_s: float, log) -> None:
    """DO_CHANGE_SPEED before the flight (a refusal is only a warning: the mission sets it too)."""
    try:
        vehicle.set_speed(speed_m_s)
    except CommandFailed as e:
        log(f"warning: {e} (the mission's DO_CHANGE_SPEED still sets it)")


def _arm(vehicle: Vehicle, left: Callable[[], float]) -> None:
    """GUIDED (not on PX4) and arm as soon as the vehicle allows it (exit status 3 if arming is
    refused, 5 if a command fails)."""
    try:
        if vehicle.autopilot != mavlink.MAV_AUTOPILOT_PX4:
            vehicle.set_mode("GUIDED")
        vehicle.arm_when_ready(timeout_s=min(60.0, left()))  # the estimator may still be aligning
    except ArmingRefused as e:
        raise ExitError(3, str(e)) from None
    except CommandFailed as e:
        raise ExitError(5, str(e)) from None


def _take_off_and_start(vehicle: Vehicle, takeoff_alt_m: float, left: Callable[[], float]) -> float:
    """Take off, then start the mission; returns the wall time the takeoff ended (exit status 5
    if a command fails)."""
    try:
        vehicle.takeoff(takeoff_alt_m, wait_s=min(60.0, left()))
        t_start = time.time()
        vehicle.mission_start()
    except CommandFailed as e:
        raise ExitError(5, str(e)) from None
    return t_start


class _MissionWatch:
    """Follows a running mission until it is complete and the vehicle has landed and disarmed:
    the progress bar, the largest live distance to the helix, and a disarm after
    ``disarm_wait_s`` on the ground if the vehicle stays armed."""

    def __init__(self, vehicle: Vehicle, mission: HelixMission, upload_items: Sequence[MissionItem], off: int,
                 t_start: float, disarm_wait_s: float, log, progress: bool) -> None:
        self.vehicle = vehicle
        self.mission = mission
        self.t_start = t_start
        self.disarm_wait_s = disarm_wait_s
        self.log = log
        self.first_h, self.last_h = mission.first_helix_seq + off, mission.last_helix_seq + off
        self.end_seq = mission.end_seq + off
        # the bar counts NAV items (vehicles send no MISSION_ITEM_REACHED for DO_ items)
        self.nav_seqs = {seq for seq, it in enumerate(upload_items)
                         if seq >= off and it.command <= mavlink.MAV_CMD_NAV_LAST}
        self.bar = None
        if progress:
            from tqdm import tqdm

            # On a terminal the bar redraws in place; into a log file it prints a line every 10 s.
            interactive = sys.stderr.isatty()
            self.bar = tqdm(total=len(self.nav_seqs), unit="wp", desc="waypoints", dynamic_ncols=True,
                            file=sys.stderr, mininterval=0.1 if interactive else 10.0)
        self.complete = False
        self.landed_since: float | None = None
        self.disarm_sent = False
        self.max_err = 0.0
        self.last_upd = 0.0
        self.src = "none"

    def reached(self) -> set[int]:
        return self.vehicle.reached_seqs(since_s=self.t_start)

    def mission_complete(self) -> bool:
        vehicle = self.vehicle
        r = self.reached()
        mc = vehicle.mission_current()
        if self.end_seq in r or (mc is not None and mc.mission_state == MISSION_STATE_COMPLETE):
            return True
        # ArduPilot reports no ITEM_REACHED for a final LAND; all helix points + on the ground
        # at the end item counts.
        helix_done = all(s in r for s in range(self.first_h, self.last_h + 1))
        return helix_done and mc is not None and mc.seq >= self.end_seq and _landed(vehicle)

    def _update_progress(self, now: float) -> None:
        """At most every 0.2 s: the distance to the helix (its maximum while on the helix) and
        the bar."""
        if now - self.last_upd <= 0.2:
            return
        vehicle = self.vehicle
        self.last_upd = now
        p, self.src = position_enu(vehicle, self.mission.home)
        r = self.reached()
        if p is not None:
            d, _ = distance_to_helix(p, self.mission.helix)
            in_helix = self.first_h in r and self.last_h not in r
            if in_helix:
                self.max_err = max(self.max_err, d)
            if self.bar is not None:
                self.bar.n = len(r & self.nav_seqs)
                self.bar.set_postfix_str(
                    f"dist {100 * d:5.1f} cm, max {100 * self.max_err:4.1f} cm, alt {p[2]:4.2f} m, "
                    f"{vehicle.mode}{'' if vehicle.armed else ' disarmed'}", refresh=True)

    def _disarm_if_left_armed(self, now: float, landed: bool) -> None:
        """Disarm a vehicle that sits on the ground armed for ``disarm_wait_s`` after the mission."""
        vehicle = self.vehicle
        if self.complete and landed and vehicle.armed:
            if self.landed_since is None:
                self.landed_since = now
            elif now - self.landed_since > self.disarm_wait_s and not self.disarm_sent:
                self.disarm_sent = True
                self.log(f"landed but still armed after {self.disarm_wait_s:g} s: disarming")
                vehicle.disarm()

    def step(self) -> bool:
        """One poll: True once the mission is complete and the vehicle landed and disarmed."""
        now = time.monotonic()
        self._update_progress(now)
        if not self.complete:
            self.complete = self.mission_complete()
        landed = _landed(self.vehicle)
        self._disarm_if_left_armed(now, landed)
        return self.complete and landed and not self.vehicle.armed

    def wait(self, left: Callable[[], float]) -> None:
        """Poll :meth:`step` until it holds (exit status 2 on a lost heartbeat, 1 on a timeout)."""
        vehicle = self.vehicle
        try:
            vehicle.wait_for(self.step, left(), "the mission to complete, the vehicle to land and disarm")
        except NoHeartbeat as e:
            raise ExitError(2, str(e)) from None
        except GcsError as e:
            r = self.reached()
            raise ExitError(1, f"{e} (reached {len(r & self.nav_seqs)} of {len(self.nav_seqs)} waypoints, mode "
                               f"{vehicle.mode}, {'armed' if vehicle.armed else 'disarmed'})") from None
        finally:
            if self.bar is not None:
                self.bar.n = len(self.nav_seqs) if self.complete else len(self.reached() & self.nav_seqs)
                self.bar.close()


def _landed(vehicle: Vehicle) -> bool:
    ls = vehicle.landed_state()
    if ls is not None and vehicle.last_age_s("EXTENDED_SYS_STATE") < 3.0:
        return ls == MAV_LANDED_STATE_ON_GROUND
    alt = vehicle.relative_alt_m()
    lp = vehicle.local_position()
    return alt is not None and alt < 0.15 and (lp is None or abs(lp.vz_m_s) < 0.1)


@dataclass(frozen=True)
class FlightOptions:
    """How :func:`fly_helix` flies and records (the ``gcs-helix`` options)."""

    frame: str = "global-rel"
    points: int | None = None
    spacing_s: float | None = DEFAULT_SPACING_S
    takeoff_item: bool = True
    end: str = "land"
    yaw_deg: float = math.nan
    home_item: str = "auto"          # auto | yes | no
    home: Home | None = None         # used when the vehicle gives no home
    record: bool = True              # helix.tlog / helix.csv in the output directory
    plot: bool = True                # figures and summary.json (needs record)
    rate_hz: float = 25.0            # recorded stream rate, Hz
    timeout_s: float = 600.0         # wall-clock limit of the flight, s
    progress: bool = True            # tqdm progress bar


def _build(helix: Helix, home: Home, frame: str, points: int | None, spacing_s: float | None, takeoff_item: bool,
           end: str, yaw_deg: float) -> HelixMission:
    try:
        return build_mission(helix, home, frame, points, spacing_s, takeoff_item, end, yaw_deg)
    except ValueError as e:
        raise ExitError(1, str(e)) from None


def fly_helix(vehicle: Vehicle, helix: Helix, out_dir: str | Path, opts: FlightOptions = FlightOptions(),
              log=print) -> dict[str, Any]:
    """The whole ``gcs-helix`` flight on a connected ``vehicle``: record, read home, build the
    mission around it, write the mission files to ``out_dir``, fly (:func:`fly`), stop recording,
    plot. Raises :class:`ExitError` (with the exit status) on failure.

    Returns ``{"facts": fly's facts, "home": Home, "mission": HelixMission, "files": mission files,
    "tlog"/"csv": recorded paths (when recording), "summary": gcs-plot's summary (when plotting)}``.
    Does not close the vehicle.
    """
    out = Path(out_dir)
    rec = None
    result: dict[str, Any] = {}
    try:
        if opts.record:
            from gcs_tools.record import Recorder

            rec = Recorder(vehicle, out, "helix", opts.rate_hz)
            rec.start()
        home = _get_home(vehicle, opts.home)
        m = _build(helix, home, opts.frame, opts.points, opts.spacing_s, opts.takeoff_item, opts.end, opts.yaw_deg)
        send_home = opts.home_item == "yes" or (opts.home_item == "auto"
                                                and vehicle.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
        result.update(home=home, mission=m, files=write_mission_files(out, m, home_item_sent=send_home))
        upload = m.with_home_item() if send_home else m.items
        result["facts"] = fly(vehicle, m, upload, send_home, opts.timeout_s, helix.start_alt_m, opts.progress, log)
        vehicle.pump(1.0)  # trailing telemetry into the log
    finally:
        if rec is not None:
            rec.stop()
    if rec is not None:
        result["tlog"], result["csv"] = rec.tlog_path, rec.csv_path
        if opts.plot:
            from gcs_tools.plot import make_report

            result["summary"] = make_report(rec.csv_path, out, helix)
    return result


def _parse_home(text: str | None) -> Home | None:
    if text is None:
        return None
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise SystemExit(f"gcs-helix: error: --home wants LAT,LON,ALT_AMSL, got {text!r}") from None
    return Home(lat, lon, alt)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="gcs-helix", description="Fly the paper's helix (Eq. 19) as a MAVLink mission.",
                                 epilog="Exit status: 0 ok; 1 other failure; 2 no vehicle / link lost; "
                                        "3 arming refused; 4 mission rejected; 5 command failed.")
    ap.add_argument("--connect", default=None,
                    help="pymavlink connection string (default tcp:127.0.0.1:5760 + 10 * --instance)")
    add_signing_arguments(ap)
    ap.add_argument("--instance", type=int, default=0, metavar="I",
                    help="the sim-vehicle instance to fly (its TCP port 5760 + 10*I; default 0)")
    ap.add_argument("--phase-deg", type=float, default=0.0, metavar="DEG",
                    help="rotate the helix by DEG degrees about home (counter-clockwise from above; default 0, "
                         "the paper's helix starting east of home)")
    ap.add_argument("--duration", type=float, default=60.0, help="helix time span, s (default 60)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--points", type=int, default=None, help="number of helix waypoints (evenly spaced)")
    g.add_argument("--spacing-s", type=float, default=None,
                   help="helix time between waypoints, s (default 0.5: 121 waypoints for 60 s; a straight "
                        "chord between samples deviates at most 1-cos(spacing/4) m from the helix, 0.8 cm at 0.5 s, "
                        "3.1 cm at 1 s)")
    ap.add_argument("--start-alt", type=float, default=1.0, help="height of the helix start above home, m (default 1)")
    ap.add_argument("--frame", choices=sorted(FRAMES), default="global-rel", help="waypoint frame (default global-rel)")
    ap.add_argument("--end", choices=("land", "rtl"), default="land", help="last item (default land)")
    ap.add_argument("--no-takeoff-item", action="store_true", help="no NAV_TAKEOFF item in the mission")
    ap.add_argument("--yaw-deg", type=float, default=math.nan, help="waypoint yaw param4, deg (default NaN: vehicle's choice)")
    ap.add_argument("--home-item", choices=("auto", "yes", "no"), default="auto",
                    help="send an ArduPilot-style home item as seq 0 (auto: only to ArduPilot)")
    ap.add_argument("--home", default=None, help="LAT,LON,ALT_AMSL used when the vehicle gives no home (and with --no-fly)")
    ap.add_argument("--out", default=None, help="directory: mission files, helix.tlog, helix.csv, figures, summary.json")
    ap.add_argument("--no-fly", action="store_true", help="only write the mission files (no vehicle needed)")
    ap.add_argument("--no-plot", action="store_true", help="with --out: do not make the figures")
    ap.add_argument("--rate-hz", type=float, default=25.0, help="recorded telemetry rate, Hz (default 25)")
    ap.add_argument("--timeout-s", type=float, default=600.0, help="wall-clock limit for the whole flight, s")
    ap.add_argument("--connect-timeout-s", type=float, default=15.0, help="seconds to wait for the vehicle")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def instance_connect(instance: int, host: str = "127.0.0.1") -> str:
    """The pymavlink connection string of sim-vehicle instance ``instance``'s TCP endpoint
    (``tcpin`` port 5760 + 10 * I, docs/mavlink.md "Connecting")."""
    return f"tcp:{host}:{5760 + 10 * int(instance)}"


def main(argv: list[str] | None = None) -> int:
    ap = parser()
    a = ap.parse_args(argv)
    if a.instance < 0 or 5760 + 10 * a.instance > 65535:
        ap.error(f"--instance {a.instance} has no TCP port")
    if a.connect is None:
        a.connect = instance_connect(a.instance)
    if a.points is None and a.spacing_s is None:
        a.spacing_s = DEFAULT_SPACING_S
    try:
        helix = Helix(a.duration, a.start_alt, a.phase_deg)
    except ValueError as e:
        print(f"gcs-helix: error: {e}", file=sys.stderr)
        return 1
    out = Path(a.out) if a.out else Path(".")

    def log(msg: str) -> None:
        print(f"gcs-helix: {msg}", file=sys.stderr)

    try:
        if a.no_fly:
            m = _build(helix, _parse_home(a.home) or DEFAULT_HOME, a.frame, a.points, a.spacing_s,
                       not a.no_takeoff_item, a.end, a.yaw_deg)
            files = write_mission_files(out, m)
            for k, p in files.items():
                print(f"{k}: {p}")
            return 0
        try:
            vehicle = connect(a.connect, timeout_s=a.connect_timeout_s, signing_key=signing_key(a))
        except NoHeartbeat as e:
            raise ExitError(2, str(e)) from None
        log(f"vehicle system {vehicle.target_system} ({mavlink.enums['MAV_AUTOPILOT'][vehicle.autopilot].name}) "
            f"on {a.connect}")
        opts = FlightOptions(frame=a.frame, points=a.points, spacing_s=a.spacing_s, takeoff_item=not a.no_takeoff_item,
                             end=a.end, yaw_deg=a.yaw_deg, home_item=a.home_item, home=_parse_home(a.home),
                             record=bool(a.out), plot=not a.no_plot, rate_hz=a.rate_hz, timeout_s=a.timeout_s,
                             progress=not a.no_progress)
        try:
            result = fly_helix(vehicle, helix, out, opts, log)
        finally:
            vehicle.close()
        log(f"mission complete, landed and disarmed ({result['facts']['flight_wall_s']:.1f} s wall from arming)")
        for k, p in result["files"].items():
            print(f"{k}: {p}")
        if result.get("tlog"):
            print(f"tlog: {result['tlog']}")
            print(f"csv: {result['csv']}")
        summary = result.get("summary")
        if summary is not None:
            for k, p in summary["files"].items():
                print(f"{k}: {p}")
            if not summary["helix_window_valid"]:
                log("warning: the recorded flight does not cover the whole helix")
            print(f"rms distance to helix: {100 * summary['rms_distance_m']:.2f} cm, "
                  f"max {100 * summary['max_distance_m']:.2f} cm ({summary['source']})")
        return 0
    except ExitError as e:
        print(f"gcs-helix: error: {e}", file=sys.stderr)
        return e.code
    except GcsError as e:
        print(f"gcs-helix: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("gcs-helix: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
