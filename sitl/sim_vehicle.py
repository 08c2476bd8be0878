"""``sim-vehicle``: start the plant (``sitl``) and the flight controller (``autopilot``) together.

This is what a user starts before any ground-station script, like ArduPilot's ``sim_vehicle.py``
or PX4's ``make px4_sitl``::

    sim-vehicle --scenario ground-start               # lockstep at (at most) real time
    sim-vehicle --scenario ground-disturbed --speedup max --seed 3   # lockstep, as fast as possible
    sim-vehicle --speedup 5                           # lockstep, simulated time <= 5x wall clock
    sim-vehicle --free-running                        # free-running plant at real time
    sim-vehicle --count 3 --speedup max               # a fleet: instances 0, 1, 2 (docs/fleet.md)

Both children get the same ``--scenario``, ``--config``, ``--set``, ``--seed`` and
``--instance``. As in PX4 and ArduPilot SITL the plant always runs in lockstep (never a frame
skipped): ``--speedup N`` (default 1) paces simulated time to at most N x wall clock (slower when
the CPU cannot keep up; the achieved factor is in sitl's status line and CLOCK message),
``--speedup max`` runs unpaced. ``--free-running`` (with ``--speedup N``) instead runs the plant
free at N x wall clock, holding the last command and cutting the motors after
``link.command_timeout_s`` without one. SIGINT/SIGTERM are forwarded so both stop cleanly; if either child
dies the other is stopped and ``sim-vehicle`` exits non-zero.

Fleets (docs/fleet.md, layout in :mod:`sitl.fleet`): ``--count N`` starts instances
``--instance`` .. ``--instance + N - 1``, each its own ``sitl`` and ``autopilot`` with system id
``1 + I``, MAVLink ports ``+10 I`` (the API port ``+I``) (``--mavlink`` endpoints: ``+10 k`` for the k-th vehicle),
plant port ``link.base_port + I``, keys ``<prefix>/I/...``, seed ``--seed + k``, logs in
``--log DIR/vehicle-<I>/`` and a home ``k * DIST`` m along ``--auto-offset-line BEARING,DIST``
(default 90,5: a line to the east, 5 m apart), or the homes and per-vehicle ``--set`` items of a
fleet file (``--fleet config/fleets/square.toml``). It prints a table of every vehicle. One
supervisor for all: SIGINT/SIGTERM stop every child; a child that fails (non-zero exit) stops the
whole fleet and ``sim-vehicle`` exits 1; a vehicle whose plant ends cleanly (``--duration``)
is stopped alone and the others go on (exit 0 once all have). ``--count 1`` (the default) is the
single-vehicle launcher, unchanged.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from autopilot.configuration import ConfigError, add_config_arguments, config_from_args, load_config
from autopilot.config_loader import read_toml
from autopilot.geodesy import GeoPoint
from sitl.fleet import (  # noqa: F401  (MAVLINK_PORT_STEP, default_mavlink_endpoints: public names of this module)
    DEFAULT_OFFSET_LINE,
    MAVLINK_PORT_STEP,
    FleetFileVehicle,
    FleetVehicle,
    OffsetLine,
    default_mavlink_endpoints,
    fleet_table,
    gcs_hint,
    parse_fleet_file,
    parse_offset_line,
    plan_fleet,
)
from sitl.process_group import signal_group, start_group, stop_group


def parse_speedup(text: str) -> float | None:
    """``max`` -> None (unpaced lockstep); a positive number -> that speed-up."""
    if text.strip().lower() == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speedup must be a positive number or 'max', got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError("--speedup must be a positive number or 'max'")
    return value


def _parse_count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--count must be a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"--count must be >= 1, got {value}")
    return value


def _parse_offset_line(text: str) -> OffsetLine:
    try:
        return parse_offset_line(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sim-vehicle", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arguments(p, scenario_default="ground-start")
    p.add_argument("--speedup", type=parse_speedup, default=1.0, metavar="N|max",
                   help="lockstep with simulated time at most N times real time (default 1), or 'max': "
                        "lockstep as fast as possible; with --free-running: the free-running plant's speed")
    p.add_argument("--free-running", action="store_true",
                   help="run the plant free (not lockstep) at --speedup x real time, ESC-style motor cut "
                        "after link.command_timeout_s without a command")
    p.add_argument("--seed", type=int, default=0, help="seed of every random source of the plant "
                                                       "(vehicle k of a fleet: seed + k)")
    p.add_argument("--instance", type=int, default=0,
                   help="vehicle instance (system id 1+I, ports shifted); with --count: the first instance")
    p.add_argument("--count", type=_parse_count, default=None, metavar="N",
                   help="start N vehicles, instances I..I+N-1, each its own plant and autopilot (default 1, "
                        "or the fleet file's number of vehicles)")
    p.add_argument("--fleet", type=Path, default=None, metavar="FILE",
                   help="fleet file (e.g. config/fleets/square.toml): one [[vehicle]] per vehicle with its home "
                        "offset east_m/north_m and its own --set items (replaces --auto-offset-line)")
    p.add_argument("--auto-offset-line", type=_parse_offset_line, default=parse_offset_line(DEFAULT_OFFSET_LINE),
                   metavar="BEARING,DIST",
                   help="with --count: vehicle k's home is k*DIST m from the configured home towards BEARING "
                        f"(deg from north; default {DEFAULT_OFFSET_LINE}: a line to the east, 5 m apart; 0,0: "
                        "all at the same home)")
    p.add_argument("--estimator", choices=["ekf", "truth"], default=None, help="autopilot state source")
    p.add_argument("--mavlink", action="append", default=None, metavar="ENDPOINT",
                   help="autopilot MAVLink endpoint (repeatable; default the three standard ones); with "
                        "--count, vehicle k gets each endpoint's port + 10*k")
    p.add_argument("--log", type=Path, default=None, metavar="DIR",
                   help="directory for the truth log and both processes' logs (a fleet: DIR/vehicle-<I>/)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds of simulated time")
    p.add_argument("--router", default=None, metavar="ZENOH_ENDPOINT",
                   help="plant and autopilot reach each other through this zenoh router (sitl-router; "
                        "docs/plant-link.md \"Across hosts\") instead of the direct peer link")
    p.add_argument("--state-dir", type=Path, default=None, metavar="DIR",
                   help="the autopilots' persistent state (MAVLink signing key store; default their working "
                        "directory, as ArduPilot SITL's eeprom)")
    p.add_argument("--plan-listen", default=None, metavar="ZENOH_ENDPOINT",
                   help="the autopilot also listens on this zenoh endpoint (e.g. tcp/127.0.0.1:7500), so tools "
                        "can subscribe to its controller plan <prefix>/<I>/plan (docs/plant-link.md; zenoh peers "
                        "do not forward each other's samples); in a fleet vehicle I gets the port + I")
    return p


def plan_listen_endpoint(endpoint: str, instance: int) -> str:
    """``endpoint`` (``proto/host:port``) with the port moved up by ``instance``."""
    head, sep, port = endpoint.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"--plan-listen {endpoint!r}: expected proto/host:port, e.g. tcp/127.0.0.1:7500")
    return f"{head}:{int(port) + int(instance)}"


def child_env() -> dict[str, str]:
    """The environment for stack processes: single-threaded BLAS, MAVLink 2, unbuffered output."""
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("MAVLINK20", "1")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def vehicle_log_dir(args: argparse.Namespace, vehicle: FleetVehicle | None) -> Path | None:
    """Where ``vehicle``'s logs go: ``--log`` itself for one vehicle, ``--log/vehicle-<I>`` in a fleet."""
    if args.log is None:
        return None
    return args.log / vehicle.log_subdir if vehicle is not None and vehicle.log_subdir else args.log


