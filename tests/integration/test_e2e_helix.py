"""End-to-end: the paper's helix flown through MAVLink on the real stack (issue 6, "End-to-end tests").

Every flight starts its own ``sim-vehicle`` (real ``sitl`` + ``autopilot`` processes over real
zenoh) in lockstep (``--speedup max``) on free localhost ports (``--mavlink tcpin:127.0.0.1:<free>``,
zenoh ``--set link.base_port=<free>``), is flown by a real pymavlink client, and is stopped
afterwards: sim-vehicle and both children gone, the ports free again. Every wait is bounded
(pytest timeout per test, wall-clock limits per flight).

Flights (~100-125 s simulated each, 55-120 s wall at the 1-1.7x real time this shared machine gives):

* ``nominal``: ``gcs-helix --out`` on ``ground-start`` (upload, verify, GUIDED, arm, takeoff, mission
  start, land, tlog/CSV/figures). Used by the tracking test, the tlog/plot test and as the reference
  path of the ``.waypoints`` test.
* ``disturbed``: the same on ``ground-disturbed`` (wind, gust, drag, +-40 % parameter error).
* ``wpl_a`` / ``wpl_b``: the nominal flight's ``helix.waypoints`` uploaded as MAVProxy ``wp load``
  does (pymavlink ``mavwp.MAVWPLoader``, MISSION_COUNT, MISSION_REQUEST(_INT) answered with the
  loader's items converted as MAVProxy converts them), then mode AUTO + arm (the vehicle starts the
  mission on arming; its NAV_TAKEOFF item takes off). ``wpl_a`` is compared with ``nominal`` (same
  path); ``wpl_a`` against ``wpl_b`` is the lockstep-determinism check (same seed, same commands).
* ``noise_free_a`` / ``noise_free_b``: a 10 s helix, the same way, with zero sensor noise: locates
  what makes two same-seed runs differ (see "3. Lockstep determinism").

``E2E_OUT=DIR`` keeps every flight's output (tlog, CSV, figures, stack logs, truth.csv) in DIR.

Position source for all path figures: the plant's truth log ``truth.csv`` (``--log DIR``), not the
SIM_STATE messages of the tlog. truth.csv has every plant frame (250 Hz) at full double precision
and simulated-time stamps; SIM_STATE is sampled at the recorder's 25 Hz, its lat/lon travel as
degE7 integers (1.1 cm north-south, 0.75 cm east-west steps here) and it carries no timestamp of
its own. The SIM_STATE figure that gcs-helix writes to ``summary.json`` is cross-checked against
the truth figure.

"Between the first and last helix waypoint" is the window of ``gcs_tools.plot.helix_window``:
from the truth sample closest to the first helix point (1, 0, 1) m ENU to the one closest to the
last, which leaves out take-off transit and landing; distances are to the true continuous helix
(Eq. 19, ``gcs_tools.helix_path.distance_to_helix``), not to the waypoints.
"""

from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink import mavutil, mavwp

from gcs_tools.api import MISSION_STATE_COMPLETE, Vehicle, connect, mavlink
from gcs_tools.helix_path import Helix
from gcs_tools.plot import Telemetry, Track, summarize
from helpers.processes import ProcessManager
from helpers.stack import SimVehicle, Truth

pytestmark = [pytest.mark.integration]

#: Wall-clock limits (s). A flight is ~125 s simulated; at the slowest rate seen on this machine
#: (~1.5x real time, 2 shared cores) that is ~85 s wall; 4x margin.
FLIGHT_WALL_LIMIT_S = 360.0
#: pytest timeout per test: its flights (module fixtures not flown yet included) x this.
TEST_TIMEOUT_PER_FLIGHT_S = FLIGHT_WALL_LIMIT_S + 60.0

HELIX = Helix(60.0, 1.0)  # gcs-helix defaults: 60 s of helix time, start 1 m above home
SEED = 0

# ---------------------------------------------------------------------------------------------
# Path figures
# ---------------------------------------------------------------------------------------------


