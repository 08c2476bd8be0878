"""Figures and a summary of a helix flight (``gcs-plot``), from a .tlog or the recorder's CSV.

``gcs-plot FLIGHT.tlog|FLIGHT.csv [--out DIR]`` writes to DIR (default: the input's directory):

* ``fig3_helix_3d.png``  the paper's Fig. 3 style: 3-D flown path against the reference helix;
* ``fig4_xyz.png``       the paper's Fig. 4 style: x, y, z against helix time, flown vs reference
  (Eq. 19) and, when recorded, the autopilot's own reference POSITION_TARGET_LOCAL_NED;
* ``tracking_error.png`` distance to the true continuous helix against time;
* ``fig_prediction_fan.png`` the prediction fan, when the log has the MPC's plans
  (TRAJECTORY_REPRESENTATION_WAYPOINTS in a .tlog, or ``<stem>-plan.csv`` beside a CSV): a top
  view of the reference and the flown path with the plan at :data:`FAN_INSTANTS` instants (the
  middles of equal parts of the helix window), each also in a close-up around the vehicle (its
  estimate LOCAL_POSITION_NED at the plan's time, from which the plan starts, and the estimated
  path 2 s either side: SIM_STATE's 1e-7 degree steps, ~1 cm, would show as stairs at that
  scale), and every plan of the window as a faint fan;
* ``summary.json``       RMS / max / mean distance to the helix in the helix window, flight time.

Frames: MAVLink telemetry is NED (x north, y east, z down); the figures use the paper's ENU frame
(x east, y north, z up, metres around home): x_enu = y_ned, y_enu = x_ned, z_enu = -z_ned.
The flown path is SIM_STATE (simulator truth, lat/lon/alt converted around HOME_POSITION) when
present, else LOCAL_POSITION_NED (the vehicle's estimate, local origin assumed at home).

Time: the vehicle's time_boot_ms (simulated time on a SITL), shifted so that the reference
x(t), y(t), z(t) of Eq. 19 lines up with the flight: t = 0 at ``reference_t0_s``, the median over
the helix window of (sample time - helix time of the sample's nearest helix point). A vehicle
that keeps the paper's timing has a constant phase, so the median is that phase; the summary's
``lag_after_first_waypoint_s`` says how long after reaching the first helix point that is (time
spent accelerating from rest there, typically). The helix parameters (duration, start altitude) come from ``helix.json`` beside
the input when ``gcs-helix`` wrote one, else from ``--duration`` / ``--start-alt``.

Helix window ("between the first and last helix waypoint"): from the sample closest to the first
helix point (1, 0, start_alt) to the sample closest to the last one, the closest approach to the
last point being searched over the whole flight and the one to the first point before it. This
needs no mission bookkeeping, works from a CSV alone, and excludes the take-off transit and the
landing descent (which crosses lower turns of the helix and would otherwise count as "on" it).
Distances are to the continuous helix over 0 <= t <= duration (not to the waypoints, not
time-indexed): the paper's path-tracking error.

Flight time: from the first to the last sample more than 0.1 m above home.

``helix_window_valid`` is false when the log does not contain a flight of this helix (first or
last point missed by more than 0.25 m, or less than half the helix time covered); the numbers are
then not a tracking result.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402

from gcs_tools.helix_path import Helix, distance_to_helix  # noqa: E402
from gcs_tools.plan import Plan, plans_from_tlog  # noqa: E402

AIRBORNE_HEIGHT_M = 0.1
#: The window is marked invalid (``helix_window_valid`` false) when the flight passes farther than
#: this from the helix's first or last point, covers under half the helix time, or has < 10 samples.
WINDOW_MISS_LIMIT_M = 0.25
#: How many plans the prediction fan shows in close-up (evenly spaced over the helix window).
FAN_INSTANTS = 6


@dataclass(frozen=True)
class Track:
    """Time-stamped ENU positions: ``t_s`` (N,) seconds, ``enu_m`` (N, 3) metres."""

    name: str
    t_s: np.ndarray
    enu_m: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class Telemetry:
    """Tracks read from a flight log (None when that message was not recorded)."""

    local: Track | None
    truth: Track | None
    target: Track | None
    time_base: str

    @property
    def flown(self) -> Track | None:
        """SIM_STATE truth if present, else the LOCAL_POSITION_NED estimate."""
        return self.truth if self.truth is not None and len(self.truth) else self.local


def load_rows(path: str | Path) -> Iterable[dict[str, Any]]:
    """CSV rows of a recorder CSV or of a .tlog (converted as the live recorder does)."""
    p = Path(path)
    if p.suffix.lower() in (".tlog", ".bin_tlog"):
        from gcs_tools.record import rows_from_tlog

        return list(rows_from_tlog(p))
    with open(p, newline="") as f:
        return list(csv.DictReader(f))


def _f(v: Any) -> float:
    if v is None or v == "":
        return math.nan
    return float(v)


def telemetry_from_rows(rows: Iterable[dict[str, Any]]) -> Telemetry:
    """Split rows into tracks; time base is t_boot_s when the log has it, else t_recv_s."""
    rows = list(rows)
    use_boot = any(r.get("t_boot_s") not in (None, "") for r in rows)
    key = "t_boot_s" if use_boot else "t_recv_s"
    data: dict[str, list[tuple[float, float, float, float]]] = {}
    for r in rows:
        t = _f(r.get(key))
        e, n, u = _f(r.get("e_m")), _f(r.get("n_m")), _f(r.get("u_m"))
        if math.isnan(t) or math.isnan(e) or math.isnan(n) or math.isnan(u):
            continue
        data.setdefault(r["msg"], []).append((t, e, n, u))

    def track(msg: str, name: str) -> Track | None:
        d = data.get(msg)
        if not d:
            return None
        a = np.array(d, dtype=float)
        order = np.argsort(a[:, 0], kind="stable")
        a = a[order]
        return Track(name, a[:, 0], a[:, 1:])

    return Telemetry(
        local=track("LOCAL_POSITION_NED", "LOCAL_POSITION_NED (estimate)"),
        truth=track("SIM_STATE", "SIM_STATE (truth)"),
        target=track("POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_LOCAL_NED (autopilot reference)"),
        time_base=key,
    )


def helix_window(track: Track, helix: Helix) -> tuple[int, int]:
    """Indices [i0, i1] of the helix window (see the module docstring)."""
    d_end = np.linalg.norm(track.enu_m - helix.end_enu_m, axis=1)
    i1 = int(np.argmin(d_end))
    d_start = np.linalg.norm(track.enu_m[: i1 + 1] - helix.start_enu_m, axis=1)
    i0 = int(np.argmin(d_start))
    return i0, i1


def flight_time_s(track: Track) -> float:
    """Seconds between the first and last sample above :data:`AIRBORNE_HEIGHT_M`."""
    up = np.nonzero(track.enu_m[:, 2] > AIRBORNE_HEIGHT_M)[0]
    if len(up) == 0:
        return 0.0
    return float(track.t_s[up[-1]] - track.t_s[up[0]])


def summarize(tel: Telemetry, helix: Helix) -> dict[str, Any]:
    """RMS / max / mean distance to the helix within the helix window, and timings."""
    tr = tel.flown
    if tr is None or len(tr) < 2:
        raise ValueError("no position samples (LOCAL_POSITION_NED or SIM_STATE) in the log")
    i0, i1 = helix_window(tr, helix)
    d, t_near = distance_to_helix(tr.enu_m[i0 : i1 + 1], helix)
    d = np.atleast_1d(d)
    # time alignment of the reference: median of (sample time - helix time of its nearest point)
    t_ref0 = float(np.median(tr.t_s[i0 : i1 + 1] - np.atleast_1d(t_near)))
    out: dict[str, Any] = {
        "source": "SIM_STATE" if tr is tel.truth else "LOCAL_POSITION_NED",
        "time_base": tel.time_base,
        "rms_distance_m": float(np.sqrt(np.mean(d**2))),
        "max_distance_m": float(np.max(d)),
        "mean_distance_m": float(np.mean(d)),
        "n_samples": int(len(d)),
        "window_start_s": float(tr.t_s[i0]),
        "window_end_s": float(tr.t_s[i1]),
        "helix_window_s": float(tr.t_s[i1] - tr.t_s[i0]),
        "helix_nominal_s": helix.duration_s,
        "reference_t0_s": t_ref0,
        "lag_after_first_waypoint_s": t_ref0 - float(tr.t_s[i0]),
        "start_point_miss_m": float(np.linalg.norm(tr.enu_m[i0] - helix.start_enu_m)),
        "end_point_miss_m": float(np.linalg.norm(tr.enu_m[i1] - helix.end_enu_m)),
        "flight_time_s": flight_time_s(tr),
        "helix_window_valid": True,
        "helix": {"duration_s": helix.duration_s, "start_alt_m": helix.start_alt_m,
                  **({"phase_deg": helix.phase_deg} if helix.phase_deg else {})},
    }
    miss = max(out["start_point_miss_m"], out["end_point_miss_m"])
    if miss > WINDOW_MISS_LIMIT_M or len(d) < 10 or out["helix_window_s"] < 0.5 * helix.duration_s:
        out["helix_window_valid"] = False  # the flight did not fly this helix (or not all of it)
    if tr is tel.truth and tel.local is not None and len(tel.local) > 1:
        m = (tel.local.t_s >= tr.t_s[i0]) & (tel.local.t_s <= tr.t_s[i1])
        if m.any():
            de = np.atleast_1d(distance_to_helix(tel.local.enu_m[m], helix)[0])
            out["estimate_rms_distance_m"] = float(np.sqrt(np.mean(de**2)))
    return out


def plans_from_csv(path: str | Path) -> list[Plan]:
    """The plans of a plan CSV (``gcs_tools.record.PlanCsvWriter``), in file order."""
    by_t: dict[str, list[dict[str, str]]] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            by_t.setdefault(r["t_plan_s"], []).append(r)
    plans = []
    for t, rows in by_t.items():
        rows.sort(key=lambda r: int(r["point"]))
        pos = np.array([[_f(r["x_ned_m"]), _f(r["y_ned_m"]), _f(r["z_ned_m"])] for r in rows])
        vel = np.array([[_f(r["vx_ned_m_s"]), _f(r["vy_ned_m_s"]), _f(r["vz_ned_m_s"])] for r in rows])
        plans.append(Plan(float(t), pos, vel, np.array([_f(r["yaw_rad"]) for r in rows])))
    return plans


def load_plans(path: str | Path) -> list[Plan]:
    """The MPC's plans of a flight log: from a .tlog itself, or ``<stem>-plan.csv`` beside a CSV
    (empty when the log has none: a vehicle that does not send them)."""
    p = Path(path)
    if p.suffix.lower() in (".tlog", ".bin_tlog"):
        return plans_from_tlog(p)
    side = p.with_name(p.stem + "-plan.csv")
    return plans_from_csv(side) if side.is_file() else []


def fan_instants(plans: list[Plan], t0_s: float, t1_s: float, n: int = FAN_INSTANTS) -> list[Plan]:
    """``n`` plans made in [t0_s, t1_s] (vehicle s): the nearest to the middles of ``n`` equal
    parts of the window (fewer when the window holds fewer plans), in time order. The middles
    keep the instants off the window's ends (the arrival at the first point, the stop at the last)."""
    inside = [p for p in plans if t0_s <= p.t_s <= t1_s]
    if not inside or n <= 0:
        return []
    ts = np.array([p.t_s for p in inside])
    middles = t0_s + (np.arange(n) + 0.5) * (t1_s - t0_s) / n
    picks = sorted({int(np.argmin(np.abs(ts - t))) for t in middles})
    return [inside[i] for i in picks]