def build_commands(args: argparse.Namespace, vehicle: FleetVehicle | None = None) -> tuple[list[str], list[str]]:
    """The ``sitl`` and ``autopilot`` command lines for the parsed options.

    ``vehicle``: one vehicle of a fleet (:func:`sitl.fleet.plan_fleet`); None (or vehicle 0 of a
    fleet of one) is the single vehicle ``--instance`` exactly as the options say.
    """
    instance = args.instance if vehicle is None else vehicle.instance
    seed = args.seed if vehicle is None else vehicle.seed
    common = ["--config", str(args.config), "--scenario", args.scenario, "--instance", str(instance)]
    for item in args.overrides:
        common += ["--set", item]
    if vehicle is not None:  # after the user's --set, so a fleet home wins over a home.* override
        for item in [*vehicle.home_overrides(), *vehicle.overrides]:
            common += ["--set", item]
    if getattr(args, "router", None):
        common += ["--router", args.router]
    sitl = [sys.executable, "-m", "sitl", *common, "--seed", str(seed)]
    if args.free_running:
        sitl += ["--free-running"]
    sitl += ["--speedup", "max" if args.speedup is None else repr(args.speedup)]
    if args.duration is not None:
        sitl += ["--duration", repr(args.duration)]
    autopilot = [sys.executable, "-m", "autopilot", *common]
    if args.estimator:
        autopilot += ["--estimator", args.estimator]
    if getattr(args, "state_dir", None) is not None:
        autopilot += ["--state-dir", str(args.state_dir)]
    if getattr(args, "plan_listen", None):
        autopilot += ["--listen", plan_listen_endpoint(args.plan_listen, instance - args.instance)]
    endpoints = (args.mavlink or []) if vehicle is None or args.mavlink is None else list(vehicle.mavlink)
    for endpoint in endpoints:
        autopilot += ["--mavlink", endpoint]
    log_dir = vehicle_log_dir(args, vehicle)
    if log_dir is not None:
        sitl += ["--truth-log", str(log_dir / "truth.csv")]
        autopilot += ["--log", str(log_dir)]
    return sitl, autopilot


