"""Fly a fleet on phase-shifted helices at once: ``gcs-fleet`` / ``python -m gcs_tools.fleet``.

The ground-station side of ``sim-vehicle --count N`` (docs/fleet.md)::

    sim-vehicle --count 3 --speedup max                  # terminal 1: instances 0, 1, 2
    gcs-fleet --count 3 --out output/fleet               # terminal 2: fly all three
    gcs-fleet --count 3 --launch --out output/fleet      # or both in one command

Vehicle ``k`` (``k = 0 .. N-1``, instance ``I = B + k`` with ``--base-instance B``) is reached on
its TCP endpoint ``tcp:127.0.0.1:5760 + 10 I`` (or the k-th ``--connect``) and flies the paper's
helix (Eq. 19) around **its own home** with a phase of ``360 k / N`` degrees (``--phase-step-deg``):
the start point rotated about home, so the vehicles are spread along their helices. Every vehicle
is flown by :func:`gcs_tools.helix.fly_helix` (exactly what ``gcs-helix --instance I --phase-deg
P`` does) in its own thread, all at once; each is recorded and plotted on its own in
``DIR/vehicle-<I>/`` (``helix.tlog``, ``helix.csv``, mission files, ``gcs-plot``'s figures and
``summary.json``), and all together in ``DIR``:

* ``fleet_3d.png``  every flown path and its reference helix in one 3-D figure, in a common ENU
  frame: metres from vehicle 0's home (each vehicle's HOME_POSITION), x east, y north, z up;
* ``fleet_xyz.png`` x, y, z (the same frame) against each vehicle's helix time (its reference
  aligned to its flight as ``gcs-plot`` does), flown and reference;
* ``summary.json`` per vehicle: instance, system id, home, offset in the common frame, phase,
  RMS / max distance to its own helix in its helix window, whether the window is valid, and
  the exit status of its flight.

No vehicle is commanded on another's link: each link's commands carry that vehicle's system id
(pymavlink's target from its heartbeat), and two links answering with the same system id are
refused before anything is flown (two vehicles with one id would cross-talk on a shared GCS).

Exit status: 0 every vehicle completed its mission, landed and disarmed; otherwise the status of
the first vehicle that failed, as ``gcs-helix`` numbers them (2 no vehicle / link lost, 3 arming
refused, 4 mission rejected, 5 command failed, 1 anything else).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402

from gcs_tools.api import GcsError, Home, NoHeartbeat, Vehicle, connect  # noqa: E402
from gcs_tools.geodesy import latlon_to_enu  # noqa: E402
from gcs_tools.helix import DEFAULT_SPACING_S, ExitError, FlightOptions, fly_helix, instance_connect  # noqa: E402
from gcs_tools.helix_path import Helix  # noqa: E402
from gcs_tools.link import add_signing_arguments, signing_key  # noqa: E402


def phases_deg(count: int, step_deg: float | None = None, offset_deg: float = 0.0) -> list[float]:
    """Helix phase (deg) of each vehicle: ``offset + k * step``, step 360 / count by default."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    step = 360.0 / count if step_deg is None else float(step_deg)
    return [(offset_deg + k * step) % 360.0 for k in range(count)]


def connect_strings(count: int, base_instance: int = 0, given: list[str] | None = None,
                    host: str = "127.0.0.1") -> list[str]:
    """pymavlink connection strings of the fleet: the ``given`` ones (one per vehicle) or each
    instance's TCP endpoint ``tcp:HOST:5760 + 10 I``. ValueError when they do not fit."""
    if given:
        if len(given) != count:
            raise ValueError(f"--connect given {len(given)} times for --count {count}: give one per vehicle or none")
        if len(set(given)) != len(given):
            raise ValueError("--connect lists the same connection twice")
        return list(given)
    if base_instance < 0 or 5760 + 10 * (base_instance + count - 1) > 65535:
        raise ValueError(f"instances {base_instance}..{base_instance + count - 1} have no TCP ports")
    return [instance_connect(base_instance + k, host) for k in range(count)]