def helix_figures(truth: Truth, helix: Helix = HELIX) -> dict:
    """``gcs_tools.plot.summarize`` on the truth track: RMS/max distance in the helix window."""
    track = Track("truth.csv", truth.t_s, truth.pos_m)
    s = summarize(Telemetry(local=None, truth=track, target=None, time_base="t_s"), helix)
    i0 = int(np.searchsorted(truth.t_s, s["window_start_s"]))
    i1 = int(np.searchsorted(truth.t_s, s["window_end_s"]))
    s["window_index"] = (i0, i1)
    return s


def _fmt(s: dict) -> str:
    return (f"RMS {100 * s['rms_distance_m']:.2f} cm, max {100 * s['max_distance_m']:.2f} cm over "
            f"{s['helix_window_s']:.1f} s ({s['n_samples']} samples)")


# ---------------------------------------------------------------------------------------------
# Flights
# ---------------------------------------------------------------------------------------------


@dataclass
class Flight:
    name: str
    out_dir: Path
    truth: Truth
    figures: dict
    wall_s: float
    sim_s: float
    info: dict = field(default_factory=dict)
    unix_span: tuple[float, float] = (0.0, 0.0)  # wall clock (s since the epoch) at the start and the end


def _finish(name: str, out_dir: Path, stack: SimVehicle, t0: float, info: dict | None = None,
            helix: Helix = HELIX) -> Flight:
    stack.stop()
    wall = time.monotonic() - t0
    unix_end = time.time()
    truth = Truth.read(stack.truth_csv)
    fig = helix_figures(truth, helix)
    f = Flight(name, out_dir, truth, fig, wall, float(truth.t_s[-1]), info or {}, (unix_end - wall, unix_end))
    print(f"\n[e2e] {name}: {_fmt(fig)}; {f.sim_s:.1f} s simulated in {wall:.1f} s wall "
          f"({f.sim_s / wall:.2f}x real time)")
    return f


def fly_gcs_helix(root: Path, name: str, scenario: str) -> Flight:
    """Start a stack, fly ``gcs-helix --out`` (the user's tool, as a subprocess), stop the stack."""
    out = root / name
    with ProcessManager(out / "proc-logs") as manager:
        t0 = time.monotonic()
        stack = SimVehicle(manager, out / "stack", scenario)
        try:
            helix = manager.start("gcs-helix", ["-m", "gcs_tools.helix", "--connect", stack.connect_string,
                                                "--out", str(out), "--timeout-s", str(FLIGHT_WALL_LIMIT_S - 30),
                                                "--connect-timeout-s", "30", "--no-progress"])
            try:
                code = helix.wait(FLIGHT_WALL_LIMIT_S)
            except TimeoutError:
                helix.kill()
                raise AssertionError(f"gcs-helix did not finish within {FLIGHT_WALL_LIMIT_S} s\n"
                                     f"{helix.output()}\n{stack.logs()}") from None
            assert code == 0, f"gcs-helix exited with {code}\n{helix.output()}\n{stack.logs()}"
            flight = _finish(name, out, stack, t0, {"gcs_helix_stdout": helix.stdout()})
        finally:
            stack.stop(check=False)
    return flight


def wp_to_mission_item_int(wp):
    """MAVProxy's conversion (``MAVProxy/modules/mavproxy_wp.py``): a MISSION_ITEM from the loader
    becomes MISSION_ITEM_INT with x/y ``int(deg * 1e7)`` (truncated, not rounded) for commands with
    a location, ``int(x)`` otherwise."""
    if wp.get_type() == "MISSION_ITEM_INT":
        return wp
    enum = mavlink.enums["MAV_CMD"].get(wp.command)
    if getattr(enum, "has_location", True):
        x, y = int(wp.x * 1.0e7), int(wp.y * 1.0e7)
    else:
        x, y = int(wp.x), int(wp.y)
    return mavlink.MAVLink_mission_item_int_message(
        wp.target_system, wp.target_component, wp.seq, wp.frame, wp.command, wp.current, wp.autocontinue,
        wp.param1, wp.param2, wp.param3, wp.param4, x, y, wp.z, getattr(wp, "mission_type", 0))