def plan_from_args(args: argparse.Namespace) -> list[FleetVehicle]:
    """The fleet the options describe (one vehicle without ``--count`` or ``--fleet``).

    Raises ConfigError for a bad configuration or fleet file (naming the file and key) and
    ValueError for a fleet that cannot exist (instances or ports out of range, a malformed
    ``--mavlink``, ``--count`` disagreeing with the fleet file).
    """
    config = config_from_args(args)  # validate once here so a bad value is reported before anything starts
    file_vehicles: list[FleetFileVehicle] | None = None
    if args.fleet is not None:
        file_vehicles = parse_fleet_file(read_toml(args.fleet), str(args.fleet))
        for k, fv in enumerate(file_vehicles):  # each vehicle's own configuration must load too
            if fv.overrides:
                try:
                    load_config(scenario=args.scenario, overrides=[*args.overrides, *fv.overrides],
                                config_dir=args.config)
                except ConfigError as exc:
                    raise ConfigError(f"{args.fleet}: vehicle[{k}].set: {exc}") from None
    count = args.count if args.count is not None else (len(file_vehicles) if file_vehicles else 1)
    home = GeoPoint(config.home.lat_deg, config.home.lon_deg, config.home.alt_m)
    link = config.link
    return plan_fleet(count, args.instance, args.seed, home, args.auto_offset_line, link.listen_host,
                      link.base_port, link.key_prefix, args.mavlink, file_vehicles)


def mode_text(args: argparse.Namespace) -> str:
    if args.free_running:
        return f"free-running x{args.speedup:g}"
    return "lockstep (as fast as possible)" if args.speedup is None else f"lockstep paced x{args.speedup:g}"


class _Child:
    """One started process of a vehicle."""

    def __init__(self, vehicle: FleetVehicle, name: str, proc: subprocess.Popen, log) -> None:
        self.vehicle = vehicle
        self.name = name
        self.proc = proc
        self.log = log
        self.reported = False
        self.stopped = False  # sim-vehicle stopped it (its exit code is not a failure)

    def describe(self, fleet: bool) -> str:
        return f"{self.vehicle.label} {self.name}" if fleet else self.name


def _terminate(children: list[_Child]) -> None:
    """SIGTERM the process group of each child still running (marked as stopped by sim-vehicle)."""
    for c in children:
        if c.proc.poll() is None:
            c.stopped = True
            signal_group(c.proc, signal.SIGTERM, whole_group=True)