def _at(track: Track, t_s: float) -> np.ndarray:
    """The track's position (ENU m) at ``t_s``, interpolated per axis."""
    return np.array([np.interp(t_s, track.t_s, track.enu_m[:, k]) for k in range(3)])


def make_fan_figure(tel: Telemetry, plans: list[Plan], helix: Helix, summary: dict[str, Any],
                    path: Path, n: int = FAN_INSTANTS) -> dict[str, Any] | None:
    """Write the prediction fan (see the module docstring) to ``path``; returns what it shows
    (the instants, points per plan, the plans in the window) or None when the window holds no plan."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = tel.flown
    assert tr is not None
    t0, t1 = summary["window_start_s"], summary["window_end_s"]
    window = [p for p in plans if t0 <= p.t_s <= t1]
    picks = fan_instants(plans, t0, t1, n)
    if not picks:
        return None
    origin_track = tel.local if tel.local is not None and len(tel.local) > 1 else tr
    ref = helix.position_enu_m(np.linspace(0.0, helix.duration_s, 2000))
    cols = min(len(picks), 3)
    rows = 1 + (len(picks) + cols - 1) // cols
    fig = plt.figure(figsize=(4.0 * cols + 1.0, 4.2 * rows))
    gs = fig.add_gridspec(rows, cols, height_ratios=[1.6] + [1.0] * (rows - 1))
    ax = fig.add_subplot(gs[0, :])
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.0, label="reference helix (Eq. 19)")
    ax.plot(tr.enu_m[:, 0], tr.enu_m[:, 1], color="tab:blue", lw=0.9, label=f"flown ({summary['source']})")
    for k, p in enumerate(window):
        e = p.enu_m
        ax.plot(e[:, 0], e[:, 1], color="tab:orange", lw=0.6, alpha=0.35,
                label="every plan in the helix window" if k == 0 else None)
    for k, p in enumerate(picks):
        o = _at(origin_track, p.t_s)
        ax.annotate(str(k + 1), o[:2], textcoords="offset points", xytext=(6, 6), fontsize=9, color="tab:red")
        ax.plot([o[0]], [o[1]], "o", color="tab:red", ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(f"Prediction fan: the outer MPC's plan ({len(window)} plans of {len(picks[0])} points "
                 "in the helix window), top view")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(True, alpha=0.3)
    for k, p in enumerate(picks):
        a = fig.add_subplot(gs[1 + k // cols, k % cols])
        e = p.enu_m
        o = _at(origin_track, p.t_s)
        span = max(0.05, 1.5 * float(np.max(np.linalg.norm(e[:, :2] - o[:2], axis=1))))
        near = np.linalg.norm(ref[:, :2] - o[:2], axis=1) < 3 * span
        a.plot(ref[near, 0], ref[near, 1], "k--", lw=1.0)
        m = (origin_track.t_s >= p.t_s - 2.0) & (origin_track.t_s <= p.t_s + 2.0)
        a.plot(origin_track.enu_m[m, 0], origin_track.enu_m[m, 1], color="tab:cyan", lw=1.0,
               label="estimated path, 2 s either side")
        a.plot([o[0], *e[:, 0]], [o[1], *e[:, 1]], "-", color="tab:orange", lw=1.2)
        a.plot(e[:, 0], e[:, 1], "o", color="tab:orange", ms=4, label=f"plan ({len(p)} points)")
        a.plot([o[0]], [o[1]], "o", color="tab:red", ms=5, label="vehicle (estimate) at plan time")
        a.set_xlim(o[0] - span, o[0] + span)
        a.set_ylim(o[1] - span, o[1] + span)
        a.set_aspect("equal")
        a.set_title(f"{k + 1}: t = {p.t_s - summary['reference_t0_s']:.1f} s, z {e[-1, 2]:.2f} m", fontsize=9)
        a.tick_params(labelsize=7)
        a.grid(True, alpha=0.3)
        if k == 0:
            a.legend(loc="best", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"plans_in_window": len(window), "points_per_plan": len(picks[0]),
            "instants_s": [round(p.t_s - summary["reference_t0_s"], 3) for p in picks]}


def _helix_from_metadata(path: Path) -> Helix | None:
    for cand in (path.with_suffix(".json"), path.parent / "helix.json"):
        if cand.is_file():
            try:
                h = json.loads(cand.read_text())["helix"]
                return Helix(float(h["duration_s"]), float(h["start_alt_m"]), float(h.get("phase_deg", 0.0)))
            except (KeyError, ValueError, TypeError):
                continue
    return None


def make_figures(tel: Telemetry, helix: Helix, out_dir: Path, summary: dict[str, Any]) -> dict[str, Path]:
    """Write the three PNG figures; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = tel.flown
    assert tr is not None
    t0 = summary["reference_t0_s"]
    t1 = summary["window_end_s"]
    tw0 = summary["window_start_s"]
    th = np.linspace(0.0, helix.duration_s, 2000)
    ref = helix.position_enu_m(th)
    files: dict[str, Path] = {}

    # Fig. 3: 3-D path
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(111, projection="3d")
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.2, label="reference helix (Eq. 19)")
    ax.plot(tr.enu_m[:, 0], tr.enu_m[:, 1], tr.enu_m[:, 2], "-", color="tab:blue", lw=1.0,
            label=f"flown ({summary['source']})")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title("Helicoidal path tracking")
    ax.legend(loc="upper left", fontsize=8)
    files["fig3"] = out_dir / "fig3_helix_3d.png"
    fig.tight_layout()
    fig.savefig(files["fig3"], dpi=110)
    plt.close(fig)

    # Fig. 4: x, y, z against time
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    labels = ("x east (m)", "y north (m)", "z up (m)")
    for k in range(3):
        a = axs[k]
        a.plot(th, ref[:, k], "k--", lw=1.2, label="reference (Eq. 19)")
        a.plot(tr.t_s - t0, tr.enu_m[:, k], color="tab:blue", lw=1.0, label=f"flown ({summary['source']})")
        if tel.target is not None and len(tel.target):
            a.plot(tel.target.t_s - t0, tel.target.enu_m[:, k], color="tab:orange", lw=0.8, alpha=0.8,
                   label="autopilot reference (POSITION_TARGET_LOCAL_NED)")
        a.set_ylabel(labels[k])
        a.grid(True, alpha=0.3)
    axs[0].legend(loc="best", fontsize=8)
    axs[0].set_title("Translational position (x, y, z)")
    axs[-1].set_xlabel("helix time t (s), reference aligned to the flight's median phase")
    files["fig4"] = out_dir / "fig4_xyz.png"
    fig.tight_layout()
    fig.savefig(files["fig4"], dpi=110)
    plt.close(fig)

    # tracking error
    d, _ = distance_to_helix(tr.enu_m, helix)
    d = np.atleast_1d(d)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(tr.t_s - t0, 100 * d, color="0.6", lw=0.8, label="whole flight")
    w = (tr.t_s >= tw0) & (tr.t_s <= t1)
    ax.plot(tr.t_s[w] - t0, 100 * d[w], color="tab:red", lw=1.0, label="helix window")
    ax.axhline(100 * summary["rms_distance_m"], color="k", ls=":",
               label=f"RMS {100 * summary['rms_distance_m']:.2f} cm")
    ax.set_xlabel("helix time t (s)")
    ax.set_ylabel("distance to the helix (cm)")
    ax.set_title("Tracking error (distance to the continuous helix)")
    top = 100 * max(summary["max_distance_m"] * 2.0, 1e-3)
    ax.set_ylim(0, top)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    files["tracking_error"] = out_dir / "tracking_error.png"
    fig.tight_layout()
    fig.savefig(files["tracking_error"], dpi=110)
    plt.close(fig)
    return files