def wp_load(vehicle: Vehicle, path: Path, timeout_s: float = 30.0) -> int:
    """Upload a QGC WPL 110 file the way MAVProxy ``wp load`` does; returns the item count.

    ``mavwp.MAVWPLoader`` reads every row (the home row 0 included, sent as item 0), MISSION_COUNT
    goes out, each MISSION_REQUEST(_INT) is answered with the loader's item ``seq``, until
    MISSION_ACK. The vehicle must drop the home row (docs/missions.md: the home-row rule).
    """
    loader = mavwp.MAVWPLoader(target_system=vehicle.target_system, target_component=vehicle.target_component)
    n = loader.load(str(path))
    assert n == loader.count() and n > 3, f"mavwp loaded {n} items from {path}"
    mav = vehicle.conn.mav
    mav.mission_count_send(vehicle.target_system, vehicle.target_component, n, 0)
    deadline = time.monotonic() + timeout_s
    answered: set[int] = set()
    while time.monotonic() < deadline:
        m = vehicle.recv(0.5)
        if m is None or m.get_srcSystem() != vehicle.target_system:
            continue
        mt = m.get_type()
        if mt in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            assert 0 <= m.seq < n, f"vehicle requested item {m.seq} of {n}"
            mav.send(wp_to_mission_item_int(loader.wp(m.seq)))
            answered.add(int(m.seq))
        elif mt == "MISSION_ACK" and answered:
            assert m.type == mavlink.MAV_MISSION_ACCEPTED, (
                f"mission rejected: {mavlink.enums['MAV_MISSION_RESULT'][m.type].name}; "
                f"{[s.text for s in vehicle.statustexts]}")
            assert answered == set(range(n)), f"ACK before all items were requested: {sorted(answered)}"
            return n
    raise AssertionError(f"wp load: no MISSION_ACK within {timeout_s} s (answered {len(answered)} of {n})")


def fly_waypoints_file(root: Path, name: str, waypoints: Path, scenario: str = "ground-start",
                       overrides: tuple[str, ...] = (), helix: Helix = HELIX) -> Flight:
    """Start a stack, ``wp load`` the file, AUTO + arm (the mission's NAV_TAKEOFF takes off), wait
    for mission complete, landed and disarmed; stop the stack."""
    out = root / name
    out.mkdir(parents=True, exist_ok=True)
    with ProcessManager(out / "proc-logs") as manager:
        t0 = time.monotonic()
        stack = SimVehicle(manager, out / "stack", scenario, overrides=overrides)
        try:
            v = connect(stack.connect_string, timeout_s=30.0)
            try:
                n = wp_load(v, waypoints)
                v.set_mode("AUTO")
                v.arm_when_ready()
                state = {"landed_since": None, "disarm_sent": False}

                def done() -> bool:
                    mc = v.mission_current()
                    complete = mc is not None and mc.mission_state == MISSION_STATE_COMPLETE
                    landed = v.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND
                    if complete and landed and v.armed:  # as gcs-helix: disarm if it does not itself
                        now = time.monotonic()
                        state["landed_since"] = state["landed_since"] or now
                        if now - state["landed_since"] > 5.0 and not state["disarm_sent"]:
                            state["disarm_sent"] = True
                            v.disarm()
                    return complete and landed and not v.armed

                v.wait_for(done, FLIGHT_WALL_LIMIT_S, "mission complete, landed and disarmed")
                reached = sorted(v.reached_seqs())
            finally:
                v.close()
            flight = _finish(name, out, stack, t0, {"items": n, "reached": reached,
                                                    "texts": [s.text for s in v.statustexts]}, helix)
        finally:
            stack.stop(check=False)
    return flight


# ---------------------------------------------------------------------------------------------
# Fixtures: one flight each, shared by the tests that read it
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def e2e_root(tmp_path_factory) -> Path:
    """Flights' output (tlogs, figures, stack logs): a pytest temp dir, or ``$E2E_OUT/<time>`` to keep
    them (pytest prunes old temp dirs, also those of concurrent pytest runs)."""
    keep = os.environ.get("E2E_OUT")
    if keep:
        root = Path(keep) / time.strftime("e2e-helix-%Y%m%d-%H%M%S")
        root.mkdir(parents=True, exist_ok=False)
        return root
    return tmp_path_factory.mktemp("e2e-helix")


@pytest.fixture(scope="module")
def nominal(e2e_root) -> Flight:
    return fly_gcs_helix(e2e_root, "nominal", "ground-start")


@pytest.fixture(scope="module")
def wpl_a(e2e_root, nominal) -> Flight:
    return fly_waypoints_file(e2e_root, "wpl_a", nominal.out_dir / "helix.waypoints")