def _reap(children: list[_Child], fleet: bool, timeout_s: float = 5.0) -> None:
    """Wait for ``children`` (already signalled) for ``timeout_s`` in all; SIGKILL the rest."""
    deadline = time.monotonic() + timeout_s
    for c in children:
        stop_group(c.proc, signal_first=None, timeout_s=max(0.1, deadline - time.monotonic()), kill_wait_s=None,
                   on_kill=lambda c=c: print(f"sim-vehicle: {c.describe(fleet)} did not stop, killing it",
                                             file=sys.stderr, flush=True))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.free_running and args.speedup is None:
        parser.error("--free-running needs a numeric --speedup (max is lockstep only)")
    try:
        vehicles = plan_from_args(args)
    except ConfigError as exc:
        print(f"sim-vehicle: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"sim-vehicle: {exc}", file=sys.stderr)
        return 2
    fleet = len(vehicles) > 1
    if args.log is not None:
        for v in vehicles:
            vehicle_log_dir(args, v).mkdir(parents=True, exist_ok=True)
    env = child_env()
    stopping = False

    def _forward(signum: int, _frame: object) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGINT, _forward)
    signal.signal(signal.SIGTERM, _forward)

    children: list[_Child] = []
    mode = mode_text(args)
    exit_code = 0
    try:
        for v in vehicles:
            per_vehicle = fleet or args.fleet is not None  # a one-vehicle fleet file still sets its home
            sitl_cmd, autopilot_cmd = build_commands(args, v if per_vehicle else None)
            log_dir = vehicle_log_dir(args, v if per_vehicle else None)
            for name, cmd in (("sitl", sitl_cmd), ("autopilot", autopilot_cmd)):
                fh = open(log_dir / f"{name}.log", "w") if log_dir is not None else None
                try:
                    proc = start_group(cmd, env=env, stderr=fh, stdout=fh, stdin=None, die_with_parent=True)
                except BaseException:
                    if fh is not None:
                        fh.close()
                    raise
                children.append(_Child(v, name, proc, fh))
            if fleet:
                pids = [c.proc.pid for c in children[-2:]]
                print(f"sim-vehicle: vehicle {v.instance} sysid {v.system_id} sitl pid {pids[0]}, "
                      f"autopilot pid {pids[1]}", flush=True)
        if fleet:
            first, last = vehicles[0].instance, vehicles[-1].instance
            print(f"sim-vehicle: {len(vehicles)} vehicles (instances {first}..{last}), scenario {args.scenario}, "
                  f"seeds {vehicles[0].seed}..{vehicles[-1].seed}, {mode}", flush=True)
            for line in fleet_table(vehicles):
                print(f"sim-vehicle: {line}", flush=True)
        else:
            by_name = {c.name: c.proc for c in children}
            print(f"sim-vehicle: scenario {args.scenario}, seed {args.seed}, instance {args.instance}, {mode}",
                  flush=True)
            print(f"sim-vehicle: sitl pid {by_name['sitl'].pid}, autopilot pid {by_name['autopilot'].pid}", flush=True)
            for endpoint in args.mavlink or default_mavlink_endpoints(args.instance):
                print(f"sim-vehicle: MAVLink {endpoint}  ->  connect a GCS with {gcs_hint(endpoint)}", flush=True)
        if args.log is not None:
            print(f"sim-vehicle: logs in {args.log}" + (" (vehicle-<I>/ per vehicle)" if fleet else ""), flush=True)

        while not stopping:
            failed = False
            for c in children:
                code = c.proc.poll()
                if code is None or c.reported or c.stopped:
                    continue
                c.reported = True
                print(f"sim-vehicle: {c.describe(fleet)} exited with code {code}", file=sys.stderr, flush=True)
                if code != 0:
                    failed = True
                else:  # a plant that reached --duration ends with 0: that vehicle is done
                    _terminate([o for o in children if o.vehicle is c.vehicle])
            if failed:
                exit_code = 1  # one child failed: the whole fleet stops (docs/fleet.md)
                break
            if all(c.proc.poll() is not None for c in children):
                break
            time.sleep(0.1)
        if fleet and stopping:
            print("sim-vehicle: stopping all vehicles", file=sys.stderr, flush=True)
    finally:
        _terminate(children)
        _reap(children, fleet)
        for c in children:
            if c.log is not None:
                c.log.close()
    return exit_code


if __name__ == "__main__":
    sys.exit(main())