def common_offsets_m(homes: list[Home]) -> list[tuple[float, float, float]]:
    """(east, north, up) m of each home from the first one (the fleet's common frame)."""
    h0 = homes[0]
    out = []
    for h in homes:
        e, n = latlon_to_enu(h.lat_deg, h.lon_deg, h0.lat_deg, h0.lon_deg, h0.alt_amsl_m)
        out.append((float(e), float(n), float(h.alt_amsl_m - h0.alt_amsl_m)))
    return out


@dataclass
class FleetMember:
    """One vehicle of the fleet and what happened to it."""

    index: int
    instance: int
    connect: str
    helix: Helix
    out_dir: Path
    vehicle: Vehicle | None = None
    exit_code: int | None = None
    error: str = ""
    result: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"vehicle {self.instance}"


def _fly_member(m: FleetMember, opts: FlightOptions, log_lock: threading.Lock) -> None:
    def log(msg: str) -> None:
        with log_lock:
            print(f"gcs-fleet: {m.label} (sysid {m.vehicle.target_system if m.vehicle else '?'}): {msg}",
                  file=sys.stderr, flush=True)

    assert m.vehicle is not None
    try:
        m.result = fly_helix(m.vehicle, m.helix, m.out_dir, opts, log)
        m.exit_code = 0
        log(f"mission complete, landed and disarmed ({m.result['facts']['flight_wall_s']:.1f} s wall from arming)")
    except ExitError as e:
        m.exit_code, m.error = e.code, str(e)
    except NoHeartbeat as e:
        m.exit_code, m.error = 2, str(e)
    except GcsError as e:
        m.exit_code, m.error = 1, str(e)
    except Exception as e:  # a bug in one vehicle's thread must not hang the others' report
        m.exit_code, m.error = 1, f"{type(e).__name__}: {e}"
    if m.exit_code:
        log(f"error: {m.error}")


def fleet_summary(members: list[FleetMember]) -> dict[str, Any]:
    """The fleet's summary.json content (see the module docstring)."""
    homes = [m.result.get("home") for m in members]
    offsets = common_offsets_m(homes) if all(h is not None for h in homes) else [None] * len(members)
    vehicles = []
    for m, off in zip(members, offsets):
        s = m.result.get("summary") or {}
        h = m.result.get("home")
        vehicles.append({
            "instance": m.instance,
            "system_id": m.vehicle.target_system if m.vehicle is not None else None,
            "connect": m.connect,
            "exit_code": m.exit_code,
            "error": m.error or None,
            "home": None if h is None else {"lat_deg": h.lat_deg, "lon_deg": h.lon_deg, "alt_amsl_m": h.alt_amsl_m},
            "offset_enu_m": None if off is None else list(off),
            "phase_deg": m.helix.phase_deg,
            "rms_distance_m": s.get("rms_distance_m"),
            "max_distance_m": s.get("max_distance_m"),
            "helix_window_valid": s.get("helix_window_valid"),
            "flight_time_s": s.get("flight_time_s"),
            "flight_wall_s": (m.result.get("facts") or {}).get("flight_wall_s"),
            "source": s.get("source"),
            "dir": str(m.out_dir),
        })
    ok = [v for v in vehicles if v["exit_code"] == 0]
    return {
        "count": len(members),
        "completed": len(ok),
        "helix": {"duration_s": members[0].helix.duration_s, "start_alt_m": members[0].helix.start_alt_m},
        "frame": "ENU metres from vehicle 0's home (x east, y north, z up)",
        "worst_rms_distance_m": max((v["rms_distance_m"] for v in ok if v["rms_distance_m"] is not None), default=None),
        "worst_max_distance_m": max((v["max_distance_m"] for v in ok if v["max_distance_m"] is not None), default=None),
        "vehicles": vehicles,
    }