# ---------------------------------------------------------------------------------------------
# 1. Tracking through MAVLink
# ---------------------------------------------------------------------------------------------

#: ground-start thresholds. Measured (truth.csv, seed 0, 2026-12-13, gcs-helix, 3 runs): RMS
#: 0.72-0.78 cm, max 1.86-1.9 cm. Target (issue 6): RMS <= 2 cm (met). Max: measured + ~60 %.
NOMINAL_RMS_MAX_M = 0.02
NOMINAL_MAX_MAX_M = 0.03

#: ground-disturbed thresholds. Measured (truth.csv, seed 0, gcs-helix, 2 runs): RMS 0.86 / 0.85 cm,
#: max 3.34 / 2.06 cm (the 3 m/s gust at simulated t = 20 s meets the helix at a wall-clock-dependent
#: point of it). Target: RMS <= 4 cm (met). Max: the larger measured + ~80 %.
DISTURBED_RMS_MAX_M = 0.04
DISTURBED_MAX_MAX_M = 0.06


@pytest.mark.timeout(1 * TEST_TIMEOUT_PER_FLIGHT_S)
def test_helix_ground_start_tracking(nominal):
    s = nominal.figures
    assert s["helix_window_valid"], f"the flight did not fly the helix: {s}"
    assert s["start_point_miss_m"] < 0.05 and s["end_point_miss_m"] < 0.05, s
    assert s["helix_window_s"] == pytest.approx(HELIX.duration_s, abs=3.0), s
    assert s["rms_distance_m"] <= NOMINAL_RMS_MAX_M, _fmt(s)
    assert s["max_distance_m"] <= NOMINAL_MAX_MAX_M, _fmt(s)
    # gcs-helix's own figure (SIM_STATE at 25 Hz, degE7) agrees with the truth log's
    summary = json.loads((nominal.out_dir / "summary.json").read_text())
    print(f"\n[e2e] gcs-helix summary.json (SIM_STATE, 25 Hz): RMS {100 * summary['rms_distance_m']:.2f} cm, "
          f"max {100 * summary['max_distance_m']:.2f} cm; truth.csv: {_fmt(s)}")
    assert summary["source"] == "SIM_STATE" and summary["helix_window_valid"], summary
    assert summary["rms_distance_m"] == pytest.approx(s["rms_distance_m"], abs=0.003), (summary, _fmt(s))
    assert summary["max_distance_m"] == pytest.approx(s["max_distance_m"], abs=0.006), (summary, _fmt(s))


@pytest.mark.timeout(1 * TEST_TIMEOUT_PER_FLIGHT_S)
def test_helix_ground_disturbed_tracking(e2e_root):
    flight = fly_gcs_helix(e2e_root, "disturbed", "ground-disturbed")
    s = flight.figures
    assert s["helix_window_valid"], f"the flight did not fly the helix: {s}"
    assert s["helix_window_s"] == pytest.approx(HELIX.duration_s, abs=3.0), s
    assert s["rms_distance_m"] <= DISTURBED_RMS_MAX_M, _fmt(s)
    assert s["max_distance_m"] <= DISTURBED_MAX_MAX_M, _fmt(s)


