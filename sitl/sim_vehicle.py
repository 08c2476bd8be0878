"""``sim-vehicle``: start the plant (``sitl``) and the flight controller (``autopilot``) together.

This is what a user starts before any ground-station script, like ArduPilot's ``sim_vehicle.py``
or PX4's ``make px4_sitl``::

    sim-vehicle --scenario ground-start               # lockstep at (at most) real time
    sim-vehicle --scenario ground-disturbed --speedup max --seed 3   # lockstep, as fast as possible
    sim-vehicle --speedup 5                           # lockstep, simulated time <= 5x wall clock
    sim-vehicle --free-running                        # free-running plant at real time

Both children get the same ``--scenario``, ``--config``, ``--set``, ``--seed`` and
``--instance``. As in PX4 and ArduPilot SITL the plant always runs in lockstep (never a frame
skipped): ``--speedup N`` (default 1) paces simulated time to at most N x wall clock (slower when
the CPU cannot keep up; the achieved factor is in sitl's status line and CLOCK message),
``--speedup max`` runs unpaced. ``--free-running`` (with ``--speedup N``) instead runs the plant
free at N x wall clock, holding the last command and cutting the motors after
``link.command_timeout_s`` without one. SIGINT/SIGTERM are forwarded so both stop cleanly; if either child
dies the other is stopped and ``sim-vehicle`` exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from autopilot.configuration import ConfigError, add_config_arguments, config_from_args

#: MAVLink ports of instance 0; instance I adds 10 * I (as ArduPilot SITL does per instance).
MAVLINK_PORT_STEP = 10


def default_mavlink_endpoints(instance: int) -> list[str]:
    """The autopilot's default MAVLink endpoints for ``instance`` (docs/mavlink.md "Connecting")."""
    k = MAVLINK_PORT_STEP * instance
    return [f"udpout:127.0.0.1:{14550 + k}", f"udpout:127.0.0.1:{14540 + k}", f"tcpin:127.0.0.1:{5760 + k}"]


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
    p.add_argument("--seed", type=int, default=0, help="seed of every random source of the plant")
    p.add_argument("--instance", type=int, default=0, help="vehicle instance (system id 1+I, ports shifted)")
    p.add_argument("--estimator", choices=["ekf", "truth"], default=None, help="autopilot state source")
    p.add_argument("--mavlink", action="append", default=None, metavar="ENDPOINT",
                   help="autopilot MAVLink endpoint (repeatable; default the three standard ones)")
    p.add_argument("--log", type=Path, default=None, metavar="DIR",
                   help="directory for the truth log and both processes' logs")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds of simulated time")
    return p


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM if sim-vehicle dies (Linux prctl PR_SET_PDEATHSIG).

    The children run in their own sessions (so a terminal's Ctrl-C reaches them once, through
    sim-vehicle), which also means a SIGKILLed sim-vehicle would otherwise leave them running.
    """
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def child_env() -> dict[str, str]:
    """The environment for stack processes: single-threaded BLAS, MAVLink 2, unbuffered output."""
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("MAVLINK20", "1")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def build_commands(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    """The ``sitl`` and ``autopilot`` command lines for the parsed options."""
    common = ["--config", str(args.config), "--scenario", args.scenario, "--instance", str(args.instance)]
    for item in args.overrides:
        common += ["--set", item]
    sitl = [sys.executable, "-m", "sitl", *common, "--seed", str(args.seed)]
    if args.free_running:
        sitl += ["--free-running"]
    sitl += ["--speedup", "max" if args.speedup is None else repr(args.speedup)]
    if args.duration is not None:
        sitl += ["--duration", repr(args.duration)]
    autopilot = [sys.executable, "-m", "autopilot", *common]
    if args.estimator:
        autopilot += ["--estimator", args.estimator]
    for endpoint in args.mavlink or []:
        autopilot += ["--mavlink", endpoint]
    if args.log is not None:
        sitl += ["--truth-log", str(args.log / "truth.csv")]
        autopilot += ["--log", str(args.log)]
    return sitl, autopilot


def mode_text(args: argparse.Namespace) -> str:
    if args.free_running:
        return f"free-running x{args.speedup:g}"
    return "lockstep (as fast as possible)" if args.speedup is None else f"lockstep paced x{args.speedup:g}"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.free_running and args.speedup is None:
        parser.error("--free-running needs a numeric --speedup (max is lockstep only)")
    try:
        config_from_args(args)  # validate once here so a bad value is reported before anything starts
    except ConfigError as exc:
        print(f"sim-vehicle: {exc}", file=sys.stderr)
        return 2
    if args.log is not None:
        args.log.mkdir(parents=True, exist_ok=True)
    sitl_cmd, autopilot_cmd = build_commands(args)
    env = child_env()
    stopping = False

    def _forward(signum: int, _frame: object) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGINT, _forward)
    signal.signal(signal.SIGTERM, _forward)

    def _open_log(name: str):
        return open(args.log / name, "w") if args.log is not None else None

    logs = [_open_log("sitl.log"), _open_log("autopilot.log")]
    children: dict[str, subprocess.Popen] = {}
    children["sitl"] = subprocess.Popen(sitl_cmd, env=env, stderr=logs[0], stdout=logs[0], start_new_session=True,
                                        preexec_fn=_die_with_parent)
    children["autopilot"] = subprocess.Popen(autopilot_cmd, env=env, stderr=logs[1], stdout=logs[1],
                                             start_new_session=True, preexec_fn=_die_with_parent)
    mode = mode_text(args)
    print(f"sim-vehicle: scenario {args.scenario}, seed {args.seed}, instance {args.instance}, {mode}", flush=True)
    print(f"sim-vehicle: sitl pid {children['sitl'].pid}, autopilot pid {children['autopilot'].pid}", flush=True)
    for endpoint in args.mavlink or default_mavlink_endpoints(args.instance):
        kind, _, rest = endpoint.partition(":")
        hint = {"udpout": f"udp:{rest} (listen)", "tcpin": f"tcp:{rest}", "udpin": f"udpout:{rest}"}.get(kind, endpoint)
        print(f"sim-vehicle: MAVLink {endpoint}  ->  connect a GCS with {hint}", flush=True)
    if args.log is not None:
        print(f"sim-vehicle: logs in {args.log}", flush=True)

    exit_code = 0
    try:
        while not stopping:
            dead = [(name, p.returncode) for name, p in children.items() if p.poll() is not None]
            if dead:
                for name, code in dead:
                    print(f"sim-vehicle: {name} exited with code {code}", file=sys.stderr, flush=True)
                # A plant that reached --duration ends with 0; anything else is a failure.
                exit_code = 0 if all(code == 0 for _, code in dead) else 1
                break
            time.sleep(0.1)
    finally:
        for p in children.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 5.0
        for name, p in children.items():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f"sim-vehicle: {name} did not stop, killing it", file=sys.stderr, flush=True)
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for fh in logs:
            if fh is not None:
                fh.close()
    return exit_code


if __name__ == "__main__":
    sys.exit(main())