def make_fleet_figures(members: list[FleetMember], summary: dict[str, Any], out_dir: Path) -> dict[str, Path]:
    """``fleet_3d.png`` and ``fleet_xyz.png`` of the vehicles that have a recorded flight."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gcs_tools.plot import load_rows, telemetry_from_rows

    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    flown = []
    for m, v in zip(members, summary["vehicles"]):
        csv_path = m.result.get("csv")
        s = m.result.get("summary")
        if csv_path is None or s is None or v["offset_enu_m"] is None:
            continue
        tr = telemetry_from_rows(load_rows(csv_path)).flown
        if tr is not None and len(tr):
            flown.append((m, v, tr, s))
    files: dict[str, Path] = {}
    if not flown:
        return files
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(111, projection="3d")
    for i, (m, v, tr, s) in enumerate(flown):
        c = colors[i % len(colors)]
        off = np.asarray(v["offset_enu_m"])
        ref = m.helix.position_enu_m(np.linspace(0.0, m.helix.duration_s, 1500)) + off
        p = tr.enu_m + off
        ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "--", color=c, lw=0.9, alpha=0.7)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", color=c, lw=1.1,
                label=f"instance {m.instance} (sysid {v['system_id']}), phase {m.helix.phase_deg:g} deg, "
                      f"RMS {100 * s['rms_distance_m']:.1f} cm")
        ax.scatter([off[0]], [off[1]], [off[2]], color=c, marker="^", s=25)
    # true proportions: the homes spread the fleet along one axis, circles must stay circles
    pts = np.concatenate([tr.enu_m + np.asarray(v["offset_enu_m"]) for _, v, tr, _ in flown])
    span = np.maximum(pts.max(axis=0) - pts.min(axis=0), 0.5)
    ax.set_box_aspect(tuple(float(x) for x in span))
    from matplotlib.ticker import MaxNLocator

    for axis, n in zip((ax.xaxis, ax.yaxis, ax.zaxis), span):  # few ticks on a short axis
        axis.set_major_locator(MaxNLocator(max(2, min(8, int(np.ceil(n / span.max() * 8))))))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(f"Fleet of {len(members)}: phase-shifted helices (dashed: reference; ^ homes)")
    ax.legend(loc="upper left", fontsize=7)
    files["fleet_3d"] = out_dir / "fleet_3d.png"
    fig.tight_layout()
    fig.savefig(files["fleet_3d"], dpi=110)
    plt.close(fig)

    fig, axs = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    labels = ("x east (m)", "y north (m)", "z up (m)")
    for i, (m, v, tr, s) in enumerate(flown):
        c = colors[i % len(colors)]
        off = np.asarray(v["offset_enu_m"])
        th = np.linspace(0.0, m.helix.duration_s, 1500)
        ref = m.helix.position_enu_m(th) + off
        for k in range(3):
            axs[k].plot(th, ref[:, k], "--", color=c, lw=0.9, alpha=0.7)
            axs[k].plot(tr.t_s - s["reference_t0_s"], tr.enu_m[:, k] + off[k], "-", color=c, lw=1.0,
                        label=f"instance {m.instance}" if k == 0 else None)
    for k in range(3):
        axs[k].set_ylabel(labels[k])
        axs[k].grid(True, alpha=0.3)
    axs[0].legend(loc="best", fontsize=8)
    axs[0].set_title("Fleet positions in the common frame (dashed: each vehicle's reference)")
    axs[-1].set_xlabel("helix time t (s), each vehicle's reference aligned to its flight")
    files["fleet_xyz"] = out_dir / "fleet_xyz.png"
    fig.tight_layout()
    fig.savefig(files["fleet_xyz"], dpi=110)
    plt.close(fig)
    return files


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="gcs-fleet", description="Fly N sim-vehicle instances on phase-shifted helices "
                                 "at once, record and plot them together.",
                                 epilog="Exit status: 0 all vehicles ok; else the first failed vehicle's gcs-helix "
                                        "status (1 other, 2 no vehicle, 3 arming refused, 4 mission rejected, "
                                        "5 command failed).")
    ap.add_argument("--count", type=int, required=True, metavar="N", help="number of vehicles")
    add_signing_arguments(ap)
    ap.add_argument("--base-instance", type=int, default=0, metavar="B",
                    help="instance of vehicle 0 (sim-vehicle --instance; default 0)")
    ap.add_argument("--connect", action="append", default=None, metavar="URL",
                    help="pymavlink connection of one vehicle, repeat once per vehicle in order "
                         "(default tcp:127.0.0.1:5760+10*I for I = B..B+N-1)")
    ap.add_argument("--out", type=Path, required=True, metavar="DIR",
                    help="output: DIR/vehicle-<I>/ per vehicle, fleet figures and summary.json in DIR")
    ap.add_argument("--duration", type=float, default=60.0, help="helix time span, s (default 60)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--points", type=int, default=None, help="helix waypoints per vehicle (evenly spaced)")
    g.add_argument("--spacing-s", type=float, default=None, help="helix time between waypoints, s (default 0.5)")
    ap.add_argument("--start-alt", type=float, default=1.0, help="height of the helix start above home, m (default 1)")
    ap.add_argument("--phase-step-deg", type=float, default=None,
                    help="phase between consecutive vehicles, deg (default 360/N)")
    ap.add_argument("--phase-offset-deg", type=float, default=0.0, help="phase of vehicle 0, deg (default 0)")
    ap.add_argument("--rate-hz", type=float, default=25.0, help="recorded telemetry rate, Hz (default 25)")
    ap.add_argument("--timeout-s", type=float, default=900.0, help="wall-clock limit of each flight, s")
    ap.add_argument("--connect-timeout-s", type=float, default=60.0, help="seconds to wait for each vehicle")
    ap.add_argument("--link-timeout-s", type=float, default=10.0,
                    help="a vehicle's link counts as lost after this long without its HEARTBEAT, wall s "
                         "(default 10: 2N busy processes on a small machine can starve a link for seconds)")
    ap.add_argument("--no-plot", action="store_true", help="record but make no figures")
    ap.add_argument("--launch", action="store_true",
                    help="start the fleet first (python -m sitl.sim_vehicle --count N --instance B, logs in "
                         "DIR/stack) and stop it at the end")
    ap.add_argument("--speedup", default="max", help="with --launch: sim-vehicle --speedup (default max)")
    ap.add_argument("--scenario", default="ground-start", help="with --launch: scenario (default ground-start)")
    ap.add_argument("--seed", type=int, default=0, help="with --launch: sim-vehicle --seed (vehicle k: seed + k)")
    return ap


def _launch(a: argparse.Namespace) -> subprocess.Popen:
    from gcs_tools.demo import child_env
    from sitl.process_group import start_group

    stack = a.out / "stack"
    stack.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "sitl.sim_vehicle", "--count", str(a.count), "--instance", str(a.base_instance),
           "--speedup", a.speedup, "--scenario", a.scenario, "--seed", str(a.seed), "--log", str(stack)]
    log = open(stack / "sim-vehicle.log", "w")
    try:
        return start_group(cmd, env=child_env(), stdout=log, stderr=subprocess.STDOUT, stdin=None)
    finally:
        log.close()  # the child has its own descriptor


def run(a: argparse.Namespace) -> int:
    """Connect, fly every vehicle at once, report (the CLI without the launcher)."""
    try:
        urls = connect_strings(a.count, a.base_instance, a.connect)
        helices = [Helix(a.duration, a.start_alt, p)
                   for p in phases_deg(a.count, a.phase_step_deg, a.phase_offset_deg)]
    except ValueError as e:
        print(f"gcs-fleet: error: {e}", file=sys.stderr)
        return 1
    a.out.mkdir(parents=True, exist_ok=True)
    members = []
    for k, (url, h) in enumerate(zip(urls, helices)):
        inst = a.base_instance + k
        members.append(FleetMember(k, inst, url, h, a.out / f"vehicle-{inst}"))
    try:
        for m in members:
            try:
                m.vehicle = connect(m.connect, timeout_s=a.connect_timeout_s, link_timeout_s=a.link_timeout_s,
                                    signing_key=signing_key(a))
            except NoHeartbeat as e:
                print(f"gcs-fleet: error: {m.label}: {e}", file=sys.stderr)
                return 2
            print(f"gcs-fleet: {m.label}: system {m.vehicle.target_system} on {m.connect}, helix phase "
                  f"{m.helix.phase_deg:g} deg", file=sys.stderr, flush=True)
        ids = [m.vehicle.target_system for m in members if m.vehicle is not None]
        if len(set(ids)) != len(ids):
            print(f"gcs-fleet: error: two links answer with the same system id ({ids}): each vehicle needs its "
                  "own (sim-vehicle --count gives 1 + I)", file=sys.stderr)
            return 1
        opts = FlightOptions(points=a.points, spacing_s=None if a.points is not None else (a.spacing_s or DEFAULT_SPACING_S),
                             rate_hz=a.rate_hz, timeout_s=a.timeout_s, progress=False, plot=not a.no_plot)
        lock = threading.Lock()
        threads = [threading.Thread(target=_fly_member, args=(m, opts, lock), name=m.label, daemon=True)
                   for m in members]
        t0 = time.monotonic()
        for t in threads:
            t.start()
        for t in threads:  # each flight has its own timeout; leave a margin for the plots
            t.join(timeout=max(1.0, a.timeout_s + 120.0 - (time.monotonic() - t0)))
        for m in members:
            if m.exit_code is None:
                m.exit_code, m.error = 1, "the flight thread did not finish in time"
    finally:
        for m in members:
            if m.vehicle is not None:
                m.vehicle.close()
    summary = fleet_summary(members)
    if not a.no_plot:
        summary["files"] = {k: str(p) for k, p in make_fleet_figures(members, summary, a.out).items()}
    summary["wall_s"] = time.monotonic() - t0
    sp = a.out / "summary.json"
    sp.write_text(json.dumps(summary, indent=2) + "\n")
    for v in summary["vehicles"]:
        rms = "-" if v["rms_distance_m"] is None else f"{100 * v['rms_distance_m']:.2f} cm"
        mx = "-" if v["max_distance_m"] is None else f"{100 * v['max_distance_m']:.2f} cm"
        print(f"instance {v['instance']} sysid {v['system_id']}: exit {v['exit_code']}, phase {v['phase_deg']:g} deg, "
              f"rms {rms}, max {mx}, window valid {v['helix_window_valid']}  ({v['dir']})")
    for k, p in (summary.get("files") or {}).items():
        print(f"{k}: {p}")
    print(f"summary: {sp}")
    failed = [m for m in members if m.exit_code]
    return failed[0].exit_code if failed else 0


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    if a.count < 1:
        print("gcs-fleet: error: --count must be >= 1", file=sys.stderr)
        return 1
    sim = None
    try:
        if a.launch:
            a.out.mkdir(parents=True, exist_ok=True)
            sim = _launch(a)
            print(f"gcs-fleet: started sim-vehicle --count {a.count} (pid {sim.pid}, logs in {a.out / 'stack'})",
                  file=sys.stderr, flush=True)
        return run(a)
    except KeyboardInterrupt:
        print("gcs-fleet: interrupted", file=sys.stderr)
        return 130
    finally:
        if sim is not None:
            from gcs_tools.demo import _stop

            code = _stop(sim)
            if code not in (0, None):
                print(f"gcs-fleet: sim-vehicle exited with {code} (see {a.out / 'stack'})", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