# ---------------------------------------------------------------------------------------------
# 5. The tlog parses with pymavlink; the figures exist
# ---------------------------------------------------------------------------------------------

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.mark.timeout(1 * TEST_TIMEOUT_PER_FLIGHT_S)
def test_tlog_parses_and_plots_exist(nominal):
    tlog = nominal.out_dir / "helix.tlog"
    assert tlog.is_file() and tlog.stat().st_size > 10_000, tlog
    log = mavutil.mavlink_connection(str(tlog))
    counts: dict[str, int] = {}
    stamps = []
    system_time = []  # (vehicle wall clock at send, tlog stamp)
    while True:
        m = log.recv_msg()
        if m is None:
            break
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        stamps.append(m._timestamp)
        if m.get_type() == "SYSTEM_TIME":
            system_time.append((m.time_unix_usec * 1e-6, m._timestamp))
    log.close()
    total = sum(counts.values())
    assert counts.get("BAD_DATA", 0) == 0, f"{counts.get('BAD_DATA')} unparsable frames of {total}"
    for t in ("HEARTBEAT", "SIM_STATE", "LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED",
              "MISSION_ITEM_INT", "MISSION_ACK", "COMMAND_ACK", "MISSION_ITEM_REACHED", "MISSION_CURRENT"):
        assert counts.get(t, 0) > 0, f"no {t} in the tlog: {counts}"
    # the 25 Hz recording of a ~90 s flight
    assert counts["SIM_STATE"] > 25 * 60, counts
    # timestamps: wall clock (s since the epoch) of this run, non-decreasing. Judged by events, not
    # by a ratio of durations (a busy machine stretches the stack start more than the flight):
    # every stamp lies within the run, and each SYSTEM_TIME was recorded no earlier than the
    # vehicle sent it (its time_unix_usec, the same machine's clock)
    st = np.array(stamps)
    t_start, t_end = nominal.unix_span
    assert t_start - 1.0 <= st[0] and st[-1] <= t_end + 1.0, (st[0], st[-1], nominal.unix_span)
    assert np.all(np.diff(st) >= -1e-3), np.diff(st).min()
    assert len(system_time) >= 10, counts.get("SYSTEM_TIME")
    late = min(rec - sent for sent, rec in system_time)
    assert late >= -1e-3, f"a SYSTEM_TIME recorded {-late:.3f} s before the vehicle sent it"
    # the CSV
    with open(nominal.out_dir / "helix.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) > 4 * 25 * 60 and {r["msg"] for r in rows} >= {"SIM_STATE", "LOCAL_POSITION_NED"}
    # the figures
    for name in ("fig3_helix_3d.png", "fig4_xyz.png", "tracking_error.png"):
        p = nominal.out_dir / name
        assert p.is_file(), f"{name} missing"
        data = p.read_bytes()
        assert data[:8] == PNG_SIGNATURE, f"{name} is not a PNG"
        assert data[12:16] == b"IHDR"
        width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        assert 400 <= width <= 4000 and 300 <= height <= 4000, (name, width, height)
        assert 20_000 <= len(data) <= 5_000_000, (name, len(data))
        print(f"[e2e] {name}: {width}x{height}, {len(data)} bytes")
    print(f"[e2e] tlog: {total} messages, {len(counts)} types")


# ---------------------------------------------------------------------------------------------
# 2. The .waypoints file through MAVProxy-style ``wp load`` flies the same path
# ---------------------------------------------------------------------------------------------

#: Same-path tolerances. The two flights differ on purpose in how they start (gcs-helix: GUIDED
#: takeoff, then MISSION_START from the hover; here: AUTO + arm flies the file's NAV_TAKEOFF), so
#: they are compared as paths: every truth sample of the wp-load flight's helix window against the
#: nearest point of the gcs-helix flight's helix-window track (250 Hz, ~2 mm apart), plus the
#: distance-to-helix figures and the helix time. Measured (2026-12-13, 3 pairs): path-to-path RMS
#: 11.4-12.1 mm, max 29.6-32.8 mm, mean offset 3.1-4.6 mm (south, some west); RMS to the helix
#: 0.69-0.78 cm (gcs-helix) vs 0.89-0.97 cm (wp load); helix window 61.2-61.5 vs 61.3-61.9 s.
#: Where that comes from (measured): MAVProxy's int() truncation of degE7 moves each waypoint 0..1 count (up to 1.1 cm north) where
#: gcs-helix rounds, a per-waypoint step pattern that alone makes 7.0 mm RMS / 17.4 mm max
#: path difference and +0.15..0.2 cm RMS to the helix (a rounding wp load flies 0.77 cm); and
#: gcs-helix's own run-to-run spread (its takeoff and mission start land at wall-clock-dependent
#: frames) is 7.2 mm RMS / 18.4 mm max path-to-path between two identical runs.
SAME_PATH_RMS_TOL_M = 0.02
SAME_PATH_MAX_TOL_M = 0.05
SAME_PATH_MEAN_OFFSET_TOL_M = 0.01
SAME_PATH_RMS_FIGURE_TOL_M = 0.005
SAME_PATH_HELIX_TIME_TOL_S = 1.0


def path_to_path(a: Flight, b: Flight) -> dict:
    """Distance from each helix-window truth sample of ``b`` to the nearest one of ``a``."""
    from scipy.spatial import cKDTree

    pa = a.truth.pos_m[slice(*a.figures["window_index"])]
    pb = b.truth.pos_m[slice(*b.figures["window_index"])]
    d, idx = cKDTree(pa).query(pb)
    return {"rms_m": float(np.sqrt(np.mean(d**2))), "max_m": float(d.max()),
            "mean_offset_m": (pb - pa[idx]).mean(axis=0)}


@pytest.mark.timeout(2 * TEST_TIMEOUT_PER_FLIGHT_S)
def test_waypoints_file_via_mavwp_flies_the_same_path(nominal, wpl_a):
    wp_text = (nominal.out_dir / "helix.waypoints").read_text().splitlines()
    assert wp_text[0] == "QGC WPL 110"
    home_row = wp_text[1].split("\t")
    assert home_row[:4] == ["0", "1", "0", "16"], f"home row: {home_row}"  # seq 0, current, GLOBAL, NAV_WAYPOINT
    assert wpl_a.info["items"] == len(wp_text) - 1
    # every NAV item after the (dropped) home row reached: takeoff, 121 helix points, land
    assert set(range(2, wpl_a.info["items"])) <= set(wpl_a.info["reached"]), wpl_a.info["reached"]
    s_api, s_wp = nominal.figures, wpl_a.figures
    assert s_wp["helix_window_valid"], s_wp
    assert s_wp["rms_distance_m"] <= NOMINAL_RMS_MAX_M and s_wp["max_distance_m"] <= NOMINAL_MAX_MAX_M, _fmt(s_wp)
    assert abs(s_wp["rms_distance_m"] - s_api["rms_distance_m"]) <= SAME_PATH_RMS_FIGURE_TOL_M, (_fmt(s_api), _fmt(s_wp))
    assert abs(s_wp["helix_window_s"] - s_api["helix_window_s"]) <= SAME_PATH_HELIX_TIME_TOL_S, (_fmt(s_api), _fmt(s_wp))
    c = path_to_path(nominal, wpl_a)
    off = c["mean_offset_m"]
    print(f"\n[e2e] wp load vs gcs-helix: path-to-path RMS {1e3 * c['rms_m']:.1f} mm, max {1e3 * c['max_m']:.1f} mm, "
          f"mean offset E/N/U {1e3 * off[0]:.1f}/{1e3 * off[1]:.1f}/{1e3 * off[2]:.1f} mm; gcs-helix {_fmt(s_api)}; "
          f"wp load {_fmt(s_wp)}")
    assert c["rms_m"] <= SAME_PATH_RMS_TOL_M and c["max_m"] <= SAME_PATH_MAX_TOL_M, c
    assert float(np.linalg.norm(off)) <= SAME_PATH_MEAN_OFFSET_TOL_M, c


# ---------------------------------------------------------------------------------------------
# 3. Lockstep determinism
# ---------------------------------------------------------------------------------------------
#
# Finding: two lockstep runs with the same seed and the same GCS commands are NOT bit-identical
# frame for frame, and cannot be as the stack is built: a GCS command takes effect in whichever
# plant frame the autopilot is at when the MAVLink bytes arrive, which is wall-clock scheduling
# (process start-up, OS scheduling, the GCS's own timers). Measured: arming landed at t = 2.844 s
# and 2.704 s (35 frames apart) in two identical runs; with gcs-helix (arm, then takeoff, then
# mission start: three such commands) the helix started 0.5-1.4 s apart. Everything up to the
# first command is identical (truth and the EKF's estimates, which see the seeded sensor noise).
# After it, the flight is the same program run on a different stretch of the seeded noise stream
# (noise is drawn per plant frame from t = 0, so a shifted arming meets other samples), which moves
# the path by millimetres. With the sensor noise set to zero the remaining difference is the
# arming frame alone, and the helix is flown again to hundredths of a millimetre: see
# test_lockstep_determinism_noise_free.

#: Same seed, noisy sensors, aligned at arming (best shift +-5 frames). Measured (3 pairs, full
#: helix, 2026-12-13; arming 0.11 / 0.14 / 1.16 s apart): over the helix window max 5.6 / 8.1 /
#: 23.9 mm, RMS 2.2 / 2.7 / 10.9 mm; whole flight max 34 / 8 / 45 mm (at lift-off or touchdown,
#: where ground contact amplifies small differences). No phase drift along the helix (the best
#: shift is the same in every sixth of it) and no mean offset: the difference is the sensor-noise
#: realisation, and it grows with the arming gap because the IMU bias random walks (and the EKF's
#: bias estimates) are slow: runs armed close together see nearly the same slow error. So these are
#: levels, not "< 1 mm". Thresholds: helix max 4 cm, RMS 2 cm, whole flight 10 cm.
DETERMINISM_NOISY_HELIX_MAX_DIFF_M = 0.04
DETERMINISM_NOISY_HELIX_RMS_DIFF_M = 0.02
DETERMINISM_NOISY_MAX_DIFF_M = 0.10
#: Noise-free sensors, aligned at arming (best shift +-5 frames: in one of three pairs the mission
#: clock sat one frame, 4 ms = 2 mm along the helix, off the first spinning-rotor frame). Measured
#: (3 pairs): over the helix window max 0.030 / 0.068 mm, RMS 0.008 / 0.016 mm; whole flight max
#: 12.6 / 0.17 mm, at lift-off. The lift-off difference was large when the arming frames were 103
#: frames apart (not a multiple of 5, so a different phase against the 50 Hz outer MPC) and small
#: at 250 frames apart (same phase); the EKF's ground alignment also ran for different times. It
#: decays to micrometres by the time the helix starts. Thresholds: helix 0.25 mm (the "< 1 mm"
#: goal), whole flight 3 cm.
DETERMINISM_NOISE_FREE_HELIX_MAX_DIFF_M = 2.5e-4
DETERMINISM_NOISE_FREE_MAX_DIFF_M = 0.03

#: Zero sensor noise and biases (plant), the EKF's noise model from [estimator] instead.
NOISE_FREE = (
    "sensors.imu.gyro_noise_rad_s=0", "sensors.imu.gyro_bias_initial_rad_s=0",
    "sensors.imu.gyro_bias_walk_rad_s_sqrt_s=0", "sensors.imu.accel_noise_m_s2=0",
    "sensors.imu.accel_bias_initial_m_s2=0", "sensors.imu.accel_bias_walk_m_s2_sqrt_s=0",
    "sensors.position.noise_m=0", "sensors.heading.noise_rad=0", "estimator.noise_source=estimator",
)
SHORT_HELIX = Helix(10.0, 1.0)


def _estimates(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, [x, y, z, vx, vy, vz]) of the autopilot's estimate log (autopilot-0.csv, 50 Hz)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t_s"]) for r in rows])
    x = np.array([[float(r[k]) for k in ("x", "y", "z", "vx", "vy", "vz")] for r in rows])
    return t, x


#: Frames searched around the arming alignment (the mission clock can sit one frame off the first
#: spinning-rotor frame; see the thresholds' comment).
ALIGN_SEARCH_FRAMES = 5


def compare_from_arming(a: Flight, b: Flight) -> dict:
    """Truth difference frame by frame, b aligned to a at the arming frame (rotor spin-up) plus the
    shift within +-ALIGN_SEARCH_FRAMES that minimises the RMS over a's helix window; and whether
    everything before arming (truth, the EKF's estimates) is bit-identical."""
    ta, tb = a.truth, b.truth
    ia, ib = ta.spin_up_index(), tb.spin_up_index()
    i0, i1 = a.figures["window_index"]
    best = None
    for shift in range(-ALIGN_SEARCH_FRAMES, ALIGN_SEARCH_FRAMES + 1):
        j0 = ib + shift
        n = min(len(ta.t_s) - ia, len(tb.t_s) - j0)
        d = np.linalg.norm(ta.pos_m[ia:ia + n] - tb.pos_m[j0:j0 + n], axis=1)
        w = d[max(0, i0 - ia):max(1, min(n, i1 - ia))]
        key = float(np.sqrt(np.mean(w**2)))
        if best is None or key < best[0]:
            best = (key, shift, d, w)
    _, shift, d, w = best
    pre = min(ia, ib)
    ea_t, ea = _estimates(a.out_dir / "stack" / "autopilot-0.csv")
    eb_t, eb = _estimates(b.out_dir / "stack" / "autopilot-0.csv")
    t_arm = min(ta.t_s[ia], tb.t_s[ib])
    k = min(int(np.searchsorted(ea_t, t_arm)), int(np.searchsorted(eb_t, t_arm)))
    k_max = int(np.argmax(d))
    out = {
        "arm_t_s": (float(ta.t_s[ia]), float(tb.t_s[ib])), "shift_frames": shift, "frames": int(len(d)),
        "max_m": float(d.max()), "max_at_s_after_arming": round(k_max * (ta.t_s[1] - ta.t_s[0]), 3),
        "rms_m": float(np.sqrt(np.mean(d**2))),
        "helix_max_m": float(w.max()), "helix_rms_m": float(np.sqrt(np.mean(w**2))),
        "first_diff_frame": int(np.argmax(d > 0)) if np.any(d > 0) else None,
        "truth_identical_before_arming": bool(np.array_equal(ta.pos_m[:pre], tb.pos_m[:pre])),
        "estimates_identical_before_arming": bool(k > 10 and np.array_equal(ea_t[:k], eb_t[:k])
                                                  and np.array_equal(ea[:k], eb[:k])),
        "estimate_rows_before_arming": k,
    }
    print(f"\n[e2e] determinism {a.name} vs {b.name}: armed at t = {out['arm_t_s'][0]:.3f} / "
          f"{out['arm_t_s'][1]:.3f} s, aligned there {shift:+d} frames; helix window max "
          f"{1e3 * out['helix_max_m']:.4f} mm, RMS {1e3 * out['helix_rms_m']:.4f} mm; whole flight from arming "
          f"({len(d)} frames) max {1e3 * out['max_m']:.4f} mm ({out['max_at_s_after_arming']} s after arming), "
          f"RMS {1e3 * out['rms_m']:.4f} mm; first difference {out['first_diff_frame']} frames after arming; "
          f"identical before arming: truth {out['truth_identical_before_arming']}, estimates "
          f"{out['estimates_identical_before_arming']} ({k} rows at 50 Hz)")
    return out


@pytest.mark.timeout(3 * TEST_TIMEOUT_PER_FLIGHT_S)
def test_lockstep_determinism_same_seed(e2e_root, nominal, wpl_a):
    """Same seed, same file, same commands (wp load, AUTO, arm: the vehicle then takes off, flies
    and lands by itself): the same flown path, compared from each run's arming frame on."""
    wpl_b = fly_waypoints_file(e2e_root, "wpl_b", nominal.out_dir / "helix.waypoints")
    c = compare_from_arming(wpl_a, wpl_b)
    assert c["truth_identical_before_arming"] and c["estimates_identical_before_arming"], c
    assert c["helix_max_m"] <= DETERMINISM_NOISY_HELIX_MAX_DIFF_M, c
    assert c["helix_rms_m"] <= DETERMINISM_NOISY_HELIX_RMS_DIFF_M, c
    assert c["max_m"] <= DETERMINISM_NOISY_MAX_DIFF_M, c
    assert abs(wpl_a.figures["rms_distance_m"] - wpl_b.figures["rms_distance_m"]) <= 0.003, (
        _fmt(wpl_a.figures), _fmt(wpl_b.figures))


@pytest.mark.timeout(1 * TEST_TIMEOUT_PER_FLIGHT_S)
def test_lockstep_determinism_noise_free(e2e_root):
    """With zero sensor noise the arming frame is the only difference left between two runs; the
    flights then agree frame for frame (10 s helix to keep it short)."""
    wp_dir = e2e_root / "short-mission"
    from gcs_tools.helix import main as gcs_helix_main

    assert gcs_helix_main(["--no-fly", "--out", str(wp_dir), "--duration", str(SHORT_HELIX.duration_s)]) == 0
    runs = [fly_waypoints_file(e2e_root, f"noise_free_{k}", wp_dir / "helix.waypoints", overrides=NOISE_FREE,
                               helix=SHORT_HELIX) for k in "ab"]
    c = compare_from_arming(*runs)
    assert c["truth_identical_before_arming"] and c["estimates_identical_before_arming"], c
    assert c["helix_max_m"] <= DETERMINISM_NOISE_FREE_HELIX_MAX_DIFF_M, c
    assert c["max_m"] <= DETERMINISM_NOISE_FREE_MAX_DIFF_M, c