def make_report(path: str | Path, out_dir: str | Path | None = None, helix: Helix | None = None) -> dict[str, Any]:
    """Read a log, write the figures and ``summary.json``; returns the summary."""
    p = Path(path)
    out = Path(out_dir) if out_dir is not None else p.parent
    out.mkdir(parents=True, exist_ok=True)
    if helix is None:
        helix = _helix_from_metadata(p) or Helix()
    tel = telemetry_from_rows(load_rows(p))
    summary = summarize(tel, helix)
    files = make_figures(tel, helix, out, summary)
    plans = load_plans(p)
    if plans:
        fan = make_fan_figure(tel, plans, helix, summary, out / "fig_prediction_fan.png")
        if fan is not None:
            files["prediction_fan"] = out / "fig_prediction_fan.png"
            summary["prediction_fan"] = fan
    summary["input"] = str(p)
    summary["files"] = {k: str(v) for k, v in files.items()}
    sp = out / "summary.json"
    summary["files"]["summary"] = str(sp)
    sp.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="gcs-plot", description="Paper-style figures of a helix flight.")
    ap.add_argument("input", help="a .tlog or the CSV written by gcs-record / gcs-helix --out")
    ap.add_argument("--out", default=None, help="output directory (default: beside the input)")
    ap.add_argument("--duration", type=float, default=None, help="helix duration, s (default: helix.json or 60)")
    ap.add_argument("--start-alt", type=float, default=None, help="helix start altitude, m (default: helix.json or 1)")
    ap.add_argument("--phase-deg", type=float, default=None, help="helix phase, deg (default: helix.json or 0)")
    a = ap.parse_args(argv)
    p = Path(a.input)
    if not p.is_file():
        print(f"gcs-plot: error: no such file {p}", file=sys.stderr)
        return 1
    base = _helix_from_metadata(p) or Helix()
    helix = Helix(a.duration if a.duration is not None else base.duration_s,
                  a.start_alt if a.start_alt is not None else base.start_alt_m,
                  a.phase_deg if a.phase_deg is not None else base.phase_deg)
    try:
        s = make_report(p, a.out, helix)
    except ValueError as e:
        print(f"gcs-plot: error: {e}", file=sys.stderr)
        return 1
    for k, v in s["files"].items():
        print(f"{k}: {v}")
    if not s["helix_window_valid"]:
        print("gcs-plot: warning: the flight does not cover the helix (missed its first/last point by "
              f"{max(s['start_point_miss_m'], s['end_point_miss_m']):.2f} m); the figures and numbers are not "
              "a tracking result", file=sys.stderr)
    print(f"rms {100 * s['rms_distance_m']:.2f} cm, max {100 * s['max_distance_m']:.2f} cm "
          f"({s['source']}, {s['n_samples']} samples, flight {s['flight_time_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
